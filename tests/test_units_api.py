"""Units at every public function of the analysis library (issue #20).

Every public name of the analysis modules (``clustertrace/*.py``, by their
``__all__``) and every lazy name of ``clustertrace`` is either

- in `CASES`: it carries units (``fn.code_units``, published by
  `clustertrace.core.units.code_units`), and is called once with plain
  numbers in code units and once with the unit-carrying arguments given as
  Quantities in other units (km, kg, yr, km/s, g/cm^3, ...): the results must
  agree to round-off, and a wrong dimension must raise `UnitConversionError`
  naming the argument; or
- in `UNIT_FREE`: it takes no unit-carrying argument, with the reason.

A public callable in neither fails `test_every_public_callable_is_covered`,
so a new function cannot escape.
"""
from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil

import astropy.units as u
import networkx as nx
import numpy as np
import pandas as pd
import pytest

import clustertrace
from clustertrace import synthetic
from clustertrace.core import units as cu
from clustertrace.core.snapshot import Snapshot
from clustertrace.history import AccretionHistory
from clustertrace.io import open_series
from toyseries import write_toy_series

#: Modules without ``__all__`` whose public names are listed here instead.
NO_ALL = {}


def _analysis_modules():
    names = [m.name for m in pkgutil.iter_modules(clustertrace.__path__)
             if not m.ispkg and not m.name.startswith("_")]
    return {n: importlib.import_module(f"clustertrace.{n}") for n in sorted(names)}


def public_callables():
    """``"module.name" -> object`` of every public callable of the analysis library."""
    out, seen = {}, {}
    for mname, mod in _analysis_modules().items():
        if hasattr(mod, "__all__"):
            names = mod.__all__
        else:
            assert mname in NO_ALL, f"clustertrace.{mname} has no __all__"
            names = [n for n, o in vars(mod).items() if not n.startswith("_")
                     and callable(o) and getattr(o, "__module__", None) == mod.__name__]
        for n in names:
            obj = getattr(mod, n)
            if callable(obj):
                out[f"{mname}.{n}"] = obj
                seen[id(obj)] = f"{mname}.{n}"
    for n in clustertrace.__all__:
        obj = getattr(clustertrace, n)
        if callable(obj) and not inspect.ismodule(obj) and id(obj) not in seen:
            out[f"clustertrace.{n}"] = obj
    return out


