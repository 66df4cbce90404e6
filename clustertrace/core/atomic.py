"""Writing a file so that nothing already there is lost or half-overwritten.

`atomic_path` gives a temporary name in the target's folder (hidden: a
leading dot, so that readers of the folder pass over it); the caller writes
there, and on success the file is renamed over the target in one step
(``os.replace``, atomic on POSIX within a file system).  On any error,
including KeyboardInterrupt, the temporary file is removed and the target is
untouched.  The file gets the permissions of a plain ``open(path, "w")``:
0666 minus the user's umask (``tempfile.mkstemp`` alone would leave 0600,
unreadable to others on a shared machine).

`atomic_hdf5` does the same for an HDF5 file written with h5py, through a
file object that never lets HDF5 see a failed write (`GuardedFile`): HDF5
2.0 crashes the process (a segmentation fault in ``H5Fclose`` or at exit)
after a write fails, e.g. on a full disk.  The first failure is kept and
raised once h5py has closed the file, and the temporary file is removed.
"""
from __future__ import annotations

import contextlib
import os
import tempfile

__all__ = ["atomic_path", "atomic_hdf5", "GuardedFile", "umask_mode"]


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


class GuardedFile:
    """A file object for h5py's ``fileobj`` driver whose writes never fail.

    Reads and writes go to ``path`` with ``os.pread``/``os.pwrite`` at the
    position h5py seeks to.  After the first failed write (``ENOSPC``,
    ``EFBIG``, ``EDQUOT``, ``EIO``), writes are dropped but reported as done,
    so that HDF5 carries on to a clean close; `error` holds that first
    failure, and the file is to be discarded.

    Parameters
    ----------
    path : str
        An existing file, opened read-write and truncated.
    """

    def __init__(self, path):
        self.path = path
        self.fd = os.open(path, os.O_RDWR | os.O_TRUNC)
        self.pos = 0
        self.error: OSError | None = None

    def _fail(self, exc):
        if self.error is None:
            self.error = exc

    def seek(self, offset, whence=0):
        if whence == 0:
            self.pos = offset
        elif whence == 1:
            self.pos += offset
        else:
            self.pos = os.fstat(self.fd).st_size + offset
        return self.pos

    def tell(self):
        return self.pos

    def readinto(self, buf):
        view = memoryview(buf).cast("B")
        data = os.pread(self.fd, len(view), self.pos)
        view[:len(data)] = data
        self.pos += len(data)
        return len(data)

    def read(self, n=-1):
        if n is None or n < 0:
            n = max(os.fstat(self.fd).st_size - self.pos, 0)
        data = os.pread(self.fd, n, self.pos)
        self.pos += len(data)
        return data

    def write(self, buf):
        view = memoryview(buf).cast("B")
        done = 0
        while self.error is None and done < len(view):
            try:
                done += os.pwrite(self.fd, view[done:], self.pos + done)
            except OSError as exc:
                self._fail(exc)
        self.pos += len(view)
        return len(view)

    def truncate(self, size=None):
        size = self.pos if size is None else size
        if self.error is None:
            try:
                os.ftruncate(self.fd, size)
            except OSError as exc:
                self._fail(exc)
        return size

    def flush(self):
        pass

    def close(self):
        """Close the descriptor (a failure of ``close`` itself is kept too)."""
        if self.fd is not None:
            try:
                os.close(self.fd)
            except OSError as exc:
                self._fail(exc)
            self.fd = None


@contextlib.contextmanager
def atomic_hdf5(path, suffix=".tmp", **kwargs):
    """Write an HDF5 file atomically: yield an open, writable ``h5py.File``.

    Parameters
    ----------
    path : str or os.PathLike
        The file to create or replace (as `atomic_path`).
    suffix : str
        Ending of the temporary (hidden) name.
    **kwargs
        Passed to ``h5py.File`` (e.g. ``libver``).

    Yields
    ------
    h5py.File
        Closed when the block ends; the file is renamed to ``path`` only if
        every write succeeded.

    Raises
    ------
    OSError
        The first failed write (disk full, file too large, quota), naming
        ``path``; the temporary file is removed and ``path`` is untouched.
    """
    import h5py
    path = os.fspath(path)
    with atomic_path(path, suffix=suffix) as tmp:
        guard = GuardedFile(tmp)
        try:
            try:
                with h5py.File(guard, "w", **kwargs) as f:
                    yield f
            finally:
                guard.close()
        except Exception as exc:
            if guard.error is None:
                raise
            raise _write_error(path, guard.error) from exc
        if guard.error is not None:
            raise _write_error(path, guard.error) from guard.error


def _write_error(path, exc):
    return OSError(exc.errno, exc.strerror or str(exc), path)
