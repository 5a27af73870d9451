"""The re-planning planned-IBVS agents (planned-ibvs-replan, planned-ibvs-replan-limits).

Oracles: the observation's own features and desired features (a re-plan must
start at the first and end at the second whatever K-hat is), the image bounds,
least-squares orthogonality for the continued start speed, and the plain
planned-IBVS agent on the same noisy episode.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import vs_env  # noqa: F401  (registers the env ids)
from controllers import CONTROLLERS, make_controller, parse_parameters
from controllers.replanning import ReplanningPlannedIBVS

ENV = "vs_env/FreeCamera-v0"
W = 640
#: Pixel tolerance of plan ends: the plans are float64, the observations float32 (rounding ~ 3e-5 px at 640).
PX_TOL = 1e-9 * W


def _episode(options, seed=3, **env_kw):
    env = gym.make(ENV, time_limit=10.0, **env_kw)
    obs, info = env.reset(seed=seed, options=options)
    return env, obs, info


def _run(agent, env, obs, info, max_steps=None, on_step=None):
    agent.reset(obs, info)
    k, actions = 0, []
    while True:
        before = {key: np.array(v, copy=True) for key, v in obs.items()}
        a = agent.act(obs)
        for key, v in obs.items():  # the agent never writes into the observation
            assert np.array_equal(v, before[key]), key
        if on_step is not None:
            on_step(k, obs)
        actions.append(a)
        obs, _, term, trunc, step_info = env.step(a)
        k += 1
        if term or trunc or (max_steps is not None and k >= max_steps):
            return step_info, np.array(actions)


def test_registered_and_configurable():
    assert CONTROLLERS["planned-ibvs-replan"] is ReplanningPlannedIBVS
    agent = make_controller("planned-ibvs-replan", **parse_parameters("planned-ibvs-replan", ["replan_every=0.5", "keep_in_image=true"]))
    assert agent.replan_every == 0.5 and agent.keep_in_image
    limits = make_controller("planned-ibvs-replan-limits")
    assert limits.keep_in_image and limits.limit_speed and limits.image_margin_px == 40.0


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"replan_every": -1}, "replan_every"),
        ({"timing": "fast"}, "timing"),
        ({"start_window": 0}, "start_window"),
        ({"error_high_px": 5.0, "error_low_px": 10.0}, "error_low_px"),
        ({"speed_fraction": 1.5}, "speed_fraction"),
        ({"duration": 0.0}, "duration"),
        ({"min_duration": 2.0, "max_duration": 1.0}, "max_duration"),
    ],
)
def test_bad_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ReplanningPlannedIBVS(**kwargs)


@pytest.mark.parametrize("name", ["planned-ibvs-replan", "planned-ibvs-replan-limits"])
@pytest.mark.parametrize(
    "opts,seed",
    [
        ({"rotation_deg": 90.0, "translation": 0.1, "calibration_error": 0.3}, 5),
        ({"rotation_deg": 60.0, "translation": 0.05, "calibration_error": 0.5, "depth_error": 2.0}, 3),
    ],
)
def test_replans_start_at_the_measured_features_and_end_at_the_desired_ones(name, opts, seed):
    """Under a wrong K-hat each re-plan starts exactly at the observation's features and ends at its desired ones."""
    env, obs, info = _episode(opts, seed=seed)
    agent = make_controller(name, error_high_px=15.0)
    assert info["assumed_camera"] != env.unwrapped.camera  # K-hat is wrong
    seen = {"replans": 0, "checked": 0}

    def check(k, o):
        n = agent.replan_count()
        plan = agent.current_plan()
        if k == 0 or n > seen["replans"]:
            seen["replans"] = n
            t = k * info["dt"]
            assert plan.t_start == pytest.approx(t, abs=1e-12)
            s = np.asarray(o["features"], float).reshape(-1, 2)
            s_star = np.asarray(o["desired"], float).reshape(-1, 2)
            np.testing.assert_allclose(plan.reference(t)[0], s, atol=PX_TOL, rtol=0)
            np.testing.assert_allclose(plan.reference(t + plan.T)[0], s_star, atol=PX_TOL, rtol=0)
            np.testing.assert_allclose(plan.path.points(1.0), s_star, atol=PX_TOL, rtol=0)
            seen["checked"] += 1

    _run(agent, env, obs, info, on_step=check)
    assert seen["checked"] >= 3  # the first plan and at least two re-plans


