"""The benchmark: identical results across backends, resume, summaries, CLI errors."""

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from benchmarks.run.metrics import planned_camera_centres
from benchmarks.report.summary import markdown_table, summarise
from benchmarks.run.agents import resolve_controllers
from benchmarks.run.results_file import COLUMNS, read_rows
from benchmarks.run.runner import run_benchmark
from benchmarks.run.suites import SUITES, Suite, episode_seed, get_suite

# A small suite: short episodes on the free camera, a roll and a general motion.
SMALL = Suite(
    "test-small", 1, "vs_env/FreeCamera-v0", "test",
    (("roll 120°", {"rotation_deg": 120.0, "axis": (0, 0, 1), "translation": 0.0}),
     ("general 60°", {"rotation_deg": 60.0, "translation": 0.05})),
    env_kwargs={"time_limit": 1.5, "plan_duration": 1.0}, default_episodes=4,
)
CONTROLLERS = ["planned-ibvs", "ibvs"]


def _rows_without_wall(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    i = rows[0].index("wall_s")
    return [r[:i] + r[i + 1:] for r in rows]


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    run_benchmark(SMALL, resolve_controllers(CONTROLLERS), str(out), episodes=4, seed=3, backend="serial", progress=False)
    return out


def test_serial_run_is_repeatable_and_complete(serial_run, tmp_path):
    rows = read_rows(serial_run / "episodes.csv")
    assert [(r["controller"], int(r["episode"])) for r in rows] == [(c, i) for c in CONTROLLERS for i in range(4)]
    assert list(rows[0]) == list(COLUMNS)
    run_benchmark(SMALL, resolve_controllers(CONTROLLERS), str(tmp_path), episodes=4, seed=3, backend="serial", progress=False)
    assert _rows_without_wall(tmp_path / "episodes.csv") == _rows_without_wall(serial_run / "episodes.csv")


def test_process_backend_gives_identical_rows(serial_run, tmp_path):
    run_benchmark(SMALL, resolve_controllers(CONTROLLERS), str(tmp_path), episodes=4, seed=3, backend="process",
                  workers=2, progress=False)
    assert _rows_without_wall(tmp_path / "episodes.csv") == _rows_without_wall(serial_run / "episodes.csv")


def test_ray_backend_gives_identical_rows(serial_run, tmp_path):
    pytest.importorskip("ray")
    run_benchmark(SMALL, resolve_controllers(CONTROLLERS), str(tmp_path), episodes=4, seed=3, backend="ray",
                  workers=2, progress=False)
    assert _rows_without_wall(tmp_path / "episodes.csv") == _rows_without_wall(serial_run / "episodes.csv")


def test_vector_backend_gives_the_serial_outcomes_and_metrics_to_rounding(tmp_path):
    """--backend vector: same successes, terminations and step counts; floats within 1e-6 relative (or 1e-9)."""
    suite = Suite("test-vector", 1, "vs_env/FreeCamera-v1", "test", SMALL.scenarios, env_kwargs=dict(SMALL.env_kwargs),
                  default_episodes=6)
    specs = resolve_controllers(CONTROLLERS + ["pbvs"])
    a = run_benchmark(suite, specs, str(tmp_path / "serial"), episodes=6, seed=5, backend="serial", progress=False)
    b = run_benchmark(suite, specs, str(tmp_path / "vector"), episodes=6, seed=5, backend="vector", progress=False)
    assert len(a) == len(b) == 18
    for ra, rb in zip(a, b):
        for key, va in ra.items():
            vb = rb[key]
            if key == "wall_s":
                continue
            try:
                fa, fb = float(va), float(vb)
            except ValueError:  # text columns: controller, label, termination, flags, error
                assert va == vb, (ra["controller"], ra["episode"], key)
                continue
            if key in ("steps", "episode", "seed", "visibility_loss_steps", "joint_limit_hits") or math.isnan(fa):
                assert va == vb, (ra["controller"], ra["episode"], key)
            else:
                assert fb == pytest.approx(fa, rel=1e-6, abs=1e-9), (ra["controller"], ra["episode"], key)
    with pytest.raises(ValueError, match="native vector env"):
        run_benchmark(SMALL.__class__("arm-x", 1, "vs_env/EyeInHand-v1", "t", SMALL.scenarios), specs, str(tmp_path / "x"),
                      episodes=1, backend="vector", progress=False)


def test_interrupted_run_resumes(serial_run, tmp_path):
    # Simulate an interruption: the run wrote its config and the first rows only.
    full = (serial_run / "episodes.csv").read_text().splitlines()
    run_benchmark(SMALL, resolve_controllers(CONTROLLERS), str(tmp_path), episodes=4, seed=3, backend="serial", progress=False)
    (tmp_path / "episodes.csv").write_text("\n".join(full[:4]) + "\n")
    rows = run_benchmark(SMALL, resolve_controllers(CONTROLLERS), str(tmp_path), episodes=4, seed=3, backend="serial",
                         progress=False)
    assert len(rows) == 8
    assert _rows_without_wall(tmp_path / "episodes.csv") == _rows_without_wall(serial_run / "episodes.csv")
    # The kept rows were not re-run: their wall times are the interrupted run's.
    kept = [r.split(",")[-1] for r in full[1:4]]
    assert [r.split(",")[-1] for r in (tmp_path / "episodes.csv").read_text().splitlines()[1:4]] == kept


def test_a_different_run_in_the_same_folder_is_refused(serial_run):
    with pytest.raises(ValueError, match="different run"):
        run_benchmark(SMALL, resolve_controllers(CONTROLLERS), str(serial_run), episodes=4, seed=4, backend="serial",
                      progress=False)


def test_a_resumed_run_may_add_controllers_but_not_change_them(serial_run, tmp_path):
    import shutil

    d = tmp_path / "run"
    shutil.copytree(serial_run, d)
    rows = run_benchmark(SMALL, resolve_controllers(CONTROLLERS + ["pbvs"]), str(d), episodes=4, seed=3,
                         backend="serial", progress=False)
    assert [r["controller"] for r in rows].count("pbvs") == 4
    assert _rows_without_wall(d / "episodes.csv")[:9] == _rows_without_wall(serial_run / "episodes.csv")
    with pytest.raises(ValueError, match="other parameters"):
        run_benchmark(SMALL, resolve_controllers(["ibvs"], {"ibvs": {"gain": 3.0}}), str(d), episodes=4, seed=3,
                      backend="serial", progress=False)


def test_episode_seeds_are_fixed_per_suite_index_and_seed():
    a = get_suite("roll").episodes(None, 0)
    b = get_suite("roll").episodes(None, 0)
    assert [e.seed for e in a] == [e.seed for e in b]
    assert len({e.seed for e in a}) == len(a)
    assert episode_seed("roll", 1, 0, 0) != episode_seed("roll", 1, 0, 1) != episode_seed("large", 1, 0, 0)
    assert set(SUITES) >= {"default", "roll", "large", "calibration", "noise", "nonplanar", "omni", "rendered"}


def test_summary_on_hand_built_episodes():
    rows = [
        {"controller": "a", "success": "true", "termination": "success", "final_error_px": "0.5", "max_retreat_m": "0.0"},
        {"controller": "a", "success": "false", "termination": "feature_lost", "final_error_px": "300", "max_retreat_m": "2.0"},
        {"controller": "a", "success": "true", "termination": "success", "final_error_px": "0.1", "max_retreat_m": "1.0"},
        {"controller": "b", "success": "false", "termination": "scenario_error", "final_error_px": "nan", "max_retreat_m": "nan"},
    ]
    for r in rows:
        for k in COLUMNS:
            r.setdefault(k, "1.0")
    s = summarise(rows)
    assert s["a"]["episodes"] == 3 and s["a"]["success_rate"] == pytest.approx(2 / 3)
    fe = s["a"]["final_error_px"]
    assert (fe["n"], fe["median"], fe["mean"], fe["max"]) == (3, 0.5, pytest.approx(100.2), 300.0)
    assert fe["median_ci"][0] <= 0.5 <= fe["median_ci"][1]
    assert s["a"]["max_retreat_m"]["median"] == 1.0
    assert s["a"]["terminations"] == {"feature_lost": 1, "success": 2}
    # NaN metrics (no valid scenario) are left out of the statistics, never averaged in.
    assert s["b"]["final_error_px"] == {"n": 0, "median": None, "median_ci": None, "mean": None, "max": None}
    assert s["b"]["success_rate"] == 0.0 and s["b"]["not_measured"] == 1
    md = markdown_table(s, "x", "env", 0)
    assert "| `a` | 3 | 67% [21%, 94%] | 0.5 [" in md  # Wilson interval of 2/3


def test_planned_camera_centres_are_the_geodesic_end_points():
    from vs_env.geometry import exp_so3, inverse_pose, make_pose

    cdMo = make_pose(np.eye(3), [0.0, 0.0, 0.5])
    cMo = make_pose(exp_so3([0.3, -0.2, 1.0]), [0.05, 0.02, 0.6])
    c = planned_camera_centres(cMo, cdMo)
    np.testing.assert_allclose(c[-1], 0.0, rtol=0, atol=2**5 * np.finfo(float).eps)  # ends at the desired camera
    np.testing.assert_allclose(c[0], (cdMo @ inverse_pose(cMo))[:3, 3], rtol=0, atol=2**6 * np.finfo(float).eps)  # metres, < 1 m


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-c", "from benchmarks.cli import bench_main; bench_main()", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=120)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--suite", "nope"], "valid choices: default"),
        (["--controllers", "ibvs,magic"], "valid choices: ibvs"),
        (["--backend", "gpu"], "valid choices: serial, process, ray, vector"),
        (["--controllers", "/nonexistent/policy.zip"], "cannot read policy file"),
        (["--env", "vs_env/Nope-v0"], "valid choices: vs_env/"),
        (["--episodes", "0"], "--episodes must be >= 1"),
        (["--set", "ibvs:gain=fast"], "gain"),
    ],
)
def test_cli_rejects_bad_arguments(args, needle, tmp_path):
    p = _cli(*args, "--out", str(tmp_path / "o"))
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("vs-bench: error:"), p.stderr
    assert needle in lines[0]


