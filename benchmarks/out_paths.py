"""Output paths checked before any work: a run that cannot write its results fails at once, not after hours.

:func:`writable_folder` creates the folder if needed and proves that a file can be written in it
(a probe file written and removed: permission bits say nothing to root, a read-only mount or
``/proc``); :func:`writable_file` does the same for a file's folder and refuses a path that is
a folder. Both raise ValueError naming the path and the operating system's reason.
"""

from __future__ import annotations

import os

__all__ = ["writable_folder", "writable_file"]

_PROBE = ".vs-bench-write-test"


def writable_folder(path: str, what: str = "output folder") -> str:
    """``path``, created if missing, after a probe file was written in it and removed."""
    try:
        os.makedirs(path, exist_ok=True)
        probe = os.path.join(path, _PROBE)
        with open(probe, "w") as f:
            f.write("")
        os.remove(probe)
    except OSError as exc:
        raise ValueError(f"cannot write to {what} {path!r}: {exc.strerror or exc}") from None
    return path


def writable_file(path: str, what: str = "output file") -> str:
    """``path`` if it can be written as a file: not a folder, in a writable folder, and writable if it exists."""
    if os.path.isdir(path):
        raise ValueError(f"{what} {path!r} is a folder: give a file name, e.g. {os.path.join(path, 'perf.json')!r}")
    writable_folder(os.path.dirname(os.path.abspath(path)), f"the folder of {what}")
    if os.path.exists(path):
        try:
            with open(path, "a"):
                pass
        except OSError as exc:
            raise ValueError(f"cannot write to {what} {path!r}: {exc.strerror or exc}") from None
    return path
