"""Simulation: the PyBullet facade, the robots carrying the camera, the targets and rendering."""

from vs_env.sim.pybullet_sim import PyBullet
from vs_env.sim.robots import ARMS, ROBOTS, Arm, FreeCamera
from vs_env.sim.targets import TARGETS, Target, make_target

__all__ = ["PyBullet", "Arm", "FreeCamera", "ARMS", "ROBOTS", "Target", "TARGETS", "make_target"]
