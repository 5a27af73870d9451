"""Closed-loop behaviour of the laws on the independent free-camera harness, against the measurements of docs/math.md §Interaction matrix and control.

The roll table there (4-point square at 1 m, lambda = 1, dt = 10 ms, exact
SE(3) integration) was measured with the *true* current depths in L; the
agents only know d-hat*, so the test gives the law the true depths through a
test-only subclass (the oracle), which shows the implementation of the law and
the harness reproduce the recorded retreats.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_controllers_harness import SQUARE4, FreeCameraHarness, max_retreat, roll_pose

from controllers import IBVS, make_controller



class TrueDepthIBVS(IBVS):
    """IBVS with L at the current features and the TRUE current depths (test oracle only)."""

    def __init__(self, harness, **kw):
        super().__init__(depth="reference", **kw)
        self.harness = harness

    def act(self, observation):
        # L at the current features with the depths read from the observation: give it the true ones.
        return super().act(dict(observation, reference_depth=self.harness.depths()))


def _retreat(agent_factory, angle, steps=150):
    cMo, cdMo = roll_pose(angle)
    h = FreeCameraHarness(SQUARE4, cMo, cdMo, action_scale=np.full(6, 1e4))
    return max_retreat(agent_factory(h), h, steps)


@pytest.mark.parametrize("angle, recorded_m, digits", [(160.0, 4.9, 0.05), (170.0, 11.0, 0.5), (175.0, 24.0, 0.5)])
def test_true_depth_ibvs_reproduces_the_recorded_retreats(angle, recorded_m, digits):
    # The peak comes after ~70 steps; 150 steps cover it. 'digits' is the table's rounding.
    assert _retreat(lambda h: TrueDepthIBVS(h, saturate=False), angle) == pytest.approx(recorded_m, abs=digits)


def test_constant_depth_ibvs_retreats_less_than_true_depth_ibvs():
    """With Z-hat = d-hat* the translation columns do not shrink as the camera backs off: a smaller retreat."""
    r_agent = _retreat(lambda h: make_controller("ibvs", saturate=False), 160.0)
    r_true = _retreat(lambda h: TrueDepthIBVS(h, saturate=False), 160.0)
    assert 1.5 < r_agent < r_true


@pytest.mark.parametrize("name", ["ibvs", "ibvs-desired", "ibvs-mean", "pbvs"])
def test_small_errors_decay_at_the_gain(name):
    """Near the goal every law is linear: ``e(t) = e(0) exp(-lambda t)`` (task-function design)."""
    cMo, cdMo = roll_pose(1.0, translation=(2e-3, -1e-3, 3e-3), axis=(0.2, 0.1, 1.0))
    h = FreeCameraHarness(SQUARE4, cMo, cdMo, dt=0.001, action_scale=np.full(6, 10.0))
    agent = make_controller(name, gain=2.0)
    obs, info = h.reset()
    agent.reset(obs, info)
    e0 = np.linalg.norm(obs["features"] - obs["desired"])
    for _ in range(500):  # 0.5 s
        obs, _ = h.step(agent.act(obs))
    ratio = np.linalg.norm(obs["features"].astype(float) - obs["desired"]) / e0
    assert ratio == pytest.approx(np.exp(-2.0 * 0.5), rel=0.03)


def test_feedforward_removes_the_tracking_lag():
    """Without L^+ ds*/dt the law lags the plan by about |ds*/dt| / lambda; with it the lag is O(dt)."""
    cMo, cdMo = roll_pose(120.0, translation=(0.05, -0.03, 0.1), axis=(0.1, -0.05, 1.0))
    lags = {}
    for ff in (True, False):
        h = FreeCameraHarness(SQUARE4, cMo, cdMo, plan_duration=2.0, action_scale=np.full(6, 100.0))
        agent = make_controller("planned-ibvs", feedforward=ff)
        obs, info = h.reset()
        agent.reset(obs, info)
        worst = 0.0
        for _ in range(200):
            obs, inf = h.step(agent.act(obs))
            worst = max(worst, inf["tracking_error_px"])
        lags[ff] = worst
    assert lags[True] < 1.0
    assert lags[False] > 50.0 * lags[True]
