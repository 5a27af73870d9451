"""The benchmark runner: every agent on the same episodes, on a serial, process-pool or Ray backend.

Each task is (controller, a chunk of episodes). A worker builds its env and its
agent once, then for each episode calls ``env.reset(seed=episode.seed,
options=episode.options)``: the episode is fixed by its own seed, whatever ran
before it in that worker, so every backend gives identical per-episode results
(tested).

``episodes.csv`` is the run's record and its resume point. Every time a task
finishes, the whole file is rewritten to a temporary file, fsync'ed and renamed
over the old one, so a crash or Ctrl-C leaves either the previous complete file
or the new complete file, never half a row. On resume every row is checked
against the schema (:func:`load_rows`): a damaged file is an error naming the
file and the row, and ``repair=True`` (``vs-bench --repair``) keeps the valid
rows, moves the original aside and re-runs the rest. Nothing is dropped or
counted twice silently.

Trajectories for the figures are not kept during the run: the representative
episodes (the median and the worst of each agent) are only known at the end, and
:func:`record_trajectories` re-runs exactly those, which gives the same episode
because it is fixed by its seed.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import signal
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from benchmarks.metrics import plan_columns, COUNTS, METRICS, EpisodeRecorder, episode_metrics
from benchmarks.suites import Episode, Suite

__all__ = ["ControllerSpec", "resolve_controllers", "check_specs", "run_benchmark", "run_task", "record_trajectories",
           "load_rows", "read_rows", "DamagedResults", "BACKENDS", "COLUMNS", "PLAN_COLUMNS", "FAILED_RUNS"]

BACKENDS = ("serial", "process", "ray", "vector")
ID_COLUMNS = ("controller", "episode", "label", "seed")
#: The reset info's plan feasibility (``info["plan_ok"]``, ``info["plan_feasibility"]``); empty/NaN when
#: the env does not report it.
PLAN_COLUMNS = ("plan_ok", "plan_in_image", "plan_max_v_ratio", "plan_max_w_ratio", "plan_joints_ok")
COLUMNS = ID_COLUMNS + METRICS + PLAN_COLUMNS + ("error", "wall_s")
#: Terminations of episodes whose metrics were never measured: counted as failures, left out of medians.
FAILED_RUNS = ("controller_error", "scenario_error")
#: Largest number of episodes per task: bounds what a Ctrl-C can lose and how often the file is checkpointed.
MAX_CHUNK = 25


@dataclass(frozen=True)
class ControllerSpec:
    """A controller to benchmark: a registered name with parameters, or an SB3 policy file."""

    name: str
    kind: str = "registered"  # "registered" | "policy"
    params: dict = field(default_factory=dict)
    path: str | None = None

    def make(self):
        if self.kind == "policy":
            from controllers.learning.agent import LearnedAgent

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
        from controllers.learning.agent import shipped_policies
    except ImportError:
        return {}
    return shipped_policies()


def _shipped_policy_names() -> list:
    return list(_shipped_policies())


def check_specs(specs: list[ControllerSpec]) -> None:
    """Build every user-given agent once, so a bad parameter or a rejected policy file fails before any output.

    Shipped policies are the project's own, tested files: loading them here would only add
    torch's import time to every run, so they are checked by their workers.
    """
    from controllers.learning.agent import shipped_policies

    shipped = set(shipped_policies().values())
    for s in specs:
        if s.kind == "policy" and s.path in shipped:
            continue
        try:
            s.make()
        except ValueError as exc:
            msg = " ".join(str(exc).split())
            if s.kind == "policy" and os.path.basename(s.path) not in msg:
                msg = f"policy {s.path!r} rejected: {msg}"
            raise ValueError(msg) from None


# -- one task ------------------------------------------------------------------------------


def run_task(spec: ControllerSpec, episodes: list[Episode], env_id: str, env_kwargs: dict, keep: bool = False):
    """Run one controller on a list of episodes; returns [(row, trajectory or None)]."""
    import gymnasium as gym

    import vs_env  # noqa: F401  (registers the ids in a fresh worker)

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
    from benchmarks.vector_backend import run_task_vector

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


# -- episodes.csv: schema, validation, repair, atomic writes --------------------------------


class DamagedResults(ValueError):
    """episodes.csv (or run.json) of an output folder cannot be trusted as it is."""


_ANY_SIGN = ("min_depth_m",)  # a point behind the camera has a negative depth
_OPTIONAL_FLAGS = ("plan_ok", "plan_in_image", "plan_joints_ok")
_TEXT = ("label", "error")
_TERMINATION = re.compile(r"[a-z][a-z_]*\Z")
_HINT = ("run the same command with --repair to keep the valid rows and re-run the others, "
         "or start a new folder with --out")


def _parse_float(v: str, col: str, nonneg: bool, nan_ok: bool = True) -> str | None:
    try:
        x = float(v)
    except ValueError:
        return f"{col} = {v!r} is not a number"
    if math.isnan(x):
        return None if nan_ok else f"{col} is NaN"
    if math.isinf(x):
        return f"{col} = {v!r} is not finite"
    if nonneg and x < 0:
        return f"{col} = {v!r} is negative"
    return None


def _check_row(row: dict, eps: list[Episode], names) -> str | None:
    """None if the row is a valid record of this run, else what is wrong with it."""
    name = row["controller"]
    if name not in names:
        return f"controller {name!r} is not part of this run ({', '.join(names)})"
    if not re.fullmatch(r"\d+", row["episode"]) or int(row["episode"]) >= len(eps):
        return f"episode = {row['episode']!r} is not an episode index 0..{len(eps) - 1}"
    ep = eps[int(row["episode"])]
    if row["seed"] != str(ep.seed) or row["label"] != ep.label:
        return f"episode {ep.index} has seed {row['seed']} / label {row['label']!r}, but this suite's is {ep.seed} / {ep.label!r}"
    if row["success"] not in ("true", "false"):
        return f"success = {row['success']!r} is not true or false"
    if not _TERMINATION.match(row["termination"]):
        return f"termination = {row['termination']!r} is not a termination name"
    if (row["success"] == "true") != (row["termination"] == "success"):
        return f"success = {row['success']} contradicts termination = {row['termination']}"
    for col in _OPTIONAL_FLAGS:
        if row[col] not in ("true", "false", ""):
            return f"{col} = {row[col]!r} is not true, false or empty"
    for col in COUNTS:
        if not re.fullmatch(r"\d+", row[col]):
            return f"{col} = {row[col]!r} is not a count"
    for col in COLUMNS:
        if col in ID_COLUMNS or col in COUNTS or col in _OPTIONAL_FLAGS or col in _TEXT or col in ("success", "termination"):
            continue
        bad = _parse_float(row[col], col, nonneg=col not in _ANY_SIGN, nan_ok=col != "wall_s")
        if bad:
            return bad
    return None


def load_rows(path: str, eps: list[Episode], names, repair: bool = False) -> tuple[list[dict], list[str]]:
    """Rows of an existing episodes.csv, each checked against the schema and this run's episodes.

    Raises :class:`DamagedResults` naming the file and the first bad row unless
    ``repair``; with ``repair`` the bad rows (and both copies of a contradictory
    duplicate) are left out and listed in the returned notes, for the caller to
    re-run. A file not ending in a line break lost its last row in a crash.
    """
    names = list(names)
    try:
        data = open(path, "rb").read()
    except OSError as exc:
        raise DamagedResults(f"cannot read {path}: {exc.strerror or exc}") from None
    problems: list[tuple[int, str]] = []  # (line number, what is wrong)
    if not data.strip():
        if not repair:
            raise DamagedResults(f"{path} is empty (no header line): {_HINT}")
        return [], [f"{path} was empty: header rewritten"]
    text = data.decode("utf-8", errors="replace")
    lines = text.split("\n")
    truncated = lines[-1] != ""
    if not truncated:
        lines = lines[:-1]
    start = 1
    header = _fields(lines[0])
    if header != list(COLUMNS):
        if header is not None and len(header) == len(COLUMNS) and header[0] in names:
            problems.append((1, "the header line is missing"))
            start = 0
        elif header is not None and header[:1] == ["controller"] and all(re.fullmatch(r"[a-z_]+", h) for h in header):
            missing = [c for c in COLUMNS if c not in header]
            extra = [c for c in header if c not in COLUMNS]
            raise DamagedResults(
                f"{path} was written by another version of vs-bench (columns missing: {', '.join(missing) or '-'}; "
                f"unexpected: {', '.join(extra) or '-'}): start a new folder with --out")
        else:
            if not repair:
                raise DamagedResults(f"{path}, line 1: not an episodes.csv header (binary or foreign data?): {_HINT}")
            problems.append((1, "not an episodes.csv header"))
    rows, first_line = [], {}
    for ln in range(start, len(lines)):
        line_no = ln + 1
        raw = lines[ln]
        if ln == len(lines) - 1 and truncated:
            problems.append((line_no, "truncated (no line end: the write was cut off)"))
            continue
        fields = _fields(raw)
        if "\ufffd" in raw or "\x00" in raw or fields is None:
            problems.append((line_no, "binary or undecodable data"))
            continue
        if len(fields) != len(COLUMNS):
            problems.append((line_no, f"{len(fields)} fields, need {len(COLUMNS)}"))
            continue
        row = dict(zip(COLUMNS, fields))
        bad = _check_row(row, eps, names)
        if bad:
            problems.append((line_no, bad))
            continue
        key = (row["controller"], int(row["episode"]))
        if key in first_line:
            j, first = first_line[key]
            same = {k: v for k, v in first.items() if k != "wall_s"} == {k: v for k, v in row.items() if k != "wall_s"}
            problems.append((line_no, f"duplicates line {j} ({key[0]}, episode {key[1]})"
                             + ("" if same else " with different results")))
            if not same:
                first["_drop"] = True
            continue
        first_line[key] = (line_no, row)
        rows.append(row)
    if problems and not repair:
        ln, what = problems[0]
        more = f" (and {len(problems) - 1} more damaged lines)" if len(problems) > 1 else ""
        raise DamagedResults(f"{path}, line {ln}: {what}{more}: {_HINT}")
    kept = [r for r in rows if not r.pop("_drop", False)]
    notes = [f"{path}, line {ln}: {what}: left out" for ln, what in problems]
    if len(kept) < len(rows):
        notes.append(f"{len(rows) - len(kept)} rows with contradictory duplicates left out: those episodes are re-run")
    return kept, notes


def _fields(line: str):
    try:
        return next(csv.reader([line.rstrip("\r")]))
    except (csv.Error, StopIteration):
        return None


def read_rows(path: str) -> list[dict]:
    """The rows of an episodes.csv as written (no validation: see :func:`load_rows`)."""
    if not os.path.exists(path):
        return []
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _format(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        return "nan" if math.isnan(v) else repr(float(v))
    return str(v)


def _write_atomic(path: str, text: str) -> None:
    """Write, fsync, rename: a reader (or a crash) sees the old file or the new one, never a mix."""
    tmp = path + ".tmp"
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    try:
        fd = os.open(os.path.dirname(os.path.abspath(path)), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)  # the rename itself survives a power cut
    except OSError:
        pass
    finally:
        os.close(fd)


def _csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([_format(r[c]) for c in COLUMNS])
    return buf.getvalue()


def _canonical(rows: list[dict]) -> list[dict]:
    """Every value as episodes.csv spells it, so rows read back and rows just run compare equal."""
    return [{c: _format(r[c]) for c in COLUMNS} for r in rows]


# -- the whole run -------------------------------------------------------------------------


def _chunks(items, n_chunks):
    if not items:
        return []
    n_chunks = max(1, min(len(items), max(n_chunks, math.ceil(len(items) / MAX_CHUNK))))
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
        "seed": seed, "episodes": len(eps), "controllers": [asdict(s) for s in specs],
    }
    config = json.loads(json.dumps(config))
    cfg_path, csv_path = os.path.join(out_dir, "run.json"), os.path.join(out_dir, "episodes.csv")
    if os.path.exists(cfg_path):
        config = _merge_config(cfg_path, config, out_dir)
    names = [c["name"] for c in config["controllers"]]
    rows, notes = [], []
    if os.path.exists(csv_path):
        rows, notes = load_rows(csv_path, eps, names, repair)

    os.makedirs(out_dir, exist_ok=True)
    _write_atomic(cfg_path, json.dumps(config, indent=2) + "\n")
    if notes:
        backup = _free_name(csv_path + ".damaged")
        os.replace(csv_path, backup)
        for n in notes:
            log(f"repair: {n}")
        log(f"repair: the original file is kept as {backup}; {len(rows)} valid rows kept")
    _write_atomic(csv_path, _csv_text(rows))

    done = {(r["controller"], int(r["episode"])) for r in rows}
    tasks = []
    n_workers = workers or os.cpu_count() or 1
    for spec in specs:
        todo = [e for e in eps if (spec.name, e.index) not in done]
        for chunk in _chunks(todo, 1 if backend in ("serial", "vector") else 2 * n_workers):
            tasks.append((spec, chunk, env_id, suite.env_kwargs))
    n_total = sum(len(t[1]) for t in tasks)

    from tqdm import tqdm

    bar = tqdm(total=n_total, desc=f"{suite.name}", unit="ep", disable=not progress or n_total == 0)

    def consume(results):
        rows.extend(_canonical([row for row, _ in results]))
        _write_atomic(csv_path, _csv_text(rows))
        bar.update(len(results))

    try:
        _dispatch(tasks, backend, n_workers, ray_address, consume)
    finally:
        bar.close()

    order = {n: i for i, n in enumerate(names)}
    rows.sort(key=lambda r: (order[r["controller"]], int(r["episode"])))
    _write_atomic(csv_path, _csv_text(rows))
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
    same = {k: v for k, v in old.items() if k != "controllers"} == {k: v for k, v in new.items() if k != "controllers"}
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


def _ignore_sigint():
    # Ctrl-C is the parent's to handle: workers printing their own KeyboardInterrupt tracebacks
    # would bury the one line that says how to resume.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _dispatch(tasks, backend, n_workers, ray_address, consume):
    if not tasks:
        return
    if backend == "serial" or (backend == "process" and n_workers == 1):
        for t in tasks:
            consume(run_task(*t))
        return
    if backend == "vector" and (n_workers == 1 or len(tasks) == 1):
        # One vector env per task (a controller's episodes as sub-envs: benchmarks/vector_backend.py).
        from benchmarks.vector_backend import run_task_vector

        for t in tasks:
            consume(run_task_vector(*t, fallback=run_task))
        return
    if backend in ("process", "vector"):
        import multiprocessing as mp

        # spawn: a fresh interpreter per worker, no PyBullet client or torch thread pool inherited.
        # The vector backend runs one controller's vector env per worker.
        work = _run_task_vector_star if backend == "vector" else _run_task_star
        pool = mp.get_context("spawn").Pool(min(n_workers, len(tasks)), initializer=_ignore_sigint)
        try:
            for res in pool.imap_unordered(work, tasks):
                consume(res)
            pool.close()
        except BaseException:
            pool.terminate()
            raise
        finally:
            pool.join()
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
        pending = [remote.remote(*t) for t in tasks]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            consume(ray.get(ready[0]))
    finally:
        if started:
            ray.shutdown()


def record_trajectories(specs: list[ControllerSpec], picks: dict, suite: Suite, n_episodes: int, seed: int = 0,
                        env_id: str | None = None) -> dict:
    """Re-run the picked episodes ``{controller: [episode index]}`` keeping their trajectories.

    Returns ``{controller: {index: trajectory}}``. An episode is fixed by its seed,
    so the re-run is the episode whose row is in episodes.csv.
    """
    eps = suite.episodes(n_episodes, seed)
    out: dict = {}
    for spec in specs:
        idx = sorted(set(picks.get(spec.name, ())))
        if not idx:
            continue
        res = run_task(spec, [eps[i] for i in idx], env_id or suite.env_id, suite.env_kwargs, keep=True)
        out[spec.name] = {i: traj for i, (_, traj) in zip(idx, res) if traj is not None}
    return out
