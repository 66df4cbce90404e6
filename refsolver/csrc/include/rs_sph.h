/* SPH density by summation with the grad-h formalism (thesis sections 2.3 and
 * 2.4.1; Springel & Hernquist 2002, Price & Monaghan 2007), and the SPH
 * forces: pressure with grad-h terms, Monaghan-Gingold viscosity, energy
 * equation (thesis 2.4-2.5).  Declarations only (read by cffi as the cdef). */

/* The tree type of rs_tree.h (this header sorts before it). */
struct rs_tree;

/* Density, smoothing length and grad-h term of the tree's own particles, for
 * all of them or for a subset of targets.
 * For each target i, h_i solves
 *     rho_i(h_i) = sum_j m_j W(|r_i - r_j|, h_i)        (eq. 2.17 with f = rho, j incl. i)
 *     h_i = hfact (m_i / rho_i)^(1/3)        (Price & Monaghan 2007)
 * by a safeguarded Newton-Raphson iteration on
 *     f(h) = m_i (hfact/h)^3 - rho_i(h),
 *     f'(h) = -3 m_i hfact^3 / h^4 - sum_j m_j dW/dh,
 * with bisection whenever the Newton step leaves the current bracket, until
 * |dh| < tol h; then
 *     Omega_i = 1 - (dh/drho) sum_j m_j dW_ij/dh = 1 + h/(3 rho) sum_j m_j dW/dh
 * (eq. 2.22).  The sums run over all tree particles j (gather within 2 h_i);
 * the tree need not have valid softening lengths.
 *   nt, targets[nt] original indices of the particles to evaluate (distinct);
 *                targets == NULL means all n particles (nt is then ignored)
 *   h_guess[n]   starting smoothing lengths (> 0 for targets) [length],
 *                original order; only target entries are read
 *   hfact        e.g. 1.2 (about 58 neighbours for the cubic spline)
 *   tol          relative convergence tolerance on h (e.g. 1e-6)
 *   maxiter      iteration limit per particle (e.g. 100)
 *   rho[n] [mass/length^3], h[n] [length], omega[n] [1], nneigh[n]
 *   (neighbours with r < 2h, self included): outputs, original order; only
 *   target entries are written (the others keep their values)
 *   zeta[n]      NULL, or output: the softening-gradient term of rs_grav_zeta
 *                at the converged h and rho, from the same neighbour gather
 * Returns RS_EINVAL for bad arguments (also a repeated or out-of-range
 * target), RS_ENOMEM, or RS_ENOCONV if some particle did not converge (its
 * outputs then hold the last iterate). */
int rs_sph_density(const struct rs_tree *tree, long nt, const long *targets,
                   const double *h_guess, double hfact, double tol, int maxiter,
                   double *rho, double *h, double *omega, long *nneigh, double *zeta);

/* SPH accelerations, du/dt, signal speed and velocity divergence of a subset
 * of the tree's particles (targets), summed over all tree particles j with
 * r_ij < 2 max(h_i, h_j) (thesis eqs. 2.23, 2.24-2.25, 2.28, 2.42):
 *   A_i   = P_i / (Omega_i rho_i^2),   F(r, h) = dW/dr(r, h) (cubic spline),
 *   gW_i  = F(r_ij, h_i) rhat_ij,   gW_j = F(r_ij, h_j) rhat_ij,
 *   gWbar = (gW_i + gW_j) / 2,   v_ij = v_i - v_j,   r_ij = r_i - r_j,
 *   Pi_ij = (-alpha cbar mu + beta mu^2) / rhobar  if v_ij.r_ij < 0, else 0,
 *   mu    = hbar v_ij.r_ij / (r_ij^2 + 0.01 hbar^2)   (bars: pair means)
 *   a_i    = -sum_j m_j [A_i gW_i + A_j gW_j + Pi_ij gWbar]
 *   du_i/dt = A_i sum_j m_j v_ij.gW_i + (1/2) sum_j m_j Pi_ij v_ij.gWbar
 *   divv_i = -1/(Omega_i rho_i) sum_j m_j v_ij.gW_i
 *   vsig_i = max_j [c_i + c_j - beta_sig min(0, v_ij.rhat_ij)]  (j = i incl.)
 * Every pair term is symmetric in i, j, so with all particles as targets
 * sum m a = 0 and sum m (v.a + du/dt) = 0 to round-off.
 *   tree         its softening lengths must be h (rs_tree_set_h): the walk
 *                prunes with the per-node h_max; RS_EINVAL otherwise
 *   nt, targets  as for rs_sph_density (NULL = all n particles)
 *   vel[3n] [length/time], h[n] (> 0) [length], rho[n] (> 0) [mass/length^3],
 *   omega[n] (> 0) [1], pressure[n] (>= 0) [mass/(length time^2)],
 *   cs[n] (>= 0) [length/time]: every tree particle, original order
 *   agrav[n]     NULL, or the gravitational softening correction
 *                G zeta / (2 Omega) [length^5/(mass time^2)] of every particle
 *                (Price & Monaghan 2007): added to A in the momentum
 *                equation only, a_i -= sum_j m_j [agrav_i gW_i + agrav_j gW_j]
 *   alpha, beta  viscosity coefficients (>= 0; thesis 1 and 2)
 *   beta_sig     signal-speed coefficient (>= 0; e.g. 3)
 *   acc[3n] [length/time^2], dudt[n] [length^2/time^3], vsig[n]
 *   [length/time], divv[n] [1/time]: outputs, original order, only target
 *   entries written; any may be NULL.
 * OpenMP over groups of targets.  RS_EINVAL, RS_ENONFINITE or RS_ENOMEM. */
int rs_sph_forces(const struct rs_tree *tree, long nt, const long *targets,
                  const double *vel, const double *h, const double *rho,
                  const double *omega, const double *pressure, const double *cs,
                  const double *agrav, double alpha, double beta, double beta_sig,
                  double *acc, double *dudt, double *vsig, double *divv);

/* Softening-gradient term of Price & Monaghan (2007) for gravity softened by
 * the smoothing length (refsolver.gravity.softening_zeta):
 *     zeta_i = (dh_i/drho_i) sum_{j != i, r_ij < 2 h_i} m_j dphi(r_ij, h_i)/dh_i,
 *     dh/drho = -h / (3 rho),
 *     h^2 dphi/dh = 1.4 - 2 q^2 + 1.5 q^4 - 0.6 q^5          (q < 1)
 *                   1.6 - 4 q^2 + 4 q^3 - 1.5 q^4 + 0.2 q^5  (1 <= q < 2), else 0.
 * The self term j = i is left out (the potential energy has no self-energy).
 *   nt, targets  as for rs_sph_density (NULL = all n particles)
 *   h[n] (> 0 at the targets) [length], rho[n] (> 0) [mass/length^3]:
 *                original order (only target entries are read)
 *   zeta[n]      output [length^2], original order, only target entries written
 * Gather per tree leaf as in rs_sph_density; OpenMP over leaves.
 * RS_EINVAL, RS_ENONFINITE or RS_ENOMEM. */
int rs_grav_zeta(const struct rs_tree *tree, long nt, const long *targets,
                 const double *h, const double *rho, double *zeta);
