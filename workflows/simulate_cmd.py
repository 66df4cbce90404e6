"""``clustertrace simulate PROBLEM --out DIR``: run the reference solver.

``clustertrace simulate --from SNAPSHOT --out DIR`` starts instead from a
snapshot of any readable format (`refsolver.from_snapshot`, issue #21): the
file's gas and sinks, the physics its header holds, the rest from
``--params``/``--set`` (which win over the file); the parameters read,
given and defaulted are printed before the run.  ``--from`` and a problem
name exclude each other; ``--resume`` continues such a run as any other.

Parameters come from the problem's defaults, then a TOML file (``--params``,
one table per section as in `refsolver.params`), then ``--set
section.key=value`` options (`clustertrace.core.settings`, the parser of
`workflows.config` too: values parsed as TOML, a bare word is a string),
then ``--t-end``.  With
``--restart SNAP`` or ``--resume`` the base is the snapshot's stored
parameters instead of the problem's; ``--resume`` finds the last complete
snapshot of the one run in ``--out`` from the files there, whatever its
prefix (`refsolver.simulation.find_resume_point`).  Both continue bitwise
from the snapshot's exact state (`refsolver.simulation.restart_state`): its
own integrator memory or the run's restart file ``--out/restart/`` that
matches it; an ordinary snapshot without one is a clear error naming the
snapshots that can be continued and ``--from`` for a new, approximate run.
Nothing from refsolver is imported until the command runs.
"""
from __future__ import annotations

import os
import sys


def add_arguments(parser):
    """Add the ``simulate`` options to an argparse (sub)parser."""
    parser.add_argument("problem", nargs="?", default=None,
                        help="problem name (refsolver.problems), e.g. evrard; or --from")
    parser.add_argument("--from", default=None, metavar="SNAPSHOT", dest="from_file",
                        help="start from this snapshot (Phantom, sphNG, GADGET/GIZMO, "
                             "SWIFT or ours) instead of a named problem")
    parser.add_argument("--temperature", type=float, default=None, metavar="K",
                        help="with --from: gas temperature [K] for u (adiabatic) or "
                             "hydro.cs_iso (isothermal), mu = 2.381")
    parser.add_argument("--perturb", type=float, default=0.0, metavar="EPS",
                        help="with --from: displace the gas by EPS h x N(0, 1) per coordinate "
                             "(seeded by output.seed), for realisations of a chaotic run")
    parser.add_argument("--units", default=None, metavar="KEY=Q,...",
                        help="with --from: the file's units, replacing its own, e.g. "
                             "'length=1 pc,mass=1 Msun,time=1 Myr' (time or velocity; "
                             "needed for Phantom runs without units)")
    parser.add_argument("--out", required=True, help="output folder for the snapshots")
    parser.add_argument("--n", type=int, default=None,
                        help="number of gas particles (fresh runs; default: the problem's; "
                             "with --from a random subset, masses scaled up)")
    parser.add_argument("--t-end", type=float, default=None, dest="t_end",
                        help="end time [Myr] (sets output.t_end; a multiple of "
                             "output.dt_out)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        dest="overrides",
                        help="override a parameter, e.g. --set integrator.tolerance=1e-4 "
                             "(repeatable; value parsed as TOML)")
    parser.add_argument("--params", default=None, metavar="FILE.toml",
                        help="TOML file with [section] tables of parameters")
    parser.add_argument("--restart", default=None, metavar="SNAP",
                        help="continue from this snapshot, exactly: it needs the full "
                             "state (a restart file, a snapshot of output.restart_every, "
                             "or a matching restart file in SNAP's folder/restart)")
    parser.add_argument("--resume", action="store_true",
                        help="continue from the last complete snapshot in --out")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing snapshots in --out (fresh runs)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def parse_set(items) -> dict:
    """``["section.key=value", ...]`` -> ``{"section.key": value}``.

    The one ``--set`` parser of the command line
    (`clustertrace.core.settings.parse_assignments`, as ``clustertrace trace``
    and ``demo`` use it); the values are type-checked against the parameters
    by `refsolver.params.SimParams.updated`.

    Raises
    ------
    refsolver.params.ParameterError
        An item is not of the form section.key=value.
    """
    from clustertrace.core.settings import parse_assignments
    from refsolver.params import ParameterError
    return parse_assignments(items, error=ParameterError,
                             example="integrator.tolerance=1e-4")


