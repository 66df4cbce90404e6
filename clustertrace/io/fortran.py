"""Fortran unformatted sequential records and the tagged dump layout.

Shared by the Phantom native reader (:mod:`clustertrace.io.phantom`) and the
sphNG reader (:mod:`clustertrace.io.sphng`).  Specification:
``shared/spec/dump-formats.md`` sections 1-3 (summarised in docs/formats.md).

Reading happens in two steps:

1. `RecordFile` walks the record markers once (one small read per record,
   never the payloads) and keeps, per record, the byte offsets of its pieces.
   It detects byte order and marker size (4 or 8 bytes) and joins gfortran
   subrecords (negative markers).
2. `parse_dump` decodes the small records (magic numbers, file identifier,
   the eight header sections, block headers, array tags) and returns a
   `DumpLayout`: the header values and, per MPI block and sub-block, every
   array's tag, dtype and record.  Array payloads are read later, one column
   at a time, by `RecordFile.read_array` (``numpy.fromfile`` at the offset).

Every inconsistency raises `~clustertrace.core.errors.SnapshotError` (or
`~clustertrace.core.errors.FormatError` when the file is not such a dump at all),
naming the file, the record number and byte offset, and what was expected.

This module also holds `CGSUnits`, the unit conversion used by every reader.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field

import numpy as np
import astropy.units as u

from ..core import units as cu
from ..core.errors import FormatError, SnapshotError

MAGIC_I1 = (60769, 690706)
MAGIC_I2 = (60878, 780806)
MAGIC_I3 = 690706
_MAX_PIECE = 2**31 - 1

#: Type codes of the eight header/array sections.
TYPE_NAMES = ("default int", "int8", "int16", "int32", "int64",
              "default real", "float32", "float64")


# ----------------------------------------------------------------- records
@dataclass(frozen=True)
class Record:
    """One logical Fortran record.

    Attributes
    ----------
    index : int
        0-based position in the file.
    offset : int
        Byte offset of the first payload byte (of the first piece).
    nbytes : int
        Payload length, summed over subrecord pieces.
    pieces : tuple of (offset, nbytes)
        Payload pieces (one unless the record was split into subrecords).
    """

    index: int
    offset: int
    nbytes: int
    pieces: tuple


class RecordFile:
    """Index of the records of a Fortran unformatted sequential file.

    Parameters
    ----------
    path : str
        The file.
    first_marker_range : (int, int), optional
        Allowed payload length of the first record, used to detect byte order
        and marker size.  Default (16, 28): the magic-number record of
        Phantom/sphNG dumps.

    Attributes
    ----------
    endian : {"<", ">"}
    marker : {4, 8}
        Size of the record markers in bytes.
    records : list of Record
    size : int
        File size in bytes.

    Raises
    ------
    FormatError
        If the first record does not look like a record of the allowed length
        in any byte order or marker size.
    SnapshotError
        If a later marker is inconsistent or the file ends inside a record.
    """

    def __init__(self, path, first_marker_range=(16, 28)):
        self.path = os.fspath(path)
        self.size = os.path.getsize(self.path)
        with open(self.path, "rb") as fh:
            head = fh.read(16)
            self.endian, self.marker = self._detect(head, fh, first_marker_range)
            self.records = self._scan(fh)

    # -- detection ---------------------------------------------------------
    def _detect(self, head, fh, rng):
        lo, hi = rng
        for marker, code in ((4, "i"), (8, "q")):
            if len(head) < marker:
                continue
            for endian in ("<", ">"):
                (m,) = struct.unpack(endian + code, head[:marker])
                if lo <= m <= hi and marker + m + marker <= self.size:
                    fh.seek(marker + m)
                    tail = fh.read(marker)
                    if len(tail) == marker and struct.unpack(endian + code, tail)[0] == m:
                        return endian, marker
        raise FormatError(self.path, "record 0 (byte 0)",
                          f"a Fortran record marker of {lo}-{hi} bytes (4- or 8-byte "
                          f"markers, either byte order) framing the magic numbers; "
                          f"found bytes {head[:8].hex(' ')}")

    def _scan(self, fh):
        code = self.endian + ("i" if self.marker == 4 else "q")
        mk = self.marker
        recs = []
        pos = 0
        size = self.size
        while pos < size:
            idx = len(recs)
            pieces = []
            start = pos
            while True:
                if pos + mk > size:
                    raise SnapshotError(self.path, f"record {idx} (byte {pos})",
                                        f"a {mk}-byte record marker; the file ends "
                                        f"after {size - pos} bytes (truncated file)")
                fh.seek(pos)
                (m,) = struct.unpack(code, fh.read(mk))
                n = abs(m)
                end = pos + mk + n
                if end + mk > size:
                    raise SnapshotError(self.path, f"record {idx} (byte {start})",
                                        f"{n} payload bytes and a closing marker; the"
                                        f" file ends {end + mk - size} bytes short "
                                        f"(truncated file)")
                fh.seek(end)
                (t,) = struct.unpack(code, fh.read(mk))
                if abs(t) != n:
                    raise SnapshotError(self.path, f"record {idx} (byte {start})",
                                        f"a closing marker equal to the opening one "
                                        f"({n}); found {t} (corrupt or truncated file)")
                pieces.append((pos + mk, n))
                pos = end + mk
                if m >= 0:
                    break
            nbytes = sum(p[1] for p in pieces)
            recs.append(Record(idx, pieces[0][0], nbytes, tuple(pieces)))
        return recs

    # -- reading -----------------------------------------------------------
    def __len__(self):
        return len(self.records)

    def record(self, i, what):
        """Record ``i``, or a truncation error saying ``what`` was expected there."""
        if i >= len(self.records):
            last = self.records[-1] if self.records else None
            where = (f"after record {last.index} (byte {last.offset + last.nbytes})"
                     if last else "at byte 0")
            raise SnapshotError(self.path, f"record {i}",
                                f"{what}; the file ends {where} (truncated file)")
        return self.records[i]

    def read_bytes(self, rec: Record) -> bytes:
        """Whole payload of ``rec`` (for small records)."""
        out = []
        with open(self.path, "rb") as fh:
            for off, n in rec.pieces:
                fh.seek(off)
                out.append(fh.read(n))
        data = b"".join(out)
        if len(data) != rec.nbytes:
            raise SnapshotError(self.path, f"record {rec.index} (byte {rec.offset})",
                                f"{rec.nbytes} bytes; read {len(data)} (file changed?)")
        return data

    def read_array(self, rec: Record, dtype, count=None) -> np.ndarray:
        """Read ``count`` items of ``dtype`` from the payload of ``rec``.

        Uses ``numpy.fromfile`` at the record's offset, piece by piece, so only
        this record's bytes are read.  The result is native-endian.
        """
        dt = np.dtype(dtype)
        if count is None:
            count = rec.nbytes // dt.itemsize
        if count * dt.itemsize > rec.nbytes:
            raise SnapshotError(self.path, f"record {rec.index} (byte {rec.offset})",
                                f"{count} values of {dt} ({count * dt.itemsize} "
                                f"bytes); the record holds {rec.nbytes}")
        parts = []
        left = count * dt.itemsize
        with open(self.path, "rb") as fh:
            for off, n in rec.pieces:
                if left <= 0:
                    break
                take = min(n, left)
                fh.seek(off)
                parts.append(fh.read(take))
                left -= take
        buf = b"".join(parts)
        if len(buf) != count * dt.itemsize:
            raise SnapshotError(self.path, f"record {rec.index} (byte {rec.offset})",
                                f"{count * dt.itemsize} bytes; read {len(buf)} "
                                f"(file changed since it was opened?)")
        arr = np.frombuffer(buf, dtype=dt, count=count)
        return arr.astype(dt.newbyteorder("="), copy=True)


# ------------------------------------------------------------ dump layout
@dataclass
class ArrayEntry:
    """One array of a dump: where it is and how to decode it."""

    tag: str | None        # None in untagged files
    typecode: int          # 1..8, see TYPE_NAMES
    position: int          # 0-based position among arrays of this type in the sub-block
    dtype: np.dtype
    n: int
    record: Record


@dataclass
class SubBlock:
    """Arrays of one sub-block (1 SPH, 2 sinks, 3 RT, 4 MHD) of one MPI block."""

    n: int
    nums: tuple
    arrays: list = field(default_factory=list)

    def find(self, tag=None, typecode=None, position=None):
        """First array with this tag (or this type code and position), or None."""
        for a in self.arrays:
            if tag is not None and a.tag == tag:
                return a
            if tag is None and a.typecode == typecode and a.position == position:
                return a
        return None

    def find_all(self, tag):
        """Every array with this tag, in file order (tags may repeat)."""
        return [a for a in self.arrays if a.tag == tag]


@dataclass
class DumpLayout:
    """Decoded structure of a Phantom/sphNG dump (no particle data read).

    Attributes
    ----------
    path : str
    endian : str
    int_size, real_size : int
        Bytes of the default integer and default real.
    version : int
        Format version from the magic record (0 old untagged, 1 tagged).
    fileident : str
        The 100-character file identifier, trailing spaces stripped.
    tagged, full : bool
    header : dict
        Tag -> value (a list for tags repeated in consecutive positions), for
        tagged files.
    header_by_type : dict
        Type code -> list of values in file order (always filled).
    header_tags_by_type : dict
        Type code -> list of tags (None entries in untagged files).
    nblocks, narraylengths : int
    blocks : list of list of SubBlock
        ``blocks[b][j]`` is sub-block ``j+1`` of MPI block ``b``.
    magic : tuple
        The five magic values as read.
    """

    path: str
    endian: str
    int_size: int
    real_size: int
    version: int
    fileident: str
    tagged: bool
    full: bool
    header: dict
    header_by_type: dict
    header_tags_by_type: dict
    nblocks: int
    narraylengths: int
    blocks: list
    magic: tuple
    records: RecordFile

    def dtype(self, typecode):
        """numpy dtype (file byte order) of a type code 1..8."""
        return _dtype(typecode, self.int_size, self.real_size, self.endian)

    def arrays(self, subblock, tag=None, typecode=None, position=None):
        """The entry of one array in every MPI block (None where absent)."""
        return [blk[subblock - 1].find(tag, typecode, position)
                if len(blk) >= subblock else None for blk in self.blocks]

    def tags(self, subblock):
        """Tags present in sub-block ``subblock`` of the first block, in order."""
        seen = []
        for blk in self.blocks[:1]:
            if len(blk) >= subblock:
                for a in blk[subblock - 1].arrays:
                    if a.tag is not None and a.tag not in seen:
                        seen.append(a.tag)
        return seen

    def sub_n(self, subblock):
        """Length of sub-block ``subblock`` in each MPI block."""
        return [blk[subblock - 1].n if len(blk) >= subblock else 0
                for blk in self.blocks]

    def read_column(self, subblock, tag=None, typecode=None, position=None,
                    *, blocks=None):
        """Concatenate one array over the MPI blocks (native byte order).

        Raises SnapshotError naming the array when a block with particles in
        this sub-block lacks it.
        """
        parts = []
        label = tag if tag is not None else f"{TYPE_NAMES[typecode - 1]} array #{position + 1}"
        for b, blk in enumerate(self.blocks):
            if blocks is not None and b not in blocks:
                continue
            sb = blk[subblock - 1] if len(blk) >= subblock else None
            if sb is None or sb.n == 0:
                continue
            a = sb.find(tag, typecode, position)
            if a is None:
                raise SnapshotError(self.path, f"block {b + 1}, sub-block {subblock}, "
                                    f"array {label!r}",
                                    f"the array in every MPI block; missing in block {b + 1}"
                                    f" (present: {[x.tag for x in sb.arrays]})")
            parts.append(self.records.read_array(a.record, a.dtype, a.n))
        if not parts:
            return np.zeros(0)
        return np.concatenate(parts) if len(parts) > 1 else parts[0]


def _dtype(typecode, int_size, real_size, endian):
    kind = {1: f"i{int_size}", 2: "i1", 3: "i2", 4: "i4", 5: "i8",
            6: f"f{real_size}", 7: "f4", 8: "f8"}[typecode]
    return np.dtype(endian + kind)


def _decode_tags(path, rec, raw, n):
    tags = []
    for k in range(n):
        t = raw[16 * k:16 * (k + 1)]
        try:
            s = t.decode("ascii")
        except UnicodeDecodeError:
            s = None
        if s is None or not s.isprintable():
            raise SnapshotError(path, f"record {rec.index} (byte {rec.offset}), tag {k + 1}",
                                f"a 16-character ASCII tag; found bytes {t.hex(' ')} "
                                f"(unknown tag: corrupt file or misread layout)")
        tags.append(s.rstrip(" "))
    return tags


def parse_dump(rf: RecordFile, *, nblocks_from=None) -> DumpLayout:
    """Decode the structure of a Phantom or sphNG dump.

    Parameters
    ----------
    rf : RecordFile
    nblocks_from : callable, optional
        ``nblocks_from(layout_so_far) -> int`` returning the number of MPI
        blocks from the header (the default looks for the tag ``nblocks``, or
        for untagged files the 7th default integer when at least 7 are
        present, else 1).

    Returns
    -------
    DumpLayout
    """
    path = rf.path
    E = rf.endian
    rec = rf.record(0, "the magic-number record")
    raw = rf.read_bytes(rec)
    int_size, real_size = _sizes_from_magic(path, rec, raw, E)
    ifmt = {4: "i", 8: "q"}[int_size]
    rfmt = {4: "f", 8: "d"}[real_size]
    magic = struct.unpack(E + "i" + rfmt + "i" + ifmt + "i", raw)
    i1, r1, i2, iversion, i3 = magic
    if i1 not in MAGIC_I1:
        raise FormatError(path, f"record 0 (byte {rec.offset}), magic i1",
                          f"60769 or 690706; found {i1} (wrong byte order or not a dump)")
    if i2 not in MAGIC_I2 or r1 not in MAGIC_I2:
        raise FormatError(path, f"record 0 (byte {rec.offset}), magic r1/i2",
                          f"60878 or 780806; found r1={r1}, i2={i2} (wrong real size?)")
    if i3 != MAGIC_I3:
        raise FormatError(path, f"record 0 (byte {rec.offset}), magic i3",
                          f"690706; found {i3} (wrong integer size?)")
    version = 0 if iversion == 690706 else int(iversion)
    if version > 1:
        raise FormatError(path, f"record 0 (byte {rec.offset}), iversion",
                          f"dump format version 0 or 1; found {version}")

    rec = rf.record(1, "the 100-character file identifier")
    ident_raw = rf.read_bytes(rec)
    fileident = ident_raw.decode("ascii", errors="replace").rstrip(" \x00")
    if len(ident_raw) == 0:
        raise SnapshotError(path, f"record 1 (byte {rec.offset}), fileident",
                            "a file identifier of up to 100 characters; found an empty record")
    tagged = len(fileident) > 1 and fileident[1] in "Tt"
    full = not fileident.startswith("S")

    i = 2
    header, by_type, tags_by_type = {}, {}, {}
    for k in range(1, 9):
        tname = TYPE_NAMES[k - 1]
        rec = rf.record(i, f"the count of {tname} header values")
        if rec.nbytes != int_size:
            raise SnapshotError(path, f"record {i} (byte {rec.offset}), header count "
                                f"({tname})", f"one {int_size}-byte integer; found "
                                f"{rec.nbytes} bytes")
        (n,) = struct.unpack(E + ifmt, rf.read_bytes(rec))
        n = max(int(n), 0)
        if n > rf.size:  # every value takes at least one byte of the file
            raise SnapshotError(path, f"record {i} (byte {rec.offset}), header count "
                                f"({tname})", f"a count that fits in the file "
                                f"({rf.size} bytes); found {n}")
        i += 1
        tags = [None] * n
        values = []
        if n > 0:
            dt = _dtype(k, int_size, real_size, E)
            if tagged:
                rec = rf.record(i, f"{n} tags of {tname} header values")
                if rec.nbytes != 16 * n:
                    raise SnapshotError(path, f"record {i} (byte {rec.offset}), header "
                                        f"tags ({tname})", f"{n} 16-byte tags "
                                        f"({16 * n} bytes); found {rec.nbytes} bytes")
                tags = _decode_tags(path, rec, rf.read_bytes(rec), n)
                i += 1
            rec = rf.record(i, f"{n} {tname} header values")
            if rec.nbytes != n * dt.itemsize:
                raise SnapshotError(path, f"record {i} (byte {rec.offset}), header "
                                    f"values ({tname})", f"{n} values of {dt.itemsize} "
                                    f"bytes ({n * dt.itemsize}); found {rec.nbytes} bytes")
            values = [v.item() for v in np.frombuffer(rf.read_bytes(rec), dtype=dt)]
            i += 1
            prev = None
            for t, v in zip(tags, values):
                if t is None:
                    continue
                # a tag repeated in consecutive positions is an array; a tag met
                # again in a later section replaces the earlier value (so the
                # int64 nparttot/npartoftype win over the default-int ones)
                if t == prev and isinstance(header.get(t), list):
                    header[t].append(v)
                elif t == prev:
                    header[t] = [header[t], v]
                else:
                    header[t] = v
                prev = t
        by_type[k] = values
        tags_by_type[k] = tags

    layout = DumpLayout(path, E, int_size, real_size, version, fileident, tagged,
                        full, header, by_type, tags_by_type, 1, 0, [], magic, rf)

    rec = rf.record(i, "the number of block arrays (nblockarrays)")
    if rec.nbytes != int_size:
        raise SnapshotError(path, f"record {i} (byte {rec.offset}), nblockarrays",
                            f"one {int_size}-byte integer; found {rec.nbytes} bytes")
    (nblockarrays,) = struct.unpack(E + ifmt, rf.read_bytes(rec))
    i += 1
    nblocks = (nblocks_from or _default_nblocks)(layout)
    if nblocks < 1 or nblocks > 1_000_000:
        raise SnapshotError(path, "header nblocks", f"a number of MPI blocks >= 1; found {nblocks}")
    if nblockarrays <= 0 or nblockarrays % nblocks:
        raise SnapshotError(path, f"record {i - 1}, nblockarrays",
                            f"a positive multiple of nblocks={nblocks}; found {nblockarrays}")
    narr = nblockarrays // nblocks
    if narr > 8:
        raise SnapshotError(path, f"record {i - 1}, nblockarrays",
                            f"at most 8 array lengths per block (2 hydro, 3 RT, 4 MHD);"
                            f" found {narr} (nblockarrays={nblockarrays}, nblocks={nblocks})")
    layout.nblocks, layout.narraylengths = nblocks, narr
    bh_size = 8 + 8 * int_size
    for b in range(nblocks):
        subs = []
        for j in range(narr):
            rec = rf.record(i, f"block header {j + 1} of MPI block {b + 1}")
            if rec.nbytes != bh_size:
                raise SnapshotError(path, f"record {i} (byte {rec.offset}), block header"
                                    f" {j + 1} of block {b + 1}", f"an int64 length and "
                                    f"8 {int_size}-byte counts ({bh_size} bytes); found "
                                    f"{rec.nbytes} bytes")
            vals = struct.unpack(E + "q" + ifmt * 8, rf.read_bytes(rec))
            n, nums = int(vals[0]), tuple(int(v) for v in vals[1:])
            if n < 0 or min(nums) < 0:
                raise SnapshotError(path, f"record {i} (byte {rec.offset}), block header"
                                    f" {j + 1} of block {b + 1}", f"non-negative length"
                                    f" and counts; found n={n}, counts={list(nums)}")
            subs.append(SubBlock(n, nums))
            i += 1
        for j, sb in enumerate(subs):
            for k in range(1, 9):
                dt = _dtype(k, int_size, real_size, E)
                for p in range(sb.nums[k - 1]):
                    what = (f"{TYPE_NAMES[k - 1]} array #{p + 1} of sub-block {j + 1}, "
                            f"MPI block {b + 1}")
                    tag = None
                    if tagged:
                        rec = rf.record(i, f"the tag of the {what}")
                        if rec.nbytes != 16:
                            raise SnapshotError(path, f"record {i} (byte {rec.offset}), "
                                                f"tag of the {what}", f"a 16-byte tag; "
                                                f"found a {rec.nbytes}-byte record")
                        tag = _decode_tags(path, rec, rf.read_bytes(rec), 1)[0]
                        i += 1
                    rec = rf.record(i, f"the data of the {what}"
                                    + (f" ({tag!r})" if tag else ""))
                    if rec.nbytes != sb.n * dt.itemsize:
                        raise SnapshotError(
                            path, f"record {i} (byte {rec.offset}), array "
                            f"{tag or what!r} of sub-block {j + 1}, block {b + 1}",
                            f"{sb.n} values of {dt.itemsize} bytes ({sb.n * dt.itemsize}"
                            f" bytes, the length in the block header); found "
                            f"{rec.nbytes} bytes")
                    sb.arrays.append(ArrayEntry(tag, k, p, dt, sb.n, rec))
                    i += 1
        layout.blocks.append(subs)
    layout.trailing_records = len(rf) - i
    return layout


def _sizes_from_magic(path, rec, raw, E):
    n = len(raw)
    if n == 20:
        return 4, 4
    if n == 28:
        return 8, 8
    if n == 24:
        (r8,) = struct.unpack(E + "d", raw[4:12])
        if r8 in (60878.0, 780806.0):
            return 4, 8
        return 8, 4
    raise FormatError(path, f"record 0 (byte {rec.offset}), magic numbers",
                      f"a 20-, 24- or 28-byte magic record; found {n} bytes")


def _default_nblocks(layout):
    h = layout.header
    if layout.tagged:
        v = h.get("nblocks", 1)
        return int(v[0] if isinstance(v, list) else v)
    ints = layout.header_by_type.get(1, [])
    return int(ints[6]) if len(ints) >= 7 else 1


# -------------------------------------------------------------------- units
_PC_CM = float(u.pc.to(u.cm))
_MSUN_G = float(u.Msun.to(u.g))
_MYR_S = float(u.Myr.to(u.s))


@dataclass(frozen=True)
class CGSUnits:
    """A file's unit system, as cgs values of its length, mass and time units.

    Attributes
    ----------
    length_cm, mass_g, time_s : float
    source : str
        Where the values came from (for ``Snapshot.units`` and messages).
    """

    length_cm: float
    mass_g: float
    time_s: float
    source: str = "file"

    @classmethod
    def from_user(cls, units, path, *, field="units="):
        """Build from ``units={"length": Q, "mass": Q, "time"|"velocity": Q}``.

        Plain numbers are taken as cgs.  Raises SnapshotError when a key is
        missing or a Quantity has the wrong dimension.
        """
        def cgs(key, unit):
            val = units[key]
            if isinstance(val, u.Quantity):
                try:
                    return float(val.to_value(unit))
                except u.UnitConversionError as exc:
                    raise SnapshotError(path, f"{field}[{key!r}]", f"a quantity "
                                        f"convertible to {unit}; got {val}") from exc
            return float(val)
        for key in ("length", "mass"):
            if key not in units:
                raise SnapshotError(path, field, f"a {key!r} entry; got keys {sorted(units)}")
        length = cgs("length", u.cm)
        mass = cgs("mass", u.g)
        if "time" in units:
            time = cgs("time", u.s)
        elif "velocity" in units:
            time = length / cgs("velocity", u.cm / u.s)
        else:
            raise SnapshotError(path, field, f"a 'time' or 'velocity' entry; got keys "
                                f"{sorted(units)}")
        for name, v in (("length", length), ("mass", mass), ("time", time)):
            if not np.isfinite(v) or v <= 0:
                raise SnapshotError(path, f"{field}[{name!r}]", f"a positive finite unit; got {v}")
        return cls(length, mass, time, "units= argument")

    def check(self, path, where):
        """Raise SnapshotError unless all three units are positive and finite."""
        for name, v in (("length", self.length_cm), ("mass", self.mass_g),
                        ("time", self.time_s)):
            if not (np.isfinite(v) and v > 0):
                raise SnapshotError(path, f"{where} ({name} unit)",
                                    f"a positive finite cgs value; found {v}")
        return self

    @property
    def length(self):
        """Factor from the file's length unit to pc."""
        return self.length_cm / _PC_CM

    @property
    def mass(self):
        """Factor from the file's mass unit to Msun."""
        return self.mass_g / _MSUN_G

    @property
    def time(self):
        """Factor from the file's time unit to Myr."""
        return self.time_s / _MYR_S

    @property
    def velocity(self):
        """Factor from the file's velocity unit to pc/Myr."""
        return self.length / self.time

    @property
    def energy_per_mass(self):
        """Factor from the file's specific energy unit to (pc/Myr)^2."""
        return self.velocity ** 2

    @property
    def density(self):
        """Factor from the file's density unit to Msun/pc^3."""
        return self.mass / self.length ** 3

    @property
    def angmom(self):
        """Factor from the file's angular momentum unit to Msun pc^2/Myr."""
        return self.mass * self.length ** 2 / self.time

    def factor(self, dim):
        """Factor for a dimension name: length, mass, time, velocity, energy_per_mass,
        density, angmom, rate (1/time), mdot (mass/time), or None/"" (1)."""
        if not dim:
            return 1.0
        if dim == "rate":
            return 1.0 / self.time
        if dim == "mdot":
            return self.mass / self.time
        return getattr(self, dim)

    def describe(self):
        """Units for ``Snapshot.units``: the file's units as astropy strings."""
        return {"length": f"{self.length_cm:.10g} cm", "mass": f"{self.mass_g:.10g} g",
                "time": f"{self.time_s:.10g} s", "source": self.source,
                "code_length": cu.LENGTH.to_string(), "code_mass": cu.MASS.to_string(),
                "code_time": cu.TIME.to_string()}


