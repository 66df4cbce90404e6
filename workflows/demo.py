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
   (`choose_phi_bg`, `clustertrace.calibration`; the thesis's -1e11
   cm^2 s^-2 belongs to clusters of 1e3-1e4 Msun), every stage cached.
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

from clustertrace.calibration import THESIS_PHI_BG

from .cache import atomic_write_json
from .config import load_config
from .figures_stage import draw_figures
from .pipeline import Pipeline

#: The demo runs: `refsolver.spiral.make_spiral` options and their folders
#: (docs/default-problem.md).  All keep the particle mass (2 Msun), so the
#: same sink scale.
DEMO_RUNS = {
    # issue 18: the thesis region's mean density, a 154 pc region of 4e5 Msun
    # in 2e5 particles of 2 Msun, to 4.5 Myr (docs/default-problem.md, "The
    # default run")
    "full": {"folder": "run", "options": {"n": 200000, "mass": 4e5, "density": 1.0,
                                          "t_end": 4.5, "dt_out": 0.1}},
    # the same mean density in the interior of a 204 pc region whose faces
    # fade out over a fifth of each side (4.0e5 Msun in 199,748 particles of
    # 2 Msun): its clusters form inside, but it needs about 75 minutes
    # (docs/default-problem.md, "The run with faded faces")
    "faded": {"folder": "run-faded", "options": {"particle_mass": 2.0, "mass": 4.76e5,
                                                 "density": 1.0, "taper": 0.2,
                                                 "t_end": 4.5, "dt_out": 0.1}},
    # the earlier default: a cloud complex at 8 times that density
    # (`refsolver.spiral.DEFAULTS`), 1.7 Myr in about 6 minutes
    "cloud": {"folder": "run-cloud", "options": {}},
    "quick": {"folder": "run-quick", "options": {"n": 6000, "mass": 1.2e4, "t_end": 1.5}},
}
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


def demo_problem(quick=False, t_end=None, *, run=None):
    """The spiral-arm problem of a demo run.

    Parameters
    ----------
    quick : bool
        The smaller run (``run="quick"``).
    t_end : float, optional
        End time [Myr] instead of the run's (a multiple of its dt_out).
    run : str, optional
        A key of `DEMO_RUNS` (default "quick" if ``quick`` else "full").

    Returns
    -------
    refsolver.problem_base.Problem
    """
    from refsolver.spiral import make_spiral
    run = run or ("quick" if quick else "full")
    if run not in DEMO_RUNS:
        raise ValueError(f"run: expected one of {sorted(DEMO_RUNS)}, got {run!r}")
    options = dict(DEMO_RUNS[run]["options"])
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
    problem : refsolver.problem_base.Problem
        The problem; its parameters are the run's.
    progress : bool
        Progress bar on stderr.

    Returns
    -------
    SimSummary

    Notes
    -----
    If the last snapshot in ``folder`` was written with other parameters
    (``output.t_end`` excepted, which a resumed run may extend), or cannot
    be continued exactly (`refsolver.simulation.NoRestartState`: its restart
    file was removed), the run starts afresh and replaces the old snapshots.
    """
    from refsolver import simulation as sim
    params = problem.params
    found = sim.find_snapshots(folder, params.output.prefix)
    replaced = False
    why = ""
    if found:
        # the last complete snapshot (an unreadable last file is skipped)
        try:
            point = sim.find_resume_point(folder, params.output.prefix)
            if point is None:
                replaced, why = True, "no complete snapshot"
            elif _comparable(point.params.to_dict()) != _comparable(params.to_dict()):
                replaced, why = True, "snapshots of other parameters"
        except sim.NoRestartState:  # its restart files were removed or damaged
            replaced, why = True, "no exact state of its last snapshot"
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


def scaled_finder(folder, finder_cfg) -> tuple:
    """The ``[finder]`` configuration with Phi_bg chosen for this run.

    Parameters
    ----------
    folder : str
        The run's snapshots.
    finder_cfg : workflows.config.FinderConfig
        The ``[finder]`` configuration (``r_pot_out`` and ``epsilon`` [pc]
        are used).

    Returns
    -------
    cfg : workflows.config.FinderConfig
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
    return finder_cfg.replace(phi_bg=info["phi_bg"]), info


