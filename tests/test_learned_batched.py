"""LearnedAgent on a batch: one base law, one input matrix and one ``model.predict`` per step.

Oracle: the single-env path, one agent per sub-env acting on that sub-env's unbatched
observation (a batch of one), on the same observations. The inputs and the base law are
float64 row by row, so they agree exactly; the policy network is float32, and torch's
matrix product over B rows rounds differently from its product on one row. The actions
therefore agree to float32 rounding: within 32 float32 eps of the actions' scale (1, the
action box), measured at a few eps. One sub-env restarts mid-run, off the others' decision
phase, so its decisions fall on other steps than theirs: a wrong hold would differ by far
more than rounding.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import vs_env  # noqa: F401  (registers the ids)
from controllers.learning.agent import LearnedAgent, shipped_policies

B = 5
STEPS = 32
RESTART = (13, 2)  # at step 13 sub-env 2 starts a new episode
TOL = 32 * np.finfo(np.float32).eps  # the action box's scale is 1


def _row(d: dict, b: int) -> dict:
    return {k: v[b] for k, v in d.items() if not k.startswith("_") and k != "ground_truth"}


@pytest.mark.parametrize("name", ["ppo", "sac", "bc-dagger", "residual-ppo"])
def test_batched_act_equals_per_sub_env_act_to_float32_rounding(name):
    import torch

    torch.set_num_threads(1)
    path = shipped_policies()[name]
    venv = gym.make_vec("vs_env/FreeCamera-v1", num_envs=B, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled")
    obs, info = venv.reset(seed=list(range(100, 100 + B)))
    batched = LearnedAgent(path)
    batched.reset(obs, info)
    single = [LearnedAgent(path) for _ in range(B)]
    for b in range(B):
        single[b].reset(_row(obs, b), _row(info, b))
    decide_every = batched.meta["decision_every"]
    assert RESTART[0] % decide_every != 0  # the restarted sub-env decides off the others' phase
    calls = []
    predict = batched.model.predict
    batched.model.predict = lambda x, **kw: (calls.append(len(x)), predict(x, **kw))[1]
    worst = 0.0
    for t in range(STEPS):
        if t == RESTART[0]:
            mask = np.zeros(B, bool)
            mask[RESTART[1]] = True
            obs, info = venv.reset(options={"reset_mask": mask, "episodes": [{}] * B})
            batched.reset(obs, info)  # only the flagged sub-env restarts
            single[RESTART[1]].reset(_row(obs, RESTART[1]), _row(info, RESTART[1]))
        a = batched.act(obs)
        a_rows = np.stack([single[b].act(_row(obs, b)) for b in range(B)])
        assert a.shape == (B, 6) and a.dtype == np.float32
        worst = max(worst, float(np.abs(a - a_rows).max()))
        obs, _, _, _, _ = venv.step(a)
    venv.close()
    assert worst <= TOL, f"{name}: batched and per-sub-env actions differ by {worst:.3g} (> {TOL:.3g})"
    # One predict per step where a decision is due, over exactly the sub-envs that decide: the
    # others every decide_every steps, the restarted one on its own phase after its restart.
    t0, b0 = RESTART
    want = []
    for t in range(STEPS):
        own = t % decide_every == 0 if t < t0 else (t - t0) % decide_every == 0
        n = (B - 1) * (t % decide_every == 0) + own
        if n:
            want.append(n)
    assert calls == want
