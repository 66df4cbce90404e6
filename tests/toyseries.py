"""Test fixture: a small, seeded snapshot series with exact event logs, made without the solver.

Gas particles fill a uniform sphere; at each step some gas particles fall into
the nearest of a few sinks (the sink takes their mass and momentum and moves to
the centre of mass) and, at chosen steps, a new sink forms from the densest
gas.  Every accretion and creation is logged, so the series exercises the
format, the readers and the event logs end to end.  This stands in for the
reference solver's output until that exists; it is not physics.
"""
from __future__ import annotations

import os

import numpy as np
import pandas as pd

from clustertrace.io.ctformat import write_snapshot
from clustertrace.core.snapshot import (ACCRETION_COLUMNS, EventLog, Snapshot)


def write_toy_series(folder, *, n_gas=2000, n_snapshots=6, dt=0.1, seed=42,
                     sink_births=(1, 2, 2, 3), accrete_per_step=150,
                     radius=1.0, m_gas=0.01):
    """Write a toy series into ``folder`` and return the file paths.

    Parameters
    ----------
    folder : str
        Output folder (created).
    n_gas : int
        Initial gas particles.
    n_snapshots : int
        Snapshots written, at t = 0, dt, 2 dt, ... [Myr].
    dt : float
        Time between snapshots [Myr].
    seed : int
        Seed of the random generator.
    sink_births : sequence of int
        Snapshot index at which each sink is born (one entry per sink).
    accrete_per_step : int
        Gas particles accreted between consecutive snapshots.
    radius : float
        Radius of the gas sphere [pc].
    m_gas : float
        Gas particle mass [Msun].
    """
    rng = np.random.default_rng(seed)
    os.makedirs(folder, exist_ok=True)
    r = radius * rng.random(n_gas) ** (1 / 3)
    v = rng.normal(size=(n_gas, 3))
    pos = r[:, None] * v / np.linalg.norm(v, axis=1)[:, None]
    vel = rng.normal(scale=0.5, size=(n_gas, 3))
    gas = {"id": np.arange(1, n_gas + 1, dtype=np.int64), "pos": pos, "vel": vel,
           "mass": np.full(n_gas, m_gas), "h": np.full(n_gas, 0.1),
           "u": np.full(n_gas, 0.04), "rho": np.full(n_gas, n_gas * m_gas /
                                                       (4 / 3 * np.pi * radius**3))}
    sinks = {k: np.zeros((0, 3)) if k in ("pos", "vel", "spin") else np.zeros(0)
             for k in ("pos", "vel", "mass", "t_form", "r_acc", "r_in", "spin")}
    sinks["id"] = np.zeros(0, dtype=np.int64)
    paths = []
    t_prev = -np.inf
    for k in range(n_snapshots):
        t = k * dt
        acc_rows, cre_rows, mem_rows = [], [], []
        for sid, born in enumerate(sink_births, start=1):
            if born != k:
                continue
            # the sink forms from the gas particle nearest the origin offset
            centre = rng.normal(scale=0.3 * radius, size=3)
            d = np.linalg.norm(gas["pos"] - centre, axis=1)
            take = np.argsort(d)[:20]
            proto = gas["id"][take[0]]
            m = gas["mass"][take].sum()
            com = (gas["mass"][take, None] * gas["pos"][take]).sum(0) / m
            cv = (gas["mass"][take, None] * gas["vel"][take]).sum(0) / m
            new = {"id": sid, "pos": com, "vel": cv, "mass": m,
                   "t_form": t - 0.5 * dt, "r_acc": 0.1, "r_in": 0.05,
                   "spin": np.zeros(3)}
            sinks = {key: np.concatenate([sinks[key], np.asarray(new[key])[None]])
                     for key in sinks}
            cre_rows.append((sid, proto, t - 0.5 * dt, len(take)))
            mem_rows += [(sid, g) for g in gas["id"][take]]
            gas = {key: np.delete(val, take, axis=0) for key, val in gas.items()}
        if len(sinks["id"]) and k > 0:
            # nearest-sink accretion of the closest particles
            d = np.linalg.norm(gas["pos"][:, None, :] - sinks["pos"][None], axis=2)
            near = d.min(axis=1)
            take = np.argsort(near)[:accrete_per_step]
            owner = d[take].argmin(axis=1)
            t_acc = t - dt * rng.random(len(take))
            for j, i in enumerate(take):
                s = owner[j]
                acc_rows.append((gas["id"][i], sinks["id"][s], t_acc[j],
                                 *gas["pos"][i], *gas["vel"][i], gas["mass"][i]))
            for s in range(len(sinks["id"])):
                sel = take[owner == s]
                if not len(sel):
                    continue
                mg = gas["mass"][sel]
                msum = sinks["mass"][s] + mg.sum()
                sinks["pos"][s] = (sinks["mass"][s] * sinks["pos"][s]
                                   + (mg[:, None] * gas["pos"][sel]).sum(0)) / msum
                sinks["vel"][s] = (sinks["mass"][s] * sinks["vel"][s]
                                   + (mg[:, None] * gas["vel"][sel]).sum(0)) / msum
                sinks["mass"][s] = msum
            gas = {key: np.delete(val, take, axis=0) for key, val in gas.items()}
        # move everything ballistically to the next time
        ev = EventLog(
            accretion=pd.DataFrame(acc_rows, columns=ACCRETION_COLUMNS).astype(
                {"gas_id": "int64", "sink_id": "int64"}),
            creation=pd.DataFrame(cre_rows, columns=["sink_id", "protosink_id",
                                                     "time", "n_members"]).astype(
                {"sink_id": "int64", "protosink_id": "int64", "n_members": "int64"}),
            creation_members=pd.DataFrame(mem_rows, columns=["sink_id", "gas_id"]
                                          ).astype("int64"),
            t_start=t_prev, t_end=t)
        snap = Snapshot(t, gas=gas, sinks=sinks,
                        meta={"code": "toyseries", "seed": seed})
        path = os.path.join(folder, f"toy_{k:05d}.h5")
        write_snapshot(path, snap, events=ev)
        paths.append(path)
        gas["pos"] = gas["pos"] + dt * gas["vel"] * 0.1
        t_prev = t
    return paths
