"""Worker pools that lose nothing when a process dies: the process pool and Ray.

The runner hands over tasks (a controller and a chunk of episodes) and a ``consume`` callback
that appends a finished task's rows to episodes.csv at once (atomically). A task is idempotent
by (agent, episode): its rows exist only once consumed, so running a task again after a death
gives the same rows, never a duplicate. The policy:

* **a worker killed** (SIGKILL, OOM): the process pool is broken (``BrokenProcessPool``); the
  tasks not yet consumed run again in a new pool, at most ``MAX_POOL_RESTARTS`` times, then the
  run stops with a message saying how to resume. Ray retries a task whose worker died
  ``RAY_TASK_RETRIES`` times itself (its ``max_retries``), then the run stops the same way.
* **the main process terminated** (SIGTERM, Ctrl-C): the CLI turns the signal into an exception
  (:func:`terminate_on_sigterm`), the workers are killed at once, the rows of every finished
  task are already on disk, and the CLI prints how to resume.
* **the main process killed** (SIGKILL): nothing can run in it, so every worker asks the kernel
  to kill it when its parent dies (Linux ``PR_SET_PDEATHSIG``); Ray's own reaper stops the local
  cluster. The rows on disk are those of the tasks consumed before the kill.

Resuming (the same command again) runs exactly the missing episodes.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import signal
import socket
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

__all__ = ["run_process_pool", "run_ray", "terminate_on_sigterm", "Terminated", "check_ray_address",
           "MAX_POOL_RESTARTS", "RAY_TASK_RETRIES"]

#: New pools after a worker death before the run gives up (the finished rows stay on disk).
MAX_POOL_RESTARTS = 3
#: Ray's retries of a task whose worker process died.
RAY_TASK_RETRIES = 3
_PR_SET_PDEATHSIG = 1


class Terminated(BaseException):
    """SIGTERM, raised in the main thread (a BaseException: nothing on the way swallows it)."""


_deferred = {"on": False, "pending": False}


def terminate_on_sigterm() -> None:
    """Turn SIGTERM into :class:`Terminated` in the main thread, so that clean-up runs.

    Inside Ray's C++ wait an exception raised by a signal handler comes out as a SystemError,
    so while :func:`run_ray` waits the signal is only noted, and raised between waits.
    """
    def handler(signum, frame):
        if _deferred["on"]:
            _deferred["pending"] = True
            return
        raise Terminated()

    signal.signal(signal.SIGTERM, handler)


def _worker_init() -> None:
    # Ctrl-C and SIGTERM are the parent's to handle: workers printing their own tracebacks would
    # bury the one line that says how to resume. And a worker must not outlive a killed parent.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no prctl: the worker may then outlive a SIGKILLed parent
            pass


def _kill_workers() -> None:
    for p in mp.active_children():
        p.kill()
    for p in mp.active_children():
        p.join(timeout=5)


def run_process_pool(work, tasks: list, n_workers: int, consume) -> None:
    """Run ``work(task)`` for every task in spawn worker processes; ``consume`` each result in the main process.

    A pool broken by a worker's death is replaced and the unconsumed tasks resubmitted
    (see the module docstring). ``consume`` runs in completion order; the runner sorts rows.
    """
    todo = list(range(len(tasks)))
    restarts = 0
    while todo:
        # spawn: a fresh interpreter per worker, no PyBullet client or torch thread pool inherited.
        pool = ProcessPoolExecutor(min(n_workers, len(todo)), mp_context=mp.get_context("spawn"),
                                   initializer=_worker_init)
        futures = {pool.submit(work, tasks[i]): i for i in todo}
        try:
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in finished:
                    if f.exception() is None:
                        consume(f.result())
                        todo.remove(futures[f])
                    elif not isinstance(f.exception(), BrokenProcessPool):
                        raise f.exception()
            pool.shutdown(wait=True)
        except BrokenProcessPool:
            pass
        except BaseException:
            _kill_workers()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        if todo:
            _kill_workers()
            pool.shutdown(wait=False, cancel_futures=True)
            restarts += 1
            if restarts > MAX_POOL_RESTARTS:
                raise RuntimeError(f"a worker process died {restarts} times ({len(todo)} tasks unfinished); the "
                                   "finished episodes are saved: run the same command again to resume")


def check_ray_address(address: str | None, timeout_s: float = 5.0) -> None:
    """Refuse an unreachable Ray address at once (``ray.init`` would retry for minutes): ``ConnectionError``."""
    if address is None or address == "auto" or ":" not in address.removeprefix("ray://"):
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except (OSError, ValueError) as exc:
        raise ConnectionError(f"cannot reach the Ray cluster at {address!r} ({exc}); start it with `ray start --head` "
                              "or leave --address out to run a local cluster") from None


def run_ray(run_task, tasks: list, n_workers: int, address: str | None, consume) -> None:
    """Run the tasks as Ray tasks (retried on worker death), consuming each result as it arrives."""
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs the optional extra: pip install -e '.[ray]'") from None
    check_ray_address(address)
    started = False
    if not ray.is_initialized():
        # Ray's core installs a C-level SIGTERM handler that aborts the driver; the run's own
        # handler (terminate_on_sigterm: kill workers, say how to resume) is put back afterwards.
        previous = signal.getsignal(signal.SIGTERM)
        try:
            ray.init(address=address, num_cpus=None if address else n_workers, include_dashboard=False,
                     log_to_driver=False)
        except ConnectionError as exc:
            raise ConnectionError(f"cannot connect to the Ray cluster at {address!r}: {exc}") from None
        finally:
            if callable(previous):
                signal.signal(signal.SIGTERM, previous)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES, retry_exceptions=False)(run_task)
        pending = [remote.remote(*t) for t in tasks]
        while pending:
            _deferred["on"] = True
            try:
                ready, pending = ray.wait(pending, num_returns=1, timeout=0.2)
            finally:
                _deferred["on"] = False
            if _deferred["pending"]:
                _deferred["pending"] = False
                raise Terminated()
            if not ready:
                continue
            try:
                consume(ray.get(ready[0]))
            except ray.exceptions.WorkerCrashedError:
                raise RuntimeError(f"a Ray worker died {RAY_TASK_RETRIES + 1} times on one task; the finished episodes "
                                   "are saved: run the same command again to resume") from None
    finally:
        if started:
            ray.shutdown()
