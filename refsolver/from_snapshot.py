"""Initial conditions from another code's snapshot (issue #21).

``from_snapshot(snapshot, params=None, **overrides)`` turns any snapshot that
`clustertrace.io.open_snapshot` reads (Phantom native and HDF5, sphNG,
GADGET/GIZMO/AREPO, SWIFT, our own format) into a `Problem` the solver runs:
the live gas (positions, velocities, masses, internal energy, smoothing
lengths, ids) and the sinks (positions, velocities, masses, spins, ids) of
the file, in code units (pc, Msun, Myr).  Accreted and dead gas, non-gas
particle types (Phantom dust and boundary particles) and merged sinks are
left out.

The physics the file does not hold comes from ``params`` (default
`SimParams()`); where the file holds a value it is used (table in
docs/problems.md, "from_snapshot"); ``overrides`` (``{"section.key":
value}``, the user's ``--set``/TOML) win over both.  ``problem.info
["parameters"]`` says, for each physics parameter, its value and whether it
was read from the file, given or defaulted.

The run starts at t = 0 from the file's state: ``info["t_file"]`` is the
file's time [Myr], so that output k of the run is at t_file + k dt_out, and
sink formation times are shifted by -t_file.

Registered in `refsolver.problems.PROBLEMS` as ``from_snapshot`` (imported
only when asked for): ``make_problem("from_snapshot", snapshot=PATH, n=...,
seed=...)``.
"""
from __future__ import annotations

import math
import os

import numpy as np
import astropy.units as u
from astropy import constants as const

from clustertrace.core import units as cu
from clustertrace.core.errors import SnapshotError
from clustertrace.core.snapshot import Snapshot

from .params import SimParams
from .problem_base import Problem, ProblemError, check_count, check_positive, check_seed
from .state import State

__all__ = ["PROBLEM_NAME", "TRACKED", "PHANTOM_GMW", "PHANTOM_F_ACC", "from_snapshot", "parameter_report"]

#: Problem name of runs started from a file (stored in the snapshots' metadata).
PROBLEM_NAME = "from_snapshot"
#: Phantom's default mean molecular weight (``gmw``), used with ``temperature``.
PHANTOM_GMW = 2.381
#: Phantom's default inner accretion radius, in units of the accretion radius (``f_acc``).
PHANTOM_F_ACC = 0.8
#: The parameters whose origin ``info["parameters"]`` reports.
TRACKED = ("hydro.eos", "hydro.gamma", "hydro.cs_iso", "hydro.hfact", "hydro.box",
           "gravity.enabled", "gravity.sink_softening",
           "sinks.enabled", "sinks.rho_crit", "sinks.r_out", "sinks.r_in", "sinks.r_crit",
           "cooling.enabled", "extpot.enabled", "output.dt_out", "output.t_end")
#: Neighbours within 2h of the smoothing-length guess when the file holds
#: neither h nor rho (58 for hfact = 1.2).
_K_GUESS = 58

_PHANTOM_EOS = {1: "isothermal", 2: "adiabatic"}
#: Second seed word of the ``perturb`` stream (apart from the subsample's).
_PERTURB_STREAM = 0x7065


def _get(params, key):
    sec, _, name = key.partition(".")
    return getattr(getattr(params, sec), name)


def _code_factor(snap, dim):
    """Code units per file unit of ``dim`` ("length", "mass", "time", "velocity")."""
    un = snap.units
    try:
        if dim == "velocity":
            return _code_factor(snap, "length") / _code_factor(snap, "time")
        target = {"length": cu.LENGTH, "mass": cu.MASS, "time": cu.TIME}[dim]
        return float(u.Quantity(un[dim]).to(target).value)
    except (KeyError, TypeError, ValueError, u.UnitsError):
        raise SnapshotError(snap.path or "<memory>", f"units['{dim}']",
                            f"the file's {dim} unit, found {un.get(dim)!r}") from None


def _u_from_temperature(temperature, mu, gamma):
    """u = k_B T / ((gamma - 1) mu m_H) [(pc/Myr)^2]."""
    cs2 = _cs2_from_temperature(temperature, mu)
    return cs2 / (gamma - 1.0)