def test_cli_rejects_unwritable_output(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    p = _cli("--out", str(blocker / "sub"))
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "cannot write to output folder" in p.stderr


def test_cli_end_to_end_writes_every_output(tmp_path):
    out = tmp_path / "bench"
    p = _cli("--suite", "roll", "--episodes", "2", "--controllers", "planned-ibvs", "--backend", "serial",
             "--quiet", "--out", str(out))
    assert p.returncode == 0, p.stderr
    doc = json.loads((out / "summary.json").read_text())
    assert doc["suite"] == "roll" and doc["env_id"] == "vs_env/FreeCamera-v1" and doc["seed"] == 0
    assert set(doc["versions"]) >= {"numpy", "pybullet", "gymnasium", "git_commit"}
    c = doc["controllers"]["planned-ibvs"]
    assert c["episodes"] == 2 and 0.0 <= c["success_rate"] <= 1.0
    for k in ("final_error_px", "max_tracking_error_px"):
        assert set(c[k]) == {"n", "median", "median_ci", "mean", "max"}
    rows = read_rows(out / "episodes.csv")
    assert len(rows) == 2
    # The summary agrees with the rows it was made from.
    fe = [float(r["final_error_px"]) for r in rows]
    assert c["final_error_px"]["max"] == pytest.approx(max(fe)) and not math.isnan(c["final_error_px"]["mean"])
    for png in ("success_rate.png", "error_curves.png", "image_trajectories.png", "camera_paths.png"):
        assert (out / png).stat().st_size > 1000
    assert "planned-ibvs" in (out / "summary.md").read_text()
    assert "| `planned-ibvs` | 2 |" in p.stdout
    lo, hi = c["success_ci"]
    assert 0.0 <= lo <= c["success_rate"] <= hi <= 1.0


# -- input checked before anything runs or is written (issue 13) ---------------------------


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--env", "CartPole-v1"], "vs-bench runs vs_env ids only"),
        (["--controllers", "ibvs", "--set", "pbvs:gain=2"], "--set names 'pbvs', which is not in this run"),
        (["--suite", "roll", "--episodes", "100000"], "suite roll@v2 has 200 episodes; --episodes must be at most"),
        (["--suite", "roll@v7"], "suite 'roll' has no version 'v7'; valid: roll@v1, roll@v2"),
    ],
)
def test_cli_refuses_before_creating_anything(args, needle, tmp_path):
    out = tmp_path / "o"
    p = _cli(*args, "--out", str(out))
    assert p.returncode == 2 and "Traceback" not in p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], p.stderr
    assert not out.exists()