def choose_phi_bg(change, pos, mass, *, r_pot_out=2.0, epsilon=0.05) -> dict:
    """Phi_bg of the demo run, read off its own Fig. 4.1 data (thesis 4.1.4).

    `clustertrace.calibration.calibrate_phi_bg`: the change-point where the
    scatter of the potential ratio rises, with its 16-84 % bootstrap range.
    Where the data show no break, `clustertrace.calibration.phi_bg_from_depth`
    of the sinks at the end (a decade above their deepest local potentials)
    with a warning; without any sink with a neighbour, the thesis value.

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
        ``phi_bg`` [cm^2 s^-2], ``method`` ("change-point", "deepest" or
        "thesis"), ``rule`` (one line), ``thesis_phi_bg``, ``phi_bg_low``,
        ``phi_bg_high`` (16-84 % range, change-point only), ``warning``
        (None or why the value is a fallback or uncertain) and the
        calibration's numbers (``calibration``).
    """
    from clustertrace.calibration import calibrate_phi_bg, phi_bg_from_depth
    cal = calibrate_phi_bg(change)
    out = {"thesis_phi_bg": THESIS_PHI_BG, "calibration": cal.to_dict(),
           "phi_bg_low": cal.phi_bg_low, "phi_bg_high": cal.phi_bg_high,
           "warning": cal.warning}
    if cal.phi_bg is not None:
        return {**out, "phi_bg": cal.phi_bg, "method": "change-point",
                "rule": "thesis 4.1.4 on this run's Fig. 4.1: " + cal.describe()}
    value, deep = phi_bg_from_depth(pos, mass, r_pot_out=r_pot_out, epsilon=epsilon)
    if value is None:
        return {**out, "phi_bg": THESIS_PHI_BG, "method": "thesis",
                "rule": f"thesis value: {cal.describe()}; no sink has a neighbour within "
                        "r_pot_out"}
    return {**out, "phi_bg": value, "method": "deepest", "phi_deep": deep,
            "rule": f"0.1 x the 90th-percentile local potential {deep:.3g} cm^2/s^2 of the "
                    f"sinks at the end, because of {cal.describe()}"}


def run_demo(out="out", *, quick=False, config=None, progress=True, t_end=None,
             phi_bg_from_run=True, run=None):
    """Run the demo into ``out``; return 0 on success.

    Parameters
    ----------
    out : str
        Output folder: snapshots in ``out/run`` (``out/run-quick``), the
        pipeline's stages, ``out/figures/index.html``, ``out/demo.json``.
    quick : bool
        The smaller run (`DEMO_RUNS`).
    config : workflows.config.Config, optional
        Pipeline configuration (default `workflows.config.load_config()`);
        its ``finder.phi_bg`` is replaced by the value `choose_phi_bg` reads
        off the run unless ``phi_bg_from_run`` is False.
    progress : bool
        Progress bars on stderr.
    t_end : float, optional
        Run the solver to this time [Myr] instead (a rerun with a later
        t_end resumes from the last snapshot).
    phi_bg_from_run : bool
        Replace ``finder.phi_bg`` by `choose_phi_bg` of the run (default);
        False keeps the configuration's value.
    run : str, optional
        A key of `DEMO_RUNS` instead of ``quick`` ("cloud": the earlier,
        smaller default).
    """
    t0 = time.perf_counter()
    kind = run or ("quick" if quick else "full")
    problem = demo_problem(t_end=t_end, run=kind)
    folder = os.path.join(out, DEMO_RUNS[kind]["folder"])
    print(f"[demo] {problem.description}")
    sim_sum = simulate(folder, problem, progress=progress)
    cfg = config if config is not None else load_config()
    if phi_bg_from_run:
        finder, scaling = scaled_finder(folder, cfg.finder)
        cfg = cfg.updated({"finder.phi_bg": finder.phi_bg}, where="demo", explicit=False)
    else:
        scaling = {"phi_bg": cfg.finder.phi_bg, "method": "user",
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
             f"{key.get('mergers (major / minor)', '0 / 0')}; gaps bridged: "
             f"{key.get('cluster gaps bridged', 0)}; sink transfers: "
             f"{key.get('sink transfers between clusters', 0)}"]
    if sc.get("warning"):
        lines.insert(3, f"[demo] warning: phi_bg: {sc['warning']}")
    lines += [f"[demo] {name}: {text}" for name, text in key.items()
              if name.startswith("warning")]
    if "most massive final cluster: sink mass [Msun]" in key:
        lines.append(f"[demo] most massive final cluster: "
                     f"{key['most massive final cluster: sink mass [Msun]']} Msun in "
                     f"{key['most massive final cluster: members']} sinks")
    for name in ("final cluster mass range (min - max) [Msun]",
                 "first maximum compactness of a system [Myr]"):
        if name in key:
            lines.append(f"[demo] {name}: {key[name]}")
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