def test_the_start_speed_continues_the_current_reference_velocity():
    """The new plan's start velocity is the least-squares fit of the old one along the new path's direction."""
    env, obs, info = _episode({"rotation_deg": 90.0, "translation": 0.1, "calibration_error": 0.3}, seed=5)
    agent = make_controller("planned-ibvs-replan", replan_every=1.0)
    probe = {}

    def check(k, o):
        plan = agent.current_plan()
        t = k * info["dt"]
        if k == 99:  # the step before the re-plan at t = 1 s
            probe["old"] = plan
        if k == 100:
            assert plan is not probe["old"] and plan.t_start == pytest.approx(1.0)
            old_v = probe["old"].reference(t)[1]
            new_v = plan.reference(t)[1]
            assert np.linalg.norm(old_v) > 10.0  # moving fast: a restart from rest would be a jump of all of it
            # Orthogonal residual of the fit, and a velocity jump well below a restart from rest.
            assert abs(np.sum(new_v * (old_v - new_v))) <= 1e-9 * np.sum(old_v * old_v)
            assert np.linalg.norm(new_v - old_v) < 0.5 * np.linalg.norm(old_v)
            probe["done"] = True

    _run(agent, env, obs, info, max_steps=101, on_step=check)
    assert probe.get("done")


def test_min_acceleration_replans_restart_from_rest():
    env, obs, info = _episode({"rotation_deg": 90.0, "translation": 0.1}, seed=5)
    agent = make_controller("planned-ibvs-replan", timing="min_acceleration")
    probe = {}

    def check(k, o):
        if k == 100:
            plan = agent.current_plan()
            assert plan.t_start == pytest.approx(1.0)
            probe["v"] = np.abs(plan.reference(1.0)[1]).max()

    _run(agent, env, obs, info, max_steps=101, on_step=check)
    assert probe["v"] == 0.0


def test_keep_in_image_plans_stay_inside_the_margin():
    """Every plan of the limits agent keeps its points image_margin_px inside (or no nearer than its ends);
    on this episode the env's own plan, tracked by planned-ibvs, loses a feature."""
    opts = {"rotation_deg": 90.0, "translation": 0.1, "calibration_error": 0.3}
    env, obs, info = _episode(opts)
    plain_info, _ = _run(make_controller("planned-ibvs"), env, obs, info)
    assert plain_info["termination"] == "feature_lost"  # the episode's premise

    env, obs, info = _episode(opts)
    agent = make_controller("planned-ibvs-replan-limits")
    margin, t = agent.image_margin_px, np.linspace(0, 1, 501)
    seen = {"plans": set()}

    def check(k, o):
        plan = agent.current_plan()
        if id(plan) in seen["plans"]:
            return
        seen["plans"].add(id(plan))
        pts = plan.path.points(t) + (1 - plan.path.timing_of(t)[0])[:, None, None] * plan.offset
        ends = min(_margin(pts[0]), _margin(pts[-1]))
        assert _margin(pts) >= min(margin, ends) - 1e-2

    step_info, _ = _run(agent, env, obs, info, on_step=check)
    assert len(seen["plans"]) >= 3
    assert step_info["termination"] == "success"


def _margin(p, w=640, h=480):
    p = np.asarray(p)
    return float(np.min([p[..., 0] + 0.5, w - 0.5 - p[..., 0], p[..., 1] + 0.5, h - 0.5 - p[..., 1]]))