_RESULT = "result container (built by the library from code-unit arrays)"
_TABLES = "takes tables/snapshots/series whose columns are in code units by construction"
UNIT_FREE = {
    "associations.AssociationResult": _RESULT,
    "associations.running_median": "generic values and a window in snapshots; the result "
                                   "is in the unit of the values",
    "associations.system_evidence": _TABLES + "; thresholds via DetectorParameters (in CASES)",
    "associations.final_host": "trace, sink ids and a table: no quantity",
    "associations.choose_comparisons": "diagnostics, ids, a snapshot index: no quantity",
    "associations.detect_associations": _TABLES + "; thresholds via DetectorParameters",
    "associations.chosen_system": "a table and a system name",
    "calibration.PhiBgCalibration": _RESULT,
    "calibration.calibrate_phi_bg": _TABLES + " (potential_change_data); the other "
                                    "arguments are counts and dimensionless",
    "diagnostics.SystemDiagnostics": _RESULT,
    "diagnostics.traced_systems": "a TraceResult and sink ids",
    "diagnostics.system_map_table": _TABLES + "; snapshot indices and a count",
    "findings.Finding": _RESULT,
    "findings.bootstrap_interval": "a generic sample and statistic; the interval is in the "
                                   "statistic's unit",
    "findings.spearman": "ranks only: any units",
    "findings.rayleigh_test": "directions only: any unit of the vectors",
    "findings.cluster_onset": _TABLES,
    "findings.clustered_fraction_plateau": _TABLES,
    "findings.reservoir_extent": _TABLES,
    "findings.sfe_per_free_fall": _TABLES,
    "findings.core_timescale": _TABLES,
    "findings.mass_trend": "a key, masses [Msun] as plain numbers and a rank-only quantity "
                           "(the rule uses mass ratios and ranks only)",
    "findings.mass_radius": "masses [Msun] and radii [pc] as plain numbers; ranks only",
    "findings.age_spread": _TABLES + "; times [Myr] read from the same tables",
    "findings.angular_momentum_directions": "directions only: any unit of the vectors",
    "findings.association_expansion": _TABLES + "; t_end [Myr] read from the same tables",
    "findings.sink_reservoir_scale": _TABLES,
    "findings.low_density_flow": _TABLES,
    "findings.accretion_densities": _TABLES,
    "findings.tidal_unbinding": _TABLES,
    "findings.sink_formation_mass": _TABLES + "; r_acc [pc] and mass_bins [Msun] read from "
                                    "the same tables' attrs",
    "findings.shock_velocity": _TABLES + " (v_y in km/s, as the map table stores it)",
    "findings.continuous_accretion": _TABLES + "; t_end [Myr] read from the same tables",
    "findings.cluster_count": "a table of traced clusters: only its length counts",
    "findings.density_slope": _TABLES + "; a dimensionless log-log slope",
    "findings.merger_age_spread": "age dispersions [Myr] and merger counts as plain numbers; "
                                  "ranks only",
    "energies.TidalEnergy": _RESULT,
    "finder.ClusterResult": _RESULT,
    "history.AccretionHistory": "edited in parallel (history.py, #20); takes the accretion "
                                "tables (code units, as the readers' event logs give them)",
    "ids.rows_of": "integer ids only",
    "ids.label_array": "integer ids and labels only",
    "maps.projected_kernel": "dimensionless q = R / h",
    "maps.ColumnDensityMap": _RESULT,
    "properties.local_density_bias": "neighbour ranks only",
    "properties.fit_power_law_slope": "generic log-log fit of any x, y (dimensionless slope)",
    "property_tables.sink_table": _TABLES + "; neighbour ranks, mu in m_H",
    "property_tables.cluster_table": _TABLES + "; mass_range is a mass fraction",
    "property_tables.cluster_reservoir_table": _TABLES + "; mass_range is a mass fraction",
    "property_tables.totals_table": _TABLES,
    "property_tables.accretion_distance_table": _TABLES + " (history, a track table)",
    "reservoirs.reservoir_table": _TABLES,
    "reservoirs.reservoir_state": _TABLES + "; column names",
    "summary.describe_snapshot": "text summary of a snapshot",
    "summary.describe_series": "text summary of a series",
    "summary.absent_lines": "text: the column names a snapshot lacks",
    "synthetic.SinkSet": _RESULT,
    "synthetic.concat": "concatenates SinkSets",
    "tidal.TidalForces": _RESULT,
    "tidal.TidalTable": _RESULT,
    "timescales.timescale_table": _TABLES + "; mu in m_H",
    "sink_growth.first_sink": "a growth table (times in code units by construction)",
    "sink_growth.time_to_fraction": "a growth table and a mass fraction (times in code "
                                    "units by construction)",
    "tracing.trace_labels": _TABLES + " (per-snapshot label tables); counts and fractions",
    "tracing.TraceResult": _RESULT,
    # the reconstruction and sink identity take snapshots (code units by the
    # readers); their tolerances are dimensionless (pos_tol, max_tol in units
    # of max(r_acc, |v| dt), tol in units of r_acc, mass_tol a fraction)
    "reconstruct.Reconstruction": _RESULT,
    "reconstruct.assigned_warning": "a mass fraction only",
    **{f"reconstruct.{n}": "takes snapshots; tolerances are dimensionless"
       for n in ("assign_accretion", "reconstruct")},
    **{f"sink_identity.{n}": "takes snapshots or sink sets; tolerances are dimensionless"
       for n in ("match_sinks", "find_mergers", "sink_identities", "merged_mask",
                 "sink_velocities", "accretion_radii")},
    "sink_identity.SinkTracks": "a sink track table (code units, as the readers give it)",
    "sink_identity.chain_ids": "a match array and integer ids only",
    "assignment.capacitated_assignment": "indices, dimensionless costs and integer "
                                         "capacities only",
    "assignment.slot_assignment_dense": "indices, dimensionless costs and integer "
                                        "capacities only",
    "reconstruct_validation.accuracy": "a Reconstruction and a truth table",
    "reconstruct_validation.validate_reconstruction": "a series with event logs; "
                                                      "counts and flags",
    "clustertrace.ClustertraceError": "exception (message arguments)",
    "clustertrace.FormatError": "exception (message arguments)",
    "clustertrace.SnapshotError": "exception (message arguments)",
    "clustertrace.EventLog": "tables in code units (the solver's and readers' logs)",
    "clustertrace.ParticleSet": "columns by mapping: Quantity columns are converted by the "
                                "snapshot schema (test_snapshot_columns_accept_quantities)",
    "clustertrace.Snapshot": "time converted by to_code, columns by ParticleSet "
                             "(test_snapshot_columns_accept_quantities)",
    "clustertrace.SnapshotSeries": "paths and header times read from files",
    "clustertrace.open_series": "paths",
    "clustertrace.open_snapshot": "a path",
    "clustertrace.write_snapshot": "a path and a Snapshot",
}

