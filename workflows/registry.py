"""The pipeline's stage table: one entry per stage.

An entry (`Stage`) says everything the runner (`workflows.pipeline.Pipeline`)
needs: the stage's name and version, the stages whose results it reads
(``inputs``: their keys enter its key; ``needs``: what must run first, by
default the inputs), the configuration keys that key its cache (``params``),
and the function that computes it (`workflows.stages`).  Adding a stage is
adding one entry to `STAGES` (and its function).

A stage's cache key is ``make_key(name, version, *param values, *extra
parts, *input keys)`` (`stage_key`): it changes when, and only when, one of
its configuration keys, its version, one of its inputs' keys, or (for the
stages that read files) a file's fingerprint changes.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from . import stages as st
from .cache import make_key

__all__ = ["Stage", "STAGES", "ALL_STAGES", "TABLE_STAGES", "stage", "param_values",
           "config_keys", "stage_key", "with_dependencies"]


@dataclass(frozen=True)
class Stage:
    """One stage of the pipeline.

    Attributes
    ----------
    name : str
        The stage's name (its folder under ``OUT/cache``).
    version : int
        Bump when its output changes for the same inputs (recomputes it).
    inputs : tuple
        Stages whose keys enter this stage's key, in order; an item that is
        a tuple of names is one part, the list of their keys.
    params : tuple
        The configuration that keys its cache, in order; each item is a
        section name (the whole section), ``"section.key"`` (one value) or
        ``(section, (key, ...))`` (a dict of those keys).
    compute : callable, optional
        ``compute(pipeline, folder) -> manifest`` of a cached stage.
    run : callable, optional
        ``run(pipeline)`` of a stage that is not one cached call (``series``,
        and ``clusters``: one cached task per snapshot).
    extra : callable, optional
        ``extra(pipeline) -> list`` of further key parts (file fingerprints).
    needs : tuple of str, optional
        Stages that must run first; default ``inputs``.
    """

    name: str
    version: int
    inputs: tuple = ()
    params: tuple = ()
    compute: Callable | None = None
    run: Callable | None = None
    extra: Callable | None = None
    needs: tuple | None = None

    @property
    def input_names(self) -> tuple:
        """The input stages, flat."""
        return tuple(n for item in self.inputs
                     for n in (item if isinstance(item, tuple) else (item,)))

    @property
    def requires(self) -> tuple:
        """The stages that must run before this one."""
        return self.input_names if self.needs is None else self.needs


# A stage's version is raised when what it computes changes for the same
# inputs, so that cached results from older code are recomputed: trace 3
# (late mergers), density_mass 2 (windows longer than the run dropped),
# associations 3 (Fig. 7.4's middle epoch).
_PRESINK = ("mass_bins", "r_min", "r_max", "n_r", "presink_lead", "softening", "gravity")
_DENSITY = ("mu", "n_min", "n_max", "bins_per_decade")
_FIGURE_DATA = ("gas_radius", "iso_densities", "iso_potentials", "n_reference_clusters",
                "clump_relation")

#: Every stage, in the order they run.
STAGES = (
    Stage("series", 1, run=st.series),
    Stage("history", 1, params=("history", "run.format"), extra=st.history_files,
          compute=st.history),
    Stage("clusters", 2, params=("finder", "run.format"), run=st.clusters,
          needs=("history",)),
    Stage("trace", 3, inputs=("clusters",), params=("tracing",), compute=st.trace),
    Stage("potential_change", 1, inputs=("clusters",), compute=st.potential_change),
    Stage("totals", 1, inputs=("clusters",), compute=st.totals),
    Stage("sink_table", 1, inputs=("history", "trace"), params=("tables.mu",),
          compute=st.sink_table),
    Stage("cluster_table", 1, inputs=("history", "trace"),
          params=("tables.slope_mass_range",), compute=st.cluster_table),
    Stage("cluster_reservoirs", 1, inputs=("cluster_table",),
          params=("tables.slope_mass_range",), compute=st.cluster_reservoirs),
    Stage("reservoirs", 1, inputs=("history",), params=("tables.mass_bins",),
          compute=st.reservoirs),
    Stage("presink", 1, inputs=("history",), params=(("tables", _PRESINK),),
          compute=st.presink),
    Stage("timescales", 1, inputs=("history",), params=(("tables", _DENSITY),),
          compute=st.timescales),
    Stage("density_mass", 2, inputs=("history",),
          params=(("tables", _DENSITY + ("accretion_windows",)),), compute=st.density_mass),
    Stage("figure_data", 1, inputs=(("sink_table", "cluster_table", "cluster_reservoirs"),),
          params=(("tables", _FIGURE_DATA),), compute=st.figure_data),
    Stage("maps", 1, inputs=("history", "cluster_table"), params=("maps", "tables.mu"),
          compute=st.maps),
    # keyed by the tracing configuration and the per-snapshot clusters (what
    # the trace key holds) rather than by the trace key
    Stage("associations", 3, inputs=("clusters", "history"),
          params=("associations", "tracing"), compute=st.associations,
          needs=("history", "trace")),
)

_BY_NAME = {s.name: s for s in STAGES}

#: Every stage name, in order.
ALL_STAGES = tuple(s.name for s in STAGES)

#: The chapter 4-7 table stages (after ``trace``), in the order they run.
TABLE_STAGES = ALL_STAGES[ALL_STAGES.index("trace") + 1:]


def stage(name) -> Stage:
    """The `Stage` called ``name``.

    Raises
    ------
    ValueError
        No such stage (the message lists them).
    """
    if name not in _BY_NAME:
        raise ValueError(f"unknown stage {name!r}; stages: {', '.join(ALL_STAGES)}")
    return _BY_NAME[name]


def param_values(entry: Stage, config) -> list:
    """The configuration values of ``entry.params`` (plain types), in order.

    Parameters
    ----------
    entry : Stage
    config : workflows.config.Config
    """
    out = []
    for spec in entry.params:
        if isinstance(spec, tuple):
            section, names = spec
            out.append({k: _plain(config[section][k]) for k in names})
        elif "." in spec:
            section, key = spec.split(".", 1)
            out.append(_plain(config[section][key]))
        else:
            out.append(config[spec].to_dict())
    return out


def _plain(v):
    return list(v) if isinstance(v, (list, tuple)) else v


def config_keys(entry: Stage, config) -> set:
    """Every ``section.key`` that keys ``entry``'s cache."""
    keys = set()
    for spec in entry.params:
        if isinstance(spec, tuple):
            keys.update(f"{spec[0]}.{k}" for k in spec[1])
        elif "." in spec:
            keys.add(spec)
        else:
            keys.update(f"{spec}.{k}" for k in config[spec].keys())
    return keys


def stage_key(entry: Stage, config, input_keys: dict, extra=()) -> str:
    """The cache key of ``entry``.

    Parameters
    ----------
    entry : Stage
    config : workflows.config.Config
    input_keys : dict
        Key of each input stage (``clusters``: the list of per-snapshot keys).
    extra : sequence
        Further parts (file fingerprints; a snapshot's for ``clusters``).

    Returns
    -------
    str
        ``make_key(name, version, *param values, *extra, *input keys)``.
    """
    def key_of(item):
        if isinstance(item, tuple):
            return [input_keys.get(s) for s in item]
        return input_keys.get(item)
    return make_key(entry.name, entry.version, *param_values(entry, config), *extra,
                    *[key_of(item) for item in entry.inputs])


def with_dependencies(names) -> set:
    """The stages ``names`` and every stage they need, recursively (not ``series``,
    which always runs)."""
    want = set()

    def add(name):
        if name in want or name == "series":
            return
        want.add(name)
        for d in stage(name).requires:
            add(d)
    for name in names:
        add(name)
    return want
