"""Features measured in rendered images with OpenCV (colour-coded discs and bars), pinhole and unified."""

from vs_env.perception.blobs import ColourFeatureDetector
from vs_env.perception.sphere import SphereFeatureDetector, pixel_solid_angles

__all__ = ["ColourFeatureDetector", "SphereFeatureDetector", "pixel_solid_angles"]