# ---------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------


def _sink_series(n_snap=3, seed=5):
    """Clumpy sinks drifting with their velocities: in-memory Snapshots."""
    s = synthetic.clumpy_population(240, clump_size=40, sink_mass=10.0, a=0.08,
                                    spacing=4.0, seed=seed)
    ids = np.arange(1, len(s.mass) + 1, dtype=np.int64)
    snaps = []
    for k in range(n_snap):
        t = 0.05 * k
        snaps.append(Snapshot(t, sinks={"id": ids, "pos": s.pos + s.vel * t, "vel": s.vel,
                                        "mass": s.mass}))
    return s, snaps


class Data:
    pass


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    rng = np.random.default_rng(20)
    d = Data()
    d.pos = rng.normal(size=(40, 3))
    d.vel = rng.normal(scale=0.5, size=(40, 3))
    d.mass = rng.uniform(0.5, 2.0, 40)
    d.h = rng.uniform(0.1, 0.3, 40)
    d.u = rng.uniform(0.01, 0.1, 40)
    d.ext_pos = rng.normal(size=(30, 3)) + 4.0
    d.ext_mass = rng.uniform(0.5, 2.0, 30)
    d.r = rng.uniform(0.01, 1.0, 25)
    d.hr = rng.uniform(0.05, 0.5, 25)
    d.clumps, d.sink_snaps = _sink_series()
    folder = tmp_path_factory.mktemp("units_api_toy")
    write_toy_series(str(folder), n_gas=500, n_snapshots=4, accrete_per_step=60)
    d.series = open_series(str(folder))
    d.history = AccretionHistory.from_series(d.series)
    d.first, d.last = d.series[0], d.series[len(d.series) - 1]
    from clustertrace import potentials, reservoirs, timescales, property_tables
    d.change = potentials.potential_change_data(d.sink_snaps)
    d.profiles = reservoirs.presink_profiles(d.series, d.history, method="direct")
    d.res_table = reservoirs.reservoir_table(d.series, d.history)
    d.ts_table = timescales.timescale_table(d.first, d.history)
    d.sink_rows = property_tables.sink_table([d.last], d.history)
    d.labels = pd.DataFrame({"time": [0.0, 0.0, 0.1], "sink_id": [1, 2, 1],
                             "cluster_id": [0, 0, -1]})
    return d


