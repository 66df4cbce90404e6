"""The units of the result tables' columns: one registry, kept by column name.

Every table the library returns is a pandas DataFrame whose columns are in
code units (pc, Msun, Myr, pc/Myr; number densities in cm^-3, potentials
``*_cgs`` in cm^2 s^-2).  The unit of each column is written down here once,
per table (`SCHEMAS`, keyed by table name then column name), and the table
functions copy it into ``df.attrs["units"]`` (and the table's name into
``df.attrs["table"]``) with `annotate`.  ``attrs`` does not survive every
pandas operation (``pd.concat`` of frames with different attrs, many
reshapes), the registry does:

- `unit_of(table, column)` gives a column's unit from a table name, a
  DataFrame (its ``attrs["table"]`` when present) or None (the column name
  alone, `UNITS`);
- `to_qtable(df, table=None)` returns an astropy `~astropy.table.QTable`
  whose columns carry their units, whatever happened to ``df.attrs``.

A column name means the same unit in every table (`UNITS`), except the few
in `AMBIGUOUS` (``n`` is a number density in the timescale tables and a
count elsewhere; ``mean``/``median`` of the profile bins take the unit of
the averaged column): for those, name the table.

Unit strings are astropy's (``"Msun/pc3"``, ``"cm-3"``, ``"Msun pc2 Myr-2"``);
``""`` marks a dimensionless number, a count, an id, a flag or a label.
"""
from __future__ import annotations

import fnmatch

import astropy.units as u

__all__ = ["SCHEMAS", "UNITS", "AMBIGUOUS", "schema", "unit_of", "annotate", "to_qtable"]

_E = "Msun pc2 Myr-2"
_POS = {"x": "pc", "y": "pc", "z": "pc"}
_VEL = {"vx": "pc/Myr", "vy": "pc/Myr", "vz": "pc/Myr"}
_ID = ""

