"""Agents from anywhere: a plug-in from an installed package, an import path or a file, on every backend.

The plug-in is a real package, built and installed by pip into a temporary folder
(``pip install --no-deps --no-build-isolation --target``); ``vs-bench`` finds it by its
``vs_env.agents`` entry point, which only the installed ``.dist-info`` declares. Its agent has
no batched ``act``, so the vector backend runs it through the per-row adapter.
"""

import csv
import math
import os
import subprocess
import sys
import textwrap

import pytest

from benchmarks.cli import bench_main
from benchmarks.run.results_file import COLUMNS, EXACT_COLUMNS
from benchmarks.run.suites import Suite

AGENT_SOURCE = '''
import numpy as np


class DriftToGoal:
    """Moves the camera parallel to the image plane toward the desired centroid (no rotation)."""

    def __init__(self, gain: float = 0.01, roll: bool = False):
        self.gain, self.roll = float(gain), bool(roll)

    def reset(self, obs, info):
        self.steps = 0

    def act(self, obs):
        s = np.asarray(obs["features"], float).reshape(-1, 2)
        d = np.asarray(obs["desired"], float).reshape(-1, 2)
        e = (d - s).mean(axis=0)
        self.steps += 1
        a = np.zeros(6, np.float32)
        a[:2] = np.clip(-self.gain * e, -1.0, 1.0)
        return a
'''

PYPROJECT = '''
[build-system]
requires = ["setuptools>=64"]
build-backend = "setuptools.build_meta"

[project]
name = "vs-bench-test-agent"
version = "0.1"

[project.entry-points."vs_env.agents"]
drift = "vs_bench_test_agent:DriftToGoal"

[tool.setuptools]
py-modules = ["vs_bench_test_agent"]
'''

# Short episodes on the id with a native vector env, so that all four backends can run it.
SUITE = Suite("test-plugin", 1, "vs_env/FreeCamera-v1", "test",
              (("general 60°", {"rotation_deg": 60.0, "translation": 0.05}),
               ("roll 90°", {"rotation_deg": 90.0, "axis": (0, 0, 1), "translation": 0.0})),
              env_kwargs={"time_limit": 1.0, "plan_duration": 0.8}, default_episodes=4)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The package installed into a fresh folder, on sys.path and PYTHONPATH (for spawned and Ray workers)."""
    src = tmp_path_factory.mktemp("src")
    (src / "pyproject.toml").write_text(PYPROJECT)
    (src / "vs_bench_test_agent.py").write_text(AGENT_SOURCE)
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--no-index", "--target", str(target), str(src)], check=True, capture_output=True)
    assert any(p.name.endswith(".dist-info") for p in target.iterdir())
    mp = pytest.MonkeyPatch()
    mp.syspath_prepend(str(target))
    mp.setenv("PYTHONPATH", os.pathsep.join([str(target)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    yield target
    mp.undo()
    sys.modules.pop("vs_bench_test_agent", None)


def _rows(out):
    with open(os.path.join(out, "episodes.csv"), newline="") as f:
        return list(csv.DictReader(f))


def _bench(out, backend, controllers="drift,ibvs", extra=(), workers=2):
    from benchmarks.run import suites

    suites.SUITE_VERSIONS[SUITE.key] = SUITE
    try:
        code = bench_main(["--suite", SUITE.key, "--controllers", controllers, "--set", "drift:gain=0.02",
                           "--backend", backend, "--workers", str(workers), "--out", str(out), "--no-figures", "--quiet", *extra])
    finally:
        del suites.SUITE_VERSIONS[SUITE.key]
    assert code == 0
    return _rows(out)


def test_the_entry_point_is_listed_with_its_parameters(installed, capsys):
    from controllers import plugin_agents

    assert plugin_agents()["drift"] == "vs_bench_test_agent:DriftToGoal"
    assert bench_main(["--list"]) == 0
    out = capsys.readouterr().out
    assert "drift  (vs_bench_test_agent:DriftToGoal)" in out and "gain=0.01, roll=False" in out
    assert "planned-ibvs" in out  # the registered ones too


def test_a_plugin_runs_on_all_four_backends_with_identical_rows(installed, tmp_path):
    pytest.importorskip("ray")
    serial = _bench(tmp_path / "serial", "serial")
    with pytest.warns(RuntimeWarning, match="no batched act"):  # one worker: the warning is raised here
        vector = _bench(tmp_path / "vector", "vector", workers=1)
    process = _bench(tmp_path / "process", "process")
    ray = _bench(tmp_path / "ray", "ray")
    assert [(r["controller"], r["episode"]) for r in serial] == [(c, str(i)) for c in ("drift", "ibvs") for i in range(4)]
    assert any(r["termination"] != serial[0]["termination"] for r in serial) or serial[0]["steps"] != "0"
    for other in (process, ray):  # the same single-env code: every column but the wall clock, bit for bit
        assert [{c: r[c] for c in COLUMNS if c != "wall_s"} for r in other] == \
               [{c: r[c] for c in COLUMNS if c != "wall_s"} for r in serial]
    # The vector env: the exact columns bit for bit, the float metrics to rounding (docs/reproducibility.md).
    assert [{c: r[c] for c in EXACT_COLUMNS} for r in vector] == [{c: r[c] for c in EXACT_COLUMNS} for r in serial]
    for rs, rv in zip(serial, vector):
        for c in COLUMNS:
            if c in EXACT_COLUMNS or c == "wall_s" or c in ("termination", "success"):
                continue
            a, b = float(rs[c]), float(rv[c])
            assert (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-9 * max(1.0, abs(a)), (c, rs["controller"], a, b)


def test_an_import_path_and_a_file_give_the_entry_points_rows(installed, tmp_path):
    by_entry_point = _bench(tmp_path / "ep", "serial", "drift")
    by_import = _bench(tmp_path / "import", "serial", "drift=vs_bench_test_agent:DriftToGoal")
    path = tmp_path / "my_agent.py"
    path.write_text(textwrap.dedent(AGENT_SOURCE))
    by_file = _bench(tmp_path / "file", "serial", f"drift={path}:DriftToGoal")

    def strip(rows):
        return [{c: r[c] for c in COLUMNS if c != "wall_s"} for r in rows]

    assert strip(by_import) == strip(by_entry_point) == strip(by_file)
    unlabelled = _bench(tmp_path / "unlabelled", "serial", f"{path}:DriftToGoal,drift", ["--set", "DriftToGoal:roll=true"])
    assert {r["controller"] for r in unlabelled} == {"DriftToGoal", "drift"}


def test_set_on_a_plugin_checks_its_parameters(installed, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        bench_main(["--controllers", "drift", "--set", "drift:speed=2", "--episodes", "1", "--out", str(tmp_path)])
    assert e.value.code == 2
    assert "has no parameter 'speed'; valid: gain, roll" in capsys.readouterr().err
