"""Pipeline configuration: one typed dataclass per section, the thesis values as defaults.

`Config` holds one frozen dataclass per section (`RunConfig`, `FinderConfig`,
`TracingConfig`, `HistoryConfig`, `TablesConfig`, `AssociationsConfig`,
`MapsConfig`).  Each field has its default, its unit (``unit(key)``), and
its check (a ``choices`` list, or the section's ``__post_init__``) here, or,
for the parameters of a library algorithm, in the library: `FinderConfig`
*is* a `clustertrace.finder.FinderParameters` (plus ``method``), so the
finder's defaults (``phi_bg`` is `clustertrace.calibration.THESIS_PHI_BG`),
units and checks are the library's; `AssociationsConfig` is a
`clustertrace.associations.DetectorParameters`; the tracing and
reconstruction defaults are read off `clustertrace.tracing.trace_labels` and
`clustertrace.reconstruct.reconstruct`.

A configuration is read from a TOML file with one table per section and
``--set section.key=value`` options (`clustertrace.core.settings`, the
parser the solver's ``clustertrace simulate --set`` uses too: the value is
parsed as TOML, so ``--set finder.ratio=3`` gives a number and ``--set
run.format=phantom`` a string, and checked against the default's type).
``docs/pipeline.md`` lists every key with its unit.  `Config.is_set` says
whether the user gave a key (file or ``--set``).

A section reads like a dictionary too (``cfg["finder"]["phi_bg"]``), and
`Config.to_dict` is the plain form stored in ``run.json`` and hashed into the
cache keys (`workflows.stages`).
"""
from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass, field, fields

from clustertrace.associations import DetectorParameters
from clustertrace.core import settings
from clustertrace.finder import METHODS, FinderParameters

__all__ = ["Config", "ConfigError", "load_config", "RunConfig", "FinderConfig",
           "TracingConfig", "HistoryConfig", "TablesConfig", "AssociationsConfig",
           "MapsConfig", "SECTIONS", "DEFAULTS"]


class ConfigError(settings.SettingError):
    """A configuration file or --set option is invalid."""


def opt(default, unit="", choices=None):
    """A configuration field: its default, unit and allowed values.

    Parameters
    ----------
    default : object
        The default (lists are copied for each configuration).
    unit : str
        Unit of the value ("" = dimensionless or text).
    choices : tuple of str, optional
        The allowed values.

    Returns
    -------
    dataclasses.Field
    """
    meta = {"unit": unit, "choices": tuple(choices) if choices else None}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


def _default_of(func, name):
    """The default of argument ``name`` of library function ``func`` (the one source)."""
    return inspect.signature(func).parameters[name].default


class Section:
    """What every configuration section has: checks, units, read access by key.

    Subclasses are frozen dataclasses; ``UNITS`` gives the units of fields a
    library dataclass defines (the section's own fields carry theirs).
    """

    UNITS: dict = {}

    def __post_init__(self):
        parent = getattr(super(), "__post_init__", None)
        if parent is not None:
            parent()  # the library dataclass's own checks
        for f in fields(self):
            ch = f.metadata.get("choices")
            if ch and getattr(self, f.name) not in ch:
                raise ValueError(f"{f.name}: expected one of {', '.join(map(repr, ch))}, "
                                 f"got {getattr(self, f.name)!r}")
        self.check()

    def check(self):
        """Checks across fields (none by default); raise ValueError whose
        message starts with the field's name (``"name: expected ..."``)."""

    @classmethod
    def unit(cls, key) -> str:
        """The unit of field ``key`` ("" = none)."""
        f = {f.name: f for f in fields(cls)}[key]
        return f.metadata.get("unit") or cls.UNITS.get(key, "")

    def keys(self):
        """The field names (with `__getitem__`, ``dict(section)`` works)."""
        return [f.name for f in fields(self)]

    def __getitem__(self, key):
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)

    def __contains__(self, key):
        return key in self.keys()

    def to_dict(self) -> dict:
        """``{field: value}`` (lists copied)."""
        return {k: (list(v) if isinstance(v, list) else v)
                for k, v in ((k, getattr(self, k)) for k in self.keys())}