#: table name -> {column -> unit}.  A column key may be a glob pattern
#: (``"m_acc_*"``) for columns named after a parameter.
SCHEMAS: dict[str, dict[str, str]] = {
    # clustertrace.finder.cluster_table (ClusterResult.table)
    "finder_clusters": {"cluster": _ID, "mass": "Msun", "n_members": "", **_POS, **_VEL,
                        "virial_ratio": ""},
    # clustertrace.tracing (TraceResult.events, tracks, budget, bridges, lifetimes)
    "events": {"kind": "", "snapshot": "", "time": "Myr", "t_before": "Myr", "cluster": _ID,
               "other": _ID, "sink": _ID, "mass": "Msun", "mass_cluster": "Msun",
               "mass_other": "Msun", "fraction": "", "major": "", "new_sink": ""},
    "tracks": {"cluster": _ID, "snapshot": "", "time": "Myr", "mass": "Msun",
               "n_members": "", **_POS, **_VEL},
    "budget": {"snapshot": "", "time": "Myr", "t_before": "Myr", "cluster": _ID,
               **{c: "Msun" for c in ("mass_before", "mass_after", "growth", "accreted",
                                      "transferred_in", "merged_in", "ejected",
                                      "transferred_out", "split_off", "vanished",
                                      "residual")}},
    "bridges": {"cluster": _ID, "last_snapshot": "", "snapshot": "", "t_last": "Myr",
                "time": "Myr", "n_missing": "", "mass_before": "Msun", "mass_after": "Msun",
                "mass_back": "Msun"},
    "lifetimes": {"cluster": _ID, "t_start": "Myr", "t_end": "Myr", "lifetime": "Myr",
                  "n_snapshots": "", "n_bridged": "", "start": "", "end": "",
                  "peak_mass": "Msun"},
    # clustertrace.history.AccretionHistory (.table, .sinks)
    "accretion_history": {"gas_id": _ID, "sink_id": _ID, "time": "Myr", "mass": "Msun",
                          "at_creation": "", "is_protosink": "", "confidence": "",
                          **_POS, **_VEL},
    "history_sinks": {"sink_id": _ID, "protosink_id": _ID, "t_form": "Myr", "n_members": "",
                      "m_creation": "Msun", "m_accreted": "Msun", "m_final": "Msun",
                      "n_accreted": "", "t_acc_mean": "Myr", "t_acc_last": "Myr",
                      "confidence_min": ""},
    # clustertrace.property_tables
    "sink_table": {"time": "Myr", "sink_id": _ID, "cluster_id": _ID, "mass": "Msun",
                   **_POS, **_VEL, "age": "Myr", "rho_local": "Msun/pc3",
                   "t_sf_mean": "Myr", "sf_age": "Myr", "m_acc_clustered": "Msun",
                   "d_cluster": "pc", "rho_proto0": "Msun/pc3", "n_proto0": "cm-3"},
    "cluster_table": {"time": "Myr", "cluster_id": _ID, "n_sinks": "", "n_gas": "",
                      "m_sinks": "Msun", "m_gas": "Msun", "m_conserved": "Msun",
                      "f_sink": "", **_POS, **_VEL, "hmr_sinks": "pc",
                      "hmr_conserved": "pc", "j_spec": "pc2/Myr", "Lx": "Msun pc2/Myr",
                      "Ly": "Msun pc2/Myr", "Lz": "Msun pc2/Myr", "sphericity_sinks": "",
                      "sphericity_conserved": "", "slope_sinks": "", "slope_conserved": "",
                      "m_acc_clustered": "Msun", "f_acc_clustered": "", "t_sf_mean": "Myr",
                      "sf_age_mean": "Myr", "sf_age_dispersion": "Myr"},
    "totals": {"time": "Myr", "m_sinks_total": "Msun", "n_sinks": "", "m_clustered": "Msun",
               "m_cluster_mean": "Msun", "m_cluster_max": "Msun", "n_clusters": ""},
    "velocity_distance": {"kind": "", "id": _ID, "r": "pc", "v": "pc/Myr", "v_kms": "km/s"},
    "density_profile": {"sink_id": _ID, "r": "pc", "rho_local": "Msun/pc3", "member": ""},
    "accretion_distance": {"gas_id": _ID, "sink_id": _ID, "t_acc": "Myr", "at_creation": "",
                           **_POS, "r": "pc"},
    # clustertrace.reservoirs
    "reservoirs": {"time": "Myr", "sink_id": _ID, "age": "Myr", "formed": "", **_POS,
                   "m_sink": "Msun", "m_gas": "Msun", "m_reservoir": "Msun", "n_gas": "",
                   "hmr": "pc", "hmr_defined": "", "m_final": "Msun"},
    "presink_profiles": {"sink_id": _ID, "t_snap": "Myr", "t_form": "Myr", "m_final": "Msun",
                         "r": "pc", "m_enc": "Msun", "n_enc": "", "e_kin": _E, "e_th": _E,
                         "e_grav": _E, "binding": "", "hmr": "pc"},
    # bin_profiles(value=...): "mean" and "median" in the unit of ``value``
    # (a presink_profiles column), see `schema`
    "profile_bins": {"bin": "", "bin_index": "", "r": "pc", "n": "", "mean": None,
                     "log_mean": "dex", "log_std": "dex", "median": None, "hmr_bin": "pc",
                     "hmr_mean": "pc"},
    "hmr_age_bins": {"bin": "", "bin_index": "", "age_lo": "Myr", "age_hi": "Myr",
                     "age": "Myr", "n": "", "hmr_mean": "pc", "hmr_log_mean": "dex",
                     "hmr_log_std": "dex"},
    # clustertrace.timescales
    "timescales": {"gas_id": _ID, "sink_id": _ID, "rho": "Msun/pc3", "n": "cm-3",
                   "mass": "Msun", "d_sink": "pc", "v_flow": "pc/Myr", "m_enc": "Msun",
                   "t_acc": "Myr", "t_clump": "Myr", "t_core": "Myr", "t_flow": "Myr",
                   "t_depl": "Myr", "r_clump": "", "r_core": "", "r_flow": "",
                   "receding": "", "centre": ""},
    "timescale_bins": {"n_lo": "cm-3", "n_hi": "cm-3", "n_mid": "cm-3", "count": "",
                       **{f"{s}_{k}": "" for s in ("mean", "median")
                          for k in ("clump", "core", "flow")},
                       "frac_receding": ""},
    "density_mass": {"n_lo": "cm-3", "n_hi": "cm-3", "n_mid": "cm-3", "t_ff": "Myr",
                     "m_all": "Msun", "m_acc": "Msun", "m_acc_*": "Msun", "sfe_ff_*": ""},
    # clustertrace.maps.gas_scatter_table
    "gas_scatter": {"gas_id": _ID, **_POS, **_VEL, "rho": "Msun/pc3", "n": "cm-3",
                    "mass": "Msun", "accreted": "", "sink_id": _ID, "t_acc": "Myr",
                    "at_creation": "", "is_protosink": "", "cluster_id": _ID,
                    "cluster_mass": "Msun"},
    # clustertrace.potentials.potential_change_data
    "potential_change": {"sink": _ID, "snapshot": "", "t0": "Myr", "t1": "Myr",
                         "phi0_cgs": "cm2 s-2", "phi1_cgs": "cm2 s-2",
                         "phi_mean_cgs": "cm2 s-2", "ratio": ""},
    # clustertrace.tidal.tidal_table (TidalTable.members)
    "tidal_members": {"id": _ID, "mass": "Msun", "r_com": "pc",
                      **{c: "pc Myr-2" for c in ("a_tid_x", "a_tid_y", "a_tid_z", "a_tid",
                                                 "a_self", "a_tid_radial")},
                      "ratio": "", "expansive": ""},
    # clustertrace.energies.system_energetics (the entries of its row)
    "energetics": {"mass": "Msun", "com_x": "pc", "com_y": "pc", "com_z": "pc",
                   "r_half": "pc", "e_kin": _E, "e_grav_pair": _E, "e_grav_sph": _E,
                   "e_tid_vec": _E, "e_tid_vec_compressive": _E, "e_tid_vec_abs": _E,
                   "e_tid_pair": _E, "e_tid_pair_compressive": _E, "e_tid_pair_abs": _E,
                   "e_tid_sph": _E, "q_kin_sph": "", "q_tid_sph": "", "q_kin_pair": "",
                   "q_tid_pair": "", "median_tidal_ratio": "", "n_members": "",
                   "n_external": "", "bound_kin": "", "bound_tid": "", "reference": ""},
    # clustertrace.diagnostics (SystemDiagnostics.systems, members, final_sinks;
    # system_map_table)
    "system_diagnostics": {
        "time": "Myr", "snapshot": "", "system": "", "n_members": "", "n_gas": "",
        "m_sinks": "Msun", "m_gas": "Msun", "m_conserved": "Msun", **_POS, **_VEL,
        "x_cons": "pc", "y_cons": "pc", "z_cons": "pc", "hmr_sinks": "pc",
        "hmr_conserved": "pc", "rho_hmr_sinks": "Msun/pc3", "rho_hmr_conserved": "Msun/pc3",
        "n_inside_hmr": "", "rho_local_median": "Msun/pc3", "n_external": "",
        "median_tidal_ratio": "", "fraction_tidal_above_1": "", "e_kin": _E,
        "e_grav_pair": _E, "e_grav_sph": _E, "e_tid_vec": _E, "e_tid_pair": _E,
        "e_tid_sph": _E, "q_kin_sph": "", "q_tid_sph": "", "q_kin_pair": "",
        "q_tid_pair": ""},
    "system_members": {"time": "Myr", "snapshot": "", "system": "", "sink_id": _ID,
                       "formed": "", "mass": "Msun", **_POS, **_VEL, "r_com": "pc",
                       "rho_local": "Msun/pc3", "inside_hmr": "", "tidal_ratio": "",
                       "a_tid_radial": "pc Myr-2"},
    "final_sinks": {"sink_id": _ID, "mass": "Msun", **_POS, **_VEL},
    "system_map": {"snapshot": "", "time": "Myr", "system": "", "kind": "", **_POS},
    # clustertrace.associations (AssociationResult.evidence, candidates, comparisons)
    "evidence": {
        "system": "", "n_members": "", "snapshot_min": "", "t_min": "Myr", "hmr_min": "pc",
        "m_sinks_min": "Msun", "m_conserved_min": "Msun", "hmr_before_max": "pc",
        "collapse_factor": "", "hmr_after_max": "pc", "t_after_max": "Myr",
        "expansion_factor": "", "t_expanded": "Myr", "t_tidal_q": "Myr",
        "t_tidal_force": "Myr", "t_tidal": "Myr", "longest_tidal": "Myr", "q_tid_max": "",
        "q_tid_final": "", "q_kin_final": "", "hmr_final": "pc", "ends_bound": "",
        "host_cluster": "", "host_fraction": "", "absorbed": "", "collapsed": "",
        "expanded": "", "tidally_dominated": "", "candidate": "", "duplicate_of": "",
        "score": "", "rank": "", "reason": ""},
    "comparisons": {"system": "", "rank": "", "comparison": "", "distance": "pc",
                    "mass": "Msun", "mass_ratio": "", "chosen_by": ""},
}

