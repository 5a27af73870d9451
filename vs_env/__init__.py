"""vs-env: visual-servoing Gymnasium environments with closed-form planned image-space references.

Importing ``vs_env`` registers the environment ids (``vs_env/EyeInHand-v0``,
``vs_env/FreeCamera-v0``, ``vs_env/OmniEyeInHand-v0``) with Gymnasium.
"""

__version__ = "0.1.0"
