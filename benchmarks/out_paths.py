"""Output paths checked before any work: a run that cannot write its results fails at once, not after hours.

:func:`check_writable_folder` finds the deepest part of the path that exists, which must be a
folder, and proves that a file can be written there (a temporary probe file, removed at once:
permission bits say nothing to root, a read-only mount or ``/proc``). It creates nothing, so a
command refused later for another reason leaves no empty folder behind. :func:`check_writable_file`
does the same for a file's folder and refuses a path that is a folder. Both raise ValueError
naming the path and the reason.
"""

from __future__ import annotations

import os
import tempfile

__all__ = ["check_writable_folder", "check_writable_file"]


def check_writable_folder(path: str, what: str = "output folder") -> str:
    """``path`` if it is, or can be created as, a folder that takes files; creates nothing."""
    probe = os.path.abspath(path)
    while not os.path.lexists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        reason = "it is a file" if probe == os.path.abspath(path) else f"{probe!r} is a file, not a folder"
        raise ValueError(f"cannot write to {what} {path!r}: {reason}")
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as exc:
        raise ValueError(f"cannot write to {what} {path!r}: {exc.strerror or exc} (in {probe!r})") from None
    return path


def check_writable_file(path: str, what: str = "output file") -> str:
    """``path`` if it can be written as a file: not a folder, in a writable folder, and writable if it exists."""
    if os.path.isdir(path):
        raise ValueError(f"{what} {path!r} is a folder: give a file name, e.g. {os.path.join(path, 'perf.json')!r}")
    check_writable_folder(os.path.dirname(os.path.abspath(path)), f"the folder of {what}")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise ValueError(f"cannot write to {what} {path!r}: permission denied")
    return path