def test_no_chattering_on_noise():
    """2 px noise: re-planning does not make the commands rougher than planned-IBVS at the same gain,
    and the error trigger's hysteresis and minimum interval bound the re-plans."""
    opts = {"rotation_deg": 90.0, "axis": (0.0, 0.0, 1.0), "translation": 0.0, "noise_px": 2.0}
    roughness = {}
    for name, kw in (("planned-ibvs", {"gain": 4.0}), ("planned-ibvs-replan", {"error_high_px": 10.0})):
        env, obs, info = _episode(opts, seed=11, success_tol_px=10.0)
        agent = make_controller(name, **kw)
        starts = []

        def note(k, o, agent=agent, starts=starts):
            plan = getattr(agent, "current_plan", lambda: None)()
            if plan is not None and (not starts or plan.t_start != starts[-1]):
                starts.append(plan.t_start)

        step_info, actions = _run(agent, env, obs, info, on_step=note)
        assert step_info["termination"] == "success"
        twist = actions * info["action_scale"]
        roughness[name] = np.abs(np.diff(twist, axis=0)).sum(axis=1).mean()
        if name == "planned-ibvs-replan":
            gaps = np.diff(starts)
            assert len(starts) >= 2 and gaps.min() >= agent.min_interval - 1e-9
    assert roughness["planned-ibvs-replan"] <= roughness["planned-ibvs"]


def test_deterministic_and_batched():
    """Same seed, same actions; a batch of two sub-envs gives each one's single-env actions."""
    opts = {"rotation_deg": 120.0, "translation": 0.05, "calibration_error": 0.3}
    runs = []
    for _ in range(2):
        env, obs, info = _episode(opts)
        _, actions = _run(make_controller("planned-ibvs-replan-limits"), env, obs, info, max_steps=150)
        runs.append(actions)
    np.testing.assert_array_equal(runs[0], runs[1])

    envs = [_episode(opts, seed=s) for s in (3, 4)]
    agent = make_controller("planned-ibvs-replan")
    obs_b = {k: np.stack([e[1][k] for e in envs]) for k in envs[0][1]}
    agent.reset(obs_b, [e[2] for e in envs])
    singles = [make_controller("planned-ibvs-replan") for _ in envs]
    for s, (env, obs, info) in zip(singles, envs):
        s.reset(obs, info)
    for _ in range(120):
        a_b = agent.act(obs_b)
        outs = []
        for i, (s, (env, obs, info)) in enumerate(zip(singles, envs)):
            a = s.act(obs)
            np.testing.assert_array_equal(a_b[i], a)
            outs.append(env.step(a)[0])
        envs = [(e[0], o, e[2]) for e, o in zip(envs, outs)]
        obs_b = {k: np.stack([o[k] for o in outs]) for k in outs[0]}


def test_unified_camera_plans_are_retimed_catadioptric_plans():
    """The catadioptric camera has no rigid rebuild: its plans are the planner's, re-timed, and still end
    exactly at the desired features and start at the measured ones."""
    env = gym.make("vs_env/OmniEyeInHand-v0", time_limit=2.0)
    obs, info = env.reset(seed=1, options={"rotation_deg": 90.0, "translation": 0.05})
    agent = make_controller("planned-ibvs-replan")
    checked = []

    def check(k, o):
        plan = agent.current_plan()
        if plan.t_start == k * info["dt"]:
            s = np.asarray(o["features"], float).reshape(-1, 2)
            s_star = np.asarray(o["desired"], float).reshape(-1, 2)
            np.testing.assert_allclose(plan.reference(plan.t_start)[0], s, atol=1e-9 * 1024, rtol=0)
            np.testing.assert_allclose(plan.reference(plan.t_start + plan.T)[0], s_star, atol=1e-9 * 1024, rtol=0)
            assert plan.reference(plan.t_start)[3] is not None  # distances for the unified interaction matrix
            checked.append(type(plan.path).__name__)

    _run(agent, env, obs, info, on_step=check)
    assert len(checked) >= 2 and set(checked) == {"RetimedPath"}