def _cs2_from_temperature(temperature, mu):
    """Isothermal c_s^2 = k_B T / (mu m_H) [(pc/Myr)^2]."""
    v_cgs = float(cu.VELOCITY.to(u.cm / u.s))
    return float(const.k_B.cgs.value) * temperature / (mu * cu.M_H_CGS) / v_cgs ** 2


class _Sources:
    """The parameters' values and where each came from."""

    def __init__(self, params, given):
        self.params, self.given = params, dict(given)
        self.table = {key: {"value": _get(params, key), "source": "default", "from": "SimParams"}
                      for key in TRACKED}
        for key in self.given:
            self.table[key] = {"value": None, "source": "given", "from": "overrides"}

    def file(self, key, value, origin):
        """Use the file's ``value`` for ``key`` unless the user gave one."""
        if key in self.given:
            return
        self.params = self.params.updated({key: value}, source=origin)
        self.table[key] = {"value": _get(self.params, key), "source": "file", "from": origin}

    def derived(self, key, value, origin):
        """A value computed from others (e.g. t_end as a multiple of dt_out)."""
        if key in self.given:
            return
        self.params = self.params.updated({key: value}, source=origin)
        self.table[key] = {"value": _get(self.params, key), "source": "derived",
                           "from": origin}

    def finish(self):
        self.params = self.params.updated(self.given, source="overrides")
        for key, row in self.table.items():
            row["value"] = _get(self.params, key)
        return self.params


# ------------------------------------------------------------- the file
def _open(snapshot, format, units):
    if isinstance(snapshot, Snapshot):
        return snapshot
    from clustertrace.io import open_snapshot
    kwargs = {} if units is None else {"units": units}
    return open_snapshot(os.fspath(snapshot), format=format, **kwargs)


def _flag(pset, name):
    return np.asarray(pset[name], dtype=bool) if name in pset else np.zeros(pset.n, bool)


def _live_gas(snap, where, notes):
    """Rows of live gas and the counts left out."""
    gas = snap.gas
    accreted, dead = _flag(gas, "accreted"), _flag(gas, "dead")
    keep = ~accreted & ~dead
    left = {"accreted": int(accreted.sum()), "dead": int((dead & ~accreted).sum())}
    if "itype" in gas:
        itype = np.asarray(gas["itype"])
        other = keep & (np.abs(itype) != 1)
        left["not_gas_itype"] = int(other.sum())
        if other.any():
            kinds = sorted(set(np.abs(itype[other]).tolist()))
            notes.append(f"{where}: {int(other.sum())} particles of Phantom itype {kinds} "
                         "(dust, boundary, ...) left out: the solver has gas only")
        keep &= ~other
    return keep, left


def _require(pset, name, where, what):
    if name not in pset:
        raise SnapshotError(where, f"/{pset.kind}/{name}",
                            f"{what}; present: {', '.join(pset.columns) or 'none'}")
    return np.asarray(pset[name])


def _guess_h(pos, hfact):
    """h = hfact (m/rho)^(1/3) of the k-th neighbour distance [pc]."""
    from scipy.spatial import cKDTree
    k = min(_K_GUESS, len(pos) - 1)
    if k < 1:
        return np.full(len(pos), 1.0)
    d, _ = cKDTree(pos).query(pos, k=k + 1)
    r = d[:, -1]  # k neighbours within r: n = k / (4/3 pi r^3); 2h = r for hfact's N
    return np.maximum(0.5 * r * (hfact / 1.2), 1e-12 * max(np.ptp(pos), 1.0))


