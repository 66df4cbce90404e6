"""The main job (``make demo`` / ``clustertrace demo``).

1. **Simulate**: the reference solver (`refsolver.simulation.run`) on the
   embedded spiral-arm problem (`refsolver.spiral.make_spiral` with the
   options of `DEMO_RUNS`): self-gravity, SPH, Koyama-Inutsuka cooling, the
   galactic potential and sinks, whose creations and accretions are logged in
   every snapshot.  Resumable: a rerun continues from the last complete
   snapshot in ``OUT/run`` (``OUT/run-quick`` for ``--quick``) and reuses the
   finished ones; snapshots written with other parameters are replaced.
2. **Trace**: the pipeline (`workflows.pipeline.Pipeline`; exact accretion
   history from the event logs, clusters at every snapshot, tracing, the
   chapter 4-6 tables) with the cluster finder's background threshold
   Phi_bg read off this run's Fig. 4.1 data as the thesis read its own
   (`choose_phi_bg`; the thesis's -1e11 cm^2 s^-2 belongs to clusters of
   1e3-1e4 Msun), every stage cached.
3. **Figures**: every registered figure the tables support, with the HTML
   gallery (`workflows.figures_stage.draw_figures`).

The key numbers are printed and written to ``OUT/demo.json``.
"""
from __future__ import annotations

import copy
import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .cache import atomic_write_json
from .config import load_config
from .figures_stage import draw_figures
from .pipeline import Pipeline

#: The two demo runs: `refsolver.spiral.make_spiral` options (the full run is
#: the problem's defaults; docs/default-problem.md) and their folders.
#: The quick run keeps the particle mass (2 Msun), so the same sink scale.
DEMO_RUNS = {
    "full": {"folder": "run", "options": {}},
    "quick": {"folder": "run-quick", "options": {"n": 6000, "mass": 1.2e4, "t_end": 1.5}},
}
#: The thesis finder threshold [cm^2 s^-2] (thesis 4.1.4).
THESIS_PHI_BG = -1e11
#: Summary file written into the output folder.
SUMMARY = "demo.json"


@dataclass
class SimSummary:
    """What the simulation step did and what the run holds.

    Attributes
    ----------
    folder : str
        The snapshot folder.
    snapshots : int
        Snapshots in the folder at the end.
    written : int
        Snapshots written by this call (0: everything reused).
    wall_time : float
        Wall-clock time of this call [s].
    steps : int
        Integrator substeps of the whole run (from the last snapshot).
    evaluations : int
        Derivative evaluations of the whole run.
    t_end : float
        Time of the last snapshot [Myr].
    sinks : list of (float, int, float)
        (time [Myr], number of sinks, sink mass [Msun]) at every snapshot.
    gas_mass : float
        Initial gas mass [Msun].
    replaced : bool
        True if snapshots of other parameters were found and replaced.
    """

    folder: str
    snapshots: int = 0
    written: int = 0
    wall_time: float = 0.0
    steps: int = 0
    evaluations: int = 0
    t_end: float = 0.0
    sinks: list = field(default_factory=list)
    gas_mass: float = 0.0
    replaced: bool = False

    @property
    def n_sinks(self) -> int:
        """Sinks at the last snapshot."""
        return self.sinks[-1][1] if self.sinks else 0

    @property
    def sink_mass(self) -> float:
        """Sink mass at the last snapshot [Msun]."""
        return self.sinks[-1][2] if self.sinks else 0.0


def demo_problem(quick=False, t_end=None):
    """The spiral-arm problem of the full (or ``quick``) demo run.

    Parameters
    ----------
    quick : bool
        The smaller run.
    t_end : float, optional
        End time [Myr] instead of the run's (a multiple of its dt_out, 0.05).

    Returns
    -------
    refsolver.problems.Problem
    """
    from refsolver.spiral import make_spiral
    options = dict(DEMO_RUNS["quick" if quick else "full"]["options"])
    if t_end is not None:
        options["t_end"] = float(t_end)
    return make_spiral(**options)


def _comparable(params_dict):
    """A parameter dict without the keys that may change on a resumed run."""
    d = copy.deepcopy(params_dict)
    d["output"].pop("t_end", None)
    return d


