"""A known-answer series for the figure and trace tests: gas clumps that form
sink clusters, two of which merge, with exact event logs.

Three rigid gas clumps (radius 1 pc, ``n_per_clump`` particles of
``m_gas`` Msun): clumps A and B move towards each other along x and stop
when they meet (their clusters merge), clump C stays apart.  In each clump
``sinks_per_clump`` sinks are born (half at snapshot 1, half at snapshot 2)
from the 20 gas particles nearest a point inside 0.25 pc of the clump centre,
and every sink accretes its ``accrete`` nearest gas particles of its own clump
between snapshots.  Everything is logged, so the history is exact and every
sink's mass is known: 20 m_gas at creation + ``accrete`` m_gas per interval.
Gas densities fall off from the clump centre as rho0 / (1 + (r / 0.3 pc)^2).
Not physics: a fixture with answers known by construction.
"""
from __future__ import annotations

import os

import numpy as np
import pandas as pd

from clustertrace.io.ctformat import write_snapshot
from clustertrace.core.snapshot import ACCRETION_COLUMNS, EventLog, Snapshot

CENTRES = np.array([[-2.5, 0.0, 0.0], [2.5, 0.0, 0.0], [0.0, 10.0, 0.0]])
VELOCITIES = np.array([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # pc/Myr
T_MEET = 0.5    # A and B stop when their centres meet (5 pc at 10 pc/Myr)


def centre_at(g, t):
    """Centre of clump ``g`` at time ``t`` [pc]."""
    tt = min(t, T_MEET) if g < 2 else t
    c = CENTRES[g] + VELOCITIES[g] * tt
    if g < 2 and t >= T_MEET:       # keep the two merged clusters 0.3 pc apart
        c = c + np.array([-0.15 if g == 0 else 0.15, 0.0, 0.0])
    return c


def write_cluster_series(folder, *, n_snapshots=8, dt=0.1, n_per_clump=900,
                         sinks_per_clump=8, accrete=6, m_gas=8.0, seed=11):
    """Write the series into ``folder``; return the snapshot paths.

    Sink ids are 1..3 * sinks_per_clump, clump g holding ids
    g * sinks_per_clump + 1 ... (g + 1) * sinks_per_clump.
    """
    rng = np.random.default_rng(seed)
    os.makedirs(folder, exist_ok=True)
    n_gas = 3 * n_per_clump
    clump = np.repeat(np.arange(3), n_per_clump)
    r = rng.random(n_gas) ** (1 / 3)
    d = rng.normal(size=(n_gas, 3))
    offset = r[:, None] * d / np.linalg.norm(d, axis=1)[:, None]
    disp = rng.normal(scale=0.3, size=(n_gas, 3))
    rho0 = n_per_clump * m_gas / (4 / 3 * np.pi)
    gas = {"id": np.arange(1, n_gas + 1, dtype=np.int64), "offset": offset, "clump": clump,
           "disp": disp, "mass": np.full(n_gas, m_gas), "h": np.full(n_gas, 0.1),
           "u": np.full(n_gas, 0.04), "rho": rho0 / (1 + (r / 0.3) ** 2)}
    births = {}
    for g in range(3):
        for j in range(sinks_per_clump):
            births[g * sinks_per_clump + j + 1] = (g, 1 if j < sinks_per_clump // 2 else 2)
    sinks = {"id": [], "clump": [], "offset": [], "mass": [], "t_form": []}
    paths, t_prev = [], -np.inf
    for k in range(n_snapshots):
        t = k * dt
        acc_rows, cre_rows, mem_rows = [], [], []
        for sid, (g, born) in births.items():
            if born != k:
                continue
            target = rng.normal(scale=0.12, size=3)
            mine = np.flatnonzero(gas["clump"] == g)
            take = mine[np.argsort(np.linalg.norm(gas["offset"][mine] - target, axis=1))[:20]]
            m = gas["mass"][take].sum()
            off = (gas["mass"][take, None] * gas["offset"][take]).sum(0) / m
            t_form = t - 0.5 * dt
            for key, val in (("id", sid), ("clump", g), ("offset", off), ("mass", m),
                             ("t_form", t_form)):
                sinks[key].append(val)
            cre_rows.append((sid, int(gas["id"][take[0]]), t_form, len(take)))
            mem_rows += [(sid, int(i)) for i in gas["id"][take]]
            gas = {key: np.delete(val, take, axis=0) for key, val in gas.items()}
        if k > 1:   # sinks born at k = 1 accrete from k = 2 on, and so on
            t_acc = t - 0.5 * dt
            taken = []
            for s, sid in enumerate(sinks["id"]):
                if births[sid][1] >= k:
                    continue
                g = sinks["clump"][s]
                mine = np.setdiff1d(np.flatnonzero(gas["clump"] == g), taken)
                dist = np.linalg.norm(gas["offset"][mine] - sinks["offset"][s], axis=1)
                take = mine[np.argsort(dist)[:accrete]]
                taken += take.tolist()
                for i in take:
                    p = centre_at(g, t_acc) + gas["offset"][i]
                    v = VELOCITIES[g] * (t_acc < T_MEET or g == 2) + gas["disp"][i]
                    acc_rows.append((int(gas["id"][i]), sid, t_acc, *p, *v,
                                     float(gas["mass"][i])))
                sinks["mass"][s] += float(gas["mass"][take].sum())
            gas = {key: np.delete(val, taken, axis=0) for key, val in gas.items()}
        ev = EventLog(
            accretion=pd.DataFrame(acc_rows, columns=ACCRETION_COLUMNS).astype(
                {"gas_id": "int64", "sink_id": "int64"}),
            creation=pd.DataFrame(cre_rows, columns=["sink_id", "protosink_id", "time",
                                                     "n_members"]).astype(
                {"sink_id": "int64", "protosink_id": "int64", "n_members": "int64"}),
            creation_members=pd.DataFrame(mem_rows, columns=["sink_id", "gas_id"]
                                          ).astype("int64"),
            t_start=t_prev, t_end=t)
        gpos = np.array([centre_at(g, t) for g in gas["clump"]]).reshape(-1, 3) + \
            gas["offset"]
        gvel = np.array([VELOCITIES[g] * (t < T_MEET or g == 2) for g in gas["clump"]]
                        ).reshape(-1, 3) + gas["disp"]
        ns = len(sinks["id"])
        spos = (np.array([centre_at(g, t) for g in sinks["clump"]]).reshape(-1, 3)
                + np.array(sinks["offset"]).reshape(-1, 3))
        svel = np.array([VELOCITIES[g] * (t < T_MEET or g == 2) for g in sinks["clump"]]
                        ).reshape(-1, 3) + rng.normal(scale=0.5, size=(ns, 3))
        snap = Snapshot(t, gas={"id": gas["id"], "pos": gpos, "vel": gvel,
                                "mass": gas["mass"], "h": gas["h"], "u": gas["u"],
                                "rho": gas["rho"]},
                        sinks={"id": np.array(sinks["id"], np.int64), "pos": spos,
                               "vel": svel, "mass": np.array(sinks["mass"], float),
                               "t_form": np.array(sinks["t_form"], float),
                               "r_acc": np.full(ns, 0.1), "r_in": np.full(ns, 0.05),
                               "spin": np.zeros((ns, 3))},
                        meta={"code": "clusterseries", "seed": seed})
        path = os.path.join(folder, f"cl_{k:05d}.h5")
        write_snapshot(path, snap, events=ev)
        paths.append(path)
        t_prev = t
    return paths


def final_sink_masses(sinks_per_clump=8, accrete=6, m_gas=8.0, n_snapshots=8):
    """Known final mass of each sink id [Msun]."""
    out = {}
    for g in range(3):
        for j in range(sinks_per_clump):
            born = 1 if j < sinks_per_clump // 2 else 2
            n_acc = max(0, n_snapshots - 1 - born)
            out[g * sinks_per_clump + j + 1] = m_gas * (20 + accrete * n_acc)
    return out
