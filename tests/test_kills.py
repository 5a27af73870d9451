"""Killed runs lose nothing: SIGTERM and SIGKILL of vs-bench's main process, and SIGKILL of one worker,
mid-run, on the process and Ray backends; resuming gives exactly the rows of an uninterrupted run.

The agent is IBVS slowed by a sleep per step while a "brake" file exists (a plug-in file written
here), so that a run lasts long enough to be killed in the middle; the test releases the brake
once the kill is done, and the rest runs at full speed. Its rows are IBVS's rows, deterministic
whatever the speed. The oracle is an uninterrupted run of the same command, without the brake
(rows compared without ``wall_s``). The policy under
test is benchmarks/run/workers.py's: a dead worker's tasks run again (pool restart, or Ray's
retries), a terminated main process kills its workers and says how to resume, a killed one
takes its workers with it (PR_SET_PDEATHSIG).
"""

import csv
import os
import signal
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: 2 workers: the runner cuts the run into 4 tasks (2 episodes each), so a kill after the first rows is mid-run.
EPISODES = 8

SLOW_AGENT = '''
import os
import time
from controllers.ibvs import IBVS

BRAKE = os.environ.get("VS_TEST_BRAKE")


class SlowIBVS(IBVS):
    name = "slow-ibvs"

    def act(self, obs):
        global BRAKE
        if BRAKE:
            if os.path.exists(BRAKE):
                time.sleep(0.002)
            else:
                BRAKE = None  # released for good
        return super().act(obs)
'''


@pytest.fixture(scope="module")
def agent_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("agent") / "slow_agent.py"
    path.write_text(SLOW_AGENT)
    return f"{path}:SlowIBVS"


def _cmd(agent, out, backend):
    return [sys.executable, "-m", "benchmarks.cli", "--suite", "default", "--episodes", str(EPISODES),
            "--controllers", agent, "--backend", backend, "--workers", "2", "--no-figures", "--quiet", "--out", str(out)]


def _env(brake=None):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("VS_TEST_BRAKE", None)
    if brake is not None:
        env["VS_TEST_BRAKE"] = str(brake)  # the workers (spawned, or Ray's) inherit it
    return env


def _start(cmd, brake):
    """The run, slowed while the file ``brake`` exists (the test deletes it once it has killed what it kills)."""
    brake.touch()
    # The default SIGINT/SIGTERM dispositions (a backgrounded shell would pass SIGINT ignored).
    return subprocess.Popen(cmd, cwd=ROOT, env=_env(brake), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _rows(out):
    path = os.path.join(out, "episodes.csv")
    if not os.path.exists(path):
        return []
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def _wait_rows(proc, out, at_least, timeout=240):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if len(_rows(out)) >= at_least:
            return
        if proc.poll() is not None:
            pytest.fail(f"the run ended before it could be killed mid-run: {proc.communicate()}")
        time.sleep(0.05)
    pytest.fail("no rows appeared")


def _descendants(pid):
    out = subprocess.run(["ps", "-e", "-o", "pid=,ppid="], capture_output=True, text=True).stdout.split("\n")
    children = {}
    for line in out:
        if line.strip():
            p, pp = map(int, line.split())
            children.setdefault(pp, []).append(p)
    found, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            found.append(c)
            todo.append(c)
    return found


def _alive(pids):
    alive = []
    for p in pids:
        try:
            os.kill(p, 0)
        except ProcessLookupError:
            continue
        with open(f"/proc/{p}/stat") as f:
            if f.read().split(")")[-1].split()[0] != "Z":
                alive.append(p)
    return alive


def _gone(pids, timeout=30):
    t0 = time.monotonic()
    while _alive(pids) and time.monotonic() - t0 < timeout:
        time.sleep(0.1)
    return not _alive(pids)


@pytest.fixture(scope="module")
def reference(agent_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    done = subprocess.run(_cmd(agent_file, out, "process"), cwd=ROOT, env=_env(), capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    rows = _rows(out)
    assert len(rows) == EPISODES
    return rows


def _resume_equals(agent_file, out, backend, reference):
    before = _rows(out)
    assert 0 < len(before) < EPISODES, "the kill was not mid-run"
    done = subprocess.run(_cmd(agent_file, out, backend), cwd=ROOT, env=_env(), capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    after = _rows(out)
    assert after == reference  # none lost, none duplicated, the same numbers
    kept = {(r["controller"], r["episode"]) for r in before}
    assert all(r in after for r in before) and len(kept) == len(before)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_main_process_killed_mid_run_loses_nothing(sig, agent_file, reference, tmp_path):
    out, brake = tmp_path / "run", tmp_path / "brake"
    proc = _start(_cmd(agent_file, out, "process"), brake)
    _wait_rows(proc, out, 1)
    workers = _descendants(proc.pid)
    assert workers, "no worker processes"
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    if sig == signal.SIGTERM:
        assert proc.returncode == 143, stderr
        assert "run the same command again to resume" in stderr and "Traceback" not in stderr, stderr
    else:
        assert proc.returncode == -signal.SIGKILL
    assert _gone(workers), f"workers {_alive(workers)} outlived the main process"
    brake.unlink()
    _resume_equals(agent_file, out, "process", reference)


def test_a_killed_worker_is_replaced_and_the_run_completes(agent_file, reference, tmp_path):
    out, brake = tmp_path / "run", tmp_path / "brake"
    proc = _start(_cmd(agent_file, out, "process"), brake)
    _wait_rows(proc, out, 1)
    workers = [p for p in _descendants(proc.pid) if "spawn_main" in open(f"/proc/{p}/cmdline").read()]
    assert workers
    os.kill(workers[0], signal.SIGKILL)
    brake.unlink()  # the new pool and the surviving worker finish at full speed
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr
    assert _rows(out) == reference


@pytest.mark.parametrize("what", ["main-sigterm", "worker-sigkill"])
def test_ray_backend_survives_kills(what, agent_file, reference, tmp_path):
    pytest.importorskip("ray")
    out, brake = tmp_path / "run", tmp_path / "brake"
    proc = _start(_cmd(agent_file, out, "ray"), brake)
    _wait_rows(proc, out, 1)
    if what == "main-sigterm":
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 143, stderr
        assert "run the same command again to resume" in stderr, stderr
        brake.unlink()
        _resume_equals(agent_file, out, "ray", reference)
    else:
        ray_workers = [p for p in _descendants(proc.pid)
                       if "ray::" in open(f"/proc/{p}/cmdline").read() and "run_task" in open(f"/proc/{p}/cmdline").read()]
        assert ray_workers, "no Ray worker running a task"
        os.kill(ray_workers[0], signal.SIGKILL)
        brake.unlink()
        stdout, stderr = proc.communicate(timeout=600)
        assert proc.returncode == 0, stderr
        assert _rows(out) == reference


def test_unreachable_ray_address_is_a_connection_error_before_anything_is_written(tmp_path):
    out = tmp_path / "run"
    done = subprocess.run(_cmd("ibvs", out, "ray") + ["--address", "127.0.0.1:1"], cwd=ROOT, env=_env(),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "connection failed" in done.stderr and "output folder" not in done.stderr, done.stderr
    assert not os.path.exists(out / "episodes.csv") and not os.path.exists(out / "run.json")


def test_address_without_ray_is_refused(tmp_path):
    done = subprocess.run(_cmd("ibvs", tmp_path / "run", "process") + ["--address", "127.0.0.1:6379"], cwd=ROOT,
                          env=_env(), capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "--backend ray" in done.stderr, done.stderr
