"""Assembly of one derivative evaluation of the reference solver.

`Physics` turns a `refsolver.state.State` into `refsolver.state.Derivs`:
octree on the gas, grad-h density (eqs. 2.17, 2.22), equation of state
(eqs. 2.37-2.40), SPH forces and energy equation (eqs. 2.23-2.28, 2.42),
gas self-gravity with kernel softening (eqs. 2.30-2.32), sink gravity and
the external galactic potential (thesis 3.1), with optional periodic
boundaries for the hydrodynamics (ghost particles).  Code units: pc, Msun,
Myr.  See docs/solver.md for the equations and choices.

Individual time steps: only the ``active`` gas (and ``sink_active`` sinks)
are recomputed; the others keep the values of their last evaluation, which
`Physics` keeps in the state (``State.h``, ``State.rho`` and the
``state.integrator`` entries listed in `STORED`) so that a restart
continues exactly.
"""
from __future__ import annotations

import itertools
import time

import numpy as np

from ._lib import as_active
from .gravity import direct_gravity, softening_coefficient
from .hydro import BETA_SIG, EOS_NAMES, equation_of_state, sph_forces
from .params import ParameterError, SimParams
from .sph import sph_density
from .state import Derivs, State
from .tree import Tree

#: Keys of ``state.integrator`` written by `Physics.derivatives`: the values of
#: the last evaluation of each particle, used for the inactive ones.  The gas
#: arrays (length N) carry the integrator's ``g_`` prefix, so that
#: `refsolver.particle_edits.remove_gas` re-indexes them when gas is accreted and
#: the run driver writes them to the restart files as gas columns (exact
#: restarts).  The sink arrays (length M) are transient (``_`` prefix: never
#: written): the integrator evaluates every sink at every call
#: (``sink_active=None``), so they are only read when a caller passes a
#: ``sink_active`` subset.
STORED = {
    "omega": "g_phys_omega",        # grad-h term Omega [1]
    "pressure": "g_phys_pressure",  # [Msun/(pc Myr^2)]
    "cs": "g_phys_cs",              # sound speed [pc/Myr]
    "acc": "g_phys_acc",            # total gas acceleration [pc/Myr^2], (N, 3)
    "dudt": "g_phys_dudt",          # [pc^2/Myr^3]
    "vsig": "g_phys_vsig",          # [pc/Myr]
    "divv": "g_phys_divv",          # [1/Myr]
    "phi": "g_phys_phi",            # [pc^2/Myr^2]
    "zeta": "g_phys_zeta",          # softening gradient term zeta [pc^2]
    "sink_acc": "_phys_sink_acc",   # [pc/Myr^2], (M, 3)
    "sink_phi": "_phys_sink_phi",   # [pc^2/Myr^2]
}

#: Targets per tree walk in the gravity of an active subset (individual time
#: steps).  The subset's Morton-sorted chunks are spatially looser than tree
#: nodes, so with the default 64 each walk's box overlaps many kernels and the
#: softened near-field list grows; 16 was 1.5-2x faster on active subsets of
#: 180-4600 of 1e4 particles of the spiral run (1 thread; the 99th-percentile
#: force error 3e-3 against 2e-3 with 64).  All-particle evaluations keep the
#: tree's default grouping.
SUBSET_GROUP = 16

#: Sinks per tree walk in the gas's gravity on the sinks.  Sinks lie scattered
#: over the whole region, so the default Morton chunks of 64 span most of it
#: and each walk opens nearly every node (a near-direct sum: 20.6 ms for 109
#: sinks in 177,648 gas particles of the default run at 2.1 Myr, 2 threads,
#: force error median 2e-5).  Groups of 4 took 2.3-3.3 ms with the error of the
#: opening criterion itself (median 1.0e-3, max 6.7e-3 against direct
#: summation; groups of 1: 1.65 ms, 2.1e-3, 1.2e-2).  Measured with
#: benchmarks/bench_sink_gravity.py; docs/benchmarks.md, "Issue 19, session 10".
SINK_GROUP = 4

#: Ghost margin = GHOST_SAFETY x 2 h_max (h may grow during the density
#: iteration; if it outgrows the margin the ghosts are rebuilt).
GHOST_SAFETY = 1.25

_GAS_KEYS = ("omega", "pressure", "cs", "acc", "dudt", "vsig", "divv", "phi", "zeta")
_SINK_KEYS = ("sink_acc", "sink_phi")