SCHEMAS["candidates"] = dict(SCHEMAS["evidence"], comparisons="")

#: Units of the profile columns that `bin_profiles` may average.
_VALUE_OF = {"profile_bins": "presink_profiles"}


def _column_units():
    seen: dict[str, set] = {}
    for table, cols in SCHEMAS.items():
        for col, unit in cols.items():
            if any(ch in col for ch in "*?["):
                continue
            seen.setdefault(col, set()).add(unit)
    units = {c: next(iter(s)) for c, s in seen.items() if len(s) == 1 and None not in s}
    return units, frozenset(c for c in seen if c not in units)


#: column name -> unit, for every column with the same unit in all tables.
UNITS, AMBIGUOUS = _column_units()


def schema(table):
    """``{column: unit}`` of a table (a copy).

    Parameters
    ----------
    table : str
        A key of `SCHEMAS`, or ``"profile_bins[<value>]"`` for the output of
        `clustertrace.reservoirs.bin_profiles` averaging column ``<value>``.
    """
    base, _, param = table.partition("[")
    if base not in SCHEMAS:
        raise KeyError(f"table {table!r}: not in the units registry "
                       f"(clustertrace.core.columns.SCHEMAS)")
    out = dict(SCHEMAS[base])
    if param:
        value = param.rstrip("]")
        unit = SCHEMAS[_VALUE_OF[base]].get(value, "") if base in _VALUE_OF else ""
        out = {c: (unit if v is None else v) for c, v in out.items()}
    return out


