"""Pipeline configuration: a TOML file, with the thesis parameters as defaults.

The configuration has one table per stage.  Every key can be set from the
command line as ``--set section.key=value`` (the value is parsed as TOML, so
``--set finder.ratio=3`` gives a number and ``--set run.format='"phantom"'``
or ``--set run.format=phantom`` a string).  ``docs/pipeline.md`` lists every
key with its unit; `DEFAULTS` below is the single source of the defaults.
"""
from __future__ import annotations

import copy
import os

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

from clustertrace.core.errors import ClustertraceError

#: Defaults (thesis values, chapter 4).  Units are in the key names' docs.
DEFAULTS: dict[str, dict] = {
    "run": {
        "format": "",            # snapshot format; "" = detect from content
        "scheduler": "serial",   # "serial", "local" (dask LocalCluster) or an address
        "workers": 0,            # dask local workers; 0 = one per core
    },
    "finder": {
        "method": "potential",   # "potential", "fof" or "hdbscan"
        "phi_bg": -1e11,         # background potential threshold [cm^2 s^-2]
        "ratio": 2.0,            # critical local-to-enclosed potential ratio
        "r_pot_out": 2.0,        # outer radius of the potentials [pc]
        "epsilon": 0.05,         # potential smoothing length [pc]
        "min_members": 6,        # minimum sinks per cluster
        "enclosed": "spherical",  # reading of eq. 4.2: "spherical" or "literal"
        "beyond": "none",        # enclosed potential beyond R_pot_out: "none" or "flat"
        "check_bound": True,     # remove unbound clusters (sinks only: no gas binds them)
    },
    "tracing": {
        "direction": "backward",  # "backward" (thesis) or "forward"
        "window": 2,              # membership smoothing window [snapshots]
        "major_fraction": 0.3,    # child mass fraction above which a merger is major
        "gap": 2,                 # snapshots a cluster may be missing and keep its identity
    },
    "history": {
        "mode": "auto",           # "auto", "exact" (event logs), "reconstruct", "none"
        "sink_tracks": "auto",    # "auto" (*.sink next to the dumps), "" (none) or a glob
        "tol": 0.05,              # reconstruction: relative slack on the accretion radius
        "pos_tol": 3.0,           # reconstruction: sink-matching distance tolerance
        "nsamp": 33,              # reconstruction: samples along each sink path
        "vanished_path": "sinks",  # path of gas that vanished: "sinks", "ballistic", "frozen"
        "accretion_time": "t_end",     # reconstructed accretion time: "t_end", "t_start", "mid"
    },
    "tables": {
        "mass_bins": [100.0, 300.0, 1000.0],      # final sink mass bin edges [Msun]
        "r_min": 0.01,            # pre-sink profile radii: smallest [pc]
        "r_max": 30.0,            # largest [pc]
        "n_r": 31,                # number of log-spaced radii
        "presink_lead": -1.0,     # profiles at t <= t_form - lead [Myr]; < 0: last snapshot before
        "softening": "h",         # reservoir E_grav softening: "h" (gas h), "none", or a number [pc] as text
        "gravity": "tree",        # reservoir E_grav: "tree" or "direct"
        "accretion_windows": [0.5, 1.0, 2.0, 5.0],  # Figs. 5.8, 5.9 accretion windows [Myr]
        "n_min": 1e-2,            # density bins: lowest number density [cm^-3]
        "n_max": 1e7,             # highest [cm^-3]
        "bins_per_decade": 4,     # bins per decade of density
        "mu": 1.0,                # mean particle mass [m_H] of number densities
        "slope_mass_range": [0.1, 0.9],   # enclosed-mass-slope fit range (mass fractions)
        "gas_radius": 3.0,        # Fig. 6.14: gas within this distance [pc]
        "iso_densities": [1.0, 100.0, 10000.0],   # Fig. 6.11 iso-density lines [Msun pc^-3]
        "iso_potentials": [1e11, 1e12],           # Fig. 6.11 iso-potential lines [cm^2 s^-2]
        "clump_relation": [3.42, 1.67],   # Fig. 6.11 clump M-R line: log10 M [Msun] at 1 pc, slope; [] = none
        "n_reference_clusters": 10,   # Fig. 6.6: clusters whose centre of mass is the origin
    },
    "associations": {
        "membership": "ever",     # traced cluster -> sink set: "ever", "last" or "peak"
        "system": -1,             # traced cluster drawn in chapter 7; -1 = the detector's choice
        "comparisons": [],        # its comparison clusters; [] = the detector's choice
        "external_gas": False,    # gas not to be accreted by a system counts as an external source
        "gravity": "direct",      # tidal forces and pair energies: "direct" or "tree"
        "map_background": 20000,  # Fig. 7.4: environment gas particles per map
        "collapse_factor": 1.5,   # detector: largest hmr before the minimum / minimum
        "expansion_factor": 1.25,  # detector: largest hmr after the minimum / minimum
        "min_expansion_time": 0.5,  # detector: time expanded after the minimum [Myr]
        "min_tidal_time": 0.5,    # detector: time tidally dominated after the minimum [Myr]
        "criterion": "q_tid",     # detector: "q_tid", "force_ratio", "both" or "either"
        "final_window": 0.5,      # detector: length of the final stretch [Myr]
        "hmr": "conserved",       # detector: half-mass radius of "conserved" mass or "sinks"
        "smooth": 3,              # detector: running-median window [snapshots], odd
        "min_members": 6,         # detector: smallest system [sinks]
        "absorbed_fraction": 0.5,  # detector: mass fraction in another cluster = absorbed
        "n_comparisons": 2,       # detector: comparison clusters per candidate
        "comparison_mass_factor": 5.0,  # detector: comparison mass within this factor
    },
    "maps": {
        "npix": 256,              # pixels per side of every map
        "zoom_width": 50.0,       # Fig. 6.4 map side [pc] (capped to the cluster's gas extent)
        "zoom_npix": 128,         # Fig. 6.4 pixels per side of each of its eight maps
        "max_points": 200000,     # scatter maps: at most this many points per layer
    },
}


