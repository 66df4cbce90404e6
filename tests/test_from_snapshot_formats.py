"""`from_snapshot` on every readable format (issue #21): one physical state
(an Evrard sphere of 500 particles and two sinks, adiabatic, self-gravity)
written in each format's own units and layout, read back as the same state,
and run for a few steps with mass, momentum and energy conserved.

The writers follow `shared/spec/dump-formats.md` with h5py and the byte
builders of `dumpbuilders` (no reader under test is used to write).  Phantom
native, Phantom HDF5 and our format start from real files in
tests/test_from_snapshot.py.
"""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from clustertrace.core import units as cu
from dumpbuilders import MSUN_G, PC_CM, sphng_dump
from refsolver.from_snapshot import from_snapshot
from refsolver.problems import make_problem
from test_from_snapshot import assert_conserved, run_few

KM = 1.0e5
#: pc/Myr in cm/s
V_CODE = PC_CM / (cu.TIME.to("s"))


@pytest.fixture(scope="module")
def physical():
    """Gas (code units) plus two sinks outside the sphere, at rest."""
    st = make_problem("evrard", n=500, seed=3).state
    sinks = {"pos": np.array([[1.6, 0.0, 0.0], [0.0, -1.7, 0.2]]),
             "vel": np.zeros((2, 3)), "mass": np.array([0.05, 0.03]),
             "r_acc": np.full(2, 0.01)}
    return st, sinks


def write_gadget(path, st, sinks):
    """GADGET-4/GIZMO HDF5: kpc, 1e10 Msun, km/s; sinks in PartType5."""
    ul, um, uv = 1e3 * PC_CM, 1e10 * MSUN_G, KM
    n, ns = st.n_gas, len(sinks["mass"])
    with h5py.File(path, "w") as f:
        hd = f.create_group("Header")
        hd.attrs["NumPart_ThisFile"] = np.array([n, 0, 0, 0, 0, ns], np.int32)
        hd.attrs["NumPart_Total"] = np.array([n, 0, 0, 0, 0, ns], np.uint32)
        hd.attrs["NumPart_Total_HighWord"] = np.zeros(6, np.uint32)
        hd.attrs["MassTable"] = np.zeros(6)
        hd.attrs["Time"] = 0.0
        hd.attrs["Redshift"] = 0.0
        hd.attrs["HubbleParam"] = 1.0
        hd.attrs["NumFilesPerSnapshot"] = np.int32(1)
        hd.attrs["UnitLength_In_CGS"] = ul
        hd.attrs["UnitMass_In_CGS"] = um
        hd.attrs["UnitVelocity_In_CGS"] = uv
        g = f.create_group("PartType0")
        g["Coordinates"] = st.pos * PC_CM / ul
        g["Velocities"] = st.vel * V_CODE / uv
        g["Masses"] = st.mass * MSUN_G / um
        g["ParticleIDs"] = st.id.astype(np.uint64)
        g["SmoothingLength"] = 2.0 * st.h * PC_CM / ul      # kernel support H = 2h
        g["InternalEnergy"] = st.u * V_CODE ** 2 / uv ** 2
        s = f.create_group("PartType5")
        s["Coordinates"] = sinks["pos"] * PC_CM / ul
        s["Velocities"] = sinks["vel"] * V_CODE / uv
        s["Masses"] = sinks["mass"] * MSUN_G / um
        s["ParticleIDs"] = np.arange(ns, dtype=np.uint64) + 10 ** 6
        s["SinkRadius"] = sinks["r_acc"] * PC_CM / ul


def _swift_attrs(ds, e, units):
    ul, um, ut = units
    em, el, et = e
    for key, val in (("U_M", em), ("U_L", el), ("U_t", et), ("U_I", 0), ("U_T", 0)):
        ds.attrs[f"{key} exponent"] = np.array([val], np.float32)
    ds.attrs["a-scale exponent"] = np.array([0.0], np.float32)
    ds.attrs["h-scale exponent"] = np.array([0.0], np.float32)
    ds.attrs["Conversion factor to CGS (not including cosmological corrections)"] = \
        np.array([um ** em * ul ** el * ut ** et])