class Physics:
    """Right-hand side of the SPH + sink equations for a parameter set.

    Parameters
    ----------
    params : refsolver.params.SimParams
        Run parameters; the ``hydro``, ``gravity`` and ``extpot`` sections
        are used.
    extpot : refsolver.extpot.GalacticPotential, optional
        External potential used when ``params.extpot.enabled``; default
        ``params.extpot.potential(G=params.gravity.G)``: the documented
        `GalacticPotential` shape with the run's spiral phase ``phase0`` and
        frame (``frame``, ``frame_origin``, ``frame_velocity``,
        ``frame_t0``), so a run restarted from its snapshot parameters sees
        the same potential.

    Attributes
    ----------
    timings : dict
        Wall-clock seconds of the parts of the last `derivatives` call:
        ``tree``, ``density``, ``eos``, ``forces``, ``gravity``, ``sinks``,
        ``external``, ``total``.

    Raises
    ------
    refsolver.params.ParameterError
        Unknown equation of state or gravity method, or a periodic box
        together with self-gravity (gravity is not periodic).
    """

    def __init__(self, params: SimParams, *, extpot=None):
        if not isinstance(params, SimParams):
            raise TypeError(f"params: expected a refsolver.params.SimParams, "
                            f"got {type(params).__name__}")
        hy, gr = params.hydro, params.gravity
        if hy.eos not in EOS_NAMES:
            raise ParameterError(f"hydro.eos: expected one of {EOS_NAMES}, got {hy.eos!r}")
        if gr.method not in ("tree", "direct"):
            raise ParameterError(f"gravity.method: expected 'tree' or 'direct', "
                                 f"got {gr.method!r}")
        if gr.sink_softening < 0:
            raise ParameterError(f"gravity.sink_softening: expected >= 0 [pc], "
                                 f"got {gr.sink_softening!r}")
        self.box = None
        if hy.box is not None:
            box = np.asarray(hy.box, dtype=float)
            if box.shape != (3,) or not np.all(np.isfinite(box)) or np.any(box <= 0):
                raise ParameterError(f"hydro.box: expected three positive lengths [pc], "
                                     f"got {hy.box!r}")
            if gr.enabled:
                raise ParameterError("hydro.box: periodic boundaries apply to the "
                                     "hydrodynamics only; switch gravity.enabled off "
                                     "(gravity is not periodic)")
            self.box = box
        self.params = params
        self.extpot = None
        if params.extpot.enabled:
            self.extpot = (params.extpot.potential(G=params.gravity.G) if extpot is None
                           else extpot)
        self.timings = {}

    # -- geometry -----------------------------------------------------------
    def wrap(self, pos):
        """Positions put back into the periodic box [0, L) [pc].

        Parameters
        ----------
        pos : (N, 3) array_like
            Positions [pc].

        Returns
        -------
        (N, 3) ndarray
            A new array, wrapped into the box; without a box, ``pos`` as a
            float array (unchanged).
        """
        p = np.asarray(pos, dtype=float)
        if self.box is None:
            return p
        w = np.mod(p, self.box)
        return np.where(w >= self.box, w - self.box, w)   # -tiny mod L rounds to L

    def _ghost_margins(self, pos, h, safety=GHOST_SAFETY):
        """Per-particle ghost margin [pc]: 2 safety max(h_j, H).

        A periodic image of particle j (distance d_j from the faces) can
        interact with a particle i (distance d_i) only if d_i + d_j <
        2 max(h_i, h_j): either d_j < 2 h_j, or h_i > h_j and then d_i <
        2 h_i and d_j < 2 h_i <= 2 H, with H the largest h of the particles
        that reach a face (d_i < 2 safety h_i).  So j needs images within
        2 max(h_j, H) of the faces (times ``safety`` for the growth of h in
        the density iteration) rather than within 2 h_max, which in a blast
        wave (large h in the hot interior) would image most of the box.
        """
        d = np.minimum(pos, self.box - pos).min(axis=1)
        reach = d < safety * 2.0 * h
        H = float(h[reach].max()) if reach.any() else 0.0
        return safety * 2.0 * np.maximum(h, H)

    def _ghosts(self, pos, margin):
        """Periodic images within ``margin`` [pc] (a number or one per
        particle) outside the box: (orig, gpos), indices of the originals and
        the shifted positions (all 26 face, edge and corner images of each
        particle that needs them)."""
        L = self.box
        margin = np.broadcast_to(np.asarray(margin, dtype=float), (len(pos),))[:, None]
        near_lo, near_hi = pos < margin, pos >= L - margin
        orig, shift = [], []
        for s in itertools.product((-1, 0, 1), repeat=3):
            if s == (0, 0, 0):
                continue
            sel = np.ones(len(pos), dtype=bool)
            for k in range(3):
                if s[k] == 1:
                    sel &= near_lo[:, k]
                elif s[k] == -1:
                    sel &= near_hi[:, k]
            i = np.flatnonzero(sel)
            orig.append(i)
            shift.append(np.broadcast_to(np.asarray(s, float) * L, (i.size, 3)))
        orig = np.concatenate(orig)
        return orig, pos[orig] + np.concatenate(shift)

    # -- evaluation ---------------------------------------------------------
    def derivatives(self, state: State, active=None, sink_active=None) -> Derivs:
        """Derivatives of the gas and sinks at ``state``.

        Parameters
        ----------
        state : refsolver.state.State
            Current state (code units).  ``state.h`` is the starting guess of
            the density iteration of the active gas (> 0).
        active : (N,) array_like of bool or indices, optional
            Gas particles to evaluate; default all.  The others keep the
            values of their last evaluation (the first call must have every
            particle active).
        sink_active : (M,) array_like of bool or indices, optional
            Sinks to evaluate; default all.

        Returns
        -------
        refsolver.state.Derivs
            Fresh arrays (copies).  Entries of inactive particles hold their
            stored values of the last evaluation.

        Notes
        -----
        Side effects: for the active gas, ``state.h`` and ``state.rho`` are
        set to the new smoothing lengths and densities, and the arrays of
        `STORED` in ``state.integrator`` are updated, in place (created on the first
        call).  Inactive particles contribute to the sums with their current
        positions and velocities and their stored h, rho, Omega, P and cs.
        The acceleration includes pressure and viscosity (if
        ``hydro.enabled``), gas self-gravity softened by h and sink gravity
        (if ``gravity.enabled``), and the external potential (if
        ``extpot.enabled``).  ``dudt`` is 0 for the isothermal equation of
        state and for pressure-less gas (``hydro.enabled`` false).
        """
        t_start = time.perf_counter()
        tm = dict.fromkeys(("tree", "density", "eos", "forces", "gravity", "sinks",
                            "external"), 0.0)
        n, ns = state.n_gas, state.n_sinks
        idx = as_active("active", active, n)
        sidx = as_active("sink_active", sink_active, ns)
        gas_all = idx is None or idx.size == n
        sink_all = sidx is None or sidx.size == ns
        idx = np.arange(n) if idx is None else idx
        sidx = np.arange(ns) if sidx is None else sidx
        store = state.integrator
        stale = {k: self._stored(store, k, n, (n, 3) if k == "acc" else (n,), gas_all)
                 for k in _GAS_KEYS}
        stale.update({k: self._stored(store, k, ns, (ns, 3) if k == "sink_acc" else (ns,),
                                      sink_all) for k in _SINK_KEYS})
        hy, gr = self.params.hydro, self.params.gravity
        out = stale                       # the stored arrays: updated at the active entries
        h, rho = state.h.copy(), state.rho.copy()
        tree = None
        pos = self.wrap(state.pos)
        if n and idx.size:
            if not np.all(state.h[idx] > 0):
                raise ValueError("state.h: the smoothing lengths of the active gas must be "
                                 "> 0 (they start the density iteration)")
            tree, orig, t_tree, t_dens = self._density(state, pos, idx, gas_all, h, rho, out)
            tm["tree"], tm["density"] = t_tree, t_dens
            t0 = time.perf_counter()
            P, cs = equation_of_state(rho[idx], state.u[idx], eos=hy.eos, gamma=hy.gamma,
                                      cs_iso=hy.cs_iso)
            out["pressure"][idx], out["cs"][idx] = P, cs
            tm["eos"] = time.perf_counter() - t0

            ext = (lambda a: a) if orig is None else (lambda a: np.concatenate((a, a[orig])))
            h_all = ext(h)
            tree.set_softening(h_all)
            targets = None if (gas_all and orig is None) else idx   # never the ghosts
            coef = None
            if gr.enabled and gr.grad_h_softening:
                # Price & Monaghan (2007) zeta terms (softening = h(rho)): zeta
                # came with the density, the correction force is summed in the
                # hydro pair loop below
                coef = ext(softening_coefficient(out["zeta"], out["omega"], gr.G))
            t0 = time.perf_counter()
            if hy.enabled:
                f = sph_forces(tree, None, ext(state.vel), h_all, ext(rho), ext(out["omega"]),
                               ext(out["pressure"]), ext(out["cs"]), alpha=hy.alpha,
                               beta=hy.beta, active=targets, beta_sig=BETA_SIG,
                               grav_coef=coef)
            else:   # pressure-less: only div v (zero P, cs and viscosity)
                z = np.zeros(len(h_all))
                f = sph_forces(tree, None, ext(state.vel), h_all, ext(rho), ext(out["omega"]),
                               z, z, alpha=0.0, beta=0.0, active=targets, beta_sig=0.0,
                               grav_coef=coef)
            acc, dudt, vsig, divv = f
            if hy.eos == "isothermal" or not hy.enabled:
                dudt = np.zeros_like(dudt)
            tm["forces"] = time.perf_counter() - t0
            phi = np.zeros(idx.size)
            if gr.enabled:
                t0 = time.perf_counter()
                p_g, a_g = self._self_gravity(tree, pos, state.mass, h, idx, gas_all)
                acc += a_g
                phi += p_g
                tm["gravity"] = time.perf_counter() - t0
            out["acc"][idx], out["dudt"][idx] = acc, dudt
            out["vsig"][idx], out["divv"][idx] = vsig, divv
            out["phi"][idx] = phi
            # new arrays rather than in-place writes: State may hold read-only
            # views of the caller's arrays (State.__post_init__ broadcasts)
            state.h, state.rho = h, rho

        # sinks: gravity of and on them, then the external potential
        t0 = time.perf_counter()
        g_acc, g_phi = np.zeros((idx.size if n else 0, 3)), np.zeros(idx.size if n else 0)
        s_acc, s_phi = np.zeros((sidx.size, 3)), np.zeros(sidx.size)
        if gr.enabled and ns:
            g_phi, g_acc, s_phi, s_acc = self._sink_gravity(state, tree, pos, h, idx, sidx)
        if n and idx.size:
            out["acc"][idx] += g_acc
            out["phi"][idx] += g_phi
        tm["sinks"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if self.extpot is not None:
            if n and idx.size:
                pe, ae = self.extpot.evaluate(pos[idx], state.t)
                out["acc"][idx] += ae
                out["phi"][idx] += pe
            if sidx.size:
                pe, ae = self.extpot.evaluate(state.sink_pos[sidx], state.t)
                s_acc += ae
                s_phi += pe
        tm["external"] = time.perf_counter() - t0
        out["sink_acc"][sidx], out["sink_phi"][sidx] = s_acc, s_phi

        for k, v in out.items():
            store[STORED[k]] = v
        tm["total"] = time.perf_counter() - t_start
        self.timings = tm
        return Derivs(acc=out["acc"].copy(), dudt=out["dudt"].copy(), rho=state.rho.copy(),
                      h=state.h.copy(), omega=out["omega"].copy(),
                      pressure=out["pressure"].copy(), cs=out["cs"].copy(),
                      vsig=out["vsig"].copy(), divv=out["divv"].copy(),
                      phi=out["phi"].copy(), sink_acc=out["sink_acc"].copy(),
                      sink_phi=out["sink_phi"].copy())

    def removal_neighbours(self, state, candidates, removed_pos, removed_h, rings=2):
        """The ``candidates`` whose hydro sums a removal of gas changes.

        Parameters
        ----------
        state : refsolver.state.State
            The state after the removal.
        candidates : (N,) ndarray of bool
            Gas that may need a new evaluation.
        removed_pos : (K, 3) ndarray
            Positions of the removed gas [pc].
        removed_h : (K,) ndarray
            Their smoothing lengths [pc].
        rings : int
            1: the candidates with a removed particle within 2 max(h_i, h_j)
            (their density and force sums held it); 2 (default) adds the
            candidates within 2 max(h_i, h_k) of those (their forces hold
            the ring-1 particles' new pressure), which is what an evaluation
            of every candidate would change.

        Returns
        -------
        (N,) ndarray of bool
            None when the hydrodynamics is periodic (ghost images: the
            caller re-evaluates every candidate instead).
        """
        if self.box is not None:
            return None
        from scipy.spatial import cKDTree
        cand = np.flatnonzero(candidates)
        out = np.zeros(state.n_gas, dtype=bool)
        src_pos, src_h = np.asarray(removed_pos, float), np.asarray(removed_h, float)
        if not cand.size or not len(src_pos):
            return out
        pos, h = np.asarray(state.pos, float), np.asarray(state.h, float)
        for _ in range(int(rings)):
            todo = cand[~out[cand]]
            if not todo.size or not len(src_pos):
                break
            # only gas near the sources' box can hold them: its distance to
            # the box is a lower bound of the distance to every source
            lo, hi = src_pos.min(axis=0), src_pos.max(axis=0)
            x = pos[todo]
            d_box = np.sqrt((np.maximum(np.maximum(lo - x, x - hi), 0.0) ** 2).sum(axis=1))
            todo = todo[d_box < 2.0 * np.maximum(h[todo], float(src_h.max()))]
            if not todo.size:
                break
            hit = np.zeros(todo.size, dtype=bool)
            # d < 2 h_i: the nearest source decides
            dist, _ = cKDTree(src_pos).query(pos[todo], k=1,
                                             distance_upper_bound=2.0 * float(h[todo].max()))
            hit |= dist < 2.0 * h[todo]
            # d < 2 h_j: the balls of the sources
            for js in cKDTree(pos[todo]).query_ball_point(src_pos, 2.0 * src_h):
                hit[js] = True
            new = todo[hit]
            out[new] = True
            src_pos, src_h = pos[new], h[new]
        return out

    def gravity_change(self, state, derivs, targets, removed_pos, removed_mass, removed_h,
                       sinks_before):
        """Patch the gravity of ``targets`` for gas turned into or added to sinks.

        After accretion or sink creation the gas ``targets`` (unchanged
        positions and neighbours) feel the sinks at their new masses and
        positions and no longer the removed gas.  Their stored potential and
        acceleration (and those in ``derivs``) are corrected by direct sums:
        + (sinks now) - (sinks before) - (removed gas, softened by h as in
        the self-gravity), each with the softening laws of `derivatives`.
        With ``gravity.method = "direct"`` this equals a new evaluation to
        round-off; with the tree it differs by the tree's force error.

        Parameters
        ----------
        state : refsolver.state.State
            The state after the change.
        derivs : refsolver.state.Derivs
            Derivatives of the state (after the change); ``acc`` and ``phi``
            of ``targets`` are changed in place.
        targets : (K,) ndarray of int
            Gas indices to patch.
        removed_pos, removed_mass, removed_h : ndarray
            The removed gas: positions [pc], masses [Msun], smoothing lengths [pc].
        sinks_before : tuple of ndarray
            (positions (M0, 3) [pc], masses (M0,) [Msun], ids (M0,)) of the
            sinks before.
        """
        gr = self.params.gravity
        targets = np.asarray(targets, dtype=np.int64)
        if not gr.enabled or not targets.size:
            return
        eps, G = gr.sink_softening, gr.G
        pos, h = self.wrap(state.pos)[targets], np.asarray(state.h, float)[targets]
        hs = np.maximum(h, eps)
        dphi, dacc = np.zeros(targets.size), np.zeros((targets.size, 3))
        # sinks present before and after with the same position and mass
        # cancel: only the changed, new and removed ones are summed
        pos0, mass0, id0 = (np.asarray(a) for a in sinks_before)
        same_before = np.zeros(len(id0), dtype=bool)
        same_after = np.zeros(state.n_sinks, dtype=bool)
        if len(id0) and state.n_sinks:
            _, i_after, i_before = np.intersect1d(state.sink_id, id0, return_indices=True)
            eq = (np.all(state.sink_pos[i_after] == pos0[i_before], axis=1)
                  & (state.sink_mass[i_after] == mass0[i_before]))
            same_after[i_after[eq]] = True
            same_before[i_before[eq]] = True
        for spos, smass, sign in ((state.sink_pos[~same_after], state.sink_mass[~same_after], 1.0),
                                  (pos0[~same_before], mass0[~same_before], -1.0)):
            if len(smass):
                p, a = direct_gravity(spos, smass, 0.0, targets=pos, target_softening=hs, G=G)
                dphi += sign * p
                dacc += sign * a
        if len(removed_mass):
            p, a = direct_gravity(removed_pos, removed_mass, removed_h, targets=pos,
                                  target_softening=h, G=G)
            dphi -= p
            dacc -= a
        store = state.integrator
        for arr in (store[STORED["acc"]], derivs.acc):
            arr[targets] += dacc
        for arr in (store[STORED["phi"]], derivs.phi):
            arr[targets] += dphi

    @staticmethod
    def _stored(store, key, n, shape, everyone):
        """Stored array ``key`` of the last evaluation (zeros if every
        particle is evaluated now); a clear error if it is needed but absent.

        The stored array itself when it is a writeable float64 C array of
        the shape (the evaluation then updates it in place: a copy of the 11
        stored arrays per call took 11-17 ms at N = 1.8e5, as much as the
        SPH forces of 3,000 active particles); a copy otherwise (e.g. the
        read-only arrays of a restart file)."""
        name = STORED[key]
        a = store.get(name)
        if (isinstance(a, np.ndarray) and a.shape == shape and a.dtype == np.float64
                and a.flags.c_contiguous and a.flags.writeable):
            return a
        if a is not None and np.shape(a) == shape:
            return np.array(a, dtype=float)
        if everyone:
            return np.zeros(shape)
        what = "sink_active" if key.startswith("sink") else "active"
        if a is None:
            raise ValueError(f"{what}: inactive particles need the values of an earlier "
                             f"evaluation, but state.integrator has no {name!r}; evaluate "
                             "every particle first")
        raise ValueError(f"{what}: state.integrator[{name!r}] has shape {np.shape(a)}, "
                         f"expected {shape} (particles added or removed without "
                         "updating the stored arrays?)")

    def _density(self, state, pos, idx, gas_all, h, rho, out):
        """Tree build and density of the active gas; fills h, rho,
        out['omega'] at idx.  Returns (tree, orig, t_tree, t_density), orig
        being the originals of the ghosts (None without a box)."""
        hy = self.params.hydro
        m = state.mass
        targets = None if gas_all else idx
        h_guess = state.h.copy()
        t_tree = t_dens = 0.0
        while True:
            t0 = time.perf_counter()
            orig = None
            if self.box is None:
                p_all, m_all, hg_all = pos, m, h_guess
            else:
                margin = self._ghost_margins(pos, h_guess)
                if np.any(margin.max() > self.box):
                    raise ValueError(
                        f"hydro.box: a box side ({self.box.min():g} pc) is smaller than the "
                        f"ghost margin {GHOST_SAFETY} x 2 h = {margin.max():g} pc; use a "
                        "larger box or more particles")
                orig, gpos = self._ghosts(pos, margin)
                p_all = np.concatenate((pos, gpos))
                m_all = np.concatenate((m, m[orig]))
                hg_all = np.concatenate((h_guess, h_guess[orig]))
                targets = idx
            tree = Tree(p_all, m_all)
            t1 = time.perf_counter()
            want_zeta = self.params.gravity.enabled and self.params.gravity.grad_h_softening
            res = sph_density(p_all, m_all, hg_all, hfact=hy.hfact, tol=hy.h_tol,
                              tree=tree, active=targets, with_zeta=want_zeta)
            t_tree += t1 - t0
            t_dens += time.perf_counter() - t1
            h[idx], rho[idx], out["omega"][idx] = res[1], res[0], res[2]
            if want_zeta:   # Price & Monaghan (2007) zeta, from the density's gather
                out["zeta"][idx] = res[4]
            if self.box is None:
                return tree, orig, t_tree, t_dens
            need = self._ghost_margins(pos, h, safety=1.0)
            d = np.minimum(pos, self.box - pos).min(axis=1)
            if not np.any((need > margin) & (d < need)):
                return tree, orig, t_tree, t_dens
            h_guess[idx] = res[1]       # h outgrew the ghost layer: redo, wider

    def _self_gravity(self, tree, pos, m, h, idx, gas_all):
        """Potential and acceleration of the gas on the active gas (softening h)."""
        gr = self.params.gravity
        if gr.method == "direct":
            return direct_gravity(pos, m, h, targets=pos[idx], target_softening=h[idx],
                                  G=gr.G, self_index=idx)
        if gas_all:
            return tree.gravity(theta=gr.theta, G=gr.G)
        return tree.gravity(pos[idx], h[idx], theta=gr.theta, G=gr.G, self_index=idx,
                            group_size=SUBSET_GROUP)

    def _sink_gravity(self, state, tree, pos, h, idx, sidx):
        """Sink-gas and sink-sink gravity: (phi, acc) at the active gas from the
        sinks and (phi, acc) at the active sinks from gas and sinks.

        Sinks are point masses softened by eps = gravity.sink_softening; a
        sink-gas pair uses the single kernel law of max(h_gas, eps), a
        sink-sink pair the law of eps, both symmetric in the pair."""
        gr = self.params.gravity
        eps, G = gr.sink_softening, gr.G
        spos, smass = state.sink_pos, state.sink_mass
        n = state.n_gas
        g_phi, g_acc = np.zeros(idx.size), np.zeros((idx.size, 3))
        s_phi, s_acc = np.zeros(sidx.size), np.zeros((sidx.size, 3))
        if n and idx.size:
            # sources unsoftened, targets max(h, eps): rs_direct_gravity then
            # uses the one non-zero softening of the pair
            g_phi, g_acc = direct_gravity(spos, smass, 0.0, targets=pos[idx],
                                          target_softening=np.maximum(h[idx], eps), G=G)
        if sidx.size:
            if n:
                hs = np.maximum(h, eps)
                if gr.method == "tree":
                    # the gas tree softened by max(h, eps) and unsoftened
                    # targets: the near field is the single law of max(h, eps)
                    if tree is None:
                        tree = Tree(pos, state.mass, hs)
                    else:
                        tree.set_softening(hs)
                    p, a = tree.gravity(spos[sidx], 0.0, theta=gr.theta, G=G,
                                        group_size=SINK_GROUP)
                else:
                    p, a = direct_gravity(pos, state.mass, hs, targets=spos[sidx],
                                          target_softening=0.0, G=G)
                s_phi += p
                s_acc += a
            p, a = direct_gravity(spos, smass, eps, targets=spos[sidx], target_softening=eps,
                                  G=G, self_index=sidx)
            s_phi += p
            s_acc += a
        return g_phi, g_acc, s_phi, s_acc

    # -- diagnostics ----------------------------------------------------------
    def energies(self, state: State) -> dict:
        """Kinetic, thermal, potential and total energy of gas and sinks.

        Parameters
        ----------
        state : refsolver.state.State
            State to evaluate; the gravitational softening of the gas is
            ``state.h`` (0 = point masses).

        Returns
        -------
        dict
            ``kinetic`` = (1/2) sum m v^2 (gas + sinks), ``thermal`` =
            sum m u (gas), ``potential`` = (1/2) sum m phi_grav (gas + sinks,
            self-gravity and sink gravity as in `derivatives`, recomputed
            here for every particle; 0 when gravity is off) + sum m phi_ext
            (external potential, if on), ``total``; all in
            [Msun pc^2/Myr^2].
        """
        gr = self.params.gravity
        n, ns = state.n_gas, state.n_sinks
        kin = 0.5 * float(np.sum(state.mass * np.einsum("ij,ij->i", state.vel, state.vel)))
        kin += 0.5 * float(np.sum(state.sink_mass * np.einsum("ij,ij->i", state.sink_vel,
                                                              state.sink_vel)))
        therm = float(np.sum(state.mass * state.u))
        pos = self.wrap(state.pos)
        pot = 0.0
        if gr.enabled:
            idx, sidx = np.arange(n), np.arange(ns)
            h = state.h
            tree = None
            if n:
                if gr.method == "tree":
                    tree = Tree(pos, state.mass, h)
                    phi_g, _ = tree.gravity(theta=gr.theta, G=gr.G)
                else:
                    phi_g, _ = direct_gravity(pos, state.mass, h, G=gr.G)
                pot += 0.5 * float(np.sum(state.mass * phi_g))
            if ns:
                g_phi, _, s_phi, _ = self._sink_gravity(state, tree, pos, h, idx, sidx)
                pot += 0.5 * (float(np.sum(state.mass * g_phi)) if n else 0.0)
                pot += 0.5 * float(np.sum(state.sink_mass * s_phi))
        if self.extpot is not None:
            if n:
                pot += float(np.sum(state.mass * self.extpot.potential(pos, state.t)))
            if ns:
                pot += float(np.sum(state.sink_mass * self.extpot.potential(state.sink_pos,
                                                                            state.t)))
        return {"kinetic": kin, "thermal": therm, "potential": pot,
                "total": kin + therm + pot}
