"""The benchmark runner: every agent on the same episodes, on a serial, process-pool or Ray backend.

Each task is (controller, a chunk of episodes). A worker builds its env and its
agent once, then for each episode calls ``env.reset(seed=episode.seed,
options=episode.options)``: the episode is fixed by its own seed, whatever ran
before it in that worker, so every backend gives identical per-episode results
(tested).

``episodes.csv`` (:mod:`benchmarks.run.results_file`: its schema, the checks
on resume, repair and atomic writes) is the run's record and its resume point:
it is rewritten after every finished task.

Trajectories for the figures are not kept during the run: the representative
episodes (the median and the worst of each agent) are only known at the end, and
:func:`record_trajectories` re-runs exactly those, which gives the same episode
because it is fixed by its seed.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time

import numpy as np

from benchmarks.run.metrics import METRICS, EpisodeRecorder, episode_metrics, plan_columns
from benchmarks.run.results_file import DamagedResults, canonical, csv_text, load_rows, write_atomic
from benchmarks.run.agents import ControllerSpec
from benchmarks.run.suites import Episode, Suite, pinned_version
from benchmarks.run.vector_backend import CHUNK as VECTOR_CHUNK
from vs_env._json import dumps_json

__all__ = ["run_benchmark", "run_task", "record_trajectories", "BACKENDS"]

BACKENDS = ("serial", "process", "ray", "vector")
#: Largest number of episodes per task: bounds what a Ctrl-C can lose and how often the file is checkpointed.
MAX_CHUNK = 25
#: The vector backend's task is one batch (up to vector_backend.CHUNK episodes of one agent): chunks of 25
#: would step 8 batches where one does, about 3x the time for a batched agent (docs/performance.md).
VECTOR_MAX_CHUNK = VECTOR_CHUNK


# -- one task ------------------------------------------------------------------------------


def run_task(spec: ControllerSpec, episodes: list[Episode], env_id: str, env_kwargs: dict, keep: bool = False):
    """Run one controller on a list of episodes; returns [(row, trajectory or None)]."""
    import gymnasium as gym

    import vs_env  # noqa: F401  (registers the ids in a fresh worker)

    with pinned_version():
        env = gym.make(env_id, **env_kwargs)
    agent = spec.make()
    results = []
    try:
        for ep in episodes:
            results.append(_run_episode(env, agent, spec.name, ep, keep))
    finally:
        env.close()
    return results


def _run_task_star(args):
    return run_task(*args)


def _run_task_vector_star(args):
    from benchmarks.run.vector_backend import run_task_vector

    return run_task_vector(*args, fallback=run_task)


def _run_episode(env, agent, name: str, ep: Episode, keep: bool = False):
    t0 = time.perf_counter()
    row = {"controller": name, "episode": ep.index, "label": ep.label, "seed": ep.seed}
    try:
        obs, info = env.reset(seed=ep.seed, options=ep.options)
    except ValueError as exc:
        # An impossible scenario is the same for every controller: record it, never drop it.
        row.update(_empty_metrics("scenario_error"))
        row.update(plan_columns({}), error=_one_line(exc), wall_s=time.perf_counter() - t0)
        return row, ({"error": str(exc), "termination": "scenario_error"} if keep else None)
    rec = EpisodeRecorder(env, obs, info, keep)
    row.update(plan_columns(info))
    error = ""
    try:
        agent.reset(obs, info)
    except ValueError as exc:  # e.g. PBVS cannot use a unified assumed camera
        error = _one_line(exc)
        rec.termination = "controller_error"
    while not error:
        try:
            action = agent.act(obs)
        except ValueError as exc:  # e.g. PBVS cannot decompose a degenerate current image
            error = _one_line(exc)
            rec.termination = "controller_error"
            break
        obs, _, terminated, truncated, info = env.step(action)
        rec.step(action, obs, info)
        if terminated or truncated:
            break
    row.update(episode_metrics(rec))
    row["error"] = error
    row["wall_s"] = time.perf_counter() - t0
    traj = rec.trajectory()
    if traj is not None:
        u = env.unwrapped
        traj.update(error=error, termination=row["termination"], success=row["success"], success_tol_px=rec.tol,
                    image_size=np.array([u.camera.width, u.camera.height]))
    return row, traj


def _one_line(exc) -> str:
    """One line of text per error: a row of episodes.csv is always one physical line."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _empty_metrics(termination: str) -> dict:
    m = {k: math.nan for k in METRICS}
    m.update(success=False, termination=termination, steps=0, visibility_loss_steps=0, joint_limit_hits=0)
    return m


