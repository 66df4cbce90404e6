"""One typed configuration, one ``--set`` parser, one stage table, open exported tables.

* every default is written once: the thesis Phi_bg only in
  `clustertrace.calibration` (no second literal anywhere in the packages),
  and the finder, the pipeline, the demo and Fig. 4.1 all read it from there;
* ``--set`` errors name the key and the expected type, and the pipeline's and
  the solver's commands parse ``--set`` with the same function;
* a stage's cache key changes when, and only when, one of its configuration
  keys or one of its inputs' keys changes;
* the exported tables under ``OUT/tables`` read back with pandas and astropy
  equal to the pipeline's tables, units included.
"""
import ast
import dataclasses
import inspect
import json
import os
import pathlib

import astropy.units as u
import numpy as np
import pandas as pd
import pytest
from astropy.table import QTable, Table

from clustertrace.calibration import THESIS_PHI_BG
from clustertrace.core import settings
from clustertrace.finder import FinderParameters
from refsolver.params import ParameterError, SimParams
from workflows import registry
from workflows import simulate_cmd
from workflows.config import DEFAULTS, SECTIONS, Config, ConfigError, load_config
from workflows.export import unit_of

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("clustertrace", "refsolver", "workflows", "figures")


# ---------------------------------------------------------------- defaults
def _numbers(path):
    """Every numeric literal of a module (``-x`` read as one number)."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) \
                and isinstance(node.operand, ast.Constant) \
                and isinstance(node.operand.value, (int, float)):
            yield -node.operand.value, node.lineno
        elif isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) \
                and not isinstance(node.value, bool):
            yield node.value, node.lineno


def test_the_thesis_phi_bg_is_written_once():
    where = [f"{p.relative_to(ROOT)}:{line}" for pkg in PACKAGES
             for p in sorted((ROOT / pkg).rglob("*.py"))
             for value, line in _numbers(p) if value == -1e11]
    assert where == [f"clustertrace/calibration.py:{_line_of_thesis_phi_bg()}"], where


def _line_of_thesis_phi_bg():
    src = (ROOT / "clustertrace" / "calibration.py").read_text().splitlines()
    return next(i + 1 for i, s in enumerate(src) if s.startswith("THESIS_PHI_BG ="))


def test_every_user_of_the_default_reads_the_one_source():
    from figures.ch4 import fig_4_1
    assert FinderParameters().phi_bg == THESIS_PHI_BG
    assert Config().finder.phi_bg == THESIS_PHI_BG == DEFAULTS["finder"]["phi_bg"]
    assert inspect.signature(fig_4_1).parameters["phi_bg"].default == THESIS_PHI_BG
    # the finder section is the library's FinderParameters (its checks, its defaults)
    assert isinstance(Config().finder, FinderParameters)
    lib = {f.name: f.default for f in dataclasses.fields(FinderParameters)}
    assert {k: DEFAULTS["finder"][k] for k in lib} == lib


def test_library_defaults_are_read_from_the_library():
    from clustertrace.associations import DetectorParameters
    from clustertrace.reconstruct import reconstruct
    from clustertrace.tracing import trace_labels
    sig = inspect.signature(trace_labels).parameters
    t = Config().tracing
    assert t.keywords() == {k: sig[k].default for k in t.keywords()}
    sig = inspect.signature(reconstruct).parameters
    h = Config().history
    assert h.keywords() == {k: sig[k].default for k in h.keywords()}
    assert Config().associations.detector() == DetectorParameters()


def test_finder_keys_per_method_come_from_the_parameters():
    names = tuple(f.name for f in dataclasses.fields(FinderParameters))
    assert FinderParameters.METHOD_KEYS["potential"] == names
    prm = FinderParameters(min_members=8)
    assert prm.keywords("fof") == {"min_members": 8, "epsilon": 0.05, "check_bound": True}
    cfg = load_config(overrides=["finder.method=hdbscan"])
    assert cfg.finder.find_kwargs() == {"method": "hdbscan", "min_members": 6,
                                        "epsilon": 0.05, "check_bound": True}
    with pytest.raises(ValueError, match="method"):
        prm.keywords("kmeans")


def test_units_and_round_trip():
    assert Config.unit("finder.phi_bg") == "cm2 / s2"
    assert Config.unit("finder.r_pot_out") == "pc"
    assert Config.unit("tables.accretion_windows") == "Myr"
    assert Config.unit("associations.final_window") == "Myr"
    cfg = load_config(overrides=["tables.mass_bins=[5, 10]", "tracing.gap=3"])
    again = Config.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg and again.to_dict() == cfg.to_dict()
    assert set(cfg.to_dict()) == set(SECTIONS)


# ---------------------------------------------------------------- --set
def test_set_errors_name_the_key_and_the_type(tmp_path):
    cases = {"finder.ratio=big": r"finder\.ratio = 'big': expected a float",
             "finder.min_members=2.5": r"finder\.min_members = 2\.5: expected an integer",
             "finder.check_bound=1": r"finder\.check_bound = 1: expected a boolean",
             "tables.mass_bins=5": r"tables\.mass_bins = 5: expected a list of numbers",
             "run.format=3": r"run\.format = 3: expected a string",
             "finder.rati=1": r"\[finder\] has no key 'rati'",
             "nope.x=1": r"unknown section \[nope\]",
             "finder.phi_bg": r"expected section\.key=value",
             "finder.method=kmeans": r"finder\.method: expected one of",
             "finder.ratio=-1": r"finder\.ratio: expected a positive number",
             "tables.softening=soft": r"tables\.softening = 'soft'"}
    for item, msg in cases.items():
        with pytest.raises(ConfigError, match=msg):
            load_config(overrides=[item])
    f = tmp_path / "c.toml"
    f.write_text("[finder]\nratio = 'x'\n")
    with pytest.raises(ConfigError, match=r"c\.toml: finder\.ratio = 'x': expected a float"):
        load_config(f)


def test_is_set_says_whether_the_user_gave_a_key(tmp_path):
    assert not load_config().is_set("finder.phi_bg")
    assert load_config(overrides=["finder.phi_bg=-3e10"]).is_set("finder.phi_bg")
    f = tmp_path / "c.toml"
    f.write_text("[finder]\nphi_bg = -3e10\n")
    cfg = load_config(f)
    assert cfg.is_set("finder.phi_bg") and cfg.finder.phi_bg == -3e10
    # an internal change (the demo's calibrated threshold) is not the user's
    assert not load_config().updated({"finder.phi_bg": -2e10},
                                     explicit=False).is_set("finder.phi_bg")


def test_the_solver_and_the_pipeline_share_the_parser(monkeypatch):
    items = ["integrator.courant=0.2", "output.prefix=run", 'output.prefix="x y"',
             "hydro.box=[1, 2, 3]", "sinks.enabled=true"]
    assert simulate_cmd.parse_set(items) == settings.parse_assignments(items)
    # both commands go through settings.parse_assignments
    seen = []
    real = settings.parse_assignments

    def spy(items, **kw):
        seen.append(list(items))
        return real(items, **kw)
    monkeypatch.setattr(settings, "parse_assignments", spy)
    load_config(overrides=["finder.ratio=3"])
    simulate_cmd.parse_set(["integrator.courant=0.2"])
    assert seen == [["finder.ratio=3"], ["integrator.courant=0.2"]]
    monkeypatch.undo()
    # and the same type rule, with the same message form
    with pytest.raises(ParameterError, match=r"integrator\.courant = 'big': expected a float"):
        SimParams().updated(simulate_cmd.parse_set(["integrator.courant=big"]), source="--set")
    with pytest.raises(ParameterError, match=r"integrator\.max_bins = 2\.5: expected an integer"):
        SimParams().updated({"integrator.max_bins": 2.5}, source="--set")
    with pytest.raises(ParameterError, match="expected section.key=value"):
        simulate_cmd.parse_set(["courant"])
    assert SimParams().updated(simulate_cmd.parse_set(["integrator.max_bins=12"])) \
        .integrator.max_bins == 12


# ---------------------------------------------------------------- stage table
def _other_value(cfg, key):
    """A value of ``key`` different from the current one that the config accepts."""
    section, name = key.split(".")
    v = cfg[section][name]
    if isinstance(v, bool):
        cands = [not v]
    elif isinstance(v, int):
        cands = [v + 1, v + 2]
    elif isinstance(v, float):
        cands = [v * 1.5 + 1.0, v + 0.5, v * 0.9, -v]
    elif isinstance(v, list):
        cands = [[*v, 1.0], [], [1.0, 2.0], [0.2, 0.8]]
    else:
        cands = ["0.01", "none", "local", "phantom", "forward", "fof", "literal", "flat",
                 "reconstruct", "ballistic", "mid", "last", "tree", "direct", "sinks", "both",
                 "*.x"]
    for c in cands:
        if c == v:
            continue
        try:
            return cfg.updated({key: c})
        except ConfigError:
            continue
    raise AssertionError(f"no other value for {key}")


def _input_keys():
    keys = {s.name: f"key-of-{s.name}" for s in registry.STAGES}
    keys["clusters"] = ["k0", "k1"]
    return keys


def test_a_stage_key_changes_when_and_only_when_its_keys_change():
    base = Config()
    every = [f"{s}.{k}" for s in SECTIONS for k in base[s].keys()]
    inputs = _input_keys()
    for entry in registry.STAGES:
        if entry.name == "series":
            continue
        mine = registry.config_keys(entry, base)
        k0 = registry.stage_key(entry, base, inputs)
        for key in every:
            k1 = registry.stage_key(entry, _other_value(base, key), inputs)
            assert (k1 != k0) == (key in mine), (entry.name, key)
        for name in registry.ALL_STAGES:
            other = dict(inputs, **{name: "changed"})
            k1 = registry.stage_key(entry, base, other)
            assert (k1 != k0) == (name in entry.input_names), (entry.name, name)
        bumped = dataclasses.replace(entry, version=entry.version + 1)
        assert registry.stage_key(bumped, base, inputs) != k0


def test_the_stage_table_is_complete_and_ordered():
    seen = []
    for entry in registry.STAGES:
        assert (entry.compute is None) != (entry.run is None), entry.name
        assert set(entry.requires) <= set(seen), (entry.name, entry.requires)
        seen.append(entry.name)
    assert registry.ALL_STAGES[:4] == ("series", "history", "clusters", "trace")
    assert registry.with_dependencies(["figure_data"]) == {
        "history", "clusters", "trace", "sink_table", "cluster_table",
        "cluster_reservoirs", "figure_data"}
    with pytest.raises(ValueError, match="unknown stage 'nope'"):
        registry.with_dependencies(["nope"])


def test_cache_keys_of_the_stage_table_are_the_earlier_ones():
    """The keys hash the same parts as before the stage table (so the caches
    of earlier runs stay valid): e.g. the sink table's key is
    make_key(name, version, tables.mu, history key, trace key).  (Version 3
    of associations: Fig. 7.4's epochs changed its tables, issue 18.)"""
    from workflows.cache import make_key
    cfg, inputs = Config(), _input_keys()
    st = registry.stage("sink_table")
    assert registry.stage_key(st, cfg, inputs) == make_key(
        "sink_table", 1, 1.0, "key-of-history", "key-of-trace")
    st = registry.stage("figure_data")
    params = {k: cfg.tables[k] for k in ("gas_radius", "iso_densities", "iso_potentials",
                                         "n_reference_clusters", "clump_relation")}
    assert registry.stage_key(st, cfg, inputs) == make_key(
        "figure_data", 1, params, ("key-of-sink_table", "key-of-cluster_table",
                                   "key-of-cluster_reservoirs"))
    st = registry.stage("associations")
    assert registry.stage_key(st, cfg, inputs) == make_key(
        "associations", 3, DEFAULTS["associations"], DEFAULTS["tracing"], ["k0", "k1"],
        "key-of-history")


# ---------------------------------------------------------------- exported tables
@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from test_pipeline import write_clumpy_series
    from workflows.pipeline import Pipeline
    tmp = tmp_path_factory.mktemp("export")
    write_clumpy_series(tmp / "run", n_snap=3)
    return Pipeline(tmp / "run", tmp / "out", progress=False).run()


def _same(df, back, units):
    assert list(back.columns) == list(df.columns)
    for c in df.columns:
        a, b = df[c].to_numpy(), back[c].to_numpy()
        if a.dtype.kind in "fiub":
            np.testing.assert_array_equal(a.astype(float), b.astype(float), err_msg=c)
        else:
            assert [str(x) for x in a] == [str(x) for x in b], c


def test_exported_tables_read_back_equal(run):
    tables = pathlib.Path(run.out) / "tables"
    index = json.loads((tables / "index.json").read_text())
    wanted = {"trace/events.ecsv", "trace/tracks.ecsv", "trace/lifetimes.ecsv",
              "trace/labels.ecsv", "sink_table/sinks.ecsv", "cluster_table/clusters.ecsv",
              "clusters/sinks.ecsv", "clusters/clusters.ecsv", "trace/tree.graphml",
              "trace/tree.json"}
    assert wanted <= set(index["files"])
    n = 0
    for rel, entry in index["files"].items():
        if not rel.endswith(".ecsv") or entry["stage"] == "clusters":
            continue
        df = run.table(entry["stage"], entry["table"])
        units = df.attrs.get("units", {})
        # pandas, without our code
        _same(df, pd.read_csv(tables / rel, comment="#"), units)
        # astropy: the same values, and every unit of the table's attrs
        qt = QTable.read(tables / rel)
        t = Table.read(tables / rel)
        _same(df, t.to_pandas(), units)
        for c, unit in units.items():
            if not unit or c not in t.colnames:
                continue
            want = unit_of(unit)
            if isinstance(want, u.UnrecognizedUnit):      # a name astropy does not parse: kept as text
                assert t[c].unit.to_string() == unit, (rel, c)
            else:
                assert t[c].unit == want, (rel, c)
                assert isinstance(qt[c], u.Quantity), (rel, c)
        n += 1
    assert n >= 8
    # the per-snapshot finder tables, as one table with snapshot and time
    s = pd.read_csv(tables / "clusters" / "sinks.ecsv", comment="#")
    for i in range(3):
        ref = run.sink_labels(i)
        got = s[s["snapshot"] == i].drop(columns=["snapshot", "time"]).reset_index(drop=True)
        _same(ref, got, {})
        assert (s.loc[s["snapshot"] == i, "time"] == ref.attrs["time"]).all()
    assert Table.read(tables / "clusters" / "sinks.ecsv")["phi_local"].unit == u.cm**2 / u.s**2


def test_merger_tree_exported(run):
    import networkx as nx
    tables = pathlib.Path(run.out) / "tables"
    g = nx.read_graphml(tables / "trace" / "tree.graphml")
    with open(tables / "trace" / "tree.json") as fh:
        data = json.load(fh)
    assert g.number_of_nodes() == len(data["tree"]["nodes"]) > 0
    assert nx.node_link_graph(data["tree"], edges="links").number_of_edges() \
        == g.number_of_edges()


def test_export_is_atomic_and_skipped_when_unchanged(run):
    from workflows.export import export_tables
    from workflows.result import PipelineResult
    tables = pathlib.Path(run.out) / "tables"
    mtime = (tables / "index.json").stat().st_mtime_ns
    res = PipelineResult.from_dir(run.out)          # the one documented loader
    export_tables(res)
    assert (tables / "index.json").stat().st_mtime_ns == mtime
    (tables / "stale.ecsv").write_text("x")
    export_tables(res, force=True)
    assert not (tables / "stale.ecsv").exists()      # a whole new folder, renamed in place
    assert not [p for p in os.listdir(run.out) if p.startswith(".tables")]
    assert not list(tables.rglob(".tmp-*"))


def test_docs_list_every_key():
    """docs/pipeline.md's configuration table has a row for every key."""
    import re
    text = (ROOT / "docs" / "pipeline.md").read_text()
    listed = set()
    for line in text.splitlines():
        if not line.startswith("| `"):
            continue
        names = re.findall(r"`([a-z_.]+)`", line.split("|")[1])
        section = None
        for n in names:
            if "." in n:
                section, n = n.split(".", 1)
            if section in SECTIONS:
                listed.add(f"{section}.{n}")
    every = {f"{s}.{k}" for s in SECTIONS for k in Config()[s].keys()}
    assert every - listed == set()
