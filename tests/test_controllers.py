"""Controllers without an env: registry, validation, batching, SB3's predict, and the laws' algebra.

Oracles: the plan's own camera path (finite differences of its poses give the
twist that the feed-forward term must reproduce), ground-truth poses for PBVS's
decomposition, and closed-form gain/saturation identities.
"""

from __future__ import annotations

import inspect

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import logm
from test_controllers_harness import K_TRUE, SQUARE4, FreeCameraHarness, roll_pose

from controllers import CONTROLLERS, adaptive_gain, controller_parameters, make_controller, parse_parameters
from controllers.pbvs import decompose_with_normal, homography_pose
from vs_env.cameras import PinholeCamera
from vs_env.geometry import exp_so3, inverse_pose, make_pose, transform

NAMES = ["ibvs", "ibvs-desired", "ibvs-mean", "planned-ibvs", "planned-ibvs-replan", "planned-ibvs-replan-limits", "pbvs",
         "ibvs-broyden"]
#: Registered too, tested in tests/test_calibration_free.py (its identification refuses smooth_start).
OTHER_NAMES = ["planned-ibvs-selfcal"]


def _scene(angle=90.0, translation=(0.03, -0.02, 0.1), axis=(0.1, -0.05, 1.0), **kw):
    cMo, cdMo = roll_pose(angle, translation=translation, axis=axis)
    h = FreeCameraHarness(SQUARE4, cMo, cdMo, **kw)
    obs, info = h.reset()
    assert np.all(obs["visible"] == 1.0)
    return h, obs, info


# -- registry and parameters ---------------------------------------------------------------------


def test_registry_holds_the_five_controllers_by_name():
    assert sorted(CONTROLLERS) == sorted(NAMES + OTHER_NAMES)
    for name in NAMES:
        agent = make_controller(name)
        assert agent.name == name
        for method in ("reset", "act", "predict"):
            assert callable(getattr(agent, method))
        sig = inspect.signature(agent.predict)
        assert list(sig.parameters) == ["observation", "state", "episode_start", "deterministic"]


@pytest.mark.parametrize("name", NAMES)
def test_every_parameter_has_a_default_and_is_documented(name):
    params = controller_parameters(name)
    assert {"gain", "saturate", "smooth_start"} <= set(params)
    docs = "".join(k.__doc__ or "" for k in CONTROLLERS[name].__mro__)  # "see IBVS" defers to the base
    for p, default in params.items():
        assert p in docs, f"{name}: parameter {p} is not documented"
        assert default is not inspect.Parameter.empty
    # Settable by keyword: the value lands on the agent.
    agent = make_controller(name, gain=2.5, smooth_start=3.0)
    assert (agent.gain, agent.smooth_start) == (2.5, 3.0)


def test_variants_fix_where_L_is_evaluated():
    assert make_controller("ibvs").evaluation == "current"
    assert make_controller("ibvs-desired").evaluation == "desired"
    assert make_controller("ibvs-mean").evaluation == "mean"


