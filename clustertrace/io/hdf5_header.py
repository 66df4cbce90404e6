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
global heap has been checked, `clustertrace.io.hdf5_vlen`).  Anything else
(a missing attribute where one is required, another type, an empty
dataspace, a link that is not a group) raises `Unsupported`, and the caller
falls back to the ordinary reader, which
gives the value or the error message it always gave.  A value returned here is
the one the high-level API would give, converted the way the readers convert
it (``float(...)``, ``int(...)``).
"""
from __future__ import annotations

import functools
import itertools
import os
from contextlib import contextmanager

import numpy as np
import h5py
from h5py import h5a, h5d, h5f, h5g, h5o, h5s, h5t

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


def check_members(path, grp):
    """Raise `SnapshotError` for a member of ``grp`` that is linked but cannot
    be opened (a damaged object header).

    h5py's ``name in group`` and ``group.get(name)`` answer False and None
    for such a member, so a reader asking for a column or a particle group
    would pass it over as absent: a silently dropped column.  A member that
    opens as a named datatype (a flipped bit in the object header's type)
    is refused too: readers take only groups and datasets.

    Parameters
    ----------
    path : str
        The file (for the message).
    grp : h5py.Group
        The group whose links are checked (each object opened once).
    """
    for k in grp:
        where = f"{grp.name.rstrip('/')}/{k}"
        try:
            oid = h5o.open(grp.id, k.encode("utf-8", "surrogateescape"))
        except (KeyError, RuntimeError, OSError, ValueError) as exc:
            raise SnapshotError(path, where, "a readable group or dataset; the object is "
                                f"linked but cannot be opened ({exc})") from exc
        if isinstance(oid, h5t.TypeID):
            raise SnapshotError(path, where, "a group or dataset; found a named datatype "
                                "(no snapshot writer stores one: a damaged object header?)")


def check_storage(path, f):
    """Raise `SnapshotError` for a dataset of ``f`` whose stored data HDF5
    would not read in full.

    A flipped bit in a chunk index or a data address is not an error to
    HDF5: a chunk it cannot find reads as the fill value (zeros), a moved
    address reads other bytes.  No snapshot writer leaves a chunk of a
    non-empty dataset unwritten or stores two datasets in the same bytes, so
    each non-empty dataset must have all its chunks (chunked) or an address
    (contiguous), and the contiguous ones must lie inside the file without
    overlapping one another.

    Parameters
    ----------
    path : str
        The file (for the message and its size).
    f : h5py.File
        The open file; every dataset is visited once (no data are read).
    """
    size = os.path.getsize(path)
    spans, names = [], []
    # the low-level visit and opens: a tenth of the cost of h5py's visititems
    h5o.visit(f.id, names.append)           # append returns None: go on
    for bname in names:
        name = bname.decode("utf-8", "surrogateescape")
        oid = h5o.open(f.id, bname)
        if not isinstance(oid, h5d.DatasetID) or not oid.shape or 0 in oid.shape:
            continue
        dcpl = oid.get_create_plist()
        layout = dcpl.get_layout()
        if layout == h5d.CHUNKED:
            want = int(np.prod([-(-n // c) for n, c in zip(oid.shape, dcpl.get_chunk())]))
            have = oid.get_num_chunks()
            if have != want:
                raise SnapshotError(path, f"/{name}", f"{want} stored chunks (the whole "
                                    f"dataset); the chunk index finds {have} (a damaged "
                                    "index: the rest would read as zeros)")
        elif layout == h5d.CONTIGUOUS:
            try:
                off, nbytes = oid.get_offset(), oid.get_storage_size()
            except (RuntimeError, OSError, ValueError) as exc:
                raise SnapshotError(path, f"/{name}", "a dataset whose data address can be "
                                    f"read; {exc}") from exc
            if off is None or off + nbytes > size:
                raise SnapshotError(path, f"/{name}", f"its {nbytes} bytes of data inside "
                                    f"the file ({size} bytes); the data address is "
                                    f"{off} (a damaged address?)")
            spans.append((off, off + nbytes, name))

    spans.sort()
    for (a0, a1, na), (b0, b1, nb) in zip(spans, spans[1:]):
        if b0 < a1:
            raise SnapshotError(path, f"/{nb}", f"data of its own; its bytes {b0}-{b1} "
                                f"overlap those of /{na} ({a0}-{a1}: a damaged address?)")


def read_all(path, ds):
    """All of dataset ``ds``, checked against chunks HDF5 cannot find.

    A flipped bit in a chunk's key in a version-1 B-tree (no checksum)
    leaves the chunk counted by the index (`check_storage` passes) but not
    found by the read, which then returns the fill value for its elements
    without an error.  So a chunk that reads as nothing but the fill value
    is looked up once more (``read_direct_chunk``, the read path's lookup):
    if it is indexed but not found, the file is damaged.  Real data rarely
    fill a whole chunk with the fill value, and for chunks of whole rows a
    chunk whose first row differs from it is passed at once, so the check
    costs about one comparison per chunk (measured on a (1e6, 3) float64
    dataset in 1,000 chunks, and gzip-compressed in 384: within the
    run-to-run spread of about 10 % of the plain read).

    Parameters
    ----------
    path : str
        The file (for the message).
    ds : h5py.Dataset

    Returns
    -------
    numpy.ndarray
        ``ds[...]``.
    """
    arr = ds[...]
    if ds.chunks is None or not arr.size:
        return arr
    fill = ds.fillvalue
    chunks = ds.chunks
    if tuple(chunks[1:]) == tuple(ds.shape[1:]):
        # chunks of whole rows (the usual layout): a chunk whose first row
        # holds a value other than the fill value is fine; only the others
        # are looked at whole
        starts = np.arange(0, len(arr), chunks[0])
        first = (arr[starts] != fill).reshape(len(starts), -1).any(axis=1)
        suspects = [(int(a),) + (0,) * (arr.ndim - 1) for a in starts[~first]
                    if not np.any(arr[a:a + chunks[0]] != fill)]
    else:
        suspects = []
        for start in itertools.product(*[range(0, n, c) for n, c in zip(ds.shape, chunks)]):
            sl = tuple(slice(a, a + c) for a, c in zip(start, chunks))
            if not np.any(arr[sl] != fill):
                suspects.append(start)
    for start in suspects:
        try:
            ds.id.read_direct_chunk(start)
        except (RuntimeError, OSError, ValueError, KeyError) as exc:
            raise SnapshotError(path, ds.name, f"the stored chunk at {start}; the chunk "
                                "index lists it but HDF5 cannot find it, so it would read "
                                f"as the fill value {fill!r} (a damaged B-tree key?): "
                                f"{exc}") from exc
    return arr


# -------------------------------------------------------------------------
# datatypes of the columns
# -------------------------------------------------------------------------
#: (sign position, exponent position, exponent size, mantissa position,
#: mantissa size, exponent bias) of the IEEE binary16/32/64 types, by size
_IEEE = {2: (15, 10, 5, 0, 10, 15), 4: (31, 23, 8, 0, 23, 127),
         8: (63, 52, 11, 0, 52, 1023)}


def nonstandard_type(tid):
    """Why a numeric datatype is not a plain IEEE float or integer, or None.

    HDF5 converts any float layout a datatype message describes, so a
    flipped bit in one (the exponent's position, the mantissa's size) gives
    other numbers without an error; no code writes such types.  Strings,
    compounds and other classes: None.

    Parameters
    ----------
    tid : h5py TypeID
        E.g. ``dataset.id.get_type()``.
    """
    cls = tid.get_class()
    size = tid.get_size()
    if cls == h5t.FLOAT:
        if size not in _IEEE:
            return f"an IEEE float of 2, 4 or 8 bytes; found a {size}-byte float"
        layout = tuple(tid.get_fields()) + (tid.get_ebias(),)
        if (layout != _IEEE[size] or tid.get_precision() != 8 * size
                or tid.get_offset() != 0 or tid.get_norm() != h5t.NORM_IMPLIED):
            return (f"an IEEE {8 * size}-bit float; the datatype describes another bit "
                    f"layout (sign, exponent, mantissa, bias {layout}: a damaged "
                    "datatype message?)")
    elif cls == h5t.INTEGER:
        if size not in (1, 2, 4, 8) or tid.get_precision() != 8 * size \
                or tid.get_offset() != 0:
            return (f"a plain integer type; found {size} bytes with "
                    f"{tid.get_precision()} bits at offset {tid.get_offset()} (a damaged "
                    "datatype message?)")
    return None


def dataset_types(grp):
    """``[(name, TypeID)]`` of the datasets of ``grp``, for `check_types`."""
    out = []
    for k in grp:
        oid = h5o.open(grp.id, k.encode("utf-8", "surrogateescape"))
        if isinstance(oid, h5d.DatasetID):
            out.append((k, oid.get_type()))
    return out


def check_types(path, where, items):
    """Raise `SnapshotError` unless every ``(name, TypeID)`` of ``items`` (the
    datasets of one group) is a plain numeric type (`nonstandard_type`), all
    of one byte order (a flipped byte-order bit turns one column into other
    numbers, silently)."""
    orders = {}
    for name, tid in items:
        why = nonstandard_type(tid)
        if why is not None:
            raise SnapshotError(path, f"{where}/{name}", why)
        if tid.get_class() in (h5t.FLOAT, h5t.INTEGER) and tid.get_size() > 1:
            orders.setdefault(tid.get_order(), []).append(name)
    if len(orders) > 1:
        odd = min(orders.values(), key=len)
        raise SnapshotError(path, f"{where}/{odd[0]}", "the byte order of the other "
                            "columns of the group; it has the other one (a damaged "
                            "datatype message?)")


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
