"""The benchmark runner: every agent on the same episodes, on a serial, process-pool or Ray backend.

Each task is (controller, a chunk of episodes). A worker builds its env and its
agent once, then for each episode calls ``env.reset(seed=episode.seed,
options=episode.options)``: the episode is fixed by its own seed, whatever ran
before it in that worker, so every backend gives identical per-episode results
(tested). Rows are appended to ``episodes.csv`` as tasks finish, so an
interrupted run resumes from what it already wrote; at the end the file is
rewritten in a canonical order (controller, episode).
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from benchmarks.metrics import METRICS, EpisodeRecorder, episode_metrics
from benchmarks.suites import Episode, Suite

__all__ = ["ControllerSpec", "resolve_controllers", "run_benchmark", "run_task", "BACKENDS", "COLUMNS", "read_rows"]

BACKENDS = ("serial", "process", "ray")
ID_COLUMNS = ("controller", "episode", "label", "seed")
COLUMNS = ID_COLUMNS + METRICS + ("wall_s",)
#: Trajectories of the first few episodes of every controller are kept for the figures.
TRAJECTORY_EPISODES = 3


@dataclass(frozen=True)
class ControllerSpec:
    """A controller to benchmark: a registered name with parameters, or an SB3 policy file."""

    name: str
    kind: str = "registered"  # "registered" | "policy"
    params: dict = field(default_factory=dict)
    path: str | None = None

    def make(self):
        if self.kind == "policy":
            from controllers.learned import LearnedAgent

            return LearnedAgent(self.path, **self.params)
        from controllers import make_controller

        return make_controller(self.name, **self.params)


def resolve_controllers(names, params: dict | None = None) -> list[ControllerSpec]:
    """Controller specs from names and/or ``.zip`` policy paths (ValueError names the choices).

    ``params`` maps a controller name to its keyword parameters. ``"all"`` means
    every registered controller plus the shipped learned policies that exist.
    """
    from controllers import CONTROLLERS

    params = params or {}
    out: list[ControllerSpec] = []
    for raw in names:
        name = raw.strip()
        if not name:
            continue
        if name == "all":
            out.extend(resolve_controllers(list(CONTROLLERS) + _shipped_policy_names(), params))
            continue
        if name.endswith(".zip") or os.sep in name:
            if not os.path.isfile(name) or not os.access(name, os.R_OK):
                raise ValueError(f"cannot read policy file {name!r}; give a readable SB3 .zip, or one of: {', '.join(CONTROLLERS)}")
            label = os.path.splitext(os.path.basename(name))[0]
            out.append(ControllerSpec(label, "policy", dict(params.get(label, {})), os.path.abspath(name)))
            continue
        shipped = _shipped_policies()
        if name in shipped:
            out.append(ControllerSpec(name, "policy", dict(params.get(name, {})), shipped[name]))
            continue
        if name not in CONTROLLERS:
            valid = list(CONTROLLERS) + list(shipped) + ["all", "<path/to/policy.zip>"]
            raise ValueError(f"unknown controller {name!r}; valid choices: {', '.join(valid)}")
        out.append(ControllerSpec(name, "registered", dict(params.get(name, {}))))
    seen, unique = set(), []
    for s in out:
        if s.name not in seen:
            seen.add(s.name)
            unique.append(s)
    if not unique:
        raise ValueError("no controller given")
    return unique


def _shipped_policies() -> dict:
    try:
        from controllers.learned import shipped_policies
    except ImportError:
        return {}
    return shipped_policies()


def _shipped_policy_names() -> list:
    return list(_shipped_policies())


# -- one task ------------------------------------------------------------------------------


def run_task(spec: ControllerSpec, episodes: list[Episode], env_id: str, env_kwargs: dict):
    """Run one controller on a list of episodes; returns [(row, trajectory or None)]."""
    import gymnasium as gym

    import vs_env  # noqa: F401  (registers the ids in a fresh worker)

    env = gym.make(env_id, **env_kwargs)
    agent = spec.make()
    results = []
    try:
        for ep in episodes:
            results.append(_run_episode(env, agent, spec.name, ep))
    finally:
        env.close()
    return results


def _run_episode(env, agent, name: str, ep: Episode):
    t0 = time.perf_counter()
    row = {"controller": name, "episode": ep.index, "label": ep.label, "seed": ep.seed}
    try:
        obs, info = env.reset(seed=ep.seed, options=ep.options)
    except ValueError as exc:
        # An impossible scenario is the same for every controller: record it, never drop it.
        row.update(_empty_metrics("scenario_error"))
        row["wall_s"] = time.perf_counter() - t0
        return row, {"error": str(exc)}
    keep = ep.index < TRAJECTORY_EPISODES
    rec = EpisodeRecorder(env, obs, info, keep)
    agent.reset(obs, info)
    error = None
    while True:
        try:
            action = agent.act(obs)
        except ValueError as exc:  # e.g. PBVS cannot decompose a degenerate current image
            error = str(exc)
            rec.termination = "controller_error"
            break
        obs, _, terminated, truncated, info = env.step(action)
        rec.step(action, obs, info)
        if terminated or truncated:
            break
    row.update(episode_metrics(rec))
    row["wall_s"] = time.perf_counter() - t0
    traj = rec.trajectory()
    if traj is not None and error:
        traj["error"] = error
    return row, traj


def _empty_metrics(termination: str) -> dict:
    m = {k: math.nan for k in METRICS}
    m.update(success=False, termination=termination, steps=0, visibility_loss_steps=0, joint_limit_hits=0)
    return m


# -- the whole run -------------------------------------------------------------------------


def _chunks(items, n_chunks):
    if not items:
        return []
    n_chunks = max(1, min(n_chunks, len(items)))
    size = math.ceil(len(items) / n_chunks)
    return [items[i: i + size] for i in range(0, len(items), size)]


def read_rows(path: str) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _format(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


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
) -> list[dict]:
    """Run (or resume) a benchmark; returns the rows in canonical order and writes episodes.csv."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid choices: {', '.join(BACKENDS)}")
    env_id = env_id or suite.env_id
    eps = suite.episodes(episodes, seed)
    config = {
        "suite": suite.name, "suite_version": suite.version, "env_id": env_id, "env_kwargs": suite.env_kwargs,
        "seed": seed, "episodes": len(eps), "controllers": [asdict(s) for s in specs],
    }
    os.makedirs(out_dir, exist_ok=True)
    cfg_path, csv_path = os.path.join(out_dir, "run.json"), os.path.join(out_dir, "episodes.csv")
    if os.path.exists(cfg_path):
        with open(cfg_path) as f:
            old = json.load(f)
        new = json.loads(json.dumps(config))
        same = {k: v for k, v in old.items() if k != "controllers"} == {k: v for k, v in new.items() if k != "controllers"}
        old_specs = {c["name"]: c for c in old.get("controllers", [])}
        clash = [c["name"] for c in new["controllers"] if c["name"] in old_specs and old_specs[c["name"]] != c]
        if not same or clash:
            why = f"controller {clash[0]!r} with other parameters" if same else f"{old.get('suite')}, seed {old.get('seed')}"
            raise ValueError(f"{out_dir} holds a different run ({why}); use another --out")
        # A resumed run may add controllers; the ones already there keep their rows.
        config["controllers"] = list(old.get("controllers", [])) + [
            c for c in new["controllers"] if c["name"] not in old_specs
        ]
    with open(cfg_path, "w") as f:
        json.dump(config, f, indent=2)
    done = {(r["controller"], int(r["episode"])) for r in read_rows(csv_path)}

    tasks = []
    n_workers = workers or os.cpu_count() or 1
    for spec in specs:
        todo = [e for e in eps if (spec.name, e.index) not in done]
        for chunk in _chunks(todo, 2 * n_workers if backend != "serial" else 1):
            tasks.append((spec, chunk))
    n_total = sum(len(c) for _, c in tasks)

    new_file = not os.path.exists(csv_path)
    traj_dir = os.path.join(out_dir, "trajectories")
    os.makedirs(traj_dir, exist_ok=True)
    with open(csv_path, "a", newline="") as f:
        writer = csv.writer(f)
        if new_file:
            writer.writerow(COLUMNS)
            f.flush()

        def consume(results):
            for row, traj in results:
                writer.writerow([_format(row[c]) for c in COLUMNS])
                if traj is not None and "features" in traj:
                    np.savez_compressed(os.path.join(traj_dir, f"{row['controller']}_{row['episode']}.npz"), **traj)
            f.flush()
            os.fsync(f.fileno())
            bar.update(len(results))

        from tqdm import tqdm

        bar = tqdm(total=n_total, desc=f"{suite.name}", unit="ep", disable=not progress or n_total == 0)
        try:
            _dispatch(tasks, env_id, suite.env_kwargs, backend, n_workers, ray_address, consume)
        finally:
            bar.close()

    rows = read_rows(csv_path)
    order = {s.name: i for i, s in enumerate(specs)}
    rows = [r for r in rows if r["controller"] in order and int(r["episode"]) < len(eps)]
    rows.sort(key=lambda r: (order[r["controller"]], int(r["episode"])))
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    return rows


def _dispatch(tasks, env_id, env_kwargs, backend, n_workers, ray_address, consume):
    if not tasks:
        return
    if backend == "serial" or (backend == "process" and n_workers == 1):
        for spec, chunk in tasks:
            consume(run_task(spec, chunk, env_id, env_kwargs))
        return
    if backend == "process":
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # spawn: a fresh interpreter per worker, no PyBullet client or torch thread pool inherited.
        with ProcessPoolExecutor(max_workers=n_workers, mp_context=mp.get_context("spawn")) as pool:
            futures = [pool.submit(run_task, spec, chunk, env_id, env_kwargs) for spec, chunk in tasks]
            for fut in as_completed(futures):
                consume(fut.result())
        return
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs the optional extra: pip install -e '.[ray]'") from None
    started = False
    if not ray.is_initialized():
        ray.init(address=ray_address, num_cpus=None if ray_address else n_workers, include_dashboard=False,
                 log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_task)
        pending = [remote.remote(spec, chunk, env_id, env_kwargs) for spec, chunk in tasks]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            consume(ray.get(ready[0]))
    finally:
        if started:
            ray.shutdown()