def simulate(folder, problem, *, progress=True) -> SimSummary:
    """Run (or resume, or reuse) the solver on ``problem`` into ``folder``.

    Parameters
    ----------
    folder : str
        Snapshot folder (created).
    problem : refsolver.problems.Problem
        The problem; its parameters are the run's.
    progress : bool
        Progress bar on stderr.

    Returns
    -------
    SimSummary

    Notes
    -----
    If the last snapshot in ``folder`` was written with other parameters
    (``output.t_end`` excepted, which a resumed run may extend), the run
    starts afresh and replaces the old snapshots.
    """
    from refsolver import simulation as sim
    params = problem.params
    found = sim.find_snapshots(folder, params.output.prefix)
    replaced = False
    why = ""
    if found:
        # the last complete snapshot (an unreadable last file is skipped)
        point = sim.find_resume_point(folder, params.output.prefix)
        if point is None:
            replaced, why = True, "no complete snapshot"
        elif _comparable(point.params.to_dict()) != _comparable(params.to_dict()):
            replaced, why = True, "snapshots of other parameters"
    t0 = time.perf_counter()
    if replaced:
        print(f"[demo] {folder} holds {why}: running afresh")
        res = sim.run(problem, params, folder, progress=progress, overwrite=True)
    else:
        res = sim.run(problem, params, folder, progress=progress, resume=True)
    summary = SimSummary(folder=folder, written=len(res.paths),
                         wall_time=time.perf_counter() - t0, replaced=replaced,
                         steps=int(res.state.step),
                         evaluations=int(res.state.integrator.get("n_eval", 0)),
                         t_end=float(res.state.t),
                         gas_mass=float(problem.state.mass.sum()))
    summary.sinks = sink_history(folder)
    summary.snapshots = len(summary.sinks)
    return summary


def sink_history(folder) -> list:
    """(time [Myr], number of sinks, sink mass [Msun]) of every snapshot."""
    from clustertrace import open_series
    out = []
    for snap in open_series(folder):
        s = snap.sinks
        out.append((float(snap.time), int(len(s)),
                    float(np.sum(s["mass"])) if len(s) else 0.0))
    return out


def scaled_finder(folder, finder_cfg) -> tuple[dict, dict]:
    """The ``[finder]`` configuration with Phi_bg chosen for this run.

    Parameters
    ----------
    folder : str
        The run's snapshots.
    finder_cfg : dict
        The ``[finder]`` configuration (``r_pot_out`` and ``epsilon`` [pc]
        are used).

    Returns
    -------
    cfg : dict
        ``finder_cfg`` with ``phi_bg`` replaced [cm^2 s^-2].
    scaling : dict
        How it was chosen (`choose_phi_bg`).
    """
    from clustertrace import open_series
    from clustertrace.potentials import potential_change_data
    series = open_series(folder)
    data = potential_change_data(series, r_pot_out=finder_cfg["r_pot_out"],
                                 epsilon=finder_cfg["epsilon"])
    last = series[-1].sinks
    info = choose_phi_bg(data, last["pos"] if len(last) else np.zeros((0, 3)),
                         last["mass"] if len(last) else np.zeros(0),
                         r_pot_out=finder_cfg["r_pot_out"], epsilon=finder_cfg["epsilon"])
    return {**finder_cfg, "phi_bg": info["phi_bg"]}, info


#: Bins of -Phi per decade in the Fig. 4.1 statistic (edges at 10^(k / BINS)).
BINS_PER_DECADE = 4
#: Pairs a bin needs for its scatter to count.
MIN_PAIRS = 10
#: The scatter of the clustered (virialised) sinks: this factor above that of
#: the shallowest bin (the distributed sinks).
SCATTER_RISE = 2.0
#: Fallback: Phi_bg / (deep end of the local potentials at the last snapshot);
#: the thesis's clusters lie between the 1e11 and 1e12 cm^2 s^-2 iso-potential
#: lines (thesis 6.11) and its threshold is the shallow end, -1e11: a decade.
PHI_BG_FRACTION = 0.1
#: The deep end of the local potentials: this percentile of -Phi_local.
PHI_DEEP_PERCENTILE = 90.0