# "module.name" -> list of calls (args, kwargs), all in code units.  Between
# them the calls pass every argument in the function's code_units.
def _cases(d):
    p, v, m, h = d.pos, d.vel, d.mass, d.h
    ep, em = d.ext_pos, d.ext_mass
    c = d.clumps
    tidal = dict(softening=0.01, external_softening=0.02, radius=6.0, G=cu.G)
    fof_labels = clustertrace.finders_alt.fof_labels(c.pos, linking_length=0.3)[0]
    times = np.linspace(0.0, 2.0, 11)
    vals = np.sin(3 * times) + 0.5
    return {
        "associations.DetectorParameters": [
            ((), dict(min_expansion_time=0.4, min_tidal_time=0.3, final_window=0.6))],
        "associations.snapshot_weights": [((times, 0.5), {})],
        "associations.time_above": [((times, vals, 0.8, 0.3), {})],
        "associations.longest_time_above": [((times, vals, 0.8, 0.3), {})],
        "calibration.phi_bg_from_depth": [((c.pos, c.mass), dict(r_pot_out=1.5, epsilon=0.04))],
        "diagnostics.hmr_is_defined": [((m,), {})],
        "diagnostics.rule_half_mass_radius": [((p, m), {})],
        "diagnostics.density_inside_half_mass": [((10.0, 0.5), {})],
        "diagnostics.system_diagnostics": [
            ((d.sink_snaps, {"a": np.arange(1, 41), "b": np.arange(41, 81)}),
             dict(external_radius=5.0, softening=0.01))],
        "energies.kinetic_energy": [((m, v), {})],
        "energies.gravitational_energy_pairwise": [((p, m, 0.01), dict(G=cu.G))],
        "energies.gravitational_energy_spherical": [((p, m), dict(softening=0.01, G=cu.G))],
        "energies.tidal_energy_vector": [((p, m, ep, em), tidal)],
        "energies.tidal_energy_pairwise": [((p, m, ep, em), tidal)],
        "energies.tidal_energy_spherical": [((p, m, ep, em), dict(r_half=0.8, radius=6.0,
                                                                   G=cu.G))],
        "energies.binding_ratios": [((3.0, -5.0, 1.0), {})],
        "energies.system_energetics": [((p, v, m, ep, em), dict(tidal, r_half=0.8))],
        "finder.FinderParameters": [((), dict(phi_bg=-2e11, r_pot_out=1.5, epsilon=0.04))],
        "finder.find_clusters": [
            ((c.pos, c.mass, c.vel), dict(phi_bg=-5e10, r_pot_out=1.5, epsilon=0.04)),
            ((c.pos, c.mass, c.vel), dict(method="fof", linking_length=0.3, epsilon=0.04))],
        "finder.find_clusters_snapshot": [
            ((d.sink_snaps[0],), dict(phi_bg=-5e10, r_pot_out=1.5, epsilon=0.04)),
            ((d.sink_snaps[0],), dict(method="fof", linking_length=0.3))],
        "finder.is_bound": [((p, v, m, 0.05), {})],
        "finder.apply_cuts": [((fof_labels, c.pos, c.mass, c.vel), dict(epsilon=0.05))],
        "finder.cluster_table": [((fof_labels, c.pos, c.mass, c.vel), {})],
        "finders_alt.fof_labels": [((p,), dict(linking_length=0.4, min_members=3))],
        "finders_alt.hdbscan_labels": [((p,), {})],
        "finders_alt.default_linking_length": [((p,), {})],
        "gravity.system_gravity": [((p, m, h), dict(targets=ep, target_softening=0.02,
                                                     G=cu.G))],
        "gravity.potential_energy": [((p, m, h), dict(method="direct", G=cu.G))],
        "gravity.inv_r": [((d.r, d.hr), {})],
        "gravity.force_law": [((d.r, d.hr), {})],
        "maps.column_density": [((p, m, h), dict(extent=(-2.0, 2.0, -1.5, 2.5), npix=24))],
        "maps.snapshot_map": [((d.first,), dict(centre=(0.1, 0.0, -0.1), width=1.5, npix=24)),
                              ((d.first,), dict(extent=(-1.0, 1.0, -1.0, 1.2), npix=24))],
        "maps.gas_scatter_table": [((d.first, d.history), dict(sink_to_cluster={1: 0, 2: 0},
                                                               cluster_mass={0: 5.0}))],
        "potentials.local_potential": [((c.pos, c.mass, 1.5, 0.04), {})],
        "potentials.local_potential_sorted": [((c.pos, c.mass, 1.5, 0.04), {})],
        "potentials.spatial_order": [((c.pos,), {})],
        "potentials.local_potential_naive": [((c.pos, c.mass, 1.5, 0.04), {})],
        "potentials.enclosed_potential": [((np.array([0.2, 0.9, 3.0]), d.r, d.hr, 2.0, 0.05),
                                           {})],
        "potentials.potential_change_data": [((d.sink_snaps,), dict(r_pot_out=1.5,
                                                                    epsilon=0.04))],
        "potentials.potential_change_scatter": [((d.change,), dict(bins=np.geomspace(
            1e9, 1e13, 7)))],
        "findings.box_edge_distance": [((p, p.min(axis=0) - 0.5,
                                         tuple(float(x) for x in p.max(axis=0) + 0.5)), {})],
        "findings.edge_band_fraction": [((p, p.min(axis=0) - 0.5,
                                          tuple(float(x) for x in p.max(axis=0) + 0.5)), {})],
        "properties.centre_of_mass": [((p, m), {})],
        "properties.half_mass_radius": [((p, m), dict(centre=(0.1, 0.2, 0.0))),
                                        ((None, m), dict(radii=np.linalg.norm(p, axis=1)))],
        "properties.lagrangian_radius": [((p, m, 0.3), dict(centre=(0.1, 0.2, 0.0))),
                                         ((None, m, 0.7), dict(radii=np.linalg.norm(p, axis=1)))],
        "properties.cumulative_mass_profile": [((np.linalg.norm(p, axis=1), m,
                                                 np.geomspace(0.1, 3, 5)), {})],
        "properties.enclosed_mass_slope": [((p, m), dict(centre=(0.1, 0.2, 0.0))),
                                           ((None, m), dict(radii=np.linalg.norm(p, axis=1)))],
        "properties.inertia_tensor": [((p, m), dict(centre=(0.1, 0.2, 0.0)))],
        "properties.sphericity": [((p, m), dict(centre=(0.1, 0.2, 0.0)))],
        "properties.angular_momentum": [((p, v, m), dict(centre=(0.1, 0.2, 0.0),
                                                         vcentre=(0.0, 0.1, 0.0)))],
        "properties.specific_angular_momentum": [((p, v, m), dict(centre=(0.1, 0.2, 0.0),
                                                                  vcentre=(0.0, 0.1, 0.0)))],
        "properties.local_density": [((p * 0.5 + 5.0, m), dict(boxsize=10.0))],
        "properties.iso_density_mass": [((d.r, 300.0), {})],
        "properties.iso_potential_mass": [((d.r, 1e11), {})],
        "properties.clump_relation_mass": [((d.r,), {})],
        "property_tables.velocity_distance": [((d.last, [1, 2]), dict(gas_radius=0.8))],
        "property_tables.density_profile": [((d.sink_rows, (0.1, 0.0, 0.0)),
                                             dict(r_range=(0.05, None)))],
        "property_tables.labels_at": [((d.labels, 0), dict(time=0.1))],
        "reservoirs.presink_profiles": [((d.series, d.history, np.geomspace(0.05, 2.0, 5)),
                                         dict(lead=0.02, softening=0.05, method="direct"))],
        "reservoirs.bin_profiles": [((d.profiles,), dict(mass_bins=(0.5, 1.0)))],
        "reservoirs.hmr_age_bins": [((d.res_table,), dict(mass_bins=(0.5, 1.0),
                                                          age_bins=np.arange(-0.5, 0.6, 0.1)))],
        "reservoirs.binding_energies": [((p, v, m, d.u, h), dict(vref=(0.1, 0.0, 0.0),
                                                                 method="direct"))],
        "reservoirs.mass_bin_labels": [((), dict(mass_bins=(10.0, 30.0, 100.0)))],
        "reservoirs.default_r_grid": [((), dict(r_min=0.02, r_max=10.0, n=7))],
        "synthetic.plummer_sphere": [((50, 100.0, 0.5), dict(centre=(1.0, 2.0, 3.0),
                                                            bulk_velocity=(0.1, 0.0, 0.0)))],
        "synthetic.uniform_field": [((50, 5.0), dict(mass=2.0, sigma_v=0.5,
                                                     origin=(1.0, 0.0, 0.0)))],
        "synthetic.filament": [((50, 5.0, 0.5), dict(mass=2.0, sigma_v=0.2,
                                                     centre=(1.0, 1.0, 1.0)))],
        "synthetic.clumpy_population": [((200,), dict(sink_mass=5.0, a=0.1, spacing=4.0,
                                                      field_mass=1.0))],
        "synthetic.plummer_potential": [((d.r, 100.0, 0.5), {})],
        "synthetic.nbody_leapfrog": [((p[:8], v[:8], m[:8]), dict(t_end=0.1, dt=0.01,
                                                                  softening=0.05)),
                                     ((p[:8], v[:8], m[:8]), dict(t_end=0.1, dt=0.01,
                                                                  out_times=(0.05, 0.1)))],
        "tidal.external_sources": [((c.pos, c.mass, np.arange(40)),
                                    dict(sink_softening=0.01, gas_pos=p, gas_mass=m,
                                         gas_softening=0.02))],
        "tidal.system_arrays": [((p, m, 0.01, ep, em, 0.02), {})],
        "tidal.tidal_forces": [((p, m, ep, em), tidal)],
        "tidal.tidal_table": [((p, m, ep, em), tidal)],
        "timescales.t_clump": [((np.geomspace(0.1, 1e4, 6),), {})],
        "timescales.t_core": [((d.r, d.hr * 10), {})],
        "timescales.t_flow": [((d.r, d.hr - 0.2), {})],
        "timescales.t_depl": [((d.r + 1.0, 0.5), {})],
        "timescales.binned_ratios": [((d.ts_table,), dict(bins=np.geomspace(1.0, 1e4, 5)))],
        "timescales.density_mass_table": [((d.first, d.history), dict(
            times=(0.1, 0.2), bins=np.geomspace(1.0, 1e4, 5),
            t_end=float(d.first.time) + 0.15))],
        "timescales.sfe_per_freefall": [((d.hr, d.hr * 3, 0.5, d.r), {})],
        "timescales.default_density_bins": [((), dict(n_min=1.0, n_max=1e5))],
        "sink_growth.growth_from_series": [((d.sink_snaps,), dict(m_total=100.0))],
        "sink_growth.growth_from_tracks": [((pd.DataFrame({"sink_id": [1, 1, 2], "time": [
            1.0, 2.0, 2.0], "mass": [1.0, 2.0, 0.5]}), 10.0), {})],
        "sink_growth.growth_at": [((pd.DataFrame({"time": [1.0, 2.0], "n_sinks": [1, 2],
                                                  "m_sinks": [1.0, 2.5],
                                                  "f_sinks": [0.1, 0.25]}),
                                    np.array([0.5, 1.5, 2.0])), {})],
        "sink_growth.mass_function": [((np.geomspace(0.02, 30.0, 9),
                                        np.geomspace(0.01, 100.0, 5)), {})],
        "tracing.trace": [((d.sink_snaps,), dict(phi_bg=-5e10, r_pot_out=1.5, epsilon=0.04)),
                          ((d.sink_snaps,), dict(method="fof", linking_length=0.3))],
    }


