"""Measure the spread of the association detector's outputs over realisations.

The association scenario (`association_scenario`) is chaotic, so the numbers
the detector reports depend on the last bits of the integration: another BLAS
kernel, CPU or numpy release gives another realisation.  The tests assert what
holds over all realisations; this script measures that spread, so the
tolerances in tests/test_associations.py and tests/test_pipeline_ch7.py can be
checked and re-derived::

    python tests/scenario_spread.py            # all variants, a table on stdout
    python tests/scenario_spread.py --json out.json

Variants: the scenario as built; its initial conditions perturbed by 1e-15,
1e-12 and 1e-9 (relative, several seeds); the accelerations summed by einsum
instead of BLAS; and, in child processes, other OpenBLAS kernels
(``OPENBLAS_CORETYPE``) and numpy without its AVX-512 kernels
(``NPY_DISABLE_CPU_FEATURES``).  The environment variables are set only in
those child processes of this measurement, never in the tests.

Not collected by pytest (the name does not start with ``test_``).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

PERTURBATIONS = [(0.0, 0)] + [(eps, s) for eps in (1e-15, 1e-12, 1e-9) for s in (1, 2, 3)]
ENV_VARIANTS = {
    "openblas Haswell": {"OPENBLAS_CORETYPE": "Haswell"},
    "openblas Zen": {"OPENBLAS_CORETYPE": "Zen"},
    "openblas Sandybridge": {"OPENBLAS_CORETYPE": "Sandybridge"},
    # numpy >= 2.4 groups its AVX-512 kernels under the X86_V4 target (the
    # older feature names alone change nothing there)
    "numpy no AVX-512": {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"},
}


def _einsum_accelerations(pos, mass, soft2):
    from clustertrace.core import units as cu
    d2 = ((pos[None, :, :] - pos[:, None, :]) ** 2).sum(-1) + soft2
    np.fill_diagonal(d2, np.inf)
    w = mass[None, :] / (d2 * np.sqrt(d2))
    return cu.G * (np.einsum("ij,jk->ik", w, pos) - w.sum(axis=1)[:, None] * pos)


def measure(perturb=0.0, perturb_seed=0, einsum=False):
    """The detector's outputs on one realisation, as a flat dict."""
    import association_scenario as sc
    from clustertrace import synthetic
    from clustertrace.associations import DetectorParameters, detect_associations
    from clustertrace.diagnostics import system_diagnostics, traced_systems
    from clustertrace.tracing import trace

    if einsum:
        synthetic._accelerations = _einsum_accelerations

    def analyse(b=4.5, perturbers=True):
        al, snaps = sc.run(b, perturbers=perturbers, perturb=perturb, perturb_seed=perturb_seed)
        tr = trace(snaps)
        diag = system_diagnostics(snaps, traced_systems(tr))
        return al, snaps, tr, diag, detect_associations(diag, tr)

    def tag_of(al, diag, system):
        tags = al.tag[diag.member_sets[system]]
        counts = np.bincount(tags + 1)
        return int(np.argmax(counts)) - 1, float(counts.max() / len(tags))

    out = {}
    al, snaps, tr, diag, res = analyse(4.5)
    cand = res.candidates
    out["n_candidates"] = len(cand)
    if len(cand):
        top = cand.iloc[0]
        sysid = top["system"]
        out["top_tag"], out["top_frac"] = tag_of(al, diag, sysid)
        for k in ("t_min", "collapse_factor", "expansion_factor", "t_tidal_q",
                  "t_tidal_force", "q_tid_final", "score"):
            out[k] = float(top[k])
        comp = res.comparisons_of(sysid)
        out["comparison_tags"] = sorted(tag_of(al, diag, c)[0] for c in comp)
        rows = res.comparisons[res.comparisons["system"] == sysid]
        out["mass_ratio_min"] = float(rows["mass_ratio"].min())
        out["mass_ratio_max"] = float(rows["mass_ratio"].max())
        out["distance_max"] = float(rows["distance"].max())
        for crit in ("force_ratio", "both", "either"):
            r = detect_associations(diag, tr, parameters=DetectorParameters(criterion=crit))
            out[f"n_candidates_{crit}"] = len(r.candidates)
            out[f"t_tidal_{crit}"] = (float(r.candidates.iloc[0]["t_tidal"])
                                      if len(r.candidates) else float("nan"))
        ev = res.evidence.set_index("system")
        bound = [s for s in ev.index if tag_of(al, diag, s)[0] in (1, 2, 3)]
        out["bound_frac_min"] = min(tag_of(al, diag, s)[1] for s in bound)
        out["bound_t_tidal_max"] = float(ev.loc[bound, ["t_tidal_q", "t_tidal_force"]]
                                         .to_numpy().max())
        mine = {"L": np.flatnonzero(al.tag == 0), "C": np.flatnonzero(al.tag == 3)}
        dl = system_diagnostics(snaps, mine)
        rl = detect_associations(dl, tr, systems=["L"]).evidence.iloc[0]
        out["truth_t_min"] = float(rl["t_min"])
        out["truth_t_tidal_q"] = float(rl["t_tidal_q"])
        out["truth_candidate"] = bool(rl["candidate"])
    for name, kw in (("isolated", dict(perturbers=False)), ("flyby8", dict(b=8.0))):
        al2, _, _, diag2, res2 = analyse(**kw)
        out[f"{name}_n_candidates"] = len(res2.candidates)
        ev2 = res2.evidence.set_index("system")
        out[f"{name}_t_tidal_max"] = float(ev2[["t_tidal_q", "t_tidal_force"]].to_numpy().max())
        if name == "isolated":
            loose = next(s for s in ev2.index if tag_of(al2, diag2, s)[0] == 0)
            out["isolated_collapsed"] = bool(ev2.loc[loose, "collapsed"])
            out["isolated_expanded"] = bool(ev2.loc[loose, "expanded"])
            out["isolated_q_tid_final"] = float(ev2.loc[loose, "q_tid_final"])
    return out


def _child(args):
    print(json.dumps(measure(args.perturb, args.seed, args.einsum)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write every variant's outputs here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--perturb", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--einsum", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return _child(args)
    jobs = [(f"perturb {eps:g} seed {s}", ["--perturb", str(eps), "--seed", str(s)], {})
            for eps, s in PERTURBATIONS]
    jobs.append(("einsum", ["--einsum"], {}))
    jobs += [(name, [], env) for name, env in ENV_VARIANTS.items()]
    from concurrent.futures import ThreadPoolExecutor

    def one(job):
        name, extra, env = job
        p = subprocess.run([sys.executable, __file__, "--child", *extra], check=True,
                           capture_output=True, text=True, env={**os.environ, **env})
        print(f"{name}: done", file=sys.stderr)
        return name, json.loads(p.stdout.strip().splitlines()[-1])

    with ThreadPoolExecutor(max_workers=2) as pool:
        results = dict(pool.map(one, jobs))
    keys = list(next(iter(results.values())))
    print(f"{'quantity':28s} {'min':>10s} {'max':>10s}  values")
    for k in keys:
        vals = [r.get(k) for r in results.values()]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            print(f"{k:28s} {min(vals):10.4g} {max(vals):10.4g}  "
                  + " ".join(f"{v:.4g}" for v in vals))
        else:
            print(f"{k:28s} {'':10s} {'':10s}  " + " ".join(str(v) for v in vals))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