def choose_phi_bg(change, pos, mass, *, r_pot_out=2.0, epsilon=0.05) -> dict:
    """Phi_bg of a run whose clusters are lighter than the thesis's.

    The thesis value, -1e11 cm^2 s^-2, belongs to its clusters of 1e3-1e4
    Msun; it was read off thesis Fig. 4.1 as the potential below which the
    ratio of a sink's local potentials at successive snapshots scatters
    (virialised motions in clusters) while at shallower potentials it does
    not (distributed sinks carried by large-scale flows; thesis 4.1.4).  The
    same reading is made here, on this run's Fig. 4.1 data: the
    scatter of ln(ratio) (`clustertrace.potentials.potential_change_scatter`,
    half the 16-84 % range) in bins of -Phi_mean, `BINS_PER_DECADE` per
    decade, bins with at least `MIN_PAIRS` pairs; going deeper from the
    shallowest such bin (the distributed level), Phi_bg is the shallow edge
    of the first bin whose scatter exceeds `SCATTER_RISE` times that level.

    If no bin rises so (too few sinks or snapshots), Phi_bg =
    `PHI_BG_FRACTION` x the `PHI_DEEP_PERCENTILE` th percentile of the
    local potentials (eq. 4.1) of the sinks at the last snapshot: the thesis
    threshold is a decade above its deepest cluster potentials (its clusters
    lie between the 1e11 and 1e12 cm^2 s^-2 iso-potential lines, thesis
    Fig. 6.11).  Without any sink with a neighbour the thesis value is kept.

    Parameters
    ----------
    change : pandas.DataFrame
        `clustertrace.potentials.potential_change_data` of the run.
    pos : (N, 3) array_like
        Sink positions at the last snapshot [pc].
    mass : (N,) array_like
        Their masses [Msun].
    r_pot_out, epsilon : float
        Outer radius and smoothing length of the local potential [pc].

    Returns
    -------
    dict
        ``phi_bg`` [cm^2 s^-2], ``method`` ("fig-4.1", "deepest" or
        "thesis"), ``rule`` (one line), ``thesis_phi_bg``, ``pairs``,
        ``baseline`` and ``rise`` (scatters of the distributed level and of
        the bin that set Phi_bg; None otherwise), ``phi_deep`` (fallback).
    """
    from clustertrace.potentials import potential_change_scatter
    out = {"thesis_phi_bg": THESIS_PHI_BG, "pairs": int(len(change)), "baseline": None,
           "rise": None, "phi_deep": None}
    x = -np.asarray(change["phi_mean_cgs"], float)
    if len(x):
        lo = np.floor(np.log10(x.min()) * BINS_PER_DECADE)
        hi = np.ceil(np.log10(x.max()) * BINS_PER_DECADE) + 1
        edges = 10.0 ** (np.arange(lo, hi + 1) / BINS_PER_DECADE)
        sc = potential_change_scatter(change, bins=edges)
        sc = sc[sc["n"] >= MIN_PAIRS]                    # rows: shallow first
        if len(sc) >= 2:
            base = float(sc["scatter"].iloc[0])
            rising = sc.iloc[1:][sc["scatter"].iloc[1:] > SCATTER_RISE * base]
            if len(rising):
                row = rising.iloc[0]
                return {**out, "phi_bg": float(row["phi_hi_cgs"]), "method": "fig-4.1",
                        "baseline": base, "rise": float(row["scatter"]),
                        "rule": f"thesis 4.1.4 on this run's Fig. 4.1: the potential-ratio "
                                f"scatter rises from {base:.3g} to {row['scatter']:.3g} "
                                f"below {row['phi_hi_cgs']:.3g} cm^2/s^2"}
    return {**out, **_deepest_rule(pos, mass, r_pot_out, epsilon)}


def _deepest_rule(pos, mass, r_pot_out, epsilon) -> dict:
    from clustertrace import units as cu
    from clustertrace.potentials import local_potential
    pos = np.asarray(pos, float).reshape(-1, 3)
    mass = np.asarray(mass, float).reshape(-1)
    phi = np.asarray(cu.potential_to_cgs(local_potential(pos, mass, r_pot_out, epsilon)))
    phi = phi[phi < 0]
    if not len(phi):
        return {"phi_bg": THESIS_PHI_BG, "method": "thesis",
                "rule": "thesis value: no sink has a neighbour within r_pot_out"}
    deep = -float(np.percentile(-phi, PHI_DEEP_PERCENTILE))
    return {"phi_bg": PHI_BG_FRACTION * deep, "method": "deepest", "phi_deep": deep,
            "rule": f"{PHI_BG_FRACTION:g} x the {PHI_DEEP_PERCENTILE:g}th-percentile local "
                    f"potential {deep:.3g} cm^2/s^2 of the sinks at the end (no Fig. 4.1 "
                    "scatter rise to read)"}