# ---------------------------------------------------------------------------
# the other units and the comparison
# ---------------------------------------------------------------------------
#: Units the code-unit values are re-expressed in (the first equivalent one
#: that is not the code unit itself).
OTHER_UNITS = [u.km, u.AU, u.kg, u.yr, u.s, u.km / u.s, u.g / u.cm**3, u.km**2 / u.s**2,
               u.erg, u.m**3 / (u.kg * u.s**2), u.m**-3]
#: A unit of no argument's dimension, for the error check.
WRONG = u.K


def other_unit(code_unit):
    if isinstance(code_unit, tuple):
        code_unit = code_unit[0]
    for unit in OTHER_UNITS:
        if unit.is_equivalent(code_unit) and unit != code_unit:
            return unit
    raise AssertionError(f"no other unit for {code_unit}")


def as_quantity(value, code_unit):
    """``value`` [code unit] as a Quantity in another unit (sequences element-wise)."""
    if isinstance(code_unit, tuple):
        code_unit = code_unit[0]
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, dict):
        return {k: as_quantity(x, code_unit) for k, x in value.items()}
    if isinstance(value, tuple):
        return tuple(as_quantity(x, code_unit) for x in value)
    return (np.asarray(value, float) * code_unit).to(other_unit(code_unit))


def wrong_quantity(value, code_unit):
    """``value`` with a unit of the wrong dimension (None: nothing to spoil)."""
    if value is None or isinstance(value, str):
        return None
    if isinstance(value, dict):
        return {k: x * WRONG for k, x in value.items()}
    if isinstance(value, tuple):
        return tuple(None if x is None else x * WRONG for x in value)
    return np.asarray(value, float) * WRONG


