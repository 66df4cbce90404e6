"""Synthetic N-body scenarios of the association tests (code units pc, Msun, Myr).

``tag`` of each sink (`clustertrace.synthetic.SinkSet`) is the ground truth:

0. L, the loose subcluster: 80 sinks, 3000 Msun, Plummer a = 2 pc truncated
   at 2.5 a, velocities 0.4 x virial (sub-virial, so it collapses: the
   sinks-only half-mass radius falls from 2.4 pc to about 0.9 pc by 1.8 Myr);
   at rest at the origin.
1. A and 2. B, two massive bound clusters: 100 sinks, 10000 Msun, a = 0.4 pc,
   virial, flying past L on opposite sides: A from (-12, +b, 0) pc at
   (+4, 0, 0) pc/Myr, B from (+12, -b, 0) pc at (-4, 0, 0) pc/Myr, so both
   pass L near t = 3 Myr at about b (their tidal fields add along y).
3. C, a distant bound cluster of similar mass to L: 60 sinks, 2500 Msun,
   a = 0.3 pc, virial, at (0, 0, 30) pc.

``b = 4.5`` pc tears L apart after its maximum compactness; ``b = 8`` pc
leaves it bound; ``perturbers=False`` is an isolated collapsing sphere (and
C).  Integrated by `clustertrace.synthetic.nbody_leapfrog` (Plummer
softening 0.02 pc, step 0.004 Myr) to 6 Myr, a snapshot every 0.1 Myr.

The system is chaotic: a relative change of 1e-15 in the initial positions
moves the bodies by about 0.4 pc at 1 Myr and 3.4 pc at 1.5 Myr, so another
BLAS kernel, CPU or numpy release integrates another *realisation* of the same
scenario.  Tests therefore assert the detector's verdict and bounds measured
over many realisations (``python tests/scenario_spread.py`` measures them),
and run on at least two: the scenario as built (``perturb=0``) and with its
initial positions and velocities multiplied by ``1 + perturb * u``, ``u``
uniform in [-1, 1] from a fixed seed (`REALISATIONS`).
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from clustertrace import synthetic as sy
from clustertrace.core.snapshot import Snapshot

T_END = 6.0
DT_OUT = 0.1
M_L, M_A, M_C = 3000.0, 10000.0, 2500.0
#: the realisations every verdict test runs on (relative perturbation of the ICs)
REALISATIONS = (0.0, 1e-12)


def bodies(b=4.5, *, perturbers=True, speed=4.0, t_pass=3.0, seed=1, perturb=0.0,
           perturb_seed=0):
    """The sinks at t = 0 (`SinkSet`, ``tag`` as in the module docstring).

    ``perturb`` > 0 multiplies every position and velocity component by
    ``1 + perturb * u`` (``u`` uniform in [-1, 1], seed ``perturb_seed``):
    another realisation of the same scenario.
    """
    loose = sy.plummer_sphere(80, M_L, 2.0, r_max=2.5, tag=0, seed=seed)
    loose.vel *= 0.4
    parts = [loose]
    if perturbers:
        x0 = speed * t_pass
        parts.append(sy.plummer_sphere(100, M_A, 0.4, centre=(-x0, b, 0.0),
                                       bulk_velocity=(speed, 0.0, 0.0), tag=1, seed=seed + 1))
        parts.append(sy.plummer_sphere(100, M_A, 0.4, centre=(x0, -b, 0.0),
                                       bulk_velocity=(-speed, 0.0, 0.0), tag=2, seed=seed + 2))
    parts.append(sy.plummer_sphere(60, M_C, 0.3, centre=(0.0, 0.0, 30.0), tag=3,
                                   seed=seed + 3))
    al = sy.concat(*parts)
    if perturb:
        rng = np.random.default_rng(perturb_seed)
        al.pos *= 1.0 + perturb * rng.uniform(-1.0, 1.0, al.pos.shape)
        al.vel *= 1.0 + perturb * rng.uniform(-1.0, 1.0, al.vel.shape)
    return al


def run(b=4.5, *, perturbers=True, t_end=T_END, dt_out=DT_OUT, dt=0.004, perturb=0.0,
        perturb_seed=0):
    """Integrate the scenario (``perturb``, ``perturb_seed`` as in `bodies`).

    Returns
    -------
    sinks : SinkSet
        Initial state (``tag`` = ground truth).
    snaps : list of Snapshot
        One per ``dt_out`` from 0 to ``t_end``, sink ids 0..N-1.
    """
    al = bodies(b, perturbers=perturbers, perturb=perturb, perturb_seed=perturb_seed)
    ts, P, V = sy.nbody_leapfrog(al.pos, al.vel, al.mass, t_end=t_end, dt=dt,
                                 softening=0.02,
                                 out_times=np.arange(0.0, t_end + 1e-9, dt_out))
    ids = np.arange(len(al.mass), dtype=np.int64)
    snaps = [Snapshot(float(t), sinks={"id": ids, "pos": P[k], "vel": V[k], "mass": al.mass})
             for k, t in enumerate(ts)]
    return al, snaps


# --------------------------------------------------------------------------
# a small series with gas and an accretion history
# --------------------------------------------------------------------------
SINK_IDS = np.arange(100, 105)
T_FORM = np.array([0.5, 0.5, 1.5, 1.5, 2.5])
GAS_PER_SINK = 4          # protosink + 1 more at creation, then 2 accreted later


def forming_series(seed=3):
    """Five sinks forming from gas between 0.5 and 2.5 Myr, snapshots at 0, 1, 2, 3 Myr.

    Each sink i is made of four 1-Msun gas particles (ids 1000 + 4 i ..
    1003 + 4 i): the protosink and one more at formation, then one each at
    t_form + 0.7 and t_form + 1.2 Myr (the last of sink 104 after the last
    snapshot).  Twenty other gas particles (ids 2000..2019) are never
    accreted.  Sinks sit at the protosink's position; gas does not move.

    Returns
    -------
    snaps : list of Snapshot
    history : AccretionHistory
    gas_pos : dict
        Gas id -> position [pc].
    """
    from clustertrace import AccretionHistory

    rng = np.random.default_rng(seed)
    rows, creation, gas_pos = [], [], {}
    for i, (s, tf) in enumerate(zip(SINK_IDS, T_FORM)):
        centre = rng.uniform(-3.0, 3.0, 3)
        gids = 1000 + GAS_PER_SINK * i + np.arange(GAS_PER_SINK)
        for g, t in zip(gids, (tf, tf, tf + 0.7, tf + 1.2)):
            rows.append({"gas_id": int(g), "sink_id": int(s), "time": float(t), "mass": 1.0})
            gas_pos[int(g)] = centre + (0 if g == gids[0] else rng.normal(0, 0.5, 3))
        creation.append({"sink_id": int(s), "protosink_id": int(gids[0]), "time": float(tf)})
    for g in range(2000, 2020):
        gas_pos[g] = rng.uniform(-8.0, 8.0, 3)
    table = pd.DataFrame(rows)
    history = AccretionHistory(table, pd.DataFrame(creation))
    t_acc = dict(zip(table["gas_id"], table["time"]))
    snaps = []
    for t in (0.0, 1.0, 2.0, 3.0):
        gids = np.array([g for g in sorted(gas_pos) if t_acc.get(g, np.inf) > t], np.int64)
        formed = T_FORM <= t
        smass = np.array([float(((table["sink_id"] == s) & (table["time"] <= t)).sum())
                          for s in SINK_IDS[formed]])
        spos = np.array([gas_pos[1000 + GAS_PER_SINK * i] for i in np.flatnonzero(formed)]
                        ).reshape(-1, 3)
        gp = np.array([gas_pos[g] for g in gids]).reshape(-1, 3)
        snaps.append(Snapshot(t, gas={"id": gids, "pos": gp, "vel": np.zeros_like(gp),
                                      "mass": np.ones(len(gids))},
                              sinks={"id": SINK_IDS[formed].astype(np.int64), "pos": spos,
                                     "vel": np.zeros_like(spos), "mass": smass}))
    return snaps, history, gas_pos
