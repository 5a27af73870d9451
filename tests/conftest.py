import os
import sys

# tests/scenes.py and other oracles are imported as plain modules.
sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MPLBACKEND", "Agg")