def _bind(fn, args, kwargs):
    target = fn.__init__ if inspect.isclass(fn) else fn
    sig = inspect.signature(target)
    names = [n for n in sig.parameters if n != "self"]
    named = dict(zip(names, args))
    return names, named


def with_quantities(fn, args, kwargs, make=as_quantity, only=None):
    """The call with every code_units argument passed replaced by ``make(value)``."""
    spec = fn.code_units
    names, named = _bind(fn, args, kwargs)
    args = list(args)
    kwargs = dict(kwargs)
    done = []
    for name, unit in spec.items():
        if only is not None and name != only:
            continue
        if name in kwargs:
            new = make(kwargs[name], unit)
            if new is not None:
                kwargs[name] = new
                done.append(name)
        elif name in named:
            new = make(named[name], unit)
            if new is not None:
                args[names.index(name)] = new
                done.append(name)
    return tuple(args), kwargs, done


def assert_same(a, b, where="result"):
    """Equal up to round-off (rtol 1e-12), recursively through containers."""
    if isinstance(a, pd.DataFrame):
        assert isinstance(b, pd.DataFrame), where
        assert list(a.columns) == list(b.columns), where
        assert len(a) == len(b), where
        for col in a.columns:
            assert_same(a[col].to_numpy(), b[col].to_numpy(), f"{where}[{col!r}]")
        return
    if isinstance(a, pd.Series):
        assert_same(a.to_numpy(), b.to_numpy(), where)
        assert_same(a.index.to_numpy(), b.index.to_numpy(), f"{where}.index")
        return
    if isinstance(a, nx.Graph):
        assert sorted(a.nodes) == sorted(b.nodes), where
        for n in a.nodes:
            assert_same(a.nodes[n], b.nodes[n], f"{where}.nodes[{n}]")
        assert sorted(a.edges) == sorted(b.edges), where
        return
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
        return
    if isinstance(a, dict):
        assert set(a) == set(b), where
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
        return
    if isinstance(a, (list, tuple)) and not (len(a) and np.isscalar(a[0])
                                             and not isinstance(a[0], str)):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{k}]")
        return
    if a is None or isinstance(a, str) or hasattr(a, "__dict__") and not isinstance(
            a, np.ndarray) and not np.isscalar(a):
        if hasattr(a, "__dict__") and not isinstance(a, str):
            assert_same(vars(a), vars(b), where)
        else:
            assert a == b, where
        return
    x, y = np.asarray(a), np.asarray(b)
    assert x.shape == y.shape, f"{where}: shapes {x.shape} != {y.shape}"
    if x.dtype.kind in "fc" or y.dtype.kind in "fc":
        x, y = x.astype(float), y.astype(float)
        fin = np.isfinite(x)
        scale = np.max(np.abs(x[fin])) if fin.any() else 0.0
        np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12 * scale, equal_nan=True,
                                   err_msg=where)
    else:
        np.testing.assert_array_equal(y, x, err_msg=where)