def test_cli_strings_are_converted_to_the_parameter_types():
    params = parse_parameters("ibvs", ["gain=2", "saturate=false", "gain-zero=4", "depth=reference"])
    assert params == {"gain": 2.0, "saturate": False, "gain_zero": 4.0, "depth": "reference"}
    assert make_controller("ibvs", **params).gain_zero == 4.0
    assert parse_parameters("pbvs", ["gain_zero=none"]) == {"gain_zero": None}
    # Strings given straight to make_controller are converted too (bool("false") would be True).
    agent = make_controller("planned-ibvs", saturate="false", gain="3")
    assert agent.saturate is False and agent.gain == 3.0


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: make_controller("visp"), "unknown controller"),
        (lambda: make_controller("ibvs", lambda_=1.0), "no parameter"),
        (lambda: make_controller("ibvs", gain=-1.0), "gain must be"),
        (lambda: make_controller("ibvs", gain=float("nan")), "gain must be"),
        (lambda: make_controller("ibvs", evaluation="middle"), "evaluation"),
        (lambda: parse_parameters("ibvs", ["gain"]), "key=value"),
        (lambda: parse_parameters("ibvs", ["gain=fast"]), "number"),
        (lambda: parse_parameters("ibvs", ["saturate=maybe"]), "boolean"),
    ],
)
def test_bad_configuration_raises_a_clear_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# -- observations: validation, batching, predict ----------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_bad_observations_raise_value_errors(name):
    _, obs, info = _scene()
    agent = make_controller(name)
    with pytest.raises(ValueError, match="reset"):
        agent.act(obs)  # no episode context yet
    agent.reset(obs, info)
    bad = dict(obs, features=obs["features"].copy())
    bad["features"][3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        agent.act(bad)
    with pytest.raises(ValueError, match="features|desired|reference"):
        agent.act(dict(obs, features=obs["features"][:-1]))
    with pytest.raises(ValueError):
        agent.act({k: v for k, v in obs.items() if k not in ("desired", "reference")})
    with pytest.raises(ValueError, match="assumed_camera"):
        make_controller(name).reset(obs, {k: v for k, v in info.items() if k != "assumed_camera"})
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    with pytest.raises(ValueError, match="one reset info per sub-env"):
        make_controller(name).reset(batch, info)


class _SpyInfo(dict):
    """A reset info that records every key read."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.read = set()

    def __getitem__(self, k):
        self.read.add(k)
        return super().__getitem__(k)

    def get(self, k, default=None):
        self.read.add(k)
        return super().get(k, default)


@pytest.mark.parametrize("name", NAMES)
def test_agents_never_read_the_ground_truth(name):
    _, obs, info = _scene()
    spy = _SpyInfo(info, ground_truth={"wMc": None, "cMo": None, "K": None, "depths": None})
    agent = make_controller(name)
    agent.reset(obs, spy)
    agent.act(obs)
    assert "ground_truth" not in spy.read
    assert spy.read  # it did read the assumed camera etc.


@pytest.mark.parametrize("name", NAMES)
def test_batched_observations_give_the_single_env_actions_bit_for_bit(name):
    scenes = [_scene(a, translation=t) for a, t in [(90.0, (0.05, 0.0, 0.1)), (40.0, (0.0, 0.02, -0.1)), (120.0, (0.02, 0.02, 0.0))]]
    singles = []
    for _, obs, info in scenes:
        agent = make_controller(name)
        agent.reset(obs, info)
        singles.append(agent.act(obs))
    batch_obs = {k: np.stack([s[1][k] for s in scenes]) for k in scenes[0][1]}
    # A gymnasium vector env's reset info: a dict of arrays, objects in object arrays.
    vec_info = {k: np.array([s[2][k] for s in scenes], dtype=object if k == "assumed_camera" else None) for k in scenes[0][2]}
    vec_info["assumed_camera"] = np.empty(3, dtype=object)
    vec_info["assumed_camera"][:] = [s[2]["assumed_camera"] for s in scenes]
    vec_info["_assumed_camera"] = np.ones(3, bool)
    for form in (vec_info, [s[2] for s in scenes]):  # dict of arrays, and SB3's list of dicts
        agent = make_controller(name)
        agent.reset(batch_obs, form)
        actions = agent.act(batch_obs)
        assert actions.shape == (3, 6) and actions.dtype == np.float32
        assert np.array_equal(actions, np.stack(singles))
        assert np.all(np.abs(actions) <= 1.0)


def _env_batch(n_envs, target="plane8", env_id="vs_env/FreeCamera-v0", hide=0, seed=0):
    """``n_envs`` observations from distinct seeded episodes of the env (each with its own K-hat and
    d-hat*, a few random steps in), with up to ``hide`` points of each marked invisible at random."""
    import gymnasium

    import vs_env  # noqa: F401

    env = gymnasium.make(env_id, target=target)
    rng = np.random.default_rng(seed)
    obs_list, infos = [], []
    for k in range(n_envs):
        opts = {"rotation_deg": float(rng.uniform(10.0, 120.0)), "translation": float(rng.uniform(0.0, 0.08)),
                "calibration_error": float(rng.uniform(0.0, 0.3)), "depth_error": float(rng.uniform(0.7, 1.4))}
        obs, info = env.reset(seed=seed + k, options=opts)
        for _ in range(int(rng.integers(0, 4))):
            obs = env.step(rng.uniform(-0.3, 0.3, 6).astype(np.float32))[0]
        obs = {key: np.array(v) for key, v in obs.items()}
        if hide:
            obs["visible"][rng.choice(len(obs["visible"]), int(rng.integers(0, hide + 1)), replace=False)] = 0.0
        obs_list.append(obs)
        infos.append(info)
    env.close()
    return obs_list, infos


@pytest.mark.parametrize("name", NAMES)
def test_a_large_batch_acts_as_each_sub_env_alone_bit_for_bit(name):
    """64 sub-envs, each with its own K-hat, d-hat* and visible points, acted on at once.

    The batched law is stacked (no loop over sub-envs; PBVS's homographies
    excepted), so this also checks that stacking changes no bit: row i of the
    batch equals the agent acting on sub-env i alone, over three consecutive
    acts (the smooth start and the adaptive gain hold per-sub-env state).
    """
    obs_list, infos = _env_batch(64, hide=3)
    batch = {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
    assert len({tuple(o["visible"]) for o in obs_list}) > 3  # several visibility patterns
    params = dict(smooth_start=4.0, gain_zero=3.0)
    agent = make_controller(name, **params)
    agent.reset(batch, infos)
    acts = np.stack([agent.act(batch) for _ in range(3)], axis=1)
    for i, (o, info) in enumerate(zip(obs_list, infos)):
        one = make_controller(name, **params)
        one.reset(o, info)
        np.testing.assert_array_equal(acts[i], np.stack([one.act(o) for _ in range(3)]), err_msg=f"sub-env {i}")


@pytest.mark.parametrize("name", ["ibvs", "ibvs-mean", "planned-ibvs"])
def test_a_batch_of_unified_cameras_acts_as_each_sub_env_alone(name):
    """The catadioptric assumed cameras' L are one stacked call (per-row K-hat and xi); row i equals sub-env i alone, bit for bit."""
    obs_list, infos = _env_batch(6, target="square4", env_id="vs_env/OmniEyeInHand-v0", hide=1, seed=11)
    assert all(info["assumed_camera"].xi > 0 for info in infos)
    batch = {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
    agent = make_controller(name, depth="reference") if name != "planned-ibvs" else make_controller(name)
    agent.reset(batch, infos)
    acts = agent.act(batch)
    for i, (o, info) in enumerate(zip(obs_list, infos)):
        one = make_controller(name, depth="reference") if name != "planned-ibvs" else make_controller(name)
        one.reset(o, info)
        np.testing.assert_array_equal(acts[i], one.act(o), err_msg=f"sub-env {i}")


def test_a_law_written_per_sub_env_runs_one_by_one_and_sees_its_step_count():
    """A subclass that overrides twist(ctx, obs) (not the stacked twists) is called per sub-env, with
    ctx.steps = the acts of that sub-env's episode so far; delegating to the stacked base gives its bits."""
    from controllers import PlannedIBVS

    class Recorder(PlannedIBVS):
        def twist(self, ctx, obs):
            assert obs["features"].ndim == 1  # one sub-env, no batch axis
            self.seen.append(ctx.steps)
            return super().twist(ctx, obs)

    obs_list, infos = _env_batch(3, seed=2)
    batch = {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
    rec, ref = Recorder(), make_controller("planned-ibvs")
    rec.seen = []
    for agent in (rec, ref):
        agent.reset(batch, infos)
    for _ in range(2):
        np.testing.assert_array_equal(rec.act(batch), ref.act(batch))
    assert rec.seen == [0, 0, 0, 1, 1, 1]
    rec.reset(batch, {"assumed_camera": np.array([infos[0]["assumed_camera"], None, None], dtype=object),
                      "_assumed_camera": np.array([True, False, False]), "d_star_hat": np.array([infos[0]["d_star_hat"], 0, 0]),
                      "action_scale": np.stack([infos[0]["action_scale"]] * 3), "dt": np.full(3, 0.01)})
    rec.act(batch)
    assert rec.seen[-3:] == [0, 2, 2]  # sub-env 0 restarted its episode


def test_batched_planned_ibvs_equals_the_law_written_per_sub_env_with_the_camera_model():
    """Oracle: each row from the assumed camera's own interaction_matrix and np.linalg.pinv, one sub-env at a time."""
    obs_list, infos = _env_batch(32, hide=3, seed=7)
    batch = {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
    agent = make_controller("planned-ibvs", gain=2.0, saturate=False)
    agent.reset(batch, infos)
    T = agent.twists(agent._context_stack(), {k: v.astype(float) for k, v in batch.items()})
    for i, (o, info) in enumerate(zip(obs_list, infos)):
        vis = o["visible"] > 0.5
        s, s_ref = o["features"].reshape(-1, 2)[vis].astype(float), o["reference"].reshape(-1, 2)[vis].astype(float)
        ds = o["reference_velocity"].reshape(-1, 2)[vis].astype(float)
        L = info["assumed_camera"].interaction_matrix(s_ref, o["reference_depth"][vis].astype(float))
        Lp = np.linalg.pinv(L, rtol=1e-6)
        expected = -2.0 * Lp @ (s - s_ref).reshape(-1) + Lp @ ds.reshape(-1)
        scale = np.abs(expected).max()
        np.testing.assert_allclose(T[i], expected, rtol=0, atol=1e-12 * scale, err_msg=f"sub-env {i}")


def test_stacked_interaction_matrices_and_pinv_equal_the_camera_and_numpy_bit_for_bit():
    """The stacked pixel L (skewed, distinct K per row) and pseudo-inverse, row by row, against the
    camera's interaction_matrix and np.linalg.pinv; a rank-deficient L (the mean matrix at a 180° roll
    of a centred square has zero v_z and roll columns) has its null singular values dropped the same way."""
    from controllers.contexts import ContextStack, EpisodeContext
    from controllers.law_inputs import interaction_matrices, pinv
    from vs_env.cameras import intrinsics

    rng = np.random.default_rng(3)
    cams = [PinholeCamera(intrinsics(*rng.uniform(300, 900, 2), *rng.uniform(200, 400, 2), skew=rng.uniform(-2, 2)), 640, 480)
            for _ in range(40)]
    stack = ContextStack([EpisodeContext(camera=c, d_star_hat=0.5, action_scale=np.ones(6)) for c in cams])
    uv, Z = rng.uniform(0, 640, (40, 6, 2)), rng.uniform(0.2, 3.0, (40, 6))
    L = interaction_matrices(stack, slice(None), uv, Z)
    for i, c in enumerate(cams):
        ref = c.interaction_matrix(uv[i], Z[i])
        assert np.array_equal(L[i], ref) and np.array_equal(np.signbit(L[i]), np.signbit(ref))
    P = pinv(L)
    for i in range(len(cams)):
        assert np.array_equal(P[i], np.linalg.pinv(L[i], rtol=1e-6))
    # Rank 4: at a 180° roll of a centred square, x -> -x cancels the v_z and w_z columns of the mean.
    cam = PinholeCamera(K_TRUE, 640, 480)
    sq = cam.project(SQUARE4 + [0.0, 0.0, 1.0])
    rolled = 2.0 * cam.principal_point - sq
    L_mean = 0.5 * (cam.interaction_matrix(sq, 1.0) + cam.interaction_matrix(rolled, 1.0))
    assert np.linalg.matrix_rank(L_mean) == 4
    stacked = pinv(np.stack([L_mean, L[0][:8]]))
    assert np.array_equal(stacked[0], np.linalg.pinv(L_mean, rtol=1e-6))
    assert np.abs(stacked[0][[2, 5]]).max() < 1e-9 * np.abs(stacked[0]).max()  # nothing through the lost columns


def test_saturation_is_one_function_for_the_laws_and_the_residual():
    """saturate(a): a / max(1, |a|_inf), row by row; the residual composition's "gain" mode with k = 1 uses it."""
    from controllers.base import saturate
    from controllers.learning.residual import compose_action

    rng = np.random.default_rng(5)
    a = rng.normal(scale=2.0, size=(200, 6))
    out = saturate(a)
    peak = np.abs(a).max(axis=1)
    big = peak > 1.0
    assert np.allclose(out[big], a[big] / peak[big, None], rtol=1e-15, atol=0)
    assert np.array_equal(out[~big], a[~big])
    assert np.all(np.abs(out) <= 1.0) and np.all(np.abs(out[big]).max(axis=1) == 1.0)
    T_ff, T_fb, scale = rng.normal(size=6), rng.normal(size=6), np.full(6, 0.1)
    np.testing.assert_array_equal(compose_action(np.zeros(2), 2.0, "gain", T_ff, T_fb, scale),
                                  saturate((T_ff + T_fb) / scale).astype(np.float32))


def test_vector_reset_mask_restarts_only_the_flagged_sub_envs():
    scenes = [_scene(90.0), _scene(30.0, translation=(0.0, 0.0, 0.05))]
    batch_obs = {k: np.stack([s[1][k] for s in scenes]) for k in scenes[0][1]}
    agent = make_controller("ibvs", smooth_start=5.0)
    agent.reset(batch_obs, [s[2] for s in scenes])
    agent.act(batch_obs)
    cams = np.empty(2, dtype=object)
    cams[:] = [scenes[0][2]["assumed_camera"], None]
    agent.reset(batch_obs, {"assumed_camera": cams, "_assumed_camera": np.array([True, False]),
                            "d_star_hat": np.array([scenes[0][2]["d_star_hat"], 0.0]),
                            "action_scale": np.stack([scenes[0][2]["action_scale"]] * 2), "dt": np.array([0.01, 0.0])})
    # Sub-env 0 restarted: its smooth start gives a zero twist again; sub-env 1 carries on.
    a = agent.act(batch_obs)
    assert np.all(a[0] == 0.0) and np.any(a[1] != 0.0)


@pytest.mark.parametrize("name", NAMES)
def test_predict_follows_sb3_conventions(name):
    h, obs, info = _scene()
    agent = make_controller(name)
    agent.reset(obs, info)
    expected = make_controller(name)
    expected.reset(obs, info)
    a, state = agent.predict(obs, state=None, episode_start=np.array([False]), deterministic=True)
    assert state is None and a.shape == (6,)
    assert np.array_equal(a, expected.act(obs))
    batch = {k: v[None] for k, v in obs.items()}
    a2, _ = agent.predict(batch, episode_start=np.array([True]))
    assert a2.shape == (1, 6)


def test_same_inputs_give_bit_identical_actions_across_agents():
    h, obs, info = _scene()
    for name in NAMES:
        runs = []
        for _ in range(2):
            agent = make_controller(name, smooth_start=2.0, gain_zero=3.0)
            agent.reset(obs, info)
            runs.append(np.stack([agent.act(obs) for _ in range(3)]))
        assert np.array_equal(runs[0], runs[1])


# -- gain, saturation, smooth start ------------------------------------------------------------


def test_adaptive_gain_matches_its_definition():
    l0, linf, slope = 4.0, 0.5, 0.3
    assert adaptive_gain(0.0, l0, linf, slope) == pytest.approx(l0)
    assert adaptive_gain(1e6, l0, linf, slope) == pytest.approx(linf)
    h = 1e-6
    d = (adaptive_gain(h, l0, linf, slope) - adaptive_gain(0.0, l0, linf, slope)) / h
    assert d == pytest.approx(-slope, rel=1e-4)


def test_saturation_scales_the_twist_and_keeps_its_direction():
    _, obs, info = _scene(action_scale=np.full(6, 0.05))
    free = make_controller("ibvs", saturate=False)
    sat = make_controller("ibvs")
    for a in (free, sat):
        a.reset(obs, info)
    # The unsaturated twist, straight from the law.
    T = free.twist(free._contexts[0], {k: np.asarray(v, float) for k, v in obs.items()})
    a = sat.act(obs).astype(float)
    assert np.max(np.abs(a)) == pytest.approx(1.0, abs=1e-6)
    cos = a @ (T / 0.05) / np.linalg.norm(a) / np.linalg.norm(T / 0.05)
    assert cos == pytest.approx(1.0, abs=1e-6)


def test_smooth_start_starts_from_rest_and_fades_in():
    _, obs, info = _scene()
    agent = make_controller("ibvs", smooth_start=10.0)
    plain = make_controller("ibvs")
    agent.reset(obs, info)
    plain.reset(obs, info)
    first = agent.act(obs)
    assert np.all(first == 0.0)
    raw = plain.act(obs).astype(float)
    for k in range(1, 4):
        a = agent.act(obs).astype(float)
        # Same observation: T(t) = (1 - exp(-mu t)) T_raw.
        assert np.allclose(a, (1.0 - np.exp(-10.0 * k * 0.01)) * raw, rtol=0, atol=2**4 * np.finfo(np.float32).eps * np.abs(raw).max())  # float32 actions


# -- the laws' algebra --------------------------------------------------------------------------


def _plan_twist(harness, t, h=1e-5):
    """Camera twist of the plan at normalised time t, by central differences of its poses (oracle)."""
    def cMcd(tt):
        R, b = harness.path.camera_path(tt)
        return make_pose(R, b * harness.d_star)

    def xi(M):
        L = np.real(logm(M))
        return np.concatenate([L[:3, 3], [L[2, 1], L[0, 2], L[1, 0]]])

    M = cMcd(t)
    fwd, bwd = xi(M @ inverse_pose(cMcd(t + h))), xi(M @ inverse_pose(cMcd(t - h)))
    return (fwd - bwd) / (2.0 * h) / harness.T


@pytest.mark.parametrize("t", [0.25, 0.5, 0.8])
def test_feedforward_reproduces_the_planned_camera_twist(t):
    """On the plan (s = s*(t)) with the true K and d*, L-hat^+ ds*/dt is the plan's camera twist."""
    h, obs, info = _scene(angle=120.0, action_scale=np.full(6, 100.0))
    agent = make_controller("planned-ibvs", saturate=False)
    agent.reset(obs, info)
    o = {
        "features": h.path.points(t).reshape(-1),
        "reference": h.path.points(t).reshape(-1),
        "reference_velocity": (h.path.point_velocities(t) / h.T).reshape(-1),
        "desired": h.s_star.reshape(-1),
        "reference_depth": h.d_star * h.path.depth_ratios(t),
        "visible": np.ones(4),
    }
    T = agent.twist(agent._contexts[0], o)
    T_plan = _plan_twist(h, t)
    assert np.allclose(T, T_plan, rtol=0, atol=2**6 * (np.finfo(float).eps / 1e-5 + 1e-5**2) * np.abs(T_plan).max())  # the oracle's step h = 1e-5: rounding eps/h, truncation h^2


def test_ibvs_is_minus_gain_times_the_pseudo_inverse_of_L_on_the_error():
    """Against an independent least-squares solve: L T = -lambda e in the least-squares sense."""
    h, obs, info = _scene()
    cam = info["assumed_camera"]
    s = obs["features"].reshape(-1, 2).astype(float)
    s_star = obs["desired"].reshape(-1, 2).astype(float)
    e = (s - s_star).reshape(-1)
    for name, at in [("ibvs", s), ("ibvs-desired", s_star)]:
        agent = make_controller(name, gain=0.7, saturate=False)
        agent.reset(obs, info)
        T = agent.twist(agent._contexts[0], {k: np.asarray(v, float) for k, v in obs.items()})
        L = cam.interaction_matrix(at, h.d_star)
        expected = np.linalg.lstsq(L, -0.7 * e, rcond=None)[0]
        assert np.allclose(T, expected, rtol=0, atol=2**10 * np.finfo(float).eps * np.abs(expected).max())


def test_invisible_points_are_left_out():
    h, obs, info = _scene()
    agent = make_controller("planned-ibvs")
    agent.reset(obs, info)
    o = dict(obs, visible=np.array([1, 1, 1, 0], np.float32))
    moved = dict(o, features=o["features"].copy())
    moved["features"][6:] += 300.0  # the hidden point's pixels must not matter
    assert np.array_equal(agent.act(o), agent.act(moved))
    assert np.all(agent.act(dict(obs, visible=np.zeros(4, np.float32))) == 0.0)


# -- PBVS's pose ---------------------------------------------------------------------------------


def _pose_case(angle, axis, translation, points):
    cMo, cdMo = roll_pose(angle, translation=translation, axis=axis)
    cam = PinholeCamera(K_TRUE, 640, 480)
    x = cam.project(transform(cMo, points))
    x_star = cam.project(transform(cdMo, points))
    cMcd = cMo @ inverse_pose(cdMo)  # X = R X* + b
    return cam, x_star, x, cMcd[:3, :3], cMcd[:3, 3], cdMo


@pytest.mark.parametrize("angle, axis, translation", [(50.0, (0.3, 0.2, 1.0), (0.05, -0.02, 0.1)), (150.0, (0.0, 0.1, 1.0), (0.1, 0.0, -0.2))])
def test_homography_pose_recovers_the_true_pose(angle, axis, translation):
    # With off-plane points the parallax picks the true decomposition; the plane is z = 0 of the object.
    pts = np.vstack([SQUARE4, [[0.03, 0.02, -0.05], [-0.04, 0.05, -0.08]]])
    on_plane = np.array([True] * 4 + [False] * 2)
    cam, x_star, x, R, b, cdMo = _pose_case(angle, axis, translation, pts)
    d_star = abs(cdMo[2, 3])
    Rh, th, nh = homography_pose(cam, x_star, x, on_plane)
    assert np.allclose(Rh, R, atol=1e-6)
    assert np.allclose(th * d_star, b, atol=1e-6)
    # n* is the least-determined part of the decomposition; cv2.findHomography's float32 internals
    # (docs/math.md §Proposition 3: ~1e-8 relative on G) leave ~1e-5 on it, on R and b far less.
    assert np.allclose(nh, cdMo[:3, 2] * np.sign(cdMo[:3, 2] @ cdMo[:3, 3]), atol=5e-5)


@settings(max_examples=25, deadline=None)
@given(
    rotvec=st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
    t=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    n=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 0.1),
)
def test_decomposition_with_a_known_normal_is_exact(rotvec, t, n):
    R, t = exp_so3(rotvec), np.array(t)
    n = np.array(n) / np.linalg.norm(n)
    Rh, th, nh = decompose_with_normal(R + np.outer(t, n), n)
    assert np.allclose(Rh, R, rtol=0, atol=2**8 * np.finfo(float).eps) and np.allclose(th, t, rtol=0, atol=2**8 * np.finfo(float).eps)


def test_pbvs_twist_is_the_gain_times_the_pose_error():
    """v = lambda b and w = lambda log(R) (Chaumette & Hutchinson's (c*t_c, theta u) law)."""
    cam, x_star, x, R, b, cdMo = _pose_case(40.0, (0.1, 0.3, 1.0), (0.03, 0.01, 0.05), SQUARE4)
    agent = make_controller("pbvs", gain=0.5, saturate=False)
    info = {"assumed_camera": cam, "d_star_hat": abs(cdMo[2, 3]), "action_scale": np.ones(6), "dt": 0.01}
    obs = {"features": x.reshape(-1), "desired": x_star.reshape(-1), "visible": np.ones(4)}
    agent.reset(obs, info)
    T = agent.twist(agent._contexts[0], obs)
    from scipy.spatial.transform import Rotation

    assert np.allclose(T[:3], 0.5 * b, atol=1e-6)
    assert np.allclose(T[3:], 0.5 * Rotation.from_matrix(R).as_rotvec(), atol=1e-6)