@dataclass(frozen=True)
class RunConfig(Section):
    """``[run]``: how the pipeline runs.

    Attributes
    ----------
    format : str
        Snapshot format; "" = detect from each file's content.
    scheduler : str
        "serial", "local" (dask LocalCluster) or a dask scheduler address.
    workers : int
        Local dask workers; 0 = one per core.
    skip_damaged : bool
        Leave snapshots that cannot be read out of the series (listed in the
        run record ``run.json`` under ``skipped`` and in the
        summary) instead of stopping with an error that lists them.
    """

    format: str = opt("")
    scheduler: str = opt("serial")
    workers: int = opt(0)
    skip_damaged: bool = opt(False)

    def check(self):
        if self.workers < 0:
            raise ValueError(f"workers: expected 0 or more, got {self.workers}")


@dataclass(frozen=True)
class FinderConfig(Section, FinderParameters):
    """``[finder]``: the cluster finder (`clustertrace.finder.FinderParameters`,
    whose defaults, units and checks these are, plus ``method``).

    Attributes
    ----------
    method : str
        "potential" (thesis), "fof" or "hdbscan"; the keys each method takes
        are `FinderParameters.METHOD_KEYS`.
    """

    UNITS = {"phi_bg": "cm2 / s2", "r_pot_out": "pc", "epsilon": "pc"}

    method: str = opt("potential", choices=METHODS)

    def parameters(self) -> FinderParameters:
        """The library's `FinderParameters` of this section."""
        return FinderParameters(**{f.name: getattr(self, f.name)
                                   for f in fields(FinderParameters)})

    def find_kwargs(self) -> dict:
        """Keyword arguments of `clustertrace.finder.find_clusters`: ``method``
        and the parameters that method takes."""
        return {"method": self.method, **self.keywords(self.method)}


def _tracing_default(name):
    from clustertrace.tracing import trace_labels
    return _default_of(trace_labels, name)


@dataclass(frozen=True)
class TracingConfig(Section):
    """``[tracing]``: `clustertrace.tracing.trace_labels` (its defaults).

    Attributes
    ----------
    direction : str
        "backward" (thesis) or "forward".
    window : int
        Membership smoothing window [snapshots] (``smooth_window``).
    major_fraction : float
        Child mass fraction above which a merger is major.
    gap : int
        Snapshots a cluster may be missing and keep its identity.
    """

    direction: str = opt(_tracing_default("direction"), choices=("backward", "forward"))
    window: int = opt(_tracing_default("smooth_window"), unit="snapshots")
    major_fraction: float = opt(_tracing_default("major_fraction"))
    gap: int = opt(_tracing_default("gap"), unit="snapshots")

    def keywords(self) -> dict:
        """Keyword arguments of `clustertrace.tracing.trace_labels`."""
        return {"direction": self.direction, "smooth_window": self.window,
                "major_fraction": self.major_fraction, "gap": self.gap}


def _reconstruct_default(name):
    from clustertrace.reconstruct import reconstruct
    return _default_of(reconstruct, name)


def _accretion_time_default():
    from clustertrace.history import AccretionHistory
    return _default_of(AccretionHistory.from_reconstruction, "time")


@dataclass(frozen=True)
class HistoryConfig(Section):
    """``[history]``: the accretion history (reconstruction defaults:
    `clustertrace.reconstruct.reconstruct`'s).

    Attributes
    ----------
    mode : str
        "auto" (exact logs, else reconstruct, else none), "exact",
        "reconstruct" or "none".
    sink_tracks : str
        "auto" (``*.sink`` next to the dumps), "" (none) or a glob.
    tol, pos_tol, nsamp, vanished_path : float, float, int, str
        Reconstruction: relative slack on the accretion radius, sink-matching
        tolerance, samples along each sink path, path of vanished gas.
    accretion_time : str
        Reconstructed accretion time: "t_end", "t_start" or "mid".
    """

    mode: str = opt("auto", choices=("auto", "exact", "reconstruct", "none"))
    sink_tracks: str = opt("auto")
    tol: float = opt(_reconstruct_default("tol"))
    pos_tol: float = opt(_reconstruct_default("pos_tol"))
    nsamp: int = opt(_reconstruct_default("nsamp"))
    vanished_path: str = opt(_reconstruct_default("vanished_path"),
                             choices=("sinks", "ballistic", "frozen"))
    accretion_time: str = opt(_accretion_time_default(), choices=("t_end", "t_start", "mid"))

    def keywords(self) -> dict:
        """Keyword arguments of `clustertrace.reconstruct.reconstruct`."""
        return {"tol": self.tol, "pos_tol": self.pos_tol, "nsamp": self.nsamp,
                "vanished_path": self.vanished_path}


