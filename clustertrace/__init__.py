"""clustertrace: star-cluster formation analysis of SPH snapshot series.

Follows R. Smilgys (2018, PhD thesis, St Andrews): accretion histories,
reservoirs, the potential-based cluster finder and merger-tree tracing,
timescales, cluster properties and OB-association diagnostics.

Code units are pc, Msun and Myr (:mod:`clustertrace.core.units`).

The names below are imported on first use (PEP 562), so that
``import clustertrace`` and the solver, which builds on
:mod:`clustertrace.core` and :mod:`clustertrace.io`, do not load the
analysis modules and their dependencies (scipy, pandas, networkx) before
they are needed (docs/architecture.md).
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

# public name -> module that defines it
_EXPORTS = {
    "ClustertraceError": "clustertrace.core.errors",
    "FormatError": "clustertrace.core.errors",
    "SnapshotError": "clustertrace.core.errors",
    "EventLog": "clustertrace.core.snapshot",
    "ParticleSet": "clustertrace.core.snapshot",
    "Snapshot": "clustertrace.core.snapshot",
    "SnapshotSeries": "clustertrace.core.snapshot",
    "open_series": "clustertrace.io",
    "open_snapshot": "clustertrace.io",
    "write_snapshot": "clustertrace.io.ctformat",
    "ClusterResult": "clustertrace.finder",
    "FinderParameters": "clustertrace.finder",
    "find_clusters": "clustertrace.finder",
    "find_clusters_snapshot": "clustertrace.finder",
    "is_bound": "clustertrace.finder",
    "enclosed_potential": "clustertrace.potentials",
    "local_potential": "clustertrace.potentials",
    "potential_change_data": "clustertrace.potentials",
    "potential_change_scatter": "clustertrace.potentials",
    "TraceResult": "clustertrace.tracing",
    "trace": "clustertrace.tracing",
    "AccretionHistory": "clustertrace.history",
}
# submodules reachable as attributes (``clustertrace.synthetic``)
_SUBMODULES = {"synthetic"}

__all__ = sorted([*_EXPORTS, *_SUBMODULES, "__version__"])


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module 'clustertrace' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return __all__