def test_a_rejected_policy_zip_leaves_no_folder(tmp_path):
    import zipfile

    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("data", "not a policy")
    out = tmp_path / "o"
    p = _cli("--controllers", str(bad), "--out", str(out))
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert len([ln for ln in p.stderr.splitlines() if ln.strip()]) == 1 and "bad.zip" in p.stderr, p.stderr
    assert not out.exists()


def test_no_figures_writes_and_announces_no_png(tmp_path):
    out = tmp_path / "o"
    p = _cli("--suite", "roll@v1", "--episodes", "1", "--controllers", "ibvs", "--backend", "serial", "--quiet",
             "--no-figures", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert "png" not in p.stdout and not list(out.glob("*.png"))
    assert {"summary.json", "summary.md", "episodes.csv"} <= {q.name for q in out.iterdir()}


def test_suites_v1_stay_reproducible_by_name_and_v2_are_sized_for_statistics():
    from benchmarks.run.suites import SUITE_VERSIONS

    v1 = get_suite("default@v1")
    assert (v1.version, v1.n_default) == (1, 20) and get_suite("default").version == 2
    # v1's episodes are exactly the published ones: same labels and seeds as before v2 existed.
    assert [e.seed for e in v1.episodes()] == [episode_seed("default", 1, i, 0) for i in range(20)]
    for key, s in SUITE_VERSIONS.items():
        if s.version != 2:
            continue
        need = 20 if "rendered" in s.name else 200 if "FreeCamera" in s.env_id else 50
        # Suites v2 draw their scenarios from the true geometry alone (the -v1 ids: no redraw under K-hat).
        assert s.env_id.endswith("-v1"), key
        assert s.n_default >= need, key
        assert s.n_default % len(s.scenarios) == 0, f"{key}: every scenario gets the same weight"
        eps = s.episodes()
        assert len({e.seed for e in eps}) == len(eps)


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_ctrl_c_prints_one_line_and_the_run_resumes(backend, tmp_path):
    import signal
    import time

    out = tmp_path / "o"
    cmd = [sys.executable, "-c", "from benchmarks.cli import bench_main; bench_main()", "--suite", "roll",
           "--controllers", "planned-ibvs,ibvs", "--backend", backend, "--workers", "2", "--quiet", "--no-figures",
           "--out", str(out)]
    # A shell's background job (nohup, `cmd &`) starts with SIGINT ignored, and children inherit that;
    # the run under test must see Ctrl-C as a terminal would deliver it.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    csv_path = out / "episodes.csv"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if csv_path.exists() and len(csv_path.read_text().splitlines()) > 1:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "run the same command again to resume" in lines[0], err
    # What was saved is a valid file of complete rows.
    from benchmarks.run.results_file import load_rows

    rows, notes = load_rows(str(csv_path), get_suite("roll").episodes(), CONTROLLERS)
    assert rows and not notes and len(rows) < 400


def test_vs_train_checks_env_kwargs_before_starting_workers(tmp_path):
    p = subprocess.run([sys.executable, "-c", "from benchmarks.train import main; main()", "--env-kwargs",
                        '{"bogus": 1}', "--n-envs", "2", "--steps", "10", "--out", str(tmp_path / "t")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--env-kwargs" in lines[0] and "bogus" in lines[0], p.stderr
    assert not (tmp_path / "t").exists()


def _hand_rows(name, results):
    """Rows of one controller from [(termination, final error, max tracking error)] per episode."""
    rows = []
    for i, (term, fe, tr) in enumerate(results):
        r = {k: "1.0" for k in COLUMNS}
        r.update(controller=name, episode=str(i), label=f"ep {i}", termination=term,
                 success="true" if term == "success" else "false", final_error_px=str(fe),
                 max_tracking_error_px=str(tr), error="", plan_ok="")
        rows.append(r)
    return rows


def test_paired_comparison_from_rows_pairs_by_episode_and_skips_unmeasured_errors():
    from benchmarks.report.summary import compare_agents

    # A succeeds on 10 episodes where B failed (B errored on 4 of them); both succeed on 10 more.
    a = _hand_rows("A", [("success", 0.2, 0.5)] * 20)
    b = _hand_rows("B", [("feature_lost", 250.0, 90.0)] * 6 + [("controller_error", 0.0, 0.0)] * 4
                   + [("success", 0.3, 0.6)] * 10)
    c = compare_agents(a + b[::-1], "A", "B")  # row order does not matter: pairs are by episode
    assert c["episodes"] == 20 and (c["successes_a"], c["successes_b"]) == (20, 10)
    assert (c["success"]["b"], c["success"]["c"]) == (10, 0) and c["verdict"] == "A better"
    # The 4 controller_error rows carry no measured error: 16 pairs, not 20, in the error tests.
    assert c["final_error_px"]["n"] == 16 and c["final_error_px"]["verdict"] == "A better"
    assert compare_agents(a + b, "B", "A")["verdict"] == "B better"
    with pytest.raises(ValueError, match="share no episode"):
        compare_agents(a, "A", "B")


def test_summary_md_gives_feasibility_split_and_verdicts_against_planned_ibvs():
    from benchmarks.report.summary import summary_markdown

    ref = _hand_rows("planned-ibvs", [("success", 0.2, 0.5)] * 8)
    other = _hand_rows("ibvs", [("success", 0.9, 80.0)] * 2 + [("time_limit", 40.0, 150.0)] * 6)
    for r in ref + other:
        i = int(r["episode"])
        r.update(plan_ok="true" if i < 6 else "false", plan_in_image="true", plan_max_v_ratio="0.5",
                 plan_max_w_ratio="1.5" if i == 0 else "0.5", plan_joints_ok="")
    rows = ref + other
    s = summarise(rows)
    # Episode 0 asks 1.5 x w_max: infeasible; episodes 6, 7 failed to plan: infeasible.
    assert s["planned-ibvs"]["by_plan"]["feasible"]["episodes"] == 5
    assert s["ibvs"]["by_plan"]["infeasible"]["successes"] == 1
    md = summary_markdown(s, rows, "x@v2", "env", 0)
    assert "| `ibvs` | 4/5 " not in md and "| `ibvs` | 1/5 20% [" in md
    assert "| `ibvs` | 8 | 2 / 8 | 0 / 6, 0.031 |" in md and "**planned-ibvs better** (success)" in md


def test_representative_episodes_are_the_median_and_the_worst():
    from benchmarks.report.summary import representative_episodes

    rows = _hand_rows("a", [("success", e, 1.0) for e in (0.3, 0.1, 9.0, 0.2, 0.4)]) + \
        _hand_rows("b", [("controller_error", "nan", "nan")] * 2)
    assert representative_episodes(rows) == {"a": [0, 2], "b": [0]}


def test_controller_colours_are_fixed_by_name():
    from benchmarks.report.summary import controller_colour

    assert controller_colour("planned-ibvs") == controller_colour("planned-ibvs") != controller_colour("ibvs")
    assert controller_colour("my-policy") == controller_colour("my-policy")


def test_vs_bench_compare_reads_finished_runs(tmp_path):
    from benchmarks.report.summary import compare_agents

    out = tmp_path / "r"
    p = _cli("--suite", "roll@v1", "--episodes", "3", "--controllers", "planned-ibvs,ibvs", "--backend", "serial",
             "--quiet", "--no-figures", "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert "Paired comparisons against `planned-ibvs`" in (out / "summary.md").read_text()
    q = subprocess.run([sys.executable, "-c", "from benchmarks.cli import bench_main; bench_main()", "compare",
                        "ibvs", "planned-ibvs", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert q.returncode == 0, q.stderr
    c = compare_agents(read_rows(out / "episodes.csv"), "ibvs", "planned-ibvs")
    row = next(ln for ln in q.stdout.splitlines() if ln.startswith("| `roll@v1`"))
    assert f"| 3 | {c['successes_a']} / {c['successes_b']} | {c['success']['b']} / {c['success']['c']}," in row
    bad = subprocess.run([sys.executable, "-c", "from benchmarks.cli import bench_main; bench_main()", "compare",
                          "ibvs", "pbvs", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "'pbvs' is not in the run" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.parametrize("key", ["arm@v3", "omni@v3", "arm-joints@v3"])
def test_suites_v3_run_on_the_v2_ids_and_every_scenario_resets_on_the_vector_backend(key):
    import gymnasium as gym

    import vs_env
    from benchmarks.run.suites import pinned_version

    s = get_suite(key)
    assert s is get_suite(key.split("@")[0]) and s.version == 3
    assert s.env_id.endswith("-v2") and s.env_id in vs_env.VECTOR_ENV_IDS, key
    # The v3 suites are v2's scenarios at 200 episodes (every scenario the same weight).
    v2 = get_suite(("omni" if key.startswith("omni") else "arm") + "@v2")
    assert s.scenarios == v2.scenarios and s.n_default == 200 and s.n_default % len(s.scenarios) == 0
    # One episode of every scenario, reset as the vector backend resets them. Oracles: the true poses of the
    # reset (ground truth) are displaced by the scenario's rotation (scipy's angle of cdMo cMo^-1), and each
    # sub-env equals the single env reset with its own seed.
    from scipy.spatial.transform import Rotation
    eps = s.episodes(len(s.scenarios))
    with pinned_version():
        venv = gym.make_vec(s.env_id, num_envs=len(eps), vectorization_mode="vector_entry_point",
                            autoreset_mode="disabled", **s.env_kwargs)
        single = gym.make(s.env_id, **s.env_kwargs)
    obs, info = venv.reset(seed=[e.seed for e in eps], options={"episodes": [dict(e.options) for e in eps]})
    assert venv.unwrapped.config.joint_limits == s.env_kwargs.get("joint_limits", False)
    for j, e in enumerate(eps):
        o1, i1 = single.reset(seed=e.seed, options=dict(e.options))
        assert np.array_equal(obs["features"][j], o1["features"]), (key, e.label)
        gt = info["ground_truth"]
        cdMc = gt["cdMo"][j] @ np.linalg.inv(gt["cMo"][j])
        assert np.degrees(Rotation.from_matrix(cdMc[:3, :3]).magnitude()) == pytest.approx(
            e.options["rotation_deg"], rel=1e-9), (key, e.label)
        assert np.allclose(gt["q"][j], i1["ground_truth"]["q"], rtol=0, atol=1e-9)
        assert info["plan_feasibility"][j]["joints_ok"] == i1["plan_feasibility"]["joints_ok"] is not None
    venv.close()
    single.close()


def test_arm_joints_runs_the_very_episodes_of_arm_v3():
    arm, joints = get_suite("arm@v3"), get_suite("arm-joints@v3")
    a, b = arm.episodes(), joints.episodes()
    assert [(e.seed, e.label, e.options) for e in a] == [(e.seed, e.label, e.options) for e in b]
    assert joints.env_kwargs == {**arm.env_kwargs, "joint_limits": True}
    # Every other suite draws its seeds with its own name: no two suites share an episode by accident.
    assert get_suite("omni@v3").episodes(5)[0].seed != a[0].seed


def test_run_json_records_a_shipped_policy_relative_to_the_checkout():
    """A committed run (docs/results/default/) resumes from any clone: run.json names a shipped policy by its
    path inside the checkout, which is the very file the agent loads."""
    import os

    from benchmarks.run import agents

    spec = resolve_controllers(["ppo"])[0]
    d = spec.describe()
    assert not os.path.isabs(d["path"]) and d["path"] == "controllers/policies/ppo.zip"
    assert os.path.samefile(os.path.join(agents._ROOT, d["path"]), spec.path)
    # A file outside the checkout keeps its path as given.
    assert agents._portable("/elsewhere/policy.zip") == "/elsewhere/policy.zip"
