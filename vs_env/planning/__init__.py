"""Closed-form image-space path planning (Mezouar & Chaumette; Hadj-Abdelkader et al.)."""

from vs_env.planning.collineation import GeneralPath, RotationPath, TranslationPath
from vs_env.planning.common import MOTIONS, PlanningError
from vs_env.planning.image_path import ImagePath, PerspectiveImagePath
from vs_env.planning.planner import plan_image_path
from vs_env.planning.timing import TIMING_LAWS, timing_law

__all__ = [
    "plan_image_path",
    "PlanningError",
    "ImagePath",
    "PerspectiveImagePath",
    "RotationPath",
    "TranslationPath",
    "GeneralPath",
    "MOTIONS",
    "TIMING_LAWS",
    "timing_law",
]
