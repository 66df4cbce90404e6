"""Test helpers: faults injected into a pipeline run (tests/test_faults.py).

`KillOnce` wraps a task function so that its first call, in whichever
process runs it (a dask worker), kills that process at once (``os._exit``:
no cleanup, no exception, as a killed worker); later calls run the function.
A marker file makes "first" hold across processes.  Picklable (by
reference: dask's spawned workers get this process's ``sys.path``).
"""
from __future__ import annotations

import os


class KillOnce:
    """``func``, except that the first call kills the calling process.

    Parameters
    ----------
    func : callable
        The real task (picklable).
    marker : str
        A file that does not exist yet; the killed process creates it and
        writes its pid.
    """

    def __init__(self, func, marker):
        self.func, self.marker = func, os.fspath(marker)

    def __call__(self, *args, **kwargs):
        try:
            fd = os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return self.func(*args, **kwargs)
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        os._exit(17)


def tree(root):
    """{relative path: bytes} of every file under ``root`` (for comparing
    two runs' outputs byte for byte)."""
    out = {}
    for folder, _, files in os.walk(root):
        for name in files:
            p = os.path.join(folder, name)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = fh.read()
    return out
