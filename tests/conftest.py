import os
import sys

# Test helper modules in tests/ are imported as plain modules.
sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MPLBACKEND", "Agg")

# Hypothesis draws the same examples on every run (CI must not depend on luck); set
# HYPOTHESIS_PROFILE=explore to search new examples locally.
from hypothesis import settings  # noqa: E402

settings.register_profile("deterministic", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))