# -- the whole run -------------------------------------------------------------------------


def _chunks(items, n_chunks, max_chunk=MAX_CHUNK):
    if not items:
        return []
    n_chunks = max(1, min(len(items), max(n_chunks, math.ceil(len(items) / max_chunk))))
    size = math.ceil(len(items) / n_chunks)
    return [items[i: i + size] for i in range(0, len(items), size)]


def run_benchmark(
    suite: Suite,
    specs: list[ControllerSpec],
    out_dir: str,
    episodes: int | None = None,
    seed: int = 0,
    backend: str = "process",
    workers: int | None = None,
    env_id: str | None = None,
    ray_address: str | None = None,
    progress: bool = True,
    repair: bool = False,
    log=None,
) -> list[dict]:
    """Run (or resume) a benchmark; returns this run's rows in canonical order and writes episodes.csv.

    Everything is checked (backend, episode count, an earlier run in ``out_dir``
    and its rows) before anything is written. ``log`` receives the repair notes
    (default: stderr).
    """
    if backend not in BACKENDS + ("auto",):
        raise ValueError(f"unknown backend {backend!r}; valid choices: {', '.join(BACKENDS)}, auto")
    if backend in ("auto", "vector"):
        why = _vector_unsupported(env_id or suite.env_id, suite.env_kwargs)
        if backend == "vector" and why:
            raise ValueError(f"--backend vector: {why}; use --backend process")
        # auto: the vector env where it batches the suite's env and settings, else the process pool.
        backend = "process" if why else "vector"
    log = log or (lambda msg: print(msg, file=sys.stderr))
    env_id = env_id or suite.env_id
    eps = suite.episodes(episodes, seed)
    config = {
        "suite": suite.name, "suite_version": suite.version, "env_id": env_id, "env_kwargs": suite.env_kwargs,
        "seed": seed, "episodes": len(eps), "controllers": [s.describe() for s in specs],
        "episode_seeds": [e.seed for e in eps],
    }
    config = json.loads(dumps_json(config))
    cfg_path, csv_path = os.path.join(out_dir, "run.json"), os.path.join(out_dir, "episodes.csv")
    if os.path.exists(cfg_path):
        config = _merge_config(cfg_path, config, out_dir)
    names = [c["name"] for c in config["controllers"]]
    rows, notes = [], []
    if os.path.exists(csv_path):
        rows, notes = load_rows(csv_path, eps, names, repair)

    os.makedirs(out_dir, exist_ok=True)
    write_atomic(cfg_path, dumps_json(config, indent=2) + "\n")
    if notes:
        backup = _free_name(csv_path + ".damaged")
        os.replace(csv_path, backup)
        for n in notes:
            log(f"repair: {n}")
        log(f"repair: the original file is kept as {backup}; {len(rows)} valid rows kept")
    write_atomic(csv_path, csv_text(rows))

    done = {(r["controller"], int(r["episode"])) for r in rows}
    tasks = []
    n_workers = workers or os.cpu_count() or 1
    for spec in specs:
        todo = [e for e in eps if (spec.name, e.index) not in done]
        for chunk in _chunks(todo, 1 if backend in ("serial", "vector") else 2 * n_workers,
                             VECTOR_MAX_CHUNK if backend == "vector" else MAX_CHUNK):
            tasks.append((spec, chunk, env_id, suite.env_kwargs))
    n_total = sum(len(t[1]) for t in tasks)

    from tqdm import tqdm

    bar = tqdm(total=n_total, desc=f"{suite.name}", unit="ep", disable=not progress or n_total == 0)

    def consume(results):
        rows.extend(canonical([row for row, _ in results]))
        write_atomic(csv_path, csv_text(rows))
        bar.update(len(results))

    try:
        _dispatch(tasks, backend, n_workers, ray_address, consume)
    finally:
        bar.close()

    order = {n: i for i, n in enumerate(names)}
    rows.sort(key=lambda r: (order[r["controller"]], int(r["episode"])))
    write_atomic(csv_path, csv_text(rows))
    wanted = {s.name for s in specs}
    return [r for r in rows if r["controller"] in wanted]