# ------------------------------------------------------------------ sniffing
def peek_dump(path):
    """Read only the first two records of a possible dump; never raises.

    Returns
    -------
    dict or None
        ``{"endian", "marker", "int_size", "real_size", "i1", "version",
        "fileident"}`` when the file starts with valid magic numbers and a
        file identifier record, else None.
    """
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as fh:
            head = fh.read(8 + 28 + 8 + 8 + 100 + 8)
    except OSError:
        return None
    for marker, code in ((4, "i"), (8, "q")):
        for E in ("<", ">"):
            if len(head) < marker:
                continue
            (m,) = struct.unpack(E + code, head[:marker])
            if m not in (20, 24, 28) or len(head) < 2 * marker + m:
                continue
            (t,) = struct.unpack(E + code, head[marker + m:2 * marker + m])
            if t != m:
                continue
            raw = head[marker:marker + m]
            try:
                isz, rsz = _sizes_from_magic(path, None, raw, E)
                i1, r1, i2, iv, i3 = struct.unpack(
                    E + "i" + {4: "f", 8: "d"}[rsz] + "i" + {4: "i", 8: "q"}[isz] + "i", raw)
            except (FormatError, struct.error):
                continue
            if i1 not in MAGIC_I1 or i2 not in MAGIC_I2 or i3 != MAGIC_I3:
                continue
            p = 2 * marker + m
            if len(head) < p + marker:
                return None
            (m2,) = struct.unpack(E + code, head[p:p + marker])
            if not 0 < m2 <= 100 or p + 2 * marker + m2 > size:
                return None
            ident = head[p + marker:p + marker + m2].decode("ascii", errors="replace")
            return {"endian": E, "marker": marker, "int_size": isz, "real_size": rsz,
                    "i1": i1, "version": 0 if iv == 690706 else iv,
                    "fileident": ident.rstrip(" \x00")}
    return None
