"""Every agent of a run has one label of its own, and every seed a run uses is in range and recorded."""

import json
import shutil

import numpy as np
import pytest
import zlib

from benchmarks.cli import bench_main
from benchmarks.run.agents import resolve_controllers
from benchmarks.run.runner import run_benchmark
from benchmarks.run.suites import SEED_LIMIT, Suite, episode_seed
from controllers.learning.agent import shipped_policies

TINY = Suite("test-identity", 1, "vs_env/FreeCamera-v1", "test",
             (("general 60°", {"rotation_deg": 60.0, "translation": 0.05}),),
             env_kwargs={"time_limit": 0.3, "plan_duration": 0.3}, default_episodes=2)


@pytest.fixture
def two_seeds(tmp_path):
    """Two seeds' runs of vs-train: the same file name, policy.zip, in two folders."""
    src = shipped_policies()["ppo"]
    paths = []
    for run in ("ppo_s0", "ppo_s1"):
        (tmp_path / run).mkdir()
        paths.append(str(tmp_path / run / "policy.zip"))
        shutil.copy(src, paths[-1])
    return paths


def test_two_policies_with_one_file_name_both_run_labelled_by_their_folders(two_seeds, tmp_path):
    specs = resolve_controllers(two_seeds + ["planned-ibvs"])
    assert [s.name for s in specs] == ["ppo_s0/policy", "ppo_s1/policy", "planned-ibvs"]
    assert [s.path for s in specs[:2]] == [str(tmp_path / "ppo_s0" / "policy.zip"), str(tmp_path / "ppo_s1" / "policy.zip")]
    rows = run_benchmark(TINY, specs[:2], str(tmp_path / "out"), backend="serial", progress=False)
    assert sorted({r["controller"] for r in rows}) == ["ppo_s0/policy", "ppo_s1/policy"] and len(rows) == 4


def test_a_policy_named_like_a_registered_controller_is_kept(tmp_path):
    (tmp_path / "x").mkdir()
    shutil.copy(shipped_policies()["ppo"], tmp_path / "x" / "ibvs.zip")
    path = str(tmp_path / "x" / "ibvs.zip")
    assert [(s.name, s.kind) for s in resolve_controllers(["ibvs", path])] == [("ibvs", "registered"), ("x/ibvs", "policy")]
    assert [s.name for s in resolve_controllers([path])] == ["x/ibvs"]  # never the registered agent's name


def test_labels_given_are_kept_and_the_same_agent_twice_runs_once(two_seeds):
    specs = resolve_controllers([f"first={two_seeds[0]}", f"second={two_seeds[1]}", "ibvs", "ibvs", "fast=ibvs"])
    assert [s.name for s in specs] == ["first", "second", "ibvs", "fast"]
    assert specs[3].kind == "registered" and specs[3].ref == "ibvs"


def test_a_clash_no_path_can_settle_asks_for_labels(two_seeds):
    with pytest.raises(ValueError, match="label=item"):
        resolve_controllers([f"a={two_seeds[0]}", f"a={two_seeds[1]}"])
    with pytest.raises(ValueError, match="label=item"):
        resolve_controllers(["controllers.ibvs:IBVS", "controllers:IBVS"])


def test_set_reaches_a_labelled_agent_only(two_seeds, tmp_path):
    specs = resolve_controllers(["ibvs", "fast=ibvs"], {"fast": {"gain": 2.0}})
    assert [s.params for s in specs] == [{}, {"gain": 2.0}]
    with pytest.raises(ValueError, match="not in this run"):
        resolve_controllers(["ibvs"], {"pbvs": {"gain": 2.0}})


@pytest.mark.parametrize("seed", ["4294967296", "-1"])
def test_a_seed_outside_32_bits_is_refused(seed, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        bench_main(["--controllers", "ibvs", "--episodes", "1", "--seed", seed, "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    assert "--seed must be an integer in [0, 2^32)" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_every_episode_seed_of_a_run_is_recorded(tmp_path):
    seed = SEED_LIMIT - 1  # the largest seed: used as given, not wrapped
    run_benchmark(TINY, resolve_controllers(["ibvs"]), str(tmp_path), seed=seed, backend="serial", progress=False)
    cfg = json.loads((tmp_path / "run.json").read_text())
    # The oracle: numpy's SeedSequence on the documented entropy, written out here.
    want = [int(np.random.SeedSequence([seed, zlib.crc32(b"test-identity"), 1, i]).generate_state(1, np.uint32)[0])
            for i in range(2)]
    assert cfg["seed"] == seed and cfg["episode_seeds"] == want
    assert [int(r.split(",")[3]) for r in (tmp_path / "episodes.csv").read_text().splitlines()[1:]] == want
    assert episode_seed("default", 2, 0, 0) != episode_seed("default", 2, 0, seed)
    with pytest.raises(ValueError, match=r"\[0, 2\^32\)"):
        episode_seed("default", 2, 0, SEED_LIMIT)


def test_timing_json_sums_each_agents_episode_times(tmp_path, monkeypatch):
    from benchmarks.perf.main_job import timing_table
    from benchmarks.run import suites

    monkeypatch.setitem(suites.SUITE_VERSIONS, TINY.key, TINY)
    out = tmp_path / "o"
    assert bench_main(["--suite", TINY.key, "--controllers", "ibvs,pbvs", "--backend", "serial", "--out", str(out),
                       "--no-figures", "--quiet"]) == 0
    doc = json.loads((out / "timing.json").read_text())
    rows = (out / "episodes.csv").read_text().splitlines()
    header = rows[0].split(",")
    wall = {n: sum(float(r.split(",")[header.index("wall_s")]) for r in rows[1:] if r.startswith(n + ","))
            for n in ("ibvs", "pbvs")}
    assert {n: a["episode_s_sum"] for n, a in doc["agents"].items()} == pytest.approx(wall, rel=1e-12)
    assert doc["episodes"] == 4 and doc["figures_s"] is None and doc["cpus"] >= 1
    assert "| `ibvs` | 2 |" in timing_table(doc) and "(no figures)" in timing_table(doc)