def read_params_file(path) -> dict:
    """The ``{"section.key": value}`` overrides of a TOML parameter file."""
    from clustertrace.core.settings import read_sections
    from refsolver.params import ParameterError
    return read_sections(path, error=ParameterError)


def _overrides(args):
    """Layers of overrides, in order, each (source, dict), checked up front."""
    from refsolver.params import SimParams
    layers = []
    if args.params:
        layers.append((args.params, read_params_file(args.params)))
    layers.append(("--set", parse_set(args.overrides)))
    if args.t_end is not None:
        layers.append(("--t-end", {"output.t_end": float(args.t_end)}))
    probe = SimParams()
    for source, ov in layers:  # unknown keys and bad types fail before any work
        probe = probe.updated(ov, source=source)
    return layers


def _apply(params, layers):
    for source, ov in layers:
        params = params.updated(ov, source=source)
    return params


def _explicit_prefix(layers):
    """``output.prefix`` if ``--params`` or ``--set`` give it, else None."""
    from refsolver.params import SimParams
    if not any("output.prefix" in ov for _, ov in layers):
        return None
    return _apply(SimParams(), layers).output.prefix


def _start(args, layers):
    """Where the run continues (``--restart`` / ``--resume``), or None for a fresh run.

    ``--resume`` takes the last complete snapshot of the run in ``--out``
    (`refsolver.simulation.find_resume_point`): the one series of
    ``{prefix}_NNNNN.h5`` there, or the series of the ``output.prefix``
    given with ``--params`` / ``--set``.

    Returns
    -------
    tuple or None
        ``(path, stored parameters, metadata)`` of the snapshot.
    """
    from refsolver import simulation as sim
    if args.restart and args.resume:
        raise sim.RunError("give either --restart SNAP or --resume, not both")
    if args.restart:
        _, params, meta = sim.load_run(args.restart)
        return args.restart, params, meta
    if not args.resume:
        return None
    point = sim.find_resume_point(args.out, _explicit_prefix(layers))
    if point is None:
        return None
    for path in point.skipped:
        print(f"simulate: {path} is not a complete refsolver snapshot; resuming from "
              f"{point.path}", file=sys.stderr)
    return point.path, point.params, point.meta


def _continue(args, layers, start):
    """Continue the run of snapshot ``start`` = (path, stored parameters, metadata);
    with ``--from``, of the same file and options (`refsolver.simulation.check_origin`)."""
    from refsolver import simulation as sim
    path, snap_params, meta = start
    sim.check_problem(meta, _problem_name(args), path)
    if args.from_file is not None:
        sim.check_origin(meta, {"source": os.path.abspath(args.from_file), "n": args.n,
                                "perturb": args.perturb}, path)
    params = _apply(snap_params, layers)
    return sim.run(None, params, args.out, restart=path, progress=not args.quiet)


def _fresh(args, layers):
    """A new run of the named problem (also ``--resume`` with nothing to resume)."""
    from refsolver import simulation as sim
    from refsolver.params import SimParams
    from refsolver.problems import make_problem
    seed = _apply(SimParams(), layers).output.seed
    if args.from_file is not None:
        return _fresh_from_file(args, layers, seed)
    problem = make_problem(args.problem, n=args.n, seed=seed)
    params = _apply(problem.params, layers)
    return sim.run(problem, params, args.out, progress=not args.quiet,
                   resume=args.resume, overwrite=args.overwrite)