class ConfigError(ClustertraceError, ValueError):
    """A configuration file or --set option is invalid."""


def load_config(path=None, overrides=()) -> dict:
    """Read the configuration.

    Parameters
    ----------
    path : str, optional
        A TOML file; missing keys take the defaults.
    overrides : iterable of str
        ``section.key=value`` strings, applied last.

    Returns
    -------
    dict
        ``{section: {key: value}}`` with every default present.

    Raises
    ------
    ConfigError
        Unknown section or key, or a value of the wrong type.
    """
    cfg = copy.deepcopy(DEFAULTS)
    if path is not None:
        if not os.path.exists(path):
            raise ConfigError(f"{path}: configuration file does not exist")
        with open(path, "rb") as fh:
            try:
                data = tomllib.load(fh)
            except tomllib.TOMLDecodeError as exc:
                raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
        for section, values in data.items():
            if not isinstance(values, dict):
                raise ConfigError(f"{path}: [{section}]: expected a table")
            for key, value in values.items():
                _set(cfg, section, key, value, where=path)
    for item in overrides:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        name, text = item.split("=", 1)
        section, key = name.split(".", 1)
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text  # a bare word is a string
        _set(cfg, section, key, value, where="--set")
    return cfg


def _set(cfg, section, key, value, *, where):
    if section not in cfg:
        raise ConfigError(f"{where}: unknown section [{section}]; known: "
                          f"{', '.join(cfg)}")
    if key not in cfg[section]:
        raise ConfigError(f"{where}: [{section}] has no key {key!r}; known: "
                          f"{', '.join(cfg[section])}")
    default = DEFAULTS[section][key]
    if isinstance(default, list):
        if not (isinstance(value, list) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            raise ConfigError(f"{where}: {section}.{key} = {value!r}: expected a list "
                              f"of numbers like {default!r}")
        cfg[section][key] = [float(v) for v in value]
        return
    if isinstance(default, bool) != isinstance(value, bool) or (
            isinstance(default, (int, float)) and not isinstance(value, (int, float))) or (
            isinstance(default, str) and not isinstance(value, str)):
        raise ConfigError(f"{where}: {section}.{key} = {value!r}: expected a "
                          f"{type(default).__name__} like {default!r}")
    if isinstance(default, float):
        value = float(value)
    cfg[section][key] = value
