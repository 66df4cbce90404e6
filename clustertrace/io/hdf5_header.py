"""What the HDF5 readers share: the error frame that turns h5py's exceptions
on a damaged file into `SnapshotError` (`hdf5_errors`, `guarded`,
`guarded_loader`), and cheap reads of a few attributes, for indexing long
series.

`open_series` reads, of each file, only what orders the series and counts its
particles (a `~clustertrace.core.snapshot.SeriesEntry`): a handful of attributes.
Through h5py's high-level API one attribute read costs about 100-150 us
(``obj.attrs[name]`` turns the HDF5 type into a numpy dtype and back on each
read) and a file open about 250 us, against about 50 us and 110 us through
the low-level calls used here (h5py 3.16, HDF5 2.0; measured in
benchmarks/bench_open_series.py).  On 1,000 small files that is the
difference between a few seconds and under one.

Only simple cases are handled: numeric scalars and arrays, and scalar
strings (fixed- or variable-length; a variable-length one only after its
global heap has been checked, `clustertrace.io.hdf5_vlen`).  Anything else (a missing attribute where one is
required, another type, an empty dataspace, a link that is not a group)
raises `Unsupported`, and the caller falls back to the ordinary reader, which
gives the value or the error message it always gave.  A value returned here is
the one the high-level API would give, converted the way the readers convert
it (``float(...)``, ``int(...)``).
"""
from __future__ import annotations

import functools
import os
from contextlib import contextmanager

import numpy as np
import h5py
from h5py import h5a, h5f, h5g, h5s, h5t

from ..core.errors import SnapshotError

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"


# -------------------------------------------------------------------------
# the error frame of every HDF5 reader
# -------------------------------------------------------------------------
@contextmanager
def hdf5_errors(path, what="file"):
    """Turn the errors h5py raises on a corrupt or odd file into SnapshotError."""
    try:
        yield
    except SnapshotError:
        raise
    except (OSError, KeyError, RuntimeError, ValueError, TypeError, IndexError,
            AttributeError, OverflowError) as exc:
        raise SnapshotError(path, what, "a readable HDF5 file of this format; "
                            f"{type(exc).__name__}: {exc}") from exc


def guarded(fn):
    """Decorator: run ``fn(path, ...)`` under `hdf5_errors`."""
    @functools.wraps(fn)
    def wrapper(path, *args, **kwargs):
        with hdf5_errors(os.fspath(path)):
            return fn(path, *args, **kwargs)
    return wrapper


def guarded_loader(cls):
    """Class decorator: a loader whose ``__call__`` raises only SnapshotError."""
    call = cls.__call__

    def __call__(self, name):
        src = getattr(self, "path", None) or (getattr(self, "ctx", None) or
                                              getattr(self, "c", {})).get("path") \
            or (getattr(self, "c", {}).get("files") or ["<hdf5>"])[0]
        with hdf5_errors(src, f"column {name!r}"):
            return call(self, name)
    cls.__call__ = __call__
    return cls


# -------------------------------------------------------------------------
# cheap attribute reads
# -------------------------------------------------------------------------
class Unsupported(Exception):
    """The attribute or object is absent or not of a kind read here."""


def _b(name):
    return name.encode("utf-8", "surrogateescape")   # as h5py encodes names


def starts_like_hdf5(path) -> bool:
    """True when the file starts with the HDF5 signature (what the sniffers check)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        return os.read(fd, 8) == HDF5_MAGIC   # unbuffered: one 8-byte read
    except OSError:
        return False
    finally:
        os.close(fd)


def read_index(path, read):
    """``read(root group)`` of an HDF5 file, or None: the file is not HDF5,
    cannot be opened, or ``read`` raises.  Never raises; always closes the
    file.  The frame of every reader's ``index``."""
    if not starts_like_hdf5(path):
        return None
    try:
        fid = open_readonly(path)
    except Exception:
        return None
    try:
        return read(root(fid))
    except Exception:
        return None
    finally:
        fid.close()


def open_readonly(path):
    """A low-level read-only FileID (close it with ``.close()``); raises on failure."""
    return h5f.open(os.fsencode(path), h5f.ACC_RDONLY)


def root(fid):
    """The root group of an open file."""
    return h5g.open(fid, b"/")


