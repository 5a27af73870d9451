"""Features measured in rendered images with OpenCV (colour-coded discs and bars)."""

from vs_env.perception.blobs import ColourFeatureDetector

__all__ = ["ColourFeatureDetector"]