@dataclass(frozen=True)
class TablesConfig(Section):
    """``[tables]``: the chapter 5-6 tables (units per key: `unit`, docs/pipeline.md)."""

    mass_bins: list = opt([100.0, 300.0, 1000.0], unit="Msun")
    r_min: float = opt(0.01, unit="pc")
    r_max: float = opt(30.0, unit="pc")
    n_r: int = opt(31)
    presink_lead: float = opt(-1.0, unit="Myr")
    softening: str = opt("h")
    gravity: str = opt("tree", choices=("tree", "direct"))
    accretion_windows: list = opt([0.5, 1.0, 2.0, 5.0], unit="Myr")
    n_min: float = opt(1e-2, unit="cm-3")
    n_max: float = opt(1e7, unit="cm-3")
    bins_per_decade: int = opt(4)
    mu: float = opt(1.0, unit="m_H")
    slope_mass_range: list = opt([0.1, 0.9])
    gas_radius: float = opt(3.0, unit="pc")
    iso_densities: list = opt([1.0, 100.0, 10000.0], unit="Msun / pc3")
    iso_potentials: list = opt([1e11, 1e12], unit="cm2 / s2")
    clump_relation: list = opt([3.42, 1.67])
    n_reference_clusters: int = opt(10)

    def check(self):
        self.softening_length()
        if len(self.clump_relation) not in (0, 2):
            raise ValueError(f"clump_relation = {self.clump_relation}: expected "
                             "[log10 M at 1 pc, slope] or [] (no line)")

    def softening_length(self):
        """``softening`` as `clustertrace.reservoirs.presink_profiles` takes it:
        "h", None (point masses) or a length [pc]."""
        text = self.softening
        if text == "h":
            return "h"
        if text in ("none", ""):
            return None
        try:
            return float(text)
        except ValueError:
            raise ValueError(f"softening = {text!r}: expected 'h', 'none' or a "
                             "length in pc such as '0.01'") from None


@dataclass(frozen=True)
class AssociationsConfig(Section, DetectorParameters):
    """``[associations]``: chapter 7; the detector's thresholds are
    `clustertrace.associations.DetectorParameters` (its defaults and checks).

    Attributes
    ----------
    membership : str
        Traced cluster -> fixed sink set: "ever", "last" or "peak".
    system : int
        Traced cluster chapter 7 shows; -1 = the detector's choice.
    comparisons : list
        Its comparison clusters; [] = the detector's choice.
    external_gas : bool
        Gas not to be accreted by a system counts as an external source.
    gravity : str
        Tidal forces and pair energies: "direct" or "tree".
    map_background : int
        Fig. 7.4: environment gas particles per map.
    """

    UNITS = {"min_expansion_time": "Myr", "min_tidal_time": "Myr", "final_window": "Myr",
             "smooth": "snapshots"}

    membership: str = opt("ever", choices=("ever", "last", "peak"))
    system: int = opt(-1)
    comparisons: list = opt([])
    external_gas: bool = opt(False)
    gravity: str = opt("direct", choices=("direct", "tree"))
    map_background: int = opt(20000)

    def detector(self) -> DetectorParameters:
        """The library's `DetectorParameters` of this section."""
        return DetectorParameters(**{f.name: getattr(self, f.name)
                                     for f in fields(DetectorParameters)})


@dataclass(frozen=True)
class MapsConfig(Section):
    """``[maps]``: the maps of chapters 5-6.

    Attributes
    ----------
    npix : int
        Pixels per side of every map.
    zoom_width : float
        Fig. 6.4 map side [pc] (capped to the cluster's gas extent).
    zoom_npix : int
        Fig. 6.4 pixels per side of each of its eight maps.
    max_points : int
        Scatter maps: at most this many points per layer.
    """

    npix: int = opt(256)
    zoom_width: float = opt(50.0, unit="pc")
    zoom_npix: int = opt(128)
    max_points: int = opt(200000)


#: Section name -> its dataclass, in the order of the file and the docs.
SECTIONS = {"run": RunConfig, "finder": FinderConfig, "tracing": TracingConfig,
            "history": HistoryConfig, "tables": TablesConfig,
            "associations": AssociationsConfig, "maps": MapsConfig}