def _problem_name(args):
    """The problem of the run: the name given, or `refsolver.from_snapshot.PROBLEM_NAME`."""
    if args.from_file is None:
        return args.problem
    from refsolver.from_snapshot import PROBLEM_NAME
    return PROBLEM_NAME


def _fresh_from_file(args, layers, seed):
    """A new run from the snapshot ``--from``: the layers are the user's overrides,
    which win over the file's values; the origin of each parameter is printed."""
    from refsolver import simulation as sim
    from refsolver.from_snapshot import from_snapshot, parameter_report
    merged = {}
    for _, ov in layers:
        merged.update(ov)
    problem = from_snapshot(args.from_file, n=args.n, seed=seed,
                            temperature=args.temperature, perturb=args.perturb,
                            units=parse_units(args.units), **merged)
    print(f"simulate: {parameter_report(problem)}")
    return sim.run(problem, problem.params, args.out, progress=not args.quiet,
                   resume=args.resume, overwrite=args.overwrite)


def parse_units(text):
    """``--units 'length=1 pc,mass=1 Msun,time=1 Myr'`` -> a ``units=`` dict.

    Parameters
    ----------
    text : str or None
        Comma-separated ``key=quantity`` pairs, keys among length, mass,
        time, velocity; quantities as astropy parses them.

    Returns
    -------
    dict of astropy.units.Quantity, or None for None

    Raises
    ------
    refsolver.simulation.RunError
        A pair that does not parse, naming ``--units`` and the pair.
    """
    if text is None:
        return None
    import astropy.units as u
    from refsolver import simulation as sim
    out = {}
    for item in filter(None, (x.strip() for x in text.split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in ("length", "mass", "time", "velocity"):
            raise sim.RunError(f"--units: expected KEY=QUANTITY with KEY one of length, "
                               f"mass, time, velocity; got {item!r}")
        try:
            out[key] = u.Quantity(value.strip())
        except (TypeError, ValueError) as exc:
            raise sim.RunError(f"--units: {key}: expected a quantity such as '1 pc'; got "
                               f"{value.strip()!r} ({exc})") from None
    return out


def _check_choice(args):
    from refsolver import simulation as sim
    if (args.problem is None) == (args.from_file is None):
        raise sim.RunError("give either a problem name or --from SNAPSHOT (one of them)")
    if args.temperature is not None and args.from_file is None:
        raise sim.RunError("--temperature applies to --from SNAPSHOT only")
    if args.perturb and args.from_file is None:
        raise sim.RunError("--perturb applies to --from SNAPSHOT only")
    if args.units is not None and args.from_file is None:
        raise sim.RunError("--units applies to --from SNAPSHOT only")


def run(args) -> int:
    """Run the ``simulate`` command; returns the exit status (0 on success).

    Raises
    ------
    refsolver.simulation.RunError
        The run cannot start; the message names this command's options
        (``--resume``, ``--overwrite``), not `refsolver.simulation.run`'s
        keywords.
    """
    from refsolver import simulation as sim
    layers = _overrides(args)
    _check_choice(args)
    try:
        start = _start(args, layers)
        res = _continue(args, layers, start) if start is not None else _fresh(args, layers)
    except sim.RunError as exc:
        if exc.cli_message == str(exc):
            raise
        raise sim.RunError(exc.cli_message) from None
    except ModuleNotFoundError as exc:
        if exc.name in ("refsolver.problems", "refsolver.physics"):
            raise sim.RunError(f"{exc.name} is not available in this installation; "
                               "it is needed to run a named problem") from None
        raise
    t = res.state.t
    if res.restarted_from is not None:
        source = ("" if res.state_from in (None, res.restarted_from)
                  else f" (its exact state from {res.state_from})")
        print(f"simulate: continued from {res.restarted_from}{source}")
    print(f"simulate: {len(res.paths)} snapshot(s) written to {os.path.abspath(args.out)}"
          f", t = {t:g} Myr, {res.state.step} steps, {res.wall_time:.1f} s")
    return 0