def run_demo(out="out", *, quick=False, config=None, progress=True, t_end=None,
             phi_bg_from_run=True):
    """Run the demo into ``out``; return 0 on success.

    Parameters
    ----------
    out : str
        Output folder: snapshots in ``out/run`` (``out/run-quick``), the
        pipeline's stages, ``out/figures/index.html``, ``out/demo.json``.
    quick : bool
        The smaller run (`DEMO_RUNS`).
    config : dict, optional
        Pipeline configuration (default `workflows.config.load_config()`);
        its ``finder.phi_bg`` is replaced by the value `choose_phi_bg` reads
        off the run.
    progress : bool
        Progress bars on stderr.
    t_end : float, optional
        Run the solver to this time [Myr] instead (a rerun with a later
        t_end resumes from the last snapshot).
    phi_bg_from_run : bool
        Replace ``finder.phi_bg`` by `choose_phi_bg` of the run (default);
        False keeps the configuration's value.
    """
    t0 = time.perf_counter()
    kind = "quick" if quick else "full"
    folder = os.path.join(out, DEMO_RUNS[kind]["folder"])
    problem = demo_problem(quick, t_end)
    print(f"[demo] {problem.description}")
    sim_sum = simulate(folder, problem, progress=progress)
    cfg = copy.deepcopy(config if config is not None else load_config())
    if phi_bg_from_run:
        cfg["finder"], scaling = scaled_finder(folder, cfg["finder"])
    else:
        scaling = {"phi_bg": cfg["finder"]["phi_bg"], "method": "user",
                   "thesis_phi_bg": THESIS_PHI_BG, "rule": "finder.phi_bg as given"}
    t1 = time.perf_counter()
    res = Pipeline(folder, out, cfg, progress=progress).run()
    fig = draw_figures(res, cfg, folder, progress=progress)
    summary = _summary(kind, sim_sum, scaling, res, fig, t_trace=time.perf_counter() - t1,
                       t_total=time.perf_counter() - t0)
    atomic_write_json(os.path.join(out, SUMMARY), summary)
    for line in summary_lines(summary):
        print(line)
    return 0


def _summary(kind, sim_sum, scaling, res, fig, *, t_trace, t_total) -> dict:
    key = fig["key_numbers"]
    comp = {s: int(n) for s, n in res.computed.items() if s != "seconds"}
    return {
        "run": kind, "simulation": {**asdict(sim_sum), "n_sinks": sim_sum.n_sinks,
                                    "sink_mass": sim_sum.sink_mass},
        "finder_scaling": scaling,
        "key_numbers": {k: (v if isinstance(v, (int, float, str)) else str(v))
                        for k, v in key.items()},
        "stages_computed": comp,
        "figures": [f["number"] for f in fig["figures"]],
        "skipped": [{"number": e["number"], "reason": e["reason"]} for e in fig["skipped"]],
        "gallery": os.path.abspath(fig["gallery"]),
        "seconds": {"simulate": sim_sum.wall_time, "trace_and_figures": t_trace,
                    "total": t_total},
    }


def summary_lines(s) -> list:
    """The printed end-of-demo summary (list of lines) from `run_demo`'s summary."""
    sim, key, sc = s["simulation"], s["key_numbers"], s["finder_scaling"]
    done = "reused" if sim["written"] == 0 else f"{sim['written']} written"
    lines = [f"[demo] simulation: {sim['snapshots']} snapshots to t = {sim['t_end']:.3g} Myr "
             f"({done}, {sim['wall_time']:.1f} s), {sim['steps']} steps, "
             f"{sim['evaluations']} evaluations",
             f"[demo] sinks formed: {sim['n_sinks']} ({sim['sink_mass']:.4g} Msun, "
             f"{100 * sim['sink_mass'] / max(sim['gas_mass'], 1e-300):.1f} % of the gas)",
             f"[demo] finder: phi_bg = {sc['phi_bg']:.3g} cm^2/s^2 ({sc['rule']})",
             f"[demo] clusters: {key.get('traced clusters', 0)} traced, "
             f"{key.get('clusters at the end', 0)} at the end; mergers (major / minor): "
             f"{key.get('mergers (major / minor)', '0 / 0')}"]
    if "most massive final cluster: sink mass [Msun]" in key:
        lines.append(f"[demo] most massive final cluster: "
                     f"{key['most massive final cluster: sink mass [Msun]']} Msun in "
                     f"{key['most massive final cluster: members']} sinks")
    comp = s["stages_computed"]
    if "associations flagged" in key:
        shown = next((v for n, v in key.items() if "chapter 7" in n), "-")
        lines.append(f"[demo] associations flagged: {key['associations flagged']}; "
                     f"chapter 7 shows {shown}")
    lines.append(f"[demo] stages computed: {comp} ({sum(comp.values())} recomputed)")
    lines.append(f"[demo] figures: {len(s['figures'])} drawn, {len(s['skipped'])} skipped")
    for e in s["skipped"]:
        lines.append(f"    Fig. {e['number']} skipped: {e['reason']}")
    sec = s["seconds"]
    lines.append(f"[demo] gallery: {s['gallery']}")
    lines.append(f"[demo] {sec['total']:.1f} s (simulation {sec['simulate']:.1f} s, "
                 f"trace and figures {sec['trace_and_figures']:.1f} s)")
    return lines