def _phantom_header(snap, src, notes):
    """What a Phantom header says about the physics."""
    hdr = snap.meta.get("header", {}) or {}
    where = snap.path or "<memory>"
    ieos = hdr.get("ieos")
    if ieos is not None:
        ieos = int(ieos)
        if ieos in _PHANTOM_EOS:
            src.file("hydro.eos", _PHANTOM_EOS[ieos], f"header ieos = {ieos}")
        elif "hydro.eos" not in src.given:
            raise SnapshotError(where, "header ieos",
                                f"ieos 1 (isothermal) or 2 (adiabatic), found {ieos}: the "
                                "solver has no such equation of state; give hydro.eos "
                                "(and hydro.cs_iso or a temperature) to run it anyway")
    vel = _code_factor(snap, "velocity")
    if ieos == 1 and hdr.get("RK2"):
        cs = math.sqrt(2.0 / 3.0 * float(hdr["RK2"])) * vel   # RK2 = 3/2 polyk, c_s^2 = polyk
        src.file("hydro.cs_iso", cs, f"header RK2 = {float(hdr['RK2']):.6g} (3/2 c_s^2)")
    if ieos == 2 and hdr.get("gamma") and float(hdr["gamma"]) > 1.0:
        src.file("hydro.gamma", float(hdr["gamma"]), f"header gamma = {float(hdr['gamma']):g}")
    hfact = snap.meta.get("hfact", hdr.get("hfact"))
    if hfact:
        src.file("hydro.hfact", float(hfact), f"header hfact = {float(hfact):g}")
    ident = str(snap.meta.get("fileident", hdr.get("fileident", "")))
    if "(" in ident:
        grav = "grav" in ident[ident.find("("):]
        src.file("gravity.enabled", grav, f"fileident {ident[ident.find('('):].split(')')[0]})")
    lo = [hdr.get(k) for k in ("xmin", "ymin", "zmin")]
    hi = [hdr.get(k) for k in ("xmax", "ymax", "zmax")]
    shift = np.zeros(3)
    if all(v is not None for v in lo + hi):
        L = _code_factor(snap, "length")
        box = [(float(b) - float(a)) * L for a, b in zip(lo, hi)]
        grav = src.given.get("gravity.enabled", src.params.gravity.enabled)
        if min(box) > 0 and not grav:
            src.file("hydro.box", box, "header xmin..zmax (periodic run)")
            shift = -np.asarray(lo, dtype=float) * L
        elif min(box) > 0 and "hydro.box" not in src.given:
            notes.append(f"{where}: a periodic run (header xmin..zmax) with self-gravity; the "
                         "solver's gravity is not periodic, so the run has open boundaries "
                         "(give gravity.enabled=false and hydro.box to keep the box)")
    if hdr.get("dtmax"):
        dt = float(hdr["dtmax"]) * _code_factor(snap, "time")
        if dt > 0:
            src.file("output.dt_out", dt, f"header dtmax = {float(hdr['dtmax']):.6g} "
                     "(Phantom's dump interval)")
    if int(hdr.get("iexternalforce", 0) or 0):
        notes.append(f"{where}: header iexternalforce = {hdr['iexternalforce']}: Phantom's "
                     "external forces are not reproduced (extpot stays as given)")
    return shift


def _refsolver_params(snap, src):
    stored = SimParams.from_dict(snap.meta["params"], source=snap.path or "<memory>")
    for key in TRACKED:
        src.file(key, _get(stored, key), "stored run parameters")


