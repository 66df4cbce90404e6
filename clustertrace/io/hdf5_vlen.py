"""Checking a variable-length string attribute's global heap before HDF5 reads it.

A variable-length string lives in a *global heap collection* (``GCOL``); the
attribute holds a heap ID (length, collection address, object index).  To
read it HDF5 parses the whole collection, and its parser (HDF5 2.0,
``H5HG__cache_heap_deserialize``) loops forever on an object header whose
index and size are both zero: sixteen zeroed bytes in a collection hang
every read of every string in it, through h5py's high- and low-level calls
alike, and no timeout or signal inside the process gets it out (issue 17).

Files we write now store strings as fixed-length (no global heap,
`clustertrace.io.ctformat`); files written before have variable-length
ones.  `check_vlen_attr` finds the attribute's heap ID in the file's own
bytes (superblock, object header, its continuation blocks) and walks the
collection as HDF5 will, refusing what would not end or would read outside
it.  Only then is the attribute read by HDF5.

Handled: superblocks v0-v3, object headers v1 and v2, compact attribute
storage (attribute messages in the header: every file written with the
default, earliest, format, and new-format files with up to 8 attributes).
An attribute that is not found there (dense storage in a fractal heap, a
shared attribute message) is reported as `Unverifiable`; the caller decides.
"""
from __future__ import annotations

import functools
import os

from h5py import h5f, h5o

__all__ = ["Damaged", "Unverifiable", "check_vlen_attr", "check_collection"]

SIGNATURE = b"\x89HDF\r\n\x1a\n"
_ATTR_MSG = 0x000C
_CONT_MSG = 0x0010
_ATTR_INFO_MSG = 0x0015


class Damaged(Exception):
    """The attribute's heap reference or its collection would make HDF5 hang
    or read outside the file; the message says what."""


class Unverifiable(Exception):
    """The attribute message was not found in the object header (dense or
    shared attribute storage): not checked."""


class _File:
    """Bounded reads of a file's bytes (every read checked against its size)."""

    def __init__(self, path):
        self.path = path
        self.fd = os.open(path, os.O_RDONLY)
        self.size = os.fstat(self.fd).st_size

    def read(self, off, n, what):
        if off < 0 or n < 0 or off + n > self.size:
            raise Damaged(f"{what} at byte {off} (+{n}) lies outside the file "
                          f"({self.size} bytes)")
        b = os.pread(self.fd, n, off)
        if len(b) != n:
            raise Damaged(f"{what} at byte {off}: short read")
        return b

    def close(self):
        os.close(self.fd)


def _uint(b):
    return int.from_bytes(b, "little")


def _superblock(fh):
    """(base address, size of offsets, size of lengths)."""
    for base in [0] + [512 << k for k in range(20)]:
        if base + 8 > fh.size:
            raise Damaged("no HDF5 signature")
        if fh.read(base, 8, "superblock signature") == SIGNATURE:
            break
    else:
        raise Damaged("no HDF5 signature")
    head = fh.read(base, 48, "superblock")
    version = head[8]
    if version in (0, 1):
        so, sl = head[13], head[14]
        at = 24 if version == 0 else 28
    elif version in (2, 3):
        so, sl = head[9], head[10]
        at = 12
    else:
        raise Damaged(f"superblock version {version}")
    if so not in (2, 4, 8) or sl not in (2, 4, 8):
        raise Damaged(f"superblock sizes of offsets/lengths {so}/{sl}")
    return base + _uint(fh.read(base + at, so, "base address")), so, sl


