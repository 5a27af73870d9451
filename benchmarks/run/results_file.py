"""The results file of a run, ``episodes.csv``: its columns, the checks of every row, repair and atomic writes.

One row per (controller, episode), in the column order of :data:`COLUMNS`. Every time a
task finishes the runner rewrites the whole file through :func:`write_atomic` (temporary
file, fsync, rename), so a crash or Ctrl-C leaves either the previous complete file or the
new complete file, never half a row. On resume every row is checked against the schema
(:func:`load_rows`): a damaged file is an error naming the file and the row, and
``repair=True`` (``vs-bench --repair``) keeps the valid rows and lists what it left out,
for the runner to re-run. Nothing is dropped or counted twice silently.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re

import numpy as np

from benchmarks.run.metrics import COUNTS, METRICS
from benchmarks.run.suites import Episode

__all__ = ["COLUMNS", "EXACT_COLUMNS", "ID_COLUMNS", "PLAN_COLUMNS", "FAILED_RUNS", "DamagedResults", "load_rows", "read_rows",
           "write_atomic", "csv_text", "canonical", "format_value", "check_values", "MEASURED"]

ID_COLUMNS = ("controller", "episode", "label", "seed")
#: The reset info's plan feasibility (``info["plan_ok"]``, ``info["plan_feasibility"]``); empty/NaN when
#: the env does not report it.
PLAN_COLUMNS = ("plan_ok", "plan_in_image", "plan_max_v_ratio", "plan_max_w_ratio", "plan_joints_ok")
COLUMNS = ID_COLUMNS + METRICS + PLAN_COLUMNS + ("error", "wall_s")
#: Columns that are the same on every backend (serial, process, Ray, vector) and under every BLAS kernel:
#: the episode's identity, its outcome, its counts and the plan's flags. The float metrics agree to about
#: 1e-11 px between the single env and the vector env (docs/reproducibility.md), so are not in this list.
EXACT_COLUMNS = ID_COLUMNS + ("success", "termination", "steps", "visibility_loss_steps", "joint_limit_hits",
                              "plan_ok", "plan_in_image", "plan_joints_ok", "error")
#: Terminations of episodes whose metrics were never measured: counted as failures, left out of medians.
FAILED_RUNS = ("controller_error", "scenario_error")


class DamagedResults(ValueError):
    """episodes.csv (or run.json) of an output folder cannot be trusted as it is."""


_ANY_SIGN = ("min_depth_m",)  # a point behind the camera has a negative depth
_OPTIONAL_FLAGS = ("plan_ok", "plan_in_image", "plan_joints_ok")
_TEXT = ("label", "error")
#: Metrics every episode that stepped has measured (finite); ``path_length_ratio`` is NaN for a pure roll and
#: ``convergence_time_s`` for an episode that did not succeed.
MEASURED = ("final_error_px", "max_tracking_error_px", "mean_tracking_error_px", "path_length_m", "max_retreat_m",
            "min_depth_m", "control_effort")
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
    return check_values(row)


def check_values(row: dict) -> str | None:
    """None if the row's values (as episodes.csv spells them) have their types, ranges and consistency, else what is wrong.

    Types and ranges: ``success`` and the plan flags are true/false (flags may be empty), counts are
    non-negative integers not above ``steps``, every other number parses and is non-negative (except
    ``min_depth_m``), ``wall_s`` is finite. Consistency: ``success`` agrees with ``termination``; an episode
    that stepped measured its metrics (:data:`MEASURED` finite), a successful one also its convergence time
    (only it has one); only :data:`FAILED_RUNS` end before the first step, and they, and only they, carry an
    error text. NaN stays legitimate where the metric is undefined: ``path_length_ratio`` of a pure roll,
    the plan ratios of an env that does not report them, every metric of a run that never stepped.
    """
    if row["success"] not in ("true", "false"):
        return f"success = {row['success']!r} is not true or false"
    if not _TERMINATION.match(row["termination"]):
        return f"termination = {row['termination']!r} is not a termination name"
    success = row["success"] == "true"
    if success != (row["termination"] == "success"):
        return f"success = {row['success']} contradicts termination = {row['termination']}"
    for col in _OPTIONAL_FLAGS:
        if row[col] not in ("true", "false", ""):
            return f"{col} = {row[col]!r} is not true, false or empty"
    for col in COUNTS:
        if not re.fullmatch(r"\d+", row[col]):
            return f"{col} = {row[col]!r} is not a count"
    steps = int(row["steps"])
    for col in COUNTS:
        if int(row[col]) > steps:
            return f"{col} = {row[col]} exceeds steps = {steps}"
    for col in COLUMNS:
        if col in ID_COLUMNS or col in COUNTS or col in _OPTIONAL_FLAGS or col in _TEXT or col in ("success", "termination"):
            continue
        bad = _parse_float(row[col], col, nonneg=col not in _ANY_SIGN, nan_ok=col != "wall_s")
        if bad:
            return bad
    failed = row["termination"] in FAILED_RUNS
    if steps == 0 and not failed:
        return (f"steps = 0 with termination = {row['termination']}: only {' and '.join(FAILED_RUNS)} "
                "end before the first step")
    if failed != bool(row["error"]):
        return (f"termination = {row['termination']} with error = {row['error']!r}: "
                f"{' and '.join(FAILED_RUNS)}, and only they, record an error text")
    if steps > 0:
        for col in MEASURED + (("convergence_time_s",) if success else ()):
            if math.isnan(float(row[col])):
                return (f"{col} is NaN in a {'successful' if success else 'measured'} episode "
                        f"({steps} steps): it measures every metric")
    if not success and not math.isnan(float(row["convergence_time_s"])):
        return f"convergence_time_s = {row['convergence_time_s']} in an episode that did not succeed"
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
            problems.append((line_no, f"({row['controller']}, episode {row['episode']}) {bad}"))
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


def format_value(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        return "nan" if math.isnan(v) else repr(float(v))
    return str(v)


def write_atomic(path: str, text: str) -> None:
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


def csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([format_value(r[c]) for c in COLUMNS])
    return buf.getvalue()


def canonical(rows: list[dict]) -> list[dict]:
    """Every value as episodes.csv spells it, so rows read back and rows just run compare equal.

    The rows a run is about to write are checked here (:func:`check_values`): a row that a
    resume would refuse is never written.
    """
    out = [{c: format_value(r[c]) for c in COLUMNS} for r in rows]
    for r in out:
        bad = check_values(r)
        if bad:
            raise ValueError(f"refusing to write the row of ({r['controller']}, episode {r['episode']}) to episodes.csv: {bad}")
    return out