# ------------------------------------------------------------------ API
def from_snapshot(snapshot, params: SimParams | None = None, *, n=None, seed=1,
                  temperature=None, mu=PHANTOM_GMW, perturb=0.0, format=None, units=None,
                  **overrides) -> Problem:
    """Initial conditions and run parameters from a snapshot of any readable format.

    Parameters
    ----------
    snapshot : str, os.PathLike or clustertrace.core.snapshot.Snapshot
        The file (opened with `clustertrace.io.open_snapshot`) or an open
        snapshot.
    params : SimParams, optional
        The parameters the file does not set (default `SimParams()`);
        reported as ``"default"``.
    n : int, optional
        Keep a random subset of ``n`` live gas particles (seeded by
        ``seed``), their masses scaled by N_live / n so the gas mass is
        kept and h by (N_live / n)^(1/3).  Default: all.
    seed : int
        Seed of the subsample; stored in ``params.output.seed``.
    temperature : float, optional
        Gas temperature [K]: u = k_B T / ((gamma - 1) mu m_H) replaces the
        file's u (adiabatic), c_s^2 = k_B T / (mu m_H) sets
        ``hydro.cs_iso`` (isothermal, unless given).
    mu : float
        Mean molecular weight [m_H] for ``temperature`` (Phantom's 2.381).
    perturb : float
        Displace every gas particle by ``perturb * h`` times a unit normal
        deviate per coordinate [1, in units of the particle's h], seeded by
        ``seed`` (a stream apart from the subsample's).  For realisations of
        a chaotic run that differ only by a tiny perturbation; 0 (default)
        keeps the file's positions exactly.
    format, units
        Passed to `clustertrace.io.open_snapshot` (``units=`` for files that
        declare none).
    **overrides
        ``{"section.key": value}`` parameters (as ``--set``); they win over
        the file's values.  Pass them as ``**{"sinks.rho_crit": 1e4}``.

    Returns
    -------
    Problem
        ``name`` = `PROBLEM_NAME`; ``state`` at t = 0 (code units: pc, Msun,
        Myr, u in (pc/Myr)^2); ``info`` with ``source``, ``format``,
        ``code``, ``t_file`` [Myr], ``n_file`` (gas rows), ``n``,
        ``left_out`` (counts: accreted, dead, not_gas_itype, merged_sinks,
        subsampled), ``parameters`` ({key: {value, source, from}} for
        `TRACKED`, source one of "file", "given", "derived", "default"),
        ``read``, ``given``, ``defaulted`` (lists of keys), ``shift`` (the
        position offset [pc] applied to put a periodic box at [0, L)),
        ``ids_assigned`` and ``notes``.

    Raises
    ------
    clustertrace.core.errors.SnapshotError
        Naming the file and the field: no gas and no sinks, gas without
        velocities or masses, a Phantom equation of state the solver lacks
        (ieos other than 1 and 2) unless ``hydro.eos`` is given, no internal
        energy for adiabatic gas (no ``u`` and no ``temperature``).
    refsolver.params.ParameterError
        An unknown or ill-typed override.
    refsolver.problem_base.ProblemError
        Bad ``n``, ``seed``, ``temperature`` or ``mu``, or ``output.t_end``
        given that is not a multiple of ``output.dt_out``.
    """
    seed = check_seed(seed)
    mu = check_positive("mu", mu)
    perturb = float(perturb)
    if not (math.isfinite(perturb) and perturb >= 0.0):
        raise ProblemError(f"perturb = {perturb!r}: a finite displacement >= 0 in units of h")
    if temperature is not None:
        temperature = check_positive("temperature", temperature)
    base = SimParams() if params is None else params
    base.updated(overrides, source="overrides")  # unknown keys / bad types fail first
    snap = _open(snapshot, format, units)
    where = snap.path or "<memory>"
    notes: list[str] = []
    src = _Sources(base, overrides)
    code = str(snap.meta.get("code", ""))

    shift = np.zeros(3)
    if code == "refsolver" and "params" in snap.meta:
        _refsolver_params(snap, src)
    elif code == "Phantom":
        shift = _phantom_header(snap, src, notes)

    gas, sinks = snap.gas, snap.sinks
    keep, left = _live_gas(snap, where, notes) if gas.n else (np.zeros(0, bool), {})
    n_live = int(keep.sum())
    if n_live == 0 and sinks.n == 0:
        raise SnapshotError(where, "/gas", "live gas particles or sinks to start from; "
                            f"found {gas.n} gas rows ({left}) and no sinks")
    if gas.n and n_live:
        pos = _require(gas, "pos", where, "gas positions")[keep]
        vel = _require(gas, "vel", where, "gas velocities (a small dump has none: start "
                       "from a full dump)")[keep]
        mass = _require(gas, "mass", where, "gas masses")[keep]
    else:
        pos, vel, mass = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        notes.append(f"{where}: no gas; a run of the {sinks.n} sinks only (gravity)")
    ids_assigned = "id" not in gas
    ids = (np.asarray(gas["id"])[keep] if not ids_assigned
           else np.arange(1, gas.n + 1, dtype=np.int64)[keep])
    if ids_assigned and gas.n:
        notes.append(f"{where}: the file has no gas ids; ids 1..{gas.n} in file order")

    # sinks: what their columns say about the parameters
    live_s = ~_flag(sinks, "merged") if sinks.n else np.zeros(0, bool)
    left["merged_sinks"] = int((~live_s).sum())
    ns = int(live_s.sum())
    if ns:
        src.file("sinks.enabled", True, f"{ns} sinks in the file")
        if "r_acc" in sinks:
            r_acc = np.abs(np.asarray(sinks["r_acc"])[live_s])
            if np.all(r_acc > 0):
                r = float(r_acc.max())
                how = "sink r_acc" + ("" if np.ptp(r_acc) <= 1e-6 * r
                                      else f" (largest of {r_acc.min():.4g}-{r:.4g} pc)")
                src.file("sinks.r_out", r, how)
                if np.ptp(r_acc) > 1e-6 * r:
                    notes.append(f"{where}: sinks have accretion radii {r_acc.min():.4g} to "
                                 f"{r:.4g} pc; the solver has one, {r:.4g} pc")
        r_out = float(src.given.get("sinks.r_out", src.params.sinks.r_out))
        r_in = float(src.params.sinks.r_in)
        if code == "Phantom":
            src.derived("sinks.r_in", PHANTOM_F_ACC * r_out,
                        f"Phantom's default f_acc = {PHANTOM_F_ACC:g} of sinks.r_out")
        elif r_in > r_out:
            src.derived("sinks.r_in", r_out, "at most sinks.r_out")
        if "h_soft" in sinks:
            hs = np.asarray(sinks["h_soft"])[live_s]
            if np.all(hs > 0) and np.ptp(hs) <= 1e-6 * hs.max():
                src.file("gravity.sink_softening", float(hs.max()), "sink h_soft")

    eos = src.given.get("hydro.eos", src.params.hydro.eos)
    gamma = src.given.get("hydro.gamma", src.params.hydro.gamma)
    if temperature is not None and eos == "isothermal":
        src.derived("hydro.cs_iso", math.sqrt(_cs2_from_temperature(temperature, mu)),
                    f"temperature = {temperature:g} K, mu = {mu:g}")

    # internal energy
    if not len(pos):
        uu = np.zeros(0)
    elif temperature is not None and eos == "adiabatic":
        uu = np.full(len(pos), _u_from_temperature(temperature, mu, float(gamma)))
    elif "u" in gas:
        uu = np.asarray(gas["u"])[keep]
    elif eos == "isothermal":
        cs = src.given.get("hydro.cs_iso", src.params.hydro.cs_iso)
        uu = np.full(len(pos), 1.5 * float(cs) ** 2)   # Phantom's and sphNG's 3/2 c_s^2
    else:
        raise SnapshotError(where, "/gas/u",
                            "a specific internal energy for adiabatic gas; the file has none: "
                            "give temperature= (--temperature K), or hydro.eos=isothermal "
                            "with hydro.cs_iso")

    # smoothing lengths
    hfact = float(src.given.get("hydro.hfact", src.params.hydro.hfact))
    if not len(pos):
        h = np.zeros(0)
    elif "h" in gas:
        h = np.abs(np.asarray(gas["h"])[keep])
    elif "rho" in gas:
        h = hfact * (mass / np.asarray(gas["rho"])[keep]) ** (1.0 / 3.0)
        notes.append(f"{where}: no gas h; h = hfact (m/rho)^(1/3)")
    else:
        h = _guess_h(pos, hfact)
        notes.append(f"{where}: no gas h or rho; h guessed from the {_K_GUESS}th neighbour")

    # subsample
    left["subsampled"] = 0
    if n is not None and len(pos):
        n = check_count("n", n, 1)
        if n < len(pos):
            rows = np.sort(np.random.default_rng(seed).choice(len(pos), n, replace=False))
            scale = len(pos) / n
            left["subsampled"] = len(pos) - n
            pos, vel, mass, uu, h, ids = (pos[rows], vel[rows], mass[rows] * scale, uu[rows],
                                         h[rows] * scale ** (1.0 / 3.0), ids[rows])

    if perturb > 0.0 and len(pos):
        kick = np.random.default_rng([seed, _PERTURB_STREAM]).standard_normal(pos.shape)
        pos = pos + perturb * h[:, None] * kick
        notes.append(f"{where}: gas positions displaced by {perturb:g} h x N(0, 1) "
                     f"per coordinate (seed {seed})")

    # sinks
    t_file = float(snap.time)
    if ns:
        s_pos = _require(sinks, "pos", where, "sink positions")[live_s]
        s_vel = _require(sinks, "vel", where, "sink velocities")[live_s]
        s_mass = _require(sinks, "mass", where, "sink masses")[live_s]
        if "spin" in sinks:
            s_spin = np.asarray(sinks["spin"])[live_s]
        elif "spin_specific" in sinks:
            s_spin = np.asarray(sinks["spin_specific"])[live_s] * s_mass[:, None]
        else:
            s_spin = np.zeros((ns, 3))
        s_tf = (np.asarray(sinks["t_form"])[live_s] - t_file if "t_form" in sinks
                else np.zeros(ns))
        top = int(max(ids.max(initial=0), gas.n))
        if "id" in sinks and not np.isin(np.asarray(sinks["id"])[live_s], ids).any():
            s_id = np.asarray(sinks["id"])[live_s]
        else:
            s_id = np.arange(top + 1, top + 1 + ns, dtype=np.int64)
            why = "the file has none" if "id" not in sinks else "the file's clash with gas ids"
            notes.append(f"{where}: sink ids {top + 1}..{top + ns} assigned ({why})")
    else:
        s_pos = s_vel = s_spin = np.zeros((0, 3))
        s_mass = s_tf = np.zeros(0)
        s_id = np.zeros(0, dtype=np.int64)

    # output grid: t_end a whole number of dt_out
    dt_out = float(src.given.get("output.dt_out", src.params.output.dt_out))
    if "output.t_end" in src.given:
        t_end = float(src.given["output.t_end"])
        k = round(t_end / dt_out)
        if k < 0 or abs(k * dt_out - t_end) > 1e-9 * max(t_end, dt_out):
            raise ProblemError(f"output.t_end = {t_end:g} Myr (given) is not a multiple of "
                               f"output.dt_out = {dt_out:g} Myr "
                               f"({src.table['output.dt_out']['source']}: "
                               f"{src.table['output.dt_out']['from']}); give a multiple (e.g. "
                               f"{max(k, 1) * dt_out!r} or {(max(k, 1) + 1) * dt_out!r}), "
                               "or set output.dt_out")
    elif src.table["output.dt_out"]["source"] == "file":
        k = max(1, round(src.params.output.t_end / dt_out))
        src.derived("output.t_end", k * dt_out, f"{k} x output.dt_out")

    params = src.finish()
    params.output.seed = seed
    box = params.hydro.box
    if box is not None:
        b = np.asarray(box, dtype=float)
        pos = np.mod(pos + shift, b)
        s_pos = np.mod(s_pos + shift, b)
    state = State(t=0.0, pos=pos, vel=vel, mass=mass, u=uu, h=h, id=ids,
                  sink_pos=s_pos, sink_vel=s_vel, sink_mass=s_mass, sink_spin=s_spin,
                  sink_id=s_id, sink_t_form=s_tf)
    table = src.table
    info = {"source": where, "format": snap.format, "code": code or None,
            "t_file": t_file, "n_file": int(gas.n), "n": state.n_gas, "n_sinks": state.n_sinks,
            "left_out": left, "parameters": table,
            "read": [k for k in TRACKED if table[k]["source"] == "file"],
            "given": [k for k in TRACKED if table[k]["source"] == "given"],
            "derived": [k for k in TRACKED if table[k]["source"] == "derived"],
            "defaulted": [k for k in TRACKED if table[k]["source"] == "default"],
            "shift": tuple(float(x) for x in shift) if box is not None else (0.0, 0.0, 0.0),
            "ids_assigned": bool(ids_assigned), "temperature": temperature, "mu": mu,
            "options": {"n": n, "seed": seed, "temperature": temperature, "mu": mu,
                        "perturb": perturb},
            "notes": notes}
    desc = (f"initial conditions from {where} ({code or snap.format}, t = {t_file:.6g} Myr): "
            f"{state.n_gas} gas, {state.n_sinks} sinks")
    return Problem(PROBLEM_NAME, desc, state, params, info)


def parameter_report(problem) -> str:
    """The lines ``clustertrace simulate --from`` prints: each tracked
    parameter with its value and origin, then the particles left out and
    the notes.

    Parameters
    ----------
    problem : Problem
        A problem made by `from_snapshot`.

    Returns
    -------
    str
    """
    info = problem.info
    lines = [problem.description]
    for key, row in info["parameters"].items():
        origin = {"file": f"read from the file ({row['from']})",
                  "given": "given", "derived": f"derived ({row['from']})",
                  "default": "default"}[row["source"]]
        lines.append(f"  {key} = {row['value']!r}: {origin}")
    gone = {k: v for k, v in info["left_out"].items() if v}
    if gone:
        lines.append("  left out: " + ", ".join(f"{v} {k.replace('_', ' ')}"
                                                for k, v in gone.items()))
    lines.extend(f"  note: {note}" for note in info["notes"])
    return "\n".join(lines)
