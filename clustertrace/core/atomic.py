"""Writing a file so that nothing already there is lost or half-overwritten.

`atomic_path` gives a temporary name in the target's folder (hidden: a
leading dot, so that readers of the folder pass over it); the caller writes
there, and on success the file is renamed over the target in one step
(``os.replace``, atomic on POSIX within a file system).  On any error,
including KeyboardInterrupt, the temporary file is removed and the target is
untouched.  The file gets the permissions of a plain ``open(path, "w")``:
0666 minus the user's umask (``tempfile.mkstemp`` alone would leave 0600,
unreadable to others on a shared machine).
"""
from __future__ import annotations

import contextlib
import os
import tempfile

__all__ = ["atomic_path", "umask_mode"]


def umask_mode(mode=0o666):
    """``mode`` with the process's umask applied (what ``open`` would create)."""
    mask = os.umask(0)
    os.umask(mask)
    return mode & ~mask


@contextlib.contextmanager
def atomic_path(path, suffix=".tmp"):
    """Yield a temporary path next to ``path``; rename it to ``path`` on success.

    Parameters
    ----------
    path : str or os.PathLike
        The file to create or replace; its folder is created if missing.
    suffix : str
        Ending of the temporary name (some writers choose the format by it,
        e.g. ``".png"``).

    Yields
    ------
    str
        The temporary file (exists, empty) to write to.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=suffix,
                               dir=folder)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, umask_mode())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