def _merge_config(cfg_path: str, new: dict, out_dir: str) -> dict:
    try:
        with open(cfg_path, encoding="utf-8") as f:
            old = json.load(f)
        if not isinstance(old, dict):
            raise ValueError
    except (ValueError, UnicodeDecodeError):
        raise DamagedResults(f"{cfg_path} is not a run description (damaged?): start a new folder with --out") from None
    # episode_seeds follow from the rest (and older run.json files lack them).
    skip = ("controllers", "episode_seeds")
    same = {k: v for k, v in old.items() if k not in skip} == {k: v for k, v in new.items() if k not in skip}
    old_specs = {c["name"]: c for c in old.get("controllers", [])}
    clash = [c["name"] for c in new["controllers"] if c["name"] in old_specs and old_specs[c["name"]] != c]
    if not same or clash:
        why = (f"controller {clash[0]!r} with other parameters" if same
               else f"{old.get('suite')} v{old.get('suite_version')}, seed {old.get('seed')}, {old.get('episodes')} episodes")
        raise ValueError(f"{out_dir} holds a different run ({why}); use another --out")
    # A resumed run may add controllers; the ones already there keep their rows.
    return {**new, "controllers": list(old.get("controllers", [])) + [
        c for c in new["controllers"] if c["name"] not in old_specs]}


def _free_name(path: str) -> str:
    if not os.path.exists(path):
        return path
    i = 2
    while os.path.exists(f"{path}-{i}"):
        i += 1
    return f"{path}-{i}"


def _vector_unsupported(env_id: str, env_kwargs: dict) -> str | None:
    """Why the native vector env cannot run this env id with these settings, or None."""
    import gymnasium as gym

    import vs_env
    from vs_env.envs.config import EnvConfig
    from vs_env.envs.vector_env import VisualServoVectorEnv

    if env_id not in vs_env.VECTOR_ENV_IDS:
        return f"{env_id} has no native vector env ({', '.join(vs_env.VECTOR_ENV_IDS)} have)"
    return VisualServoVectorEnv.unsupported(EnvConfig.from_kwargs(**{**gym.spec(env_id).kwargs, **env_kwargs}))


def _dispatch(tasks, backend, n_workers, ray_address, consume):
    if not tasks:
        return
    if backend == "serial" or (backend == "process" and n_workers == 1):
        for t in tasks:
            consume(run_task(*t))
        return
    if backend == "vector" and (n_workers == 1 or len(tasks) == 1):
        # One vector env per task (a controller's episodes as sub-envs: benchmarks/run/vector_backend.py).
        from benchmarks.run.vector_backend import run_task_vector

        for t in tasks:
            consume(run_task_vector(*t, fallback=run_task))
        return
    from benchmarks.run.workers import run_process_pool, run_ray

    if backend in ("process", "vector"):
        # The vector backend runs one controller's vector env per worker.
        run_process_pool(_run_task_vector_star if backend == "vector" else _run_task_star, tasks, n_workers, consume)
        return
    run_ray(run_task, tasks, n_workers, ray_address, consume)


def record_trajectories(specs: list[ControllerSpec], picks: dict, suite: Suite, n_episodes: int, seed: int = 0,
                        env_id: str | None = None, workers: int = 1) -> dict:
    """Re-run the picked episodes ``{controller: [episode index]}`` keeping their trajectories.

    Returns ``{controller: {index: trajectory}}``. An episode is fixed by its seed,
    so the re-run is the episode whose row is in episodes.csv. With ``workers`` > 1 the
    agents' re-runs go to that many spawn worker processes (the process backend's pool).
    """
    eps = suite.episodes(n_episodes, seed)
    tasks = []
    for spec in specs:
        idx = sorted(set(picks.get(spec.name, ())))
        if idx:
            tasks.append((spec, idx, [eps[i] for i in idx], env_id or suite.env_id, suite.env_kwargs))
    out: dict = {}

    def keep(result):
        name, idx, res = result
        out[name] = {i: traj for i, (_, traj) in zip(idx, res) if traj is not None}

    if workers > 1 and len(tasks) > 1:
        from benchmarks.run.workers import run_process_pool

        run_process_pool(_record_task, tasks, workers, keep)
    else:
        for task in tasks:
            keep(_record_task(task))
    return {spec.name: out[spec.name] for spec in specs if spec.name in out}  # the agents' order


def _record_task(task):
    spec, idx, episodes, env_id, env_kwargs = task
    return spec.name, idx, run_task(spec, episodes, env_id, env_kwargs, keep=True)
