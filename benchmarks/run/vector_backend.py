"""The ``vector`` backend of the runner: a controller's episodes as sub-envs of one native vector env.

Episode j of a chunk is sub-env j, reset with the episode's own seed and options (so it is the
episode the serial backend runs), stepped with the agent's batched ``act`` until every sub-env has
ended (``autoreset_mode="disabled"``: an ended sub-env waits). The metrics come from the same
:class:`~benchmarks.run.metrics.EpisodeRecorder` as the serial backend, fed each sub-env's row of the
observations and infos, so ``episodes.csv`` has the same successes, terminations and step counts,
and float metrics equal to rounding (tested to 1e-6 relative).

A controller that raises ``ValueError`` inside a batch (PBVS on a degenerate image, say) cannot
say which sub-env it failed on without ending the batch: that chunk is then run by the serial
backend (``fallback``, the runner's ``run_task``), whose rows are the reference anyway. An ended
sub-env waits, and the agent is handed the observation it last acted on there (its actions are ignored),
not the final one, which it may be unable to act on (PBVS once a feature is lost). Only ids with a native vector env are accepted.
"""

from __future__ import annotations

import time
import warnings
from types import SimpleNamespace

import numpy as np

from benchmarks.run.metrics import EpisodeRecorder, camera_centres, episode_metrics, plan_columns, squared_norms
from benchmarks.run.suites import pinned_version
from controllers.base import RowByRowAgent, is_batched, row_of

__all__ = ["run_task_vector", "CHUNK"]

#: Sub-envs per vector env: the batch the agent acts on.
CHUNK = 256


def run_task_vector(spec, episodes, env_id: str, env_kwargs: dict, keep: bool = False, fallback=None) -> list:
    """Like :func:`benchmarks.run.runner.run_task`, on the native vector env (``(row, trajectory)`` per episode)."""
    import vs_env

    if env_id not in vs_env.VECTOR_ENV_IDS:
        raise ValueError(f"--backend vector needs an id with a native vector env ({', '.join(vs_env.VECTOR_ENV_IDS)}), "
                         f"got {env_id!r}; use --backend process")
    out = []
    for start in range(0, len(episodes), CHUNK):
        chunk = episodes[start: start + CHUNK]
        try:
            out.extend(_run_chunk(spec, chunk, env_id, env_kwargs, keep))
        except _BatchControllerError:
            if fallback is None:
                raise ValueError(f"{spec.name} raised inside a batch; run it with --backend process") from None
            out.extend(fallback(spec, chunk, env_id, env_kwargs, keep))
    return out


class _BatchControllerError(Exception):
    pass


def _run_chunk(spec, chunk, env_id, env_kwargs, keep) -> list:
    import gymnasium as gym

    t0 = time.perf_counter()
    n = len(chunk)
    with pinned_version():
        venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode="disabled",
                            **env_kwargs)
    obs, info = venv.reset(seed=[ep.seed for ep in chunk], options={"episodes": [dict(ep.options) for ep in chunk]})
    view = SimpleNamespace(unwrapped=SimpleNamespace(config=venv.config, robot=None))
    infos0 = [row_of(info, j) for j in range(n)]
    recs = [EpisodeRecorder(view, row_of(obs, j), infos0[j], keep) for j in range(n)]
    agent = spec.make()
    if not is_batched(agent):
        warnings.warn(f"agent {spec.name!r} has no batched act (its class sets no batched = True): the vector backend "
                      "runs it one sub-env at a time, slower than a batched act", RuntimeWarning, stacklevel=2)
        agent = RowByRowAgent(spec.make)
    try:
        agent.reset(obs, info)
    except ValueError as exc:
        raise _BatchControllerError(str(exc)) from None
    # The per-step records of every sub-env, as arrays (one row per step), then each episode's lists:
    # the same numbers the EpisodeRecorder appends step by step, without a Python loop over sub-envs.
    ended = np.zeros(n, bool)
    err, trk, zmin, centres, vis_ok, live_steps = [], [], [], [], [], []
    effort = np.zeros(n)
    last_term = np.full(n, None, dtype=object)
    cdMo = np.stack([r.cdMo for r in recs])
    dt = recs[0].dt
    acted = obs  # what the agent acts on: an ended sub-env keeps the last observation it was given
    while not ended.all():
        try:
            actions = agent.act(acted)
        except ValueError as exc:
            raise _BatchControllerError(str(exc)) from None
        obs, _, terminated, truncated, info = venv.step(actions)
        live = ~ended
        gt = info["ground_truth"]
        err.append(info["error_px"].astype(float))
        trk.append(info["tracking_error_px"].astype(float))
        zmin.append(np.min(gt["depths"], axis=1))
        centres.append(camera_centres(cdMo, gt["cMo"]))
        vis_ok.append(np.min(obs["visible"], axis=1) >= 1.0)
        a64 = np.asarray(actions, float)
        effort += np.where(live, squared_norms(a64) * dt, 0.0)
        last_term[live] = info["termination"][live]
        live_steps.append(live)
        for j in np.flatnonzero(live & np.array([r.keep for r in recs])):
            recs[j].step(actions[j], row_of(obs, j), row_of(info, j))
        ended |= terminated | truncated
        # An ended sub-env waits on its final observation, which an agent may be unable to act on (PBVS
        # once a feature is lost): it is handed the one it last acted on instead, and its action is ignored.
        acted = obs if not ended.any() else {k: np.where(ended.reshape((-1,) + (1,) * (np.ndim(v) - 1)), acted[k], v)
                                             for k, v in obs.items()}
    L = np.array(live_steps)
    E, Tk, Zm, C, V = (np.array(x) for x in (err, trk, zmin, centres, vis_ok))
    for j, rec in enumerate(recs):
        if rec.keep:
            continue
        k = np.flatnonzero(L[:, j])
        rec.err += E[k, j].tolist()
        rec.trk += Tk[k, j].tolist()
        rec.zmin += Zm[k, j].tolist()
        rec.centres += list(C[k, j])
        rec.vis_loss = int((~V[k, j]).sum())
        rec.effort, rec.steps, rec.termination = float(effort[j]), len(k), last_term[j]
    wall = (time.perf_counter() - t0) / n
    rows = []
    W, H = venv.camera.width, venv.camera.height
    for ep, rec, info0 in zip(chunk, recs, infos0):
        row = {"controller": spec.name, "episode": ep.index, "label": ep.label, "seed": ep.seed}
        row.update(plan_columns(info0))
        row.update(episode_metrics(rec))
        row["error"], row["wall_s"] = "", wall
        traj = rec.trajectory()
        if traj is not None:
            traj.update(error="", termination=row["termination"], success=row["success"], success_tol_px=rec.tol,
                        image_size=np.array([W, H]))
        rows.append((row, traj))
    venv.close()
    return rows
