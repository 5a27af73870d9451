"""Closed-form image-space path planning (Mezouar & Chaumette; Hadj-Abdelkader et al.)."""

from vs_env.planning.collineation import GeneralPath, RotationPath, TranslationPath
from vs_env.planning.common import MOTIONS, PlanningError
from vs_env.planning.image_path import ImagePath, PerspectiveImagePath
from vs_env.planning.planner import plan_image_path
from vs_env.planning.timing import TIMING_LAWS, timing_law
from vs_env.planning.batch import BatchImagePath, plan_image_paths_batch  # noqa: E402 - after plan_image_path
from vs_env.planning.catadioptric_batch import BatchCatadioptricPath, plan_catadioptric_paths_batch  # noqa: E402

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
    "plan_image_paths_batch",
    "plan_catadioptric_paths_batch",
    "BatchImagePath",
    "BatchCatadioptricPath",
]
