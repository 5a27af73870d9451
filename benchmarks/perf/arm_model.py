"""Speed of the numpy arm (vs_env.sim.arm_model) beside the scalar PyBullet arm, in one run.

For each arm and B in (1, 64, 1024), configurations (or steps) per second of

* ``fk_jacobian``: ``ArmModel.kinematics(q)`` (camera pose and Jacobian);
* ``twist_step``: ``ArmModel.twist_step`` (DLS, scaling, Newton step, limits; Jacobian included);
* ``collides``: ``ArmModel.collides`` (capsules against the table and board, housing);

and the scalar ``robots.Arm`` (PyBullet kinematics, one configuration per call): ``set_joints`` +
``jacobian`` (``fk_jacobian``), ``apply_twist`` in kinematic mode (``twist_step``) and ``collides``
(PyBullet's contacts). ``python -m benchmarks.perf.arm_model`` prints the figures as JSON, with the load.
"""

from __future__ import annotations

import os
import time

import numpy as np

from vs_env._json import dumps_json

__all__ = ["perf_arm_model"]


def _rate(fn, rows: int, min_time: float) -> float:
    """Rows per second of ``fn`` (best of three runs of at least ``min_time`` each)."""
    best = np.inf
    for _ in range(3):
        n, t0 = 0, time.perf_counter()
        while True:
            fn()
            n += 1
            dt = time.perf_counter() - t0
            if dt >= min_time:
                break
        best = min(best, dt / n)
    return rows / best


def perf_arm_model(sizes=(1, 64, 1024), min_time: float = 0.3) -> dict:
    from vs_env.geometry.se3 import make_pose
    from vs_env.sim.arm_model import ArmModel
    from vs_env.sim.pybullet_sim import PyBullet
    from vs_env.sim.robots import Arm
    from vs_env.sim.targets import build_table, build_target_body, make_target

    wMo = make_pose(np.eye(3), (0.40, 0.0, 0.005))  # the envs' ARM_TARGET_POSITION
    out = {"load_average": os.getloadavg(), "min_time_s": min_time}
    for name in ("xarm6", "panda"):
        model = ArmModel(name, wMo=wMo)
        rng = np.random.default_rng(0)
        row = {}
        for B in sizes:
            q = model.home + rng.uniform(-0.2, 0.2, (B, model.n))
            W = model.camera_pose(q)
            tw = rng.normal(0.0, 0.02, (B, 6))
            row[f"B={B}"] = {
                "fk_jacobian": _rate(lambda: model.kinematics(q), B, min_time),
                "twist_step": _rate(lambda: model.twist_step(q, W, tw, 0.01), B, min_time),
                "collides": _rate(lambda: model.collides(q), B, min_time),
            }
        sim = PyBullet()
        build_target_body(sim, make_target("square4"), wMo)
        build_table(sim)
        arm = Arm(sim, name)
        q0 = model.home + 0.1
        tw = np.full(6, 1e-3)

        def fk_jacobian():
            arm.set_joints(q0)
            arm.jacobian(q0)

        def twist_step():
            arm.set_joints(q0)
            arm.apply_twist(tw, 0.01)

        set_only = _rate(lambda: arm.set_joints(q0), 1, min_time)
        row["pybullet_scalar"] = {
            "fk_jacobian": _rate(fk_jacobian, 1, min_time),
            # apply_twist alone: the set_joints that rewinds the arm each call is taken out again.
            "twist_step": 1.0 / (1.0 / _rate(twist_step, 1, min_time) - 1.0 / set_only),
            "collides": _rate(lambda: arm.collides(), 1, min_time),
        }
        sim.close()
        out[name] = row
    return out


if __name__ == "__main__":  # pragma: no cover
    print(dumps_json(perf_arm_model(), indent=2))