def _lookup(cols, column):
    if column in cols:
        return cols[column]
    for pattern, unit in cols.items():
        if any(ch in pattern for ch in "*?[") and fnmatch.fnmatchcase(column, pattern):
            return unit
    raise KeyError(column)


def unit_of(table, column):
    """The unit string of ``column``.

    Parameters
    ----------
    table : str, pandas.DataFrame or None
        A table name (see `schema`); a DataFrame, whose ``attrs["table"]``
        names its table when the attrs survived (else the column name alone
        decides); or None: the column name alone (`UNITS`).
    column : str

    Returns
    -------
    str
        An astropy unit string; ``""`` for dimensionless columns.

    Raises
    ------
    KeyError
        The column is not registered (for that table), or it is in
        `AMBIGUOUS` and no table was named.
    """
    if table is not None and not isinstance(table, str):
        table = getattr(table, "attrs", {}).get("table")
    if table is not None:
        try:
            unit = _lookup(schema(table), column)
        except KeyError:
            raise KeyError(f"column {column!r}: not in the schema of table {table!r}") \
                from None
        if unit is None:
            raise KeyError(f"column {column!r} of {table!r}: unit depends on a parameter "
                           f"(name the table as {table}[<value>])")
        return unit
    if column in AMBIGUOUS:
        raise KeyError(f"column {column!r}: its unit differs between tables; name the table")
    try:
        return UNITS[column]
    except KeyError:
        raise KeyError(f"column {column!r}: not in the units registry") from None


def annotate(df, table):
    """Set ``df.attrs["units"]`` (every column) and ``df.attrs["table"]`` from the registry.

    Columns not in the table's schema get ``""`` (as the tables did before
    the registry); tests/test_columns.py checks that none is missing.
    Returns ``df``.
    """
    cols = schema(table)
    units = {}
    for c in df.columns:
        try:
            units[c] = _lookup(cols, c) or ""
        except KeyError:
            units[c] = ""
    df.attrs["units"] = units
    df.attrs["table"] = table
    return df


def to_qtable(df, table=None, *, strict=False):
    """An astropy QTable of ``df`` whose numeric columns carry their units.

    Parameters
    ----------
    df : pandas.DataFrame
        A result table, also after ``concat``, slicing or ``copy`` dropped or
        kept its attrs.
    table : str, optional
        The table's name (see `schema`); default ``df.attrs["table"]`` if
        present, else the column names alone (`UNITS`).
    strict : bool
        Raise KeyError for a column without a registered unit (default: keep
        it as a plain column).

    Returns
    -------
    astropy.table.QTable
        Columns with a unit are Quantities; dimensionless, integer-id, flag
        and text columns are plain columns.  ``meta["table"]`` is the table
        name used.
    """
    from astropy.table import QTable

    if table is None:
        table = df.attrs.get("table")
    out = QTable(meta={"table": table})
    for c in df.columns:
        col = df[c].to_numpy()
        try:
            unit = unit_of(table, c)
        except KeyError:
            if strict:
                raise
            unit = ""
        if unit and col.dtype.kind in "fiu":
            out[c] = u.Quantity(col.astype(float), u.Unit(unit))
        else:
            out[c] = col
    return out