def write_swift(path, st, sinks):
    """SWIFT: Mpc, 1e10 Msun, a time unit of 0.978 Gyr (km/s velocities); sinks
    in PartType3; SmoothingLengths are SWIFT's (Dehnen & Aly) h, whose
    kernel support gamma h is our 2h."""
    ul, um = 1e6 * PC_CM, 1e10 * MSUN_G
    ut = ul / KM
    units = (ul, um, ut)
    n, ns = st.n_gas, len(sinks["mass"])
    gamma_k = 1.825742
    with h5py.File(path, "w") as f:
        hd = f.create_group("Header")
        hd.attrs["Code"] = np.bytes_("SWIFT")
        hd.attrs["Time"] = np.array([0.0])
        hd.attrs["NumPart_ThisFile"] = np.array([n, 0, 0, ns, 0, 0, 0], np.int64)
        hd.attrs["Dimension"] = np.array([3], np.int32)
        f.create_group("Cosmology").attrs["Cosmological run"] = np.array([0], np.int32)
        for grp in ("Units", "InternalCodeUnits"):
            g = f.create_group(grp)
            g.attrs["Unit mass in cgs (U_M)"] = np.array([um])
            g.attrs["Unit length in cgs (U_L)"] = np.array([ul])
            g.attrs["Unit time in cgs (U_t)"] = np.array([ut])
            g.attrs["Unit current in cgs (U_I)"] = np.array([1.0])
            g.attrs["Unit temperature in cgs (U_T)"] = np.array([1.0])
        f.create_group("HydroScheme").attrs["Kernel gamma"] = np.array([gamma_k], np.float32)
        g = f.create_group("PartType0")
        v = ul / ut
        for name, data, e in (("Coordinates", st.pos * PC_CM / ul, (0, 1, 0)),
                              ("Velocities", st.vel * V_CODE / v, (0, 1, -1)),
                              ("Masses", st.mass * MSUN_G / um, (1, 0, 0)),
                              ("SmoothingLengths", 2.0 * st.h / gamma_k * PC_CM / ul,
                               (0, 1, 0)),
                              ("InternalEnergies", st.u * V_CODE ** 2 / v ** 2, (0, 2, -2))):
            _swift_attrs(g.create_dataset(name, data=data), e, units)
        g["ParticleIDs"] = st.id.astype(np.uint64)
        s = f.create_group("PartType3")
        for name, data, e in (("Coordinates", sinks["pos"] * PC_CM / ul, (0, 1, 0)),
                              ("Velocities", sinks["vel"] * V_CODE / v, (0, 1, -1)),
                              ("Masses", sinks["mass"] * MSUN_G / um, (1, 0, 0))):
            _swift_attrs(s.create_dataset(name, data=data), e, units)
        s["ParticleIDs"] = np.arange(ns, dtype=np.uint64) + 10 ** 6


def write_sphng(path, st, sinks):
    """sphNG full dump (byte-built): udist 1e16 cm, umass 1 Msun, utime 1e12 s;
    sinks are rows with iphase 1."""
    udist, umass, utime = 1.0e16, MSUN_G, 1.0e12
    n, ns = st.n_gas, len(sinks["mass"])
    ntot = n + ns
    L, V = PC_CM / udist, V_CODE / (udist / utime)
    t = {"udist": udist, "umass": umass, "utime": utime, "gt": 0.0,
         "iphase": np.r_[np.zeros(n, np.int8), np.ones(ns, np.int8)],
         "iunique": np.r_[st.id, st.id.max() + 1 + np.arange(ns)],
         "m": np.r_[st.mass, sinks["mass"]] * MSUN_G / umass,
         "h": np.r_[st.h, sinks["r_acc"]] * L,
         "u": np.r_[st.u, np.zeros(ns)] * V ** 2,
         "rho": np.ones(ntot, np.float32), "sink_rows": np.arange(n, ntot),
         "spinx": np.zeros(ns), "n": n, "nsink": ns, "ntot": ntot}
    pos = np.r_[st.pos, sinks["pos"]] * L
    vel = np.r_[st.vel, sinks["vel"]] * V
    for k, c in enumerate("xyz"):
        t[c], t["v" + c] = pos[:, k], vel[:, k]
    with open(path, "wb") as fh:
        fh.write(sphng_dump(t))


WRITERS = {"gadget": (write_gadget, "g.hdf5", 1e-6), "swift": (write_swift, "s.hdf5", 1e-6),
           "sphng": (write_sphng, "SNAP001", 1e-12)}


@pytest.mark.parametrize("fmt", sorted(WRITERS))
def test_start_from_each_format_and_conserve(tmp_path, physical, fmt):
    st, sinks = physical
    write, name, rtol = WRITERS[fmt]
    path = tmp_path / name
    write(str(path), st, sinks)
    prob = from_snapshot(str(path), **{"hydro.eos": "adiabatic", "hydro.gamma": 5.0 / 3.0,
                                       "gravity.enabled": True})
    got = prob.state
    assert got.n_gas == st.n_gas and got.n_sinks == 2, prob.info
    order = np.argsort(got.id)
    np.testing.assert_array_equal(got.id[order], st.id)
    for name_, a, b in (("pos", got.pos[order], st.pos), ("vel", got.vel[order], st.vel),
                        ("mass", got.mass[order], st.mass), ("u", got.u[order], st.u),
                        ("h", got.h[order], st.h)):
        np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * np.abs(b).max(),
                                   err_msg=f"{fmt} {name_}")
    np.testing.assert_allclose(np.sort(got.sink_mass), np.sort(sinks["mass"]), rtol=rtol)
    final, e0, e1 = run_few(prob, tmp_path, outputs=1, **{"output.dt_out": 1.0})
    assert final.step > 3
    # the sphere starts at rest: momentum against the sum of m |v| it reaches
    mv = float((final.mass * np.linalg.norm(final.vel, axis=1)).sum())
    assert_conserved(prob, final, p_tol=1e-3, p_scale=mv)
    assert abs(e1 - e0) <= 5e-3 * abs(e0)