def _messages_v1(fh, addr, so, sl):
    """(type, flags, offset of the data, size) of every message of a v1 header."""
    h = fh.read(addr, 16, "object header")
    if h[0] != 1:
        raise Damaged(f"object header at byte {addr}: version {h[0]}")
    nmsg = _uint(h[2:4])
    blocks = [(addr + 16, _uint(h[8:12]))]
    seen = 0
    while blocks and seen < nmsg:
        start, length = blocks.pop(0)
        p, end = start, start + length
        if end > fh.size:
            raise Damaged(f"object header block at byte {start} (+{length}) "
                          "runs past the end of the file")
        while p + 8 <= end and seen < nmsg:
            mh = fh.read(p, 8, "header message")
            mtype, msize, mflags = _uint(mh[0:2]), _uint(mh[2:4]), mh[4]
            if p + 8 + msize > end:
                raise Damaged(f"header message at byte {p} (size {msize}) runs past "
                              "its header block")
            seen += 1
            if mtype == _CONT_MSG:
                c = fh.read(p + 8, so + sl, "continuation message")
                blocks.append((_uint(c[:so]), _uint(c[so:so + sl])))
            yield mtype, mflags, p + 8, msize
            p += 8 + msize


def _messages_v2(fh, addr, so, sl):
    """As `_messages_v1` for a v2 (``OHDR``) header."""
    h = fh.read(addr, 6, "object header")
    if h[:4] != b"OHDR" or h[4] != 2:
        raise Damaged(f"object header at byte {addr}: no OHDR v2 signature")
    flags = h[5]
    p = addr + 6 + (16 if flags & 0x20 else 0) + (4 if flags & 0x10 else 0)
    width = 1 << (flags & 3)
    size0 = _uint(fh.read(p, width, "object header chunk size"))
    p += width
    order = 2 if flags & 0x04 else 0
    blocks = [(p, size0)]
    visited = set()
    while blocks:
        start, length = blocks.pop(0)
        if start in visited:
            raise Damaged(f"object header continuation block at byte {start} "
                          "listed twice (a loop)")
        visited.add(start)
        end = start + length
        if end > fh.size:
            raise Damaged(f"object header block at byte {start} (+{length}) "
                          "runs past the end of the file")
        q = start
        while q + 4 + order <= end:
            mh = fh.read(q, 4 + order, "header message")
            mtype, msize, mflags = mh[0], _uint(mh[1:3]), mh[3]
            if q + 4 + order + msize > end:
                raise Damaged(f"header message at byte {q} (size {msize}) runs past "
                              "its header block")
            if mtype == _CONT_MSG:
                c = fh.read(q + 4 + order, so + sl, "continuation message")
                caddr, clen = _uint(c[:so]), _uint(c[so:so + sl])
                if fh.read(caddr, 4, "continuation block") != b"OCHK":
                    raise Damaged(f"continuation block at byte {caddr}: no OCHK "
                                  "signature")
                blocks.append((caddr + 4, clen - 8))   # signature and checksum
            yield mtype, mflags, q + 4 + order, msize
            q += 4 + order + msize


def _pad8(n):
    return (n + 7) // 8 * 8


def _heap_id(fh, name, addr, so, sl):
    """(length, collection address, index) stored in attribute ``name`` of
    the object whose header is at ``addr``."""
    first = fh.read(addr, 4, "object header")
    walk = _messages_v2 if first == b"OHDR" else _messages_v1
    want = name.encode("utf-8", "surrogateescape")
    dense = False
    for mtype, mflags, off, size in walk(fh, addr, so, sl):
        if mtype == _ATTR_INFO_MSG:
            dense = True
        if mtype != _ATTR_MSG or mflags & 0x02:   # 0x02: a shared message
            continue
        body = fh.read(off, size, "attribute message")
        version = body[0]
        if version == 1:
            nsize, tsize, ssize = (_uint(body[2:4]), _uint(body[4:6]),
                                   _uint(body[6:8]))
            p = 8
            nm = body[p:p + nsize]
            p += _pad8(nsize)
            dt = body[p:p + tsize]
            p += _pad8(tsize) + _pad8(ssize)
        elif version in (2, 3):
            nsize, tsize, ssize = (_uint(body[2:4]), _uint(body[4:6]),
                                   _uint(body[6:8]))
            p = 8 + (1 if version == 3 else 0)
            nm = body[p:p + nsize]
            p += nsize
            dt = body[p:p + tsize]
            p += tsize + ssize
        else:
            continue
        if nm.rstrip(b"\x00") != want:
            continue
        if not dt or dt[0] & 0x0F != 9:      # class 9: variable-length
            raise Damaged(f"attribute {name!r}: its message is not of a "
                          "variable-length type")
        ref = body[p:p + 4 + so + 4]
        if len(ref) != 4 + so + 4:
            raise Damaged(f"attribute {name!r}: the heap ID runs past its message")
        return _uint(ref[:4]), _uint(ref[4:4 + so]), _uint(ref[4 + so:])
    raise Unverifiable(f"attribute {name!r} not among the header's attribute "
                       "messages" + (" (dense attribute storage)" if dense else ""))