# ---------------------------------------------------------------------------
# the tests
# ---------------------------------------------------------------------------
PUBLIC = public_callables()


def test_every_public_callable_is_covered(data):
    cases = _cases(data)
    missing = sorted(set(PUBLIC) - set(cases) - set(UNIT_FREE))
    assert not missing, f"public callables neither tested for units nor listed unit-free: {missing}"
    stale = sorted((set(cases) | set(UNIT_FREE)) - set(PUBLIC))
    assert not stale, f"listed but not public: {stale}"
    assert not set(cases) & set(UNIT_FREE)
    for key in cases:
        assert getattr(PUBLIC[key], "code_units", None), f"{key}: no code_units"
    for key in UNIT_FREE:
        assert not getattr(PUBLIC[key], "code_units", None), \
            f"{key} carries units but is listed unit-free"


def test_cases_pass_every_unit_carrying_argument(data):
    """Between its calls, each case exercises every argument of code_units."""
    for key, calls in _cases(data).items():
        fn = PUBLIC[key]
        passed = set()
        for args, kwargs in calls:
            passed.update(with_quantities(fn, args, kwargs)[2])
        assert passed == set(fn.code_units), f"{key}: untested {set(fn.code_units) - passed}"


@pytest.mark.parametrize("key", sorted(k for k in PUBLIC if k not in UNIT_FREE))
def test_quantities_give_the_code_unit_result(data, key):
    fn = PUBLIC[key]
    for args, kwargs in _cases(data)[key]:
        expected = fn(*args, **kwargs)
        qargs, qkwargs, done = with_quantities(fn, args, kwargs)
        assert done
        assert_same(expected, fn(*qargs, **qkwargs), key)