@dataclass(frozen=True)
class Config:
    """The whole configuration: one attribute per section (`SECTIONS`).

    Build it with `load_config` (file and ``--set``) or `Config.from_dict`;
    change it with `updated`.  ``explicit`` holds the ``section.key`` names
    the user gave (`is_set`); it is not part of `to_dict` nor of any cache key.
    """

    run: RunConfig = field(default_factory=RunConfig)
    finder: FinderConfig = field(default_factory=FinderConfig)
    tracing: TracingConfig = field(default_factory=TracingConfig)
    history: HistoryConfig = field(default_factory=HistoryConfig)
    tables: TablesConfig = field(default_factory=TablesConfig)
    associations: AssociationsConfig = field(default_factory=AssociationsConfig)
    maps: MapsConfig = field(default_factory=MapsConfig)
    explicit: frozenset = field(default=frozenset(), repr=False, compare=False)

    def __getitem__(self, section):
        if section not in SECTIONS:
            raise KeyError(section)
        return getattr(self, section)

    def keys(self):
        """The section names."""
        return list(SECTIONS)

    def to_dict(self) -> dict:
        """``{section: {key: value}}``: the plain form (run record, cache keys)."""
        return {s: getattr(self, s).to_dict() for s in SECTIONS}

    def is_set(self, key) -> bool:
        """True when the user gave ``section.key`` (in the file or by ``--set``)."""
        return key in self.explicit

    @staticmethod
    def unit(key) -> str:
        """The unit of ``section.key`` ("" = none)."""
        section, _, name = key.partition(".")
        return SECTIONS[section].unit(name)

    def updated(self, values: dict, *, where="<overrides>", explicit=True) -> "Config":
        """A copy with ``{"section.key": value}`` changed, each value checked.

        Parameters
        ----------
        values : dict
            New values by ``section.key``.
        where : str
            Where they come from (starts error messages).
        explicit : bool
            Count them as given by the user (`is_set`).

        Raises
        ------
        ConfigError
            An unknown section or key, a value of the wrong type, or one the
            section's checks reject; the message names the key.
        """
        changes = {}
        for name, value in values.items():
            section, _, key = name.partition(".")
            if section not in SECTIONS:
                raise ConfigError(f"{where}: unknown section [{section}]; known: "
                                  f"{', '.join(SECTIONS)}")
            current = getattr(self, section)
            if key not in current.keys():
                raise ConfigError(f"{where}: [{section}] has no key {key!r}; known: "
                                  f"{', '.join(current.keys())}")
            default = getattr(current, key)
            changes.setdefault(section, {})[key] = settings.coerce(
                name, value, default, where=where, error=ConfigError)
        new = {}
        for section, kv in changes.items():
            try:
                new[section] = dataclasses.replace(getattr(self, section), **kv)
            except (ValueError, TypeError) as exc:
                # the checks' messages start with the field's name
                raise ConfigError(f"{where}: {section}.{exc}") from None
        keys = self.explicit | frozenset(values) if explicit else self.explicit
        return dataclasses.replace(self, **new, explicit=keys)

    @classmethod
    def from_dict(cls, data: dict, *, where="<dict>", explicit=False) -> "Config":
        """A configuration from ``{section: {key: value}}`` (e.g. `to_dict`,
        a run record); missing keys take the defaults."""
        flat = {}
        for section, table in data.items():
            if not isinstance(table, dict) and not isinstance(table, Section):
                raise ConfigError(f"{where}: [{section}]: expected a table")
            flat.update({f"{section}.{k}": v for k, v in dict(table).items()})
        return cls().updated(flat, where=where, explicit=explicit)


def load_config(path=None, overrides=()) -> Config:
    """Read the configuration.

    Parameters
    ----------
    path : str, optional
        A TOML file with one table per section; missing keys take the defaults.
    overrides : iterable of str
        ``section.key=value`` strings (``--set``), applied last
        (`clustertrace.core.settings.parse_assignments`).

    Returns
    -------
    Config
        Every section, with the keys given marked (`Config.is_set`).

    Raises
    ------
    ConfigError
        A missing or invalid file, an unknown section or key, or a value of
        the wrong type; the message names the key and the expected type.
    """
    cfg = Config()
    if path is not None:
        cfg = cfg.updated(settings.read_sections(path, error=ConfigError), where=str(path))
    return cfg.updated(settings.parse_assignments(overrides, error=ConfigError,
                                                  example="finder.ratio=3"), where="--set")


#: The defaults as plain dictionaries (``Config().to_dict()``), for reading.
DEFAULTS: dict = Config().to_dict()
