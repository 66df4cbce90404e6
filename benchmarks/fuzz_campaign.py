"""Fuzz campaign over every snapshot reader (issue 17): damaged copies of a
seed file per format, each opened in a worker subprocess with a timeout, and
the outcome classified.

Formats and seeds: Phantom native (the shared ``blast_00010`` and a
byte-built dump with sinks, tests/dumpbuilders.py), sphNG (byte-built),
Phantom HDF5 (``tests/data/phantom-hdf5/dustseparate_00000.h5``), GADGET/GIZMO
HDF5 (``tests/data/gizmo/snapshot_200_stars.hdf5`` and a GIZMO-style file
with gas, tests/test_io_gadget.py), SWIFT (tests/test_io_swift.py) and ours
(`write_snapshot`, with event logs; and a file as it was written before
issue 17, variable-length strings).

Damage, per seed (deterministic: ``--seed``):

* ``truncate``: the file cut at random points and at record/object boundaries;
* ``flip``: one bit flipped at a structural byte, and up to 16 structural
  bytes zeroed from there (the issue-17 hang): Fortran record markers, tags, integer header values,
  block headers (not array payloads nor floating-point header values);
  HDF5 metadata (every byte outside the datasets' raw data and outside the
  stored values of attributes).  A flipped *value* is a different valid
  file, not damage a reader could see (except in our format, whose metadata
  is checksummed);
* ``magic``: the signature or magic numbers overwritten;
* ``text``: a log file, an empty file or random bytes under the snapshot's
  name;
* ``rename``: a dataset or tag renamed to garbage (non-printable bytes), and
  a required one to a plausible other name.

Each case is checked in a worker process (``--worker``), which may hang or
crash without stopping the campaign: every sniffer answers True/False;
the file opened with its format forced, every column and the event log read
and compared with the seed's; the file opened with auto-detection; the
folder of the file and an intact sibling opened as a series; ``clustertrace
info`` on the file.  Outcomes (worst step wins): ``hang`` (no answer within
``--timeout``), ``crash`` (the worker died), ``raw exception`` (anything but
a `clustertrace.core.errors` error), ``error without the file name``,
``member dropped`` (the series left the file out silently), ``column
dropped`` (a column missing without an error), ``data changed``, ``clear
error`` (a SnapshotError naming the file) and ``identical``.

Run:  python benchmarks/fuzz_campaign.py [--per-family 40] [--formats ...]
Writes benchmarks/results/fuzz_campaign.json (cases per format and outcome,
examples of every outcome but the two good ones, the machine); prints the
table.  ``--case FORMAT/ID`` reruns one case in this process (to debug it).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import select
import shutil
import struct
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, HERE)

GOOD = ("clear error", "identical")
ORDER = ("hang", "crash", "raw exception", "error without the file name",
         "member dropped", "column dropped", "data changed", "clear error", "identical")
FAMILIES = ("truncate", "flip", "magic", "text", "rename")


# ===================================================================== seeds
def build_seeds(folder):
    """{format: [(seed name, path, file name of the damaged copies)]}."""
    import clustertrace as ct
    from dumpbuilders import phantom_dump, phantom_truth, sphng_dump, sphng_truth
    from test_io_gadget import _write as write_gadget
    from test_io_swift import write_swift
    from test_ctformat_strings import _snapshot, write_vlen_file
    os.makedirs(folder, exist_ok=True)
    seeds = {}

    def put(fmt, name, data_or_path, damaged_name):
        p = os.path.join(folder, f"{fmt}-{name}")
        if isinstance(data_or_path, bytes):
            with open(p, "wb") as fh:
                fh.write(data_or_path)
        else:
            shutil.copy(data_or_path, p)
        seeds.setdefault(fmt, []).append((name, p, damaged_name))

    blast = os.path.join(os.path.dirname(ROOT), "shared", "data", "phantom-native",
                         "blast_00010")
    if os.path.exists(blast):
        put("phantom", "blast_00010", blast, "blast_00011")
    put("phantom", "built", phantom_dump(phantom_truth(n=30, nsink=2)), "dump_00001")
    put("sphng", "built", sphng_dump(sphng_truth(n=20, nsink=2)), "SNAP002")
    put("phantom-hdf5", "dustseparate", os.path.join(ROOT, "tests", "data", "phantom-hdf5",
                                                     "dustseparate_00000.h5"),
        "dustseparate_00001.h5")
    put("gadget-hdf5", "starforge", os.path.join(ROOT, "tests", "data", "gizmo",
                                                 "snapshot_200_stars.hdf5"),
        "snapshot_201_stars.hdf5")
    p = os.path.join(folder, "gizmo-gas.hdf5")
    write_gadget(p, n=30, nsink=3)
    put("gadget-hdf5", "gas", p, "snapshot_001.hdf5")
    p = os.path.join(folder, "swift-built.hdf5")
    write_swift(p, n=30, nsink=3)
    put("swift", "built", p, "snap_0001.hdf5")
    snap, ev = _snapshot()
    p = os.path.join(folder, "ours-new.h5")
    ct.write_snapshot(p, snap, events=ev)
    put("clustertrace", "written", p, "snap_00001.h5")
    p = os.path.join(folder, "ours-old.h5")
    write_vlen_file(p, snap, ev)
    put("clustertrace", "pre-#17 (vlen strings)", p, "snap_00001.h5")
    return seeds


# ============================================================ damage targets
def fortran_targets(path):
    """Byte offsets of a Fortran dump's structure: markers, tags, integer
    header values, counts and block headers (not array payloads nor
    floating-point header values); and the record boundaries."""
    from clustertrace.io.fortran import RecordFile, parse_dump
    rf = RecordFile(path)
    L = parse_dump(rf)
    payload = {a.record.index for blk in L.blocks for sb in blk for a in sb.arrays}
    # header sections: count record, (tags record), values record, types 1..8
    i, values = 2, set()
    ifmt = {4: "i", 8: "q"}[L.int_size]
    with open(path, "rb") as fh:
        data = fh.read()
    for k in range(1, 9):
        rec = rf.records[i]
        (n,) = struct.unpack(L.endian + ifmt, data[rec.offset:rec.offset + L.int_size])
        i += 1
        if n > 0:
            i += 1 if L.tagged else 0
            if k >= 6:
                values.add(i)
            i += 1
    out, bounds = [], []
    mk = rf.marker
    for rec in rf.records:
        for off, n in rec.pieces:
            out += list(range(off - mk, off)) + list(range(off + n, off + n + mk))
            if rec.index not in payload and rec.index not in values:
                out += list(range(off, off + n))
            bounds += [off - mk, off, off + n, off + n + mk]
    return sorted(set(out)), sorted(set(bounds))


def hdf5_targets(path):
    """Byte offsets of an HDF5 file's metadata: everything but the datasets'
    raw data and the stored values of attributes and compact datasets; and
    the boundaries of the raw data regions."""
    import h5py
    with open(path, "rb") as fh:
        data = fh.read()
    value = np.zeros(len(data), bool)
    bounds = []

    def mark_near(name, raw):
        """The bytes ``raw`` stored after the name ``name`` (an attribute's or a
        compact dataset's value in its object header)."""
        if not raw:
            return
        key = name.encode("utf-8", "surrogateescape")
        start = 0
        while True:
            at = data.find(key, start)
            if at < 0:
                return
            hit = data.find(raw, at, at + len(key) + 512 + len(raw))
            if hit >= 0:
                value[hit:hit + len(raw)] = True
            start = at + 1

    def attrs_of(obj):
        for k in obj.attrs:
            try:
                v = obj.attrs.get_id(k)
                arr = np.empty(v.shape, dtype=v.dtype)
                if v.dtype.kind in "iufSb":
                    v.read(arr)
                    mark_near(k, arr.tobytes())
            except Exception:
                pass

    with h5py.File(path, "r") as f:
        attrs_of(f)

        def visit(name, obj):
            attrs_of(obj)
            if isinstance(obj, h5py.Dataset):
                off = obj.id.get_offset()
                size = obj.id.get_storage_size()
                if off is not None:
                    value[off:off + size] = True
                    bounds.extend([off, off + size])
                elif obj.chunks is not None:
                    for c in range(obj.id.get_num_chunks()):
                        ci = obj.id.get_chunk_info(c)
                        value[ci.byte_offset:ci.byte_offset + ci.size] = True
                        bounds.extend([ci.byte_offset, ci.byte_offset + ci.size])
                elif obj.dtype.kind in "iufSb":
                    mark_near(name.split("/")[-1], np.asarray(obj[()]).tobytes())
        f.visititems(visit)
    return np.flatnonzero(~value).tolist(), sorted(set(bounds))


def dataset_names(path):
    import h5py
    names = []
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
    return names


#: What each reader must refuse to lose: renaming one of these is an error
REQUIRED_NAMES = {
    "phantom": ("x", "y", "z", "h", "vx", "vy", "vz", "m"),
    "sphng": ("x", "y", "z", "h", "vx", "vy", "vz"),
    "phantom-hdf5": ("particles/xyz", "particles/h", "particles/vxyz", "sinks/xyz",
                     "sinks/m", "sinks/vxyz"),
    "gadget-hdf5": ("PartType0/Coordinates", "PartType0/Velocities", "PartType0/Masses",
                    "PartType5/Coordinates", "PartType5/Velocities", "PartType5/Masses"),
    "swift": ("PartType0/Coordinates", "PartType0/Velocities", "PartType0/Masses",
              "PartType0/SmoothingLengths", "PartType3/Coordinates",
              "PartType3/Velocities", "PartType3/Masses"),
    # ours requires no column (docs/format.md: a container, e.g. of sinks
    # without ids; info names the ones the analysis needs), but the event log's
    "clustertrace": ("events/accretion/gas_id", "events/accretion/time",
                     "events/sink_creation/member_ids"),
}


def make_cases(fmt, seed_name, path, per_family, rng):
    """[(id, family, description, bytes)] for one seed."""
    with open(path, "rb") as fh:
        seed = fh.read()
    hdf5 = seed[:8] == b"\x89HDF\r\n\x1a\n"
    targets, bounds = hdf5_targets(path) if hdf5 else fortran_targets(path)
    cases = []

    def add(family, what, data):
        cases.append((f"{seed_name}/{family}/{len([c for c in cases if c[1] == family])}",
                      family, what, bytes(data)))

    # truncations: at boundaries and anywhere
    cuts = sorted(set(rng.sample(bounds, min(len(bounds), per_family // 2))
                      + [rng.randrange(len(seed)) for _ in range(per_family // 2)]
                      + [0, 8, 16]))
    for cut in cuts[:per_family]:
        add("truncate", f"cut at byte {cut} of {len(seed)}", seed[:cut])
    # flips and 16 zeroed bytes at structural bytes
    for _ in range(per_family):
        pos, bit = rng.choice(targets), rng.randrange(8)
        b = bytearray(seed)
        b[pos] ^= 1 << bit
        add("flip", f"bit {bit} of byte {pos}", b)
    # up to 16 bytes zeroed, all of them structural (a run that spilled into
    # an array's payload would be a valid file with other values) and the
    # first one not zero already
    tset = set(targets)
    nonzero = [t for t in targets if seed[t]]
    for _ in range(per_family // 4):
        pos = rng.choice(nonzero or targets)
        end = pos
        while end < pos + 16 and end in tset:
            end += 1
        b = bytearray(seed)
        b[pos:end] = bytes(end - pos)
        add("flip", f"{end - pos} structural bytes zeroed at {pos}", b)
    # wrong magic / signature
    for what, start, repl in (("signature zeroed", 0, bytes(8)),
                              ("signature of a PNG", 0, b"\x89PNG\r\n\x1a\n"),
                              ("first 4 bytes 0xff", 0, b"\xff" * 4),
                              ("bytes 4-12 random", 4, bytes(rng.randrange(256)
                                                             for _ in range(8))),
                              ("byte 8 + 1", 8, bytes([(seed[8] + 1) % 256]))):
        b = bytearray(seed)
        b[start:start + len(repl)] = repl
        add("magic", what, b)
    # text (and other non-snapshots) under the snapshot's name
    log = b"".join(b"step %d  t = %.4e  dt = 1.0e-3  ekin = 0.25\n" % (k, k * 1e-3)
                   for k in range(200))
    for what, data in (("a text log", log), ("an empty file", b""),
                       ("random bytes", bytes(rng.randrange(256) for _ in range(4096))),
                       ("the file's first half, then text", seed[:len(seed) // 2] + log)):
        add("text", what, data)
    # renamed datasets / tags
    if hdf5:
        import h5py
        names = dataset_names(path)
        picks = rng.sample(names, min(len(names), per_family // 2))
        required = [n for n in REQUIRED_NAMES.get(fmt, ()) if n in names]
        for name in picks + required:
            garbage = name in picks
            new = (name.rsplit("/", 1)[0] + "/" if "/" in name else "") + (
                "\x07\x95" + name.rsplit("/", 1)[-1][2:] if garbage
                else name.rsplit("/", 1)[-1] + "_old")
            tmp = path + ".rename"
            shutil.copy(path, tmp)
            with h5py.File(tmp, "r+") as f:
                f.move(name, new)
            with open(tmp, "rb") as fh:
                add("rename", f"{name} -> {new!r}", fh.read())
            os.remove(tmp)
    else:
        tag_spots = []
        for k in range(0, len(seed) - 20):
            # a 16-byte tag record: marker 16, 16 printable bytes, marker 16
            if seed[k:k + 4] == b"\x10\x00\x00\x00" and seed[k + 20:k + 24] == \
                    b"\x10\x00\x00\x00" and all(32 <= c < 127 for c in seed[k + 4:k + 20]):
                tag_spots.append((k + 4, seed[k + 4:k + 20].decode().strip()))
        picks = rng.sample(tag_spots, min(len(tag_spots), per_family // 2))
        required = [t for t in tag_spots if t[1] in REQUIRED_NAMES.get(fmt, ())]
        for off, t in picks + rng.sample(required, min(len(required), 8)):
            b = bytearray(seed)
            if (off, t) in picks:
                b[off:off + 2] = b"\x07\x95"
                add("rename", f"tag {t!r} at byte {off} -> garbage", b)
            else:
                b[off:off + 16] = ("q" + t).ljust(16).encode()
                add("rename", f"tag {t!r} at byte {off} -> {'q' + t!r}", b)
    return cases


# ==================================================================== worker
def _dump(snap):
    """What a snapshot holds, for comparison: time, columns, event log."""
    out = {"time": snap.time, "gas": {}, "sinks": {}}
    for kind in ("gas", "sinks"):
        pset = getattr(snap, kind)
        out[kind] = {name: np.asarray(pset[name]) for name in pset.columns}
        out[f"n_{kind}"] = len(pset)
    out["events"] = None
    if snap.has_events:
        ev = snap.events
        out["events"] = {"accretion": ev.accretion.to_numpy(float),
                         "creation": ev.creation.to_numpy(float),
                         "members": ev.creation_members.to_numpy(float)}
    return out


def _equal(a, b):
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
            return False
        return bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if a is None or b is None:
        return a is b
    return a == b


def _compare(ref, got):
    """(outcome, detail) of a snapshot that opened, against the seed's."""
    if got["time"] != ref["time"]:
        return "data changed", f"time {got['time']!r} (seed {ref['time']!r})"
    for kind in ("gas", "sinks"):
        missing = sorted(set(ref[kind]) - set(got[kind]))
        if missing:
            return "column dropped", f"{kind} without {missing}"
        extra = sorted(set(got[kind]) - set(ref[kind]))
        if extra:
            return "data changed", f"{kind} has new columns {extra}"
        bad = [c for c in ref[kind] if not _equal(ref[kind][c], got[kind][c])]
        if bad:
            return "data changed", f"{kind} columns {bad} differ"
    if not _equal(ref["events"], got["events"]):
        return "data changed", "event log differs"
    return "identical", ""


def _named(exc, path):
    return exc.path == path or os.path.basename(path) in str(exc)


def check_case(path, fmt, ref, sibling):
    """Every step on one damaged file; returns (outcome, step, detail)."""
    import clustertrace as ct
    from clustertrace.core.errors import ClustertraceError, SnapshotError
    from clustertrace.io.registry import formats
    from workflows.cli import main as cli
    results = []

    def step(name, fn):
        try:
            results.append((name,) + fn())
        except SnapshotError as exc:
            if _named(exc, path):
                results.append((name, "clear error", str(exc)[:300]))
            else:
                results.append((name, "error without the file name", str(exc)[:300]))
        except ClustertraceError as exc:
            results.append((name, "error without the file name" if not
                            os.path.basename(path) in str(exc) else "clear error",
                            str(exc)[:300]))
        except Exception as exc:   # what the campaign looks for
            results.append((name, "raw exception", f"{type(exc).__name__}: {exc}"[:300]))

    def sniffers():
        for f in formats().values():
            v = f.sniff(path)
            if v not in (True, False):
                return "raw exception", f"{f.name} sniffer returned {v!r}"
        return "identical", ""

    def forced():
        return _compare(ref, _dump(ct.open_snapshot(path, format=fmt)))

    def detected():
        snap = ct.open_snapshot(path)
        if snap.format != fmt:
            return "data changed", f"read as {snap.format}"
        return _compare(ref, _dump(snap))

    def series():
        folder = os.path.dirname(path)
        try:
            s = ct.open_series(folder)
        except SnapshotError as exc:
            if os.path.basename(path) in str(exc):
                return "clear error", str(exc)[:300]
            raise
        if path not in s.paths:
            return "member dropped", f"series of {len(s)}: {[os.path.basename(p) for p in s.paths]}"
        return _compare(ref, _dump(s[s.paths.index(path)]))

    def info():
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = cli(["info", path])
        if rc == 2 and os.path.basename(path) in err.getvalue():
            return "clear error", err.getvalue()[:300]
        if rc == 0:
            return "identical", ""
        return "raw exception", f"info returned {rc}: {err.getvalue()[:300]}"

    for name, fn in (("sniff", sniffers), ("forced", forced), ("detected", detected),
                     ("series", series), ("info", info)):
        step(name, fn)
    # worst step; a clear error at open is as good as identical data for the
    # later steps (they must then fail too, clearly, or read the same)
    worst = min(results, key=lambda r: ORDER.index(r[1]))
    forced_outcome = next(r for r in results if r[0] == "forced")
    if worst[1] in GOOD:
        return forced_outcome[1], "forced", forced_outcome[2]
    return worst[1], worst[0], worst[2]


def worker():
    """Read JSON cases from stdin, answer one JSON line each."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import clustertrace as ct
    refs = {}
    for line in sys.stdin:
        case = json.loads(line)
        key = case["seed"]
        if key not in refs:
            refs[key] = _dump(ct.open_snapshot(key, format=case["format"]))
        outcome, step, detail = check_case(case["path"], case["format"], refs[key],
                                           case["sibling"])
        print(json.dumps({"id": case["id"], "outcome": outcome, "step": step,
                          "detail": detail}), flush=True)


# ==================================================================== parent
class Pool:
    """One worker process at a time, restarted after a hang or a crash."""

    def __init__(self, timeout):
        self.timeout = timeout
        self.proc = None

    def _start(self):
        self.proc = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, cwd=ROOT,
                                     bufsize=1)

    def run(self, case):
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        self.proc.stdin.write(json.dumps(case) + "\n")
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], self.timeout)
        if not ready:
            self.proc.kill()
            self.proc.wait()
            self.proc = None
            return {"outcome": "hang", "step": "?", "detail": f"no answer in {self.timeout} s"}
        line = self.proc.stdout.readline()
        if not line:
            rc = self.proc.wait()
            self.proc = None
            return {"outcome": "crash", "step": "?", "detail": f"worker exit status {rc}"}
        return json.loads(line)

    def close(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--per-family", type=int, default=40,
                    help="cases per damage family and seed (flips: 1.25 x)")
    ap.add_argument("--seed", type=int, default=17, help="random seed of the damage")
    ap.add_argument("--formats", default="", help="comma-separated subset")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds per case")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "fuzz_campaign.json"))
    ap.add_argument("--case", default=None, help="FORMAT/ID: run one case here")
    ap.add_argument("--keep", default=None, help="folder to keep the failing cases in")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker()
    t0, c0 = time.time(), time.process_time()
    tmp = tempfile.mkdtemp(prefix="ct_fuzz_campaign_")
    try:
        return _campaign(args, tmp, t0, c0)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _campaign(args, tmp, t0, c0):
    seeds = build_seeds(os.path.join(tmp, "seeds"))
    want = [f for f in args.formats.split(",") if f] or list(seeds)
    rng = random.Random(args.seed)
    pool = Pool(args.timeout)
    table, examples, n_cases = {}, {}, 0
    child_cpu0 = _children_cpu()
    try:
        for fmt in want:
            for seed_name, seed_path, damaged_name in seeds[fmt]:
                folder = os.path.join(tmp, "cases", f"{fmt}-{len(table)}")
                os.makedirs(folder, exist_ok=True)
                sibling = os.path.join(folder, _sibling_name(damaged_name))
                shutil.copy(seed_path, sibling)
                target = os.path.join(folder, damaged_name)
                row = table.setdefault(f"{fmt} ({seed_name})", {})
                for cid, family, what, data in make_cases(fmt, seed_name, seed_path,
                                                          args.per_family, rng):
                    if args.case and args.case != f"{fmt}/{cid}":
                        continue
                    with open(target, "wb") as fh:
                        fh.write(data)
                    case = {"id": cid, "format": fmt, "path": target, "seed": seed_path,
                            "sibling": sibling}
                    if args.case:
                        print(check_case(target, fmt, _ref(seed_path, fmt), sibling))
                        return 0
                    res = pool.run(case)
                    n_cases += 1
                    key = res["outcome"]
                    row.setdefault(family, {}).setdefault(key, 0)
                    row[family][key] += 1
                    if key not in GOOD:
                        examples.setdefault(f"{fmt}: {key}", []).append(
                            {"case": f"{fmt}/{cid}", "damage": what, "step": res["step"],
                             "detail": res["detail"]})
                        if args.keep:
                            os.makedirs(args.keep, exist_ok=True)
                            shutil.copy(target, os.path.join(
                                args.keep, f"{fmt}-{cid.replace('/', '-')}-{damaged_name}"))
                os.remove(target)
    finally:
        pool.close()
    from bench_open_series import machine_info
    totals = {}
    for row in table.values():
        for fam in row.values():
            for k, v in fam.items():
                totals[k] = totals.get(k, 0) + v
    result = {"machine": machine_info(), "seed": args.seed, "per_family": args.per_family,
              "cases": n_cases, "wall_s": time.time() - t0,
              "cpu_s": time.process_time() - c0 + _children_cpu() - child_cpu0,
              "outcomes": totals, "table": table,
              "examples": {k: v[:10] for k, v in examples.items()},
              "n_examples": {k: len(v) for k, v in examples.items()}}
    if not args.formats:
        os.makedirs(os.path.dirname(args.out), exist_ok=True)
        with open(args.out, "w") as fh:
            json.dump(result, fh, indent=1)
    print(markdown(result))
    for k, v in examples.items():
        print(f"\n{k}: {len(v)}")
        for e in v[:5]:
            print(f"  {e['case']} [{e['damage']}] {e['step']}: {e['detail'][:200]}")
    return 0 if set(totals) <= set(GOOD) else 1


def _sibling_name(name):
    """The intact sibling's name: the damaged file's number minus one."""
    import re
    stem, ext = os.path.splitext(name) if "." in name else (name, "")
    m = re.match(r"^(.*?)(\d+)(\D*)$", stem)
    return f"{m.group(1)}{int(m.group(2)) - 1:0{len(m.group(2))}d}{m.group(3)}{ext}"


def _ref(seed_path, fmt):
    import clustertrace as ct
    return _dump(ct.open_snapshot(seed_path, format=fmt))


def _children_cpu():
    import resource
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def markdown(result):
    """The table: cases per format (seed) and outcome."""
    cols = [o for o in ORDER if o in result["outcomes"]]
    out = ["| format (seed) | cases | " + " | ".join(cols) + " |",
           "|---|---|" + "---|" * len(cols)]
    for name, row in result["table"].items():
        tot = {}
        for fam in row.values():
            for k, v in fam.items():
                tot[k] = tot.get(k, 0) + v
        out.append(f"| {name} | {sum(tot.values())} | "
                   + " | ".join(str(tot.get(c, 0)) for c in cols) + " |")
    out.append(f"| all | {result['cases']} | "
               + " | ".join(str(result["outcomes"].get(c, 0)) for c in cols) + " |")
    m = result["machine"]
    out.append("")
    out.append(f"{result['cases']} cases in {result['wall_s']:.0f} s wall, "
               f"{result['cpu_s']:.0f} s CPU; {m['cpu']} ({m['cpu_count']} cores), "
               f"Python {m['python']}, numpy {m['numpy']}, h5py {m['h5py']}, "
               f"HDF5 {m['hdf5']}; load average {m['loadavg'][0]:.1f}.")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