def check_collection(fh, caddr, sl):
    """Walk the global heap collection at ``caddr`` as HDF5 does; return
    {index: (offset of the data, size)}.  `Damaged` where HDF5 would loop or
    read outside the collection."""
    head = fh.read(caddr, 8 + sl, "global heap collection")
    if head[:4] != b"GCOL":
        raise Damaged(f"global heap collection at byte {caddr}: no GCOL signature")
    if head[4] != 1:
        raise Damaged(f"global heap collection at byte {caddr}: version {head[4]}")
    csize = _uint(head[8:8 + sl])
    hdr = 8 + sl
    if csize < hdr:
        raise Damaged(f"global heap collection at byte {caddr}: size {csize}")
    body = fh.read(caddr, csize, "global heap collection")
    ohdr = 8 + sl                       # index 2, refcount 2, reserved 4, size
    objects = {}
    p = hdr
    while p < csize:
        if p + ohdr > csize:            # a tail too short for a header: free space
            break
        idx, size = _uint(body[p:p + 2]), _uint(body[p + 8:p + 8 + sl])
        need = ohdr + _pad8(size) if idx > 0 else size
        if need <= 0:
            raise Damaged(f"global heap collection at byte {caddr}: object header "
                          f"at byte {caddr + p} has index 0 and size 0 (HDF5 would "
                          "loop on it forever)")
        if p + need > csize:
            raise Damaged(f"global heap collection at byte {caddr}: object {idx} at "
                          f"byte {caddr + p} (size {size}) runs past the collection "
                          f"({csize} bytes)")
        if idx > 0:
            objects[idx] = (caddr + p + ohdr, size)
        p += need
    return objects


@functools.lru_cache(maxsize=256)
def _collection(path, stamp, caddr, sl):
    fh = _File(path)
    try:
        return check_collection(fh, caddr, sl)
    finally:
        fh.close()


def check_vlen_attr(oid, name):
    """Raise `Damaged` unless HDF5 can read variable-length string attribute
    ``name`` of object ``oid`` without hanging; `Unverifiable` when its
    message is not in the object header (see the module docstring).

    Parameters
    ----------
    oid : h5py ObjectID
        The group or dataset (low-level id) holding the attribute.
    name : str
        The attribute; already known to exist and to be a scalar
        variable-length string.
    """
    path = os.fsdecode(h5f.get_name(oid))
    addr = h5o.get_info(oid).addr
    fh = _File(path)
    try:
        base, so, sl = _superblock(fh)
        length, caddr, index = _heap_id(fh, name, base + addr, so, sl)
        if caddr == 0:                   # a null reference: HDF5 reads no heap
            return
        st = os.fstat(fh.fd)
    finally:
        fh.close()
    objects = _collection(path, (st.st_size, st.st_mtime_ns, st.st_ino), base + caddr,
                          sl)
    if index not in objects:
        raise Damaged(f"attribute {name!r}: heap object {index} is not in the global "
                      f"heap collection at byte {base + caddr}")
    if objects[index][1] < length:
        raise Damaged(f"attribute {name!r}: heap object {index} holds "
                      f"{objects[index][1]} bytes, the string needs {length}")