def has_link(gid, name) -> bool:
    """``name in group`` (as ``h5py.Group.__contains__``)."""
    return _b(name) in gid


def group(gid, name):
    """Sub-group ``name``, or None when there is no such link; `Unsupported` when
    the link is something else than a group."""
    bname = _b(name)
    if bname not in gid:
        return None
    try:
        return h5g.open(gid, bname)
    except Exception as exc:
        raise Unsupported(name) from exc


def has_attr(oid, name) -> bool:
    """``name in obj.attrs``."""
    return h5a.exists(oid, _b(name))


_MISSING = object()


def number(oid, name, default=_MISSING):
    """A numeric attribute as a numpy array of its stored shape (``()`` for a
    scalar): float64 for floating-point types, int64 / uint64 for integers.

    ``default`` is returned when the attribute is absent; without one an
    absent attribute raises `Unsupported`, as does any non-numeric type.
    """
    bname = _b(name)
    if not h5a.exists(oid, bname):
        if default is _MISSING:
            raise Unsupported(name)
        return default
    a = h5a.open(oid, bname)
    space = a.get_space()
    if space.get_simple_extent_type() not in (h5s.SCALAR, h5s.SIMPLE):
        raise Unsupported(name)
    t = a.get_type()
    cls = t.get_class()
    if cls == h5t.FLOAT and t.get_size() <= 8:
        dtype = np.float64
    elif cls == h5t.INTEGER and t.get_size() <= 8:
        dtype = np.int64 if t.get_sign() != h5t.SGN_NONE else np.uint64
    else:
        raise Unsupported(name)
    # the buffer has the attribute's own shape: h5py's AttrID.read does not
    # check it, so this is what keeps the read within the buffer
    buf = np.empty(space.shape, dtype=dtype)
    a.read(buf)
    return buf


def scalar(oid, name, default=_MISSING):
    """Like `number` for an attribute that must be a scalar (0-d)."""
    v = number(oid, name, default)
    if v is default:
        return v
    if v.shape != ():
        raise Unsupported(name)
    return v[()]


_STR_MTYPES = {}


class Damaged(Exception):
    """A variable-length string attribute whose global heap would make HDF5
    hang or read outside the file (`clustertrace.io.hdf5_vlen`)."""


def string(oid, name):
    """A scalar string attribute, fixed- or variable-length, decoded as h5py
    does (utf-8, surrogateescape; a fixed-length one without its padding);
    `Unsupported` for any other type or shape.

    A variable-length string is read only after `hdf5_vlen.check_vlen_attr`
    has checked its global heap (`Damaged` if HDF5 would hang on it).
    """
    bname = _b(name)
    if not h5a.exists(oid, bname):
        raise Unsupported(name)
    a = h5a.open(oid, bname)
    t = a.get_type()
    if t.get_class() != h5t.STRING:
        raise Unsupported(name)
    space = a.get_space()
    if space.get_simple_extent_type() != h5s.SCALAR:
        raise Unsupported(name)
    if not t.is_variable_str():
        buf = np.zeros((), dtype=f"S{t.get_size()}")
        a.read(buf, mtype=t)             # as stored: no character-set conversion
        v = bytes(buf[()])
        if t.get_strpad() == h5t.STR_SPACEPAD:
            v = v.rstrip(b" ")
        return v.decode("utf-8", "surrogateescape")
    from . import hdf5_vlen
    try:
        hdf5_vlen.check_vlen_attr(oid, name)
    except hdf5_vlen.Damaged as exc:
        raise Damaged(f"a readable variable-length string; {exc}") from None
    except hdf5_vlen.Unverifiable:
        pass   # not in the header (dense storage): HDF5 reads it unchecked
    cset = t.get_cset()
    if cset not in _STR_MTYPES:
        enc = "utf-8" if cset == h5t.CSET_UTF8 else "ascii"
        _STR_MTYPES[cset] = (h5py.string_dtype(enc),
                             h5t.py_create(h5py.string_dtype(enc)))
    dtype, mtype = _STR_MTYPES[cset]
    buf = np.empty((), dtype=dtype)
    a.read(buf, mtype=mtype)
    v = buf[()]
    return v.decode("utf-8", "surrogateescape") if isinstance(v, bytes) else str(v)