@pytest.mark.parametrize("key", sorted(k for k in PUBLIC if k not in UNIT_FREE))
def test_incompatible_unit_names_the_argument(data, key):
    fn = PUBLIC[key]
    checked = set()
    for args, kwargs in _cases(data)[key]:
        for name in fn.code_units:
            if name in checked:
                continue
            qargs, qkwargs, done = with_quantities(fn, args, kwargs, make=wrong_quantity,
                                                   only=name)
            if not done:
                continue
            with pytest.raises(u.UnitConversionError, match=rf"\b{name}\b"):
                fn(*qargs, **qkwargs)
            checked.add(name)


def test_the_measured_bug_is_fixed():
    """Issue #20: km positions were read as pc (3.9e13 against 1.26)."""
    from clustertrace.properties import half_mass_radius
    rng = np.random.default_rng(0)
    pos, m = rng.normal(size=(200, 3)), np.ones(200)
    assert half_mass_radius((pos * u.pc).to(u.km), m) == pytest.approx(
        half_mass_radius(pos, m), rel=1e-12)


def test_alternative_units_and_containers():
    """centre_of_mass takes positions or velocities; a mapping of Quantities."""
    from clustertrace.properties import centre_of_mass
    rng = np.random.default_rng(1)
    v, m = rng.normal(size=(20, 3)), rng.uniform(1, 2, 20)
    np.testing.assert_allclose(centre_of_mass((v * cu.VELOCITY).to(u.km / u.s), m),
                               centre_of_mass(v, m), rtol=1e-12)
    with pytest.raises(u.UnitConversionError, match="pos"):
        centre_of_mass(v * u.s, m)

    @cu.code_units(x=cu.LENGTH, m=cu.MASS)
    def f(x, *, m=None, **kw):
        return x, m, kw

    x, mm, kw = f([1 * u.kpc, None, 2.0], m={"a": 1 * u.Msun})
    assert x == [pytest.approx(1000.0), None, 2.0] and mm == {"a": pytest.approx(1.0)}
    plain = [1.0, 2.0]
    assert f(plain)[0] is plain                    # code units: the same object


def test_snapshot_columns_accept_quantities():
    rng = np.random.default_rng(2)
    pos, mass = rng.normal(size=(5, 3)), rng.uniform(1, 2, 5)
    s = Snapshot(1 * u.Myr, sinks={"id": np.arange(5), "pos": (pos * u.pc).to(u.AU),
                                   "mass": (mass * u.Msun).to(u.kg)})
    np.testing.assert_allclose(s.sinks["pos"], pos, rtol=1e-12)
    np.testing.assert_allclose(s.sinks["mass"], mass, rtol=1e-12)
    with pytest.raises(u.UnitConversionError, match="sinks/mass"):
        Snapshot(0.0, sinks={"id": np.arange(5), "pos": pos, "mass": mass * u.s})
