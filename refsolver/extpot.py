"""The external galactic potential of the thesis runs (thesis section 3.1).

Dobbs et al. (2006) / Bonnell et al. (2013) potential, evaluated in C
(``csrc/extpot/galactic.c``) with analytic gradients:

* logarithmic disc, thesis eq. 3.1 (Binney & Tremaine 1987);
* cored isothermal dark-matter halo, thesis eq. 3.2 (Caldwell & Ostriker 1981);
* four-armed Cox & Gomez (2002) spiral, thesis eq. 3.3 / CG02 eq. 8,
  rotating rigidly at Omega_p.

All arrays are in clustertrace code units: positions [pc], time [Myr],
potential [(pc/Myr)^2], acceleration [pc Myr^-2], velocities [pc/Myr];
parameters may be given as astropy Quantities (converted once per call) or as
plain floats in those code units.  See docs/galactic-potential.md.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import astropy.units as u
import numpy as np

from clustertrace.core import units as cu

from ._lib import as_f64, check, dptr, ffi, lib

__all__ = ["GalacticPotential", "V0_SPHNG", "V0_THESIS", "RHO0_SPHNG",
           "RHO0_ONE_HYDROGEN"]

#: Disc velocity of sphNG: its constant 0.5 v0^2 = 2.31e14 cm^2 s^-2
#: gives v0 = 214.94 km/s.
V0_SPHNG = np.sqrt(2.0 * 2.31e14 * u.cm**2 / u.s**2).to(u.km / u.s)
#: Disc velocity quoted in the thesis text (and Dobbs et al. 2006), 220 km/s.
V0_THESIS = 220.0 * u.km / u.s
#: Spiral amplitude of sphNG: "1 atom cm^-3" of mass 14/11 m_H
#: (2.1289e-24 g cm^-3 = 0.031455 Msun pc^-3).
RHO0_SPHNG = (14.0 / 11.0 * cu.M_H_CGS * u.g / u.cm**3).to(u.Msun / u.pc**3)
#: Alternative amplitude: one hydrogen mass per cm^3.
RHO0_ONE_HYDROGEN = (cu.M_H_CGS * u.g / u.cm**3).to(u.Msun / u.pc**3)

_FRAMES = {"translating": 0, "free-fall": 1}


def _q(value, unit):
    """``default_factory`` for a Quantity field."""
    return field(default_factory=lambda: value * unit)


@dataclass
class GalacticPotential:
    """Disc + halo + spiral potential of the thesis Global/Cloud runs.

    Parameters
    ----------
    disc, halo, spiral : bool
        Switch each component on or off.  Default all on.
    v0 : Quantity [velocity] or float [pc/Myr]
        Asymptotic circular speed of the logarithmic disc (eq. 3.1).
        Default `V0_SPHNG` (214.9 km/s); the thesis quotes `V0_THESIS`.
    r_c : Quantity [length] or float [pc]
        Core radius R_c of eq. 3.1.  Default 1 kpc.
    q : float
        Vertical flattening of eq. 3.1.  Default 0.7.
    rho_h : Quantity [mass density] or float [Msun pc^-3]
        Central halo density of eq. 3.2.  Default 0.0137 Msun pc^-3.
    r_h : Quantity [length] or float [pc]
        Halo core radius of eq. 3.2.  Default 7.8 kpc.
    n_arms : int
        Number of arms N.  Default 4.
    pitch : Quantity [angle] or float [rad]
        Pitch angle alpha.  Default 15 deg.
    omega_p : Quantity [angular frequency] or float [rad/Myr]
        Pattern speed magnitude.  Default 2e-8 rad/yr (0.02 rad/Myr).
    clockwise : bool
        Sense of rotation of the pattern seen from +z.  True (default) is
        sphNG's: gamma = N [phi + Omega_p t - ln(R/r0)/tan(alpha)], whose arms
        trail for gas rotating clockwise (v_phi < 0).  False uses the sign of
        thesis eq. 3.3 as printed (-Omega_p t; the pattern then turns
        counter-clockwise with arms that lead a counter-clockwise disc).
    phase0 : Quantity [angle] or float [rad]
        Pattern phase at t = 0.  Default 0.
    rho0 : Quantity [mass density] or float [Msun pc^-3]
        Spiral amplitude.  Default `RHO0_SPHNG` (14/11 m_H cm^-3).
    r0 : Quantity [length] or float [pc]
        Reference radius of the spiral.  Default 8 kpc.
    r_s : Quantity [length] or float [pc]
        Radial scale length R_s of the spiral.  Default 7 kpc.
    h_z : Quantity [length] or float [pc]
        Scale height H of the spiral.  Default 0.18 kpc.
    spiral_vertical : bool
        True (default): include the vertical factor [sech(K_n z/beta_n)]^beta_n
        of CG02 eq. 8; False: the z-independent mid-plane form printed as
        thesis eq. 3.3.
    frame : {"translating", "free-fall"}
        Frame of the positions passed in.  A point's galactic position is
        X(t) + x with X(t) = frame_origin + frame_velocity (t - frame_t0).
        ``"translating"``: a Galilean frame, no extra terms (the galactic
        frame itself when origin and velocity are zero).  ``"free-fall"``:
        the frame of an origin in free fall in the galaxy; returns the tidal
        field a(X + x) - a(X) and potential Phi(X + x) - Phi(X) - x . grad Phi(X).
    frame_origin : Quantity [length] (3,) or array [pc]
    frame_velocity : Quantity [velocity] (3,) or array [pc/Myr]
    frame_t0 : Quantity [time] or float [Myr]
    G : float
        Gravitational constant [pc^3 Msun^-1 Myr^-2]; default
        `clustertrace.core.units.G`.
    """

    disc: bool = True
    halo: bool = True
    spiral: bool = True
    v0: object = field(default_factory=lambda: V0_SPHNG.copy())
    r_c: object = _q(1.0, u.kpc)
    q: float = 0.7
    rho_h: object = _q(0.0137, u.Msun / u.pc**3)
    r_h: object = _q(7.8, u.kpc)
    n_arms: int = 4
    pitch: object = _q(15.0, u.deg)
    omega_p: object = _q(2.0e-8, u.rad / u.yr)
    clockwise: bool = True
    phase0: object = _q(0.0, u.rad)
    rho0: object = field(default_factory=lambda: RHO0_SPHNG.copy())
    r0: object = _q(8.0, u.kpc)
    r_s: object = _q(7.0, u.kpc)
    h_z: object = _q(0.18, u.kpc)
    spiral_vertical: bool = True
    frame: str = "translating"
    frame_origin: object = _q(np.zeros(3), u.pc)
    frame_velocity: object = _q(np.zeros(3), u.pc / u.Myr)
    frame_t0: object = _q(0.0, u.Myr)
    G: float = cu.G

    # -- C parameter block -----------------------------------------------
    @property
    def pattern_speed(self) -> float:
        """Signed pattern speed d(phase)/dt [rad/Myr] (< 0: clockwise)."""
        w = float(cu.to_code(self.omega_p, u.rad / u.Myr, name="omega_p"))
        return -w if self.clockwise else w

    def _params(self):
        if self.frame not in _FRAMES:
            raise ValueError(f"frame must be one of {sorted(_FRAMES)}, got {self.frame!r}")
        p = ffi.new("rs_galactic_params *")
        p.G = float(self.G)
        p.use_disc, p.use_halo, p.use_spiral = (int(bool(self.disc)), int(bool(self.halo)),
                                                int(bool(self.spiral)))
        p.v0 = float(cu.to_code(self.v0, cu.VELOCITY, name="v0"))
        p.r_c = float(cu.to_code(self.r_c, u.pc, name="r_c"))
        p.q = float(self.q)
        p.rho_h = float(cu.to_code(self.rho_h, cu.DENSITY, name="rho_h"))
        p.r_h = float(cu.to_code(self.r_h, u.pc, name="r_h"))
        p.n_arms = int(self.n_arms)
        p.pitch = float(cu.to_code(self.pitch, u.rad, name="pitch"))
        p.omega_p = self.pattern_speed
        p.phase0 = float(cu.to_code(self.phase0, u.rad, name="phase0"))
        p.rho0 = float(cu.to_code(self.rho0, cu.DENSITY, name="rho0"))
        p.r0 = float(cu.to_code(self.r0, u.pc, name="r0"))
        p.r_s = float(cu.to_code(self.r_s, u.pc, name="r_s"))
        p.h_z = float(cu.to_code(self.h_z, u.pc, name="h_z"))
        p.spiral_vertical = int(bool(self.spiral_vertical))
        p.frame_mode = _FRAMES[self.frame]
        org = np.broadcast_to(cu.to_code(self.frame_origin, u.pc, name="frame_origin"), (3,))
        vel = np.broadcast_to(cu.to_code(self.frame_velocity, cu.VELOCITY,
                                         name="frame_velocity"), (3,))
        for d in range(3):
            p.frame_origin[d] = float(org[d])
            p.frame_velocity[d] = float(vel[d])
        p.frame_t0 = float(cu.to_code(self.frame_t0, u.Myr, name="frame_t0"))
        return p

    # -- evaluation ---------------------------------------------------------
    def evaluate(self, pos, t=0.0):
        """Potential and acceleration at points ``pos`` at time ``t``.

        Parameters
        ----------
        pos : (N, 3) or (3,) array_like or Quantity
            Positions in the frame [pc].
        t : float or Quantity
            Time [Myr] (sets the spiral phase and the frame origin).

        Returns
        -------
        phi : (N,) ndarray
            Potential [(pc/Myr)^2] (multiply by `clustertrace.core.units.POTENTIAL_CGS`
            for cm^2 s^-2).
        acc : (N, 3) ndarray
            Acceleration -grad phi [pc Myr^-2].
        """
        x = as_f64("pos", np.atleast_2d(cu.to_code(pos, u.pc, name="pos")), (None, 3))
        tt = float(cu.to_code(t, u.Myr, name="t"))
        n = x.shape[0]
        phi = np.empty(n)
        acc = np.empty((n, 3))
        check("rs_galactic_eval",
              lib.rs_galactic_eval(self._params(), n, dptr(x), tt, dptr(phi), dptr(acc)))
        return phi, acc

    def potential(self, pos, t=0.0):
        """Potential [(pc/Myr)^2] at ``pos`` [pc], time ``t`` [Myr]; see `evaluate`."""
        x = as_f64("pos", np.atleast_2d(cu.to_code(pos, u.pc, name="pos")), (None, 3))
        phi = np.empty(x.shape[0])
        check("rs_galactic_eval",
              lib.rs_galactic_eval(self._params(), x.shape[0], dptr(x),
                                   float(cu.to_code(t, u.Myr, name="t")), dptr(phi),
                                   ffi.NULL))
        return phi

    def acceleration(self, pos, t=0.0):
        """Acceleration [pc Myr^-2] at ``pos`` [pc], time ``t`` [Myr]; see `evaluate`."""
        x = as_f64("pos", np.atleast_2d(cu.to_code(pos, u.pc, name="pos")), (None, 3))
        acc = np.empty((x.shape[0], 3))
        check("rs_galactic_eval",
              lib.rs_galactic_eval(self._params(), x.shape[0], dptr(x),
                                   float(cu.to_code(t, u.Myr, name="t")), ffi.NULL,
                                   dptr(acc)))
        return acc

    def circular_speed(self, R):
        """Mid-plane circular speed of the axisymmetric part (disc, halo).

        Parameters
        ----------
        R : array_like or Quantity
            Cylindrical galactocentric radius [pc], >= 0.

        Returns
        -------
        ndarray
            v_c = sqrt(R dPhi/dR) at z = 0 [pc/Myr] of the components
            switched on; the spiral (zero azimuthal mean) and the frame are
            ignored.  Multiply by ``(1*u.pc/u.Myr).to(u.km/u.s)`` (0.97779)
            for km/s.
        """
        r = as_f64("R", np.atleast_1d(cu.to_code(R, u.pc, name="R")))
        out = np.empty_like(r)
        check("rs_galactic_circular_speed",
              lib.rs_galactic_circular_speed(self._params(), r.size, dptr(r), dptr(out)))
        return out
