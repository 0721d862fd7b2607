"""Floating-frame FEM dynamics of the planar n-link flexible arm (paper Sec. 2, Eqs. 1, 2, 4, 5).

Kinematics (floating reference frame, Shabana [8]):

* Link i has a root frame at joint i with absolute angle theta_i. A material point at the undeformed
  abscissa x of link i sits at  r_i(x) = o_i + R(theta_i) [x, w_i(x)],  with w_i(x) = N(x) q_f,i the
  clamped-free Hermite FEM deflection (``flexarm.beam``). Axial deformation is neglected (slender links).
* Joint i+1 sits on the deformed tip of link i and its frame turns with the tip cross-section:
      o_{i+1} = o_i + R(theta_i) [L_i, w_i(L_i)],     theta_{i+1} = theta_i + w_i'(L_i) + q_r,i+1,
  so both the tip deflection and the tip slope of link i enter the next frame. q_r are the RELATIVE joint
  angles the motors measure; tau_i is the torque of motor i between link i-1 and link i (B_r = I, B_f = 0).
* Modified joint angles (Eq. 1), y = q_r + Gamma q_f, from the link geometry (De Luca [4]):
      y_i = q_r,i + w_i(L_i)/L_i + alpha (w_{i-1}'(L_{i-1}) - w_{i-1}(L_{i-1})/L_{i-1}),
  a constant Gamma that touches only the tip deflections and tip slopes. With alpha = 1 the absolute chord
  angle of link i (direction from joint i to joint i+1) is exactly Y_i = y_1 + ... + y_i to first order, and
  Eq. 2 written with these absolute angles, r(y) = sum_i L_i [cos Y_i, sin Y_i], differs from the exact tip
  only by the chord shortening sqrt(L^2 + w^2) - L = O(w^2 / L). alpha < 1 leaves a first-order error
  (1 - alpha)(w' - w/L) per joint but keeps the internal dynamics of Eq. 6 well posed; the default and its
  reason are in ``flexarm.params`` (``gamma_slope_weight``).

Dynamics (Lagrange, Eq. 4/5):  M(q) q'' + V(q, q') + g(q) + D q' + K q = B tau,  q = [q_r, q_f].

Each link is first treated as a free planar body with coordinates z_i = (o_i, theta_i, q_f,i). Its kinetic
energy, with S(q_f) = [int rho A x, int rho A N q_f], J(q_f) = int rho A x^2 + q_f^T M_ff q_f, is
    T_i = 1/2 m |o'|^2 + 1/2 J theta'^2 + 1/2 q_f'^T M_ff q_f' + theta' o'.(E R S) + o'.(R e_y) (Sbar q_f')
          + theta' (Sxbar q_f'),
giving the body mass matrix M_i(z) and the exact velocity-product vector h_i = M_i' z' - dT_i/dz:
    h_o = -theta'^2 R S + 2 theta' (Sbar q_f') E R e_y,   h_theta = 2 theta' q_f^T M_ff q_f',
    h_f = -theta'^2 M_ff q_f.
The chain maps q to z_i with Jacobian J_i(q) and velocity product gamma_i = J_i' q' (only the origin has one:
gamma_o,i+1 = gamma_o,i - theta_i'^2 R d_i + 2 theta_i' w_tip,i' E R e_y). Because Lagrange's equations are
covariant, M = sum J_i^T M_i J_i and V = sum J_i^T (M_i gamma_i + h_i) are the exact inertia and the
Coriolis/centrifugal vector consistent with it (tested against the Christoffel symbols of finite-differenced
M). A tip payload is a point mass added to the last link's shape integrals; hub inertias add to J.

Quadratic geometry (``ArmParameters.geometry = "quadratic"``; the paper's model is "linear"): the link is
inextensible, so a bent link foreshortens: the material point of abscissa x sits at (x + u(x), w(x)) in the
root frame with u(x) = -1/2 int_0^x w'^2 = -1/2 q_f^T H(x) q_f (``flexarm.beam``), and joint i+1 at the
foreshortened tip (L_i + u_i(L_i), w_i(L_i)). The link's kinetic energy is then the exact one of these
kinematics, T_i = 1/2 sum_p m_p |o' + theta' E R p_p + R p_p'|^2 over mass points that integrate it exactly
(6 Gauss points per element plus the tip with the payload): M_i = sum_p m_p A_p^T A_p with A_p = [I, E R p_p,
R dp_p/dq_f] and h_i = sum_p m_p A_p^T kappa_p, kappa_p = -theta'^2 R p_p + 2 theta' E R p_p' + R (-q_f'^T H_p
q_f', 0). Every sum over points is a polynomial in q_f, q_f' whose coefficients are the constant tensors
Hm = sum m_p H_p, Hx = sum m_p x_p H_p, C = sum m_p N_p (x) H_p and W = sum m_p H_p (x) H_p, built once, so an
evaluation costs O(k^4) per link instead of O(points k^2). Beyond the linear terms this adds the loss of axial first moment, the axial coupling -(H q)^T of the
origin block, the centrifugal stiffening theta'^2 sum_p m_p x_p H_p q_f (the Southwell effect that keeps a
fast-spinning link stiff) and their fourth-order companions, which keep M positive definite and the system
exactly Lagrangian (energy and power balance hold as for the linear model). Joint i+1 turns with the tip
tangent (1 + u'(L), w'(L)) of the foreshortened link, by atan2(w'(L), 1 - w'(L)^2/2) instead of w'(L), and
the curvature w''(1 + w'^2/2) adds the bending energy 1/2 int EI w''^2 w'^2 to 1/2 q_f^T K q_f (its force is
part of g(q)); both are the next order of the same kinematics, measured against Exudyn's exact beams
(tests/test_exudyn_oracle.py).

Elastic coordinates: the nodal (w, w') of the n_e-element mesh of each link, or, with ``build_model(params,
modes=k)``, k Craig-Bampton coordinates per link (``flexarm.reduction``), q_f,i(nodal) = Phi_i q_f,i. The
kernels see either through the same arrays: the shape integrals projected on the basis and the tip deflection
and tip slope as linear functionals of the link's coordinates (``tip_deflection``, ``tip_slope``).

Pinocchio-style split: ``build_model`` computes every constant (FEM matrices, shape integrals, Gamma) once and
packs the kernels' arrays in ``model.kernel`` (``KernelData``); the algorithms below are functions of
(model, state) and run compiled kernels with no Python loops. The compiled kernels are public for compiled
callers: ``compute_all_terms(q, qd, *model.kernel, *new_workspace(n_dof, n_links))`` writes M, V, g into a
workspace allocated once (Pinocchio's Data), ``all_terms(q, qd, *model.kernel)`` returns them, and
``flexarm.integrator.acceleration`` solves Eq. 4 for q''.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from .beam import LinkFEM, clamped_free_frequencies, link_fem
from .params import ArmParameters
from .reduction import craig_bampton_basis


class KernelData(NamedTuple):
    """The model's constant arrays in the order the compiled kernels take them: ``f(q, qd, *model.kernel, ...)``.

    Per-link arrays have a leading link index i and n_link_dof = k columns (the link's own coordinates):
    ``tip_deflection[i] @ q_f,i`` is w_i(L_i) and ``tip_slope[i] @ q_f,i`` is w_i'(L_i) (unit rows of the tip
    node for the nodal model, the basis' tip values for a reduced one).
    """

    lengths: np.ndarray  # (n,)
    mass: np.ndarray  # (n,) link mass (+ payload on the last link)
    first_moment: np.ndarray  # (n,) int rho A x
    j0: np.ndarray  # (n,) int rho A x^2 + hub inertia
    shape_integral: np.ndarray  # (n, k) int rho A N
    shape_moment: np.ndarray  # (n, k) int rho A x N
    mass_ff: np.ndarray  # (n, k, k) int rho A N^T N
    tip_deflection: np.ndarray  # (n, k)
    tip_slope: np.ndarray  # (n, k)
    foreshortening_tip: np.ndarray  # (n, k, k) H(L): the tip moves in by 1/2 q_f^T H(L) q_f
    # Sums over the mass points p of each link (the tip with the payload one of them), build_model:
    foreshortening_mass: np.ndarray  # (n, k, k) Hm = sum_p m_p H_p
    foreshortening_moment: np.ndarray  # (n, k, k) Hx = sum_p m_p x_p H_p
    virtual_shape: np.ndarray  # (n, r, k) n_j of the r compressed points (zero-sized for the linear geometry)
    virtual_foreshortening: np.ndarray  # (n, r, k, k) B_j
    quadratic: bool  # geometry "quadratic"
    # The quadratic geometry's fourth-order bending energy 1/2 int EI w''^2 w'^2 at its Gauss points:
    bending_weight: np.ndarray  # (n, B) EI times the quadrature weight
    bending_slope: np.ndarray  # (n, B, k) N'(x_b)
    bending_curvature: np.ndarray  # (n, B, k) N''(x_b)
    gravity: np.ndarray  # (2,)
    motor_inertia: np.ndarray  # (n,)


@dataclass(frozen=True, eq=False)
class Model:
    """Constant description of the arm: built once by ``build_model``, never modified.

    Coordinates q = [q_r, q_f,1, ..., q_f,n] with n_link_dof elastic coordinates per link: the nodal values
    (w, w') of the n_e-element mesh (``modes is None``), or the amplitudes eta_i of the link's reduced basis,
    q_f,i(nodal) = basis[i] @ eta_i (``modes = k``; see ``flexarm.reduction``). ``expand_to_nodal`` maps q
    (or q', q'') of either kind to the full-mesh nodal coordinates.
    """

    params: ArmParameters
    links: tuple[LinkFEM, ...]  # the full n_e-element FEM of each link
    n_links: int
    n_link_dof: int  # elastic coordinates per link: 2 n_e (nodal) or the number of modes
    n_dof: int  # n_links + n_links * n_link_dof
    modes: int | None  # None: nodal coordinates; k: k reduced coordinates per link
    basis: np.ndarray  # (n, 2 n_e, n_link_dof): nodal q_f,i = basis[i] @ q_f,i (identity for the nodal model)
    # Packed shape integrals for the kernels (payload folded into the last link, hub inertia into j0).
    lengths: np.ndarray
    mass: np.ndarray
    first_moment: np.ndarray
    j0: np.ndarray
    shape_integral: np.ndarray  # (n, n_link_dof)
    shape_moment: np.ndarray  # (n, n_link_dof)
    mass_ff: np.ndarray  # (n, n_link_dof, n_link_dof)
    tip_deflection: np.ndarray  # (n, n_link_dof): w_i(L_i) = tip_deflection[i] @ q_f,i
    tip_slope: np.ndarray  # (n, n_link_dof): w_i'(L_i) = tip_slope[i] @ q_f,i
    foreshortening_tip: np.ndarray  # (n, n_link_dof, n_link_dof): H(L) (zero for the linear geometry)
    gravity: np.ndarray
    stiffness: np.ndarray  # K (n_dof x n_dof), zero on the rigid rows
    damping: np.ndarray  # D (n_dof x n_dof), zero on the rigid rows
    gamma: np.ndarray  # Gamma of Eq. 1 (n x n_elastic)
    tip_deflection_map: np.ndarray  # (n x n_elastic): the tip deflections w(L) = tip_deflection_map @ q_f
    tip_slope_map: np.ndarray  # (n x n_elastic): the tip slopes w'(L) = tip_slope_map @ q_f
    motor_inertia: np.ndarray  # reflected rotor inertia on each relative joint rate (kg m^2)
    kernel: KernelData  # the arrays above in kernel order (no copies)

    @property
    def n_elastic(self) -> int:
        return self.n_dof - self.n_links

    @property
    def rigid(self) -> slice:
        return slice(0, self.n_links)

    @property
    def elastic(self) -> slice:
        return slice(self.n_links, self.n_dof)


# The plant's modal cut-off: fixed-interface modes below it are kept (Craig-Bampton), the rest of each link's
# mesh enters only through the two constraint modes (its exact static response to the tip loads). 150 Hz is
# a period of 6.7 steps of 1 ms, resolved by generalized-alpha (period error ~1 %); the paper arm keeps 4
# fixed-interface modes per link (11.6 ... 125 Hz) on any mesh from n_e = 3 up. Measured (README, "Plant speed
# and accuracy"): per-step cost independent of the mesh, tip after 4 s within 6.4e-5 m of the converged mesh.
PLANT_CUTOFF_HZ = 150.0


def plant_modes(params: ArmParameters, cutoff_hz: float = PLANT_CUTOFF_HZ) -> int | None:
    """Craig-Bampton coordinates per link for the plant: the tip's two plus every fixed-interface mode below
    cutoff_hz on any link; None (the nodal mesh) when that is the whole mesh anyway (n_e <= 2 for the paper
    arm) or the arm is rigid."""
    from scipy.linalg import eigh

    nodal = 2 * params.n_elements
    if nodal <= 2:
        return None
    count = 0
    for i in range(params.n_links):
        link = link_fem(params.lengths[i], params.areas[i], params.youngs_modulus[i], params.density[i],
                        params.second_moments[i], params.n_elements)
        interior = slice(0, nodal - 2)  # the tip node's (w, w') are the last two coordinates
        omega2 = eigh(link.stiffness[interior, interior], link.mass_ff[interior, interior], eigvals_only=True)
        count = max(count, int(np.sum(np.sqrt(np.maximum(omega2, 0.0)) / (2 * np.pi) < cutoff_hz)))
    return None if 2 + count >= nodal else 2 + count


def build_model(params: ArmParameters = ArmParameters(), modes: int | None = None) -> Model:
    """Assemble the constant FEM and inertia data of the arm (paper Table 1 by default).

    ``modes``: None for the nodal coordinates of the n_e-element mesh; an integer k (2 <= k <= 2 n_e) for k
    reduced coordinates per link, q_f,i = Phi_i eta_i with Phi_i the Craig-Bampton basis of the link
    (``flexarm.reduction``: tip deflection, tip slope, k - 2 fixed-interface modes). The reduced model
    is the Galerkin projection of the nodal one: every kernel array is projected, so M_red(eta) =
    T^T M(T eta) T, V_red = T^T V(T eta, T eta'), K_red = T^T K T, ... with T = blockdiag(I, Phi_1, ..., Phi_n).
    """
    p = params
    n, ne = p.n_links, p.n_elements
    links = tuple(link_fem(p.lengths[i], p.areas[i], p.youngs_modulus[i], p.density[i], p.second_moments[i], ne)
                  for i in range(n))
    nodal_dof = 2 * ne
    if modes is not None:
        if isinstance(modes, bool) or int(modes) != modes or not 2 <= modes <= nodal_dof:
            raise ValueError(f"modes = {modes!r} must be None (nodal coordinates) or an integer in [2, 2 n_e] = "
                             f"[2, {nodal_dof}] (n_elements = {ne}): the tip's deflection and slope, then "
                             f"fixed-interface modes (flexarm.reduction)")
        modes = int(modes)
    mass = np.array([link.mass for link in links])
    first_moment = np.array([link.first_moment_x for link in links])
    j0 = np.array([link.second_moment_x for link in links]) + np.asarray(p.hub_inertia)
    sbar = np.array([link.shape_integral for link in links]).reshape(n, nodal_dof)
    sxb = np.array([link.shape_moment for link in links]).reshape(n, nodal_dof)
    mff = np.array([link.mass_ff for link in links]).reshape(n, nodal_dof, nodal_dof)
    tip_w = np.zeros((n, nodal_dof))
    tip_s = np.zeros((n, nodal_dof))
    if nodal_dof:
        tip_w[:, nodal_dof - 2] = 1.0  # the tip node carries (w, w')
        tip_s[:, nodal_dof - 1] = 1.0
    # Tip payload as a point mass at x = L of the last link: every shape integral gets its Dirac term.
    mp, last = p.payload_mass, n - 1
    mass[last] += mp
    first_moment[last] += mp * p.lengths[last]
    j0[last] += mp * p.lengths[last] ** 2
    if nodal_dof:
        sbar[last] += mp * tip_w[last]
        sxb[last] += mp * p.lengths[last] * tip_w[last]
        mff[last] += mp * np.outer(tip_w[last], tip_w[last])
    # Quadratic geometry: the mass points of each link, and its tip as one more point carrying the payload.
    quadratic = p.geometry == "quadratic" and nodal_dof > 0
    h_tip = np.zeros((n, nodal_dof, nodal_dof))
    point_mass, point_x = np.zeros((n, 0)), np.zeros((n, 0))
    point_shape, point_h = np.zeros((n, 0, nodal_dof)), np.zeros((n, 0, nodal_dof, nodal_dof))
    bending = (np.zeros((n, 0)), np.zeros((n, 0, nodal_dof)), np.zeros((n, 0, nodal_dof)))
    if quadratic:
        bending = tuple(np.array(part) for part in zip(*(
            link.bending_points(p.youngs_modulus[i] * p.second_moments[i]) for i, link in enumerate(links))))
        h_tip = np.array([link.foreshortening_tip for link in links])
        sets = [link.mass_points(p.density[i], p.areas[i]) for i, link in enumerate(links)]
        point_mass = np.array([np.append(m, mp if i == last else 0.0) for i, (m, _, _, _) in enumerate(sets)])
        point_x = np.array([np.append(x, p.lengths[i]) for i, (_, x, _, _) in enumerate(sets)])
        point_shape = np.array([np.vstack([shape, tip_w[i]]) for i, (_, _, shape, _) in enumerate(sets)])
        point_h = np.array([np.concatenate([h, h_tip[i][None]]) for i, (_, _, _, h) in enumerate(sets)])

    # Stiffness-proportional damping: zeta_1 on the bare link's first clamped-free mode.
    link_stiffness = np.array([link.stiffness for link in links]).reshape(n, nodal_dof, nodal_dof)
    link_damping = np.array([(2 * p.damping_ratio / (2 * np.pi * clamped_free_frequencies(link)[0])) * link.stiffness
                             if nodal_dof else link.stiffness for link in links]).reshape(n, nodal_dof, nodal_dof)
    if modes is None:
        basis = np.broadcast_to(np.eye(nodal_dof), (n, nodal_dof, nodal_dof))
    else:
        basis = np.array([craig_bampton_basis(link_stiffness[i], mff[i], tip_w[i], tip_s[i], modes)
                          for i in range(n)])

        def project(a):  # Phi_i^T a_i Phi_i for each link
            return np.einsum("iak,iab,ibl->ikl", basis, a, basis)

        sbar, sxb = np.einsum("ia,iak->ik", sbar, basis), np.einsum("ia,iak->ik", sxb, basis)
        tip_w, tip_s = np.einsum("ia,iak->ik", tip_w, basis), np.einsum("ia,iak->ik", tip_s, basis)
        mff, link_stiffness, link_damping = project(mff), project(link_stiffness), project(link_damping)
        h_tip = project(h_tip)
        point_shape = np.einsum("ipa,iak->ipk", point_shape, basis)
        point_h = np.einsum("iak,ipab,ibl->ipkl", basis, point_h, basis)
        bending = (bending[0],) + tuple(np.einsum("ipa,iak->ipk", part, basis) for part in bending[1:])
    # The quadratic terms: Hm = sum_p m_p H_p and Hx = sum_p m_p x_p H_p for the parts linear in H, and the
    # mass points compressed for the parts bilinear in (N, H) and (H, H): the thin SVD of the rows
    # sqrt(m_p) vec(H_p) = sum_j U_pj vec(B_j) gives r <= min(P, k(k+1)/2) virtual points (B_j, n_j =
    # sum_p U_pj sqrt(m_p) N_p) with sum_p m_p H_p (x) H_p = sum_j B_j (x) B_j and sum_p m_p N_p (x) H_p =
    # sum_j n_j (x) B_j exactly: O(r k^2) per evaluation instead of O(P k^2).
    h_mass = np.einsum("ip,ipkl->ikl", point_mass, point_h)
    h_moment = np.einsum("ip,ip,ipkl->ikl", point_mass, point_x, point_h)
    virtual_shape, virtual_h = _compress_mass_points(point_mass, point_shape, point_h)
    me = basis.shape[2]
    ndof = n + n * me
    stiffness = np.zeros((ndof, ndof))
    damping = np.zeros((ndof, ndof))
    gamma = np.zeros((n, ndof - n))
    tip_w_map = np.zeros((n, ndof - n))
    tip_s_map = np.zeros((n, ndof - n))
    for i in range(n if me else 0):
        block = slice(n + i * me, n + (i + 1) * me)
        stiffness[block, block] = link_stiffness[i]
        damping[block, block] = link_damping[i]
        cols = slice(i * me, (i + 1) * me)
        tip_w_map[i, cols] = tip_w[i]
        tip_s_map[i, cols] = tip_s[i]
        gamma[i, cols] += tip_w[i] / p.lengths[i]
        if i + 1 < n:
            gamma[i + 1, cols] += p.gamma_slope_weight * tip_s[i] - (p.gamma_slope_weight / p.lengths[i]) * tip_w[i]
    kernel = KernelData(np.asarray(p.lengths, float), mass, first_moment, j0, np.ascontiguousarray(sbar),
                        np.ascontiguousarray(sxb), np.ascontiguousarray(mff), np.ascontiguousarray(tip_w),
                        np.ascontiguousarray(tip_s), np.ascontiguousarray(h_tip), np.ascontiguousarray(h_mass),
                        np.ascontiguousarray(h_moment), np.ascontiguousarray(virtual_shape),
                        np.ascontiguousarray(virtual_h), quadratic,
                        *(np.ascontiguousarray(part) for part in bending), np.asarray(p.gravity, float),
                        np.asarray(p.motor_inertia, float))
    return Model(p, links, n, me, ndof, modes, np.ascontiguousarray(basis), kernel.lengths, mass, first_moment, j0,
                 kernel.shape_integral, kernel.shape_moment, kernel.mass_ff, kernel.tip_deflection, kernel.tip_slope,
                 kernel.foreshortening_tip, kernel.gravity, stiffness, damping, gamma, tip_w_map, tip_s_map,
                 kernel.motor_inertia, kernel)


def _compress_mass_points(point_mass, point_shape, point_h):
    """(n_j, B_j) per link, zero-padded to the largest rank over the links (see build_model)."""
    n, points, k = point_shape.shape
    parts = []
    for i in range(n):
        rows = np.sqrt(point_mass[i])[:, None] * point_h[i].reshape(points, k * k)
        u, sigma, vt = np.linalg.svd(rows, full_matrices=False)
        rank = int(np.sum(sigma > 1e-13 * sigma[0])) if sigma.size and sigma[0] > 0 else 0
        shapes = u[:, :rank].T @ (np.sqrt(point_mass[i])[:, None] * point_shape[i])
        parts.append((shapes, (sigma[:rank, None] * vt[:rank]).reshape(rank, k, k)))
    r = max((part[0].shape[0] for part in parts), default=0)
    virtual_shape, virtual_h = np.zeros((n, r, k)), np.zeros((n, r, k, k))
    for i, (shapes, hs) in enumerate(parts):
        virtual_shape[i, : len(shapes)], virtual_h[i, : len(hs)] = shapes, hs
    return virtual_shape, virtual_h


def expand_to_nodal(model: Model, q) -> np.ndarray:
    """q (or q', q'') of ``model`` in the full-mesh nodal coordinates of ``build_model(model.params)``:
    q_r unchanged, q_f,i -> basis[i] @ q_f,i (the identity for a nodal model). Shape (..., n_dof) ->
    (..., n + 2 n_e n)."""
    q = np.asarray(q, float)
    n, me = model.n_links, model.n_link_dof
    qf = q[..., n:].reshape(q.shape[:-1] + (n, me))
    nodal = np.einsum("iak,...ik->...ia", model.basis, qf)
    return np.concatenate([q[..., :n], nodal.reshape(q.shape[:-1] + (-1,))], -1)


# --------------------------------------------------------------------------------------------------------------
# Compiled kernels. One evaluation of M, V and g is a single pass over the links; each link touches only the
# columns its frame depends on (earlier joints and the coordinates of earlier tips), so the cost is
# O(n^2 + n * n_link_dof^2) for the nodal model.
#
# Workspace (Pinocchio's Data): ``new_workspace`` allocates the outputs M, V, G and the kernel's scratch once;
# an algorithm that evaluates the terms many times (the integrator's Newton loop) allocates it once per call.
# --------------------------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def new_workspace(n_dof, n_links):
    """(M, V, G, origin Jacobian (2, n_dof), angle Jacobian (n_dof,), link scratch (7, n_link_dof), active
    columns (n_dof,)): the arrays ``compute_all_terms`` writes."""
    n_link_dof = (n_dof - n_links) // n_links
    return (np.empty((n_dof, n_dof)), np.empty(n_dof), np.empty(n_dof), np.empty((2, n_dof)), np.empty(n_dof),
            np.empty((7, n_link_dof)), np.empty(n_dof, np.int64))


@numba.njit(cache=True)
def _forms(h, q, qd, f0, hq, hqd):
    """hq = H q_f, hqd = H q_f' for the link whose coordinates start at f0, and the quadratic forms
    (q_f^T H q_f, q_f'^T H q_f, q_f'^T H q_f')."""
    qhq = 0.0
    qdhq = 0.0
    qdhqd = 0.0
    for k in range(hq.shape[0]):
        acc = 0.0
        acc_d = 0.0
        for l in range(hq.shape[0]):
            acc += h[k, l] * q[f0 + l]
            acc_d += h[k, l] * qd[f0 + l]
        hq[k] = acc
        hqd[k] = acc_d
        qhq += q[f0 + k] * acc
        qdhq += qd[f0 + k] * acc
        qdhqd += qd[f0 + k] * acc_d
    return qhq, qdhq, qdhqd


@numba.njit(cache=True)
def _foreshortening_terms(i, f0, q, qd, thetad, h_mass, h_moment, virtual_shape, virtual_h, M, hq, row, hf, bq, bqd):
    """What the quadratic geometry adds to link i's body terms (module docstring): returns (sum m u, sum m u',
    velocity part of sum m u'', sum m (2 x u + u^2), addition to h_theta); fills hq = sum m H q, row (angle-
    elastic inertia), hf (elastic velocity-product forces) and adds sum m (H q)(H q)^T to the elastic block of
    M. The parts linear in H come from Hm and Hx, the bilinear ones from the compressed points (B_j, n_j)."""
    me = hq.shape[0]
    sxd = 0.0  # sum m u' = -q'^T Hm q
    sxdd = 0.0  # velocity part of sum m u'' = -q'^T Hm q'
    qhq = 0.0
    qgq = 0.0  # q^T Hx q
    qdgq = 0.0  # q'^T Hx q
    for k in range(me):
        acc = 0.0
        acc_d = 0.0
        acc_g = 0.0
        for l in range(me):
            acc += h_mass[i, k, l] * q[f0 + l]
            acc_d += h_mass[i, k, l] * qd[f0 + l]
            acc_g += h_moment[i, k, l] * q[f0 + l]
        hq[k] = acc
        row[k] = 0.0
        hf[k] = thetad * thetad * acc_g  # the centrifugal stiffening theta'^2 sum m x H q
        qhq += q[f0 + k] * acc
        sxd -= qd[f0 + k] * acc
        sxdd -= qd[f0 + k] * acc_d
        qgq += q[f0 + k] * acc_g
        qdgq += qd[f0 + k] * acc_g
    uu = 0.0  # sum m u^2
    uud = 0.0  # sum m u u'
    wqdhqd = 0.0  # sum m w q'^T H q'
    centrifugal = thetad * thetad
    coriolis = 2.0 * thetad
    for j in range(virtual_h.shape[1]):
        qhq_j, qdhq_j, qdhqd = _forms(virtual_h[i, j], q, qd, f0, bq, bqd)
        w = 0.0
        wd = 0.0
        for k in range(me):
            w += virtual_shape[i, j, k] * q[f0 + k]
            wd += virtual_shape[i, j, k] * qd[f0 + k]
        u = -0.5 * qhq_j
        ud = -qdhq_j
        uu += u * u
        uud += u * ud
        wqdhqd += w * qdhqd
        along = centrifugal * u + qdhqd + coriolis * wd
        across = coriolis * ud
        for k in range(me):
            row[k] += u * virtual_shape[i, j, k] + w * bq[k]
            hf[k] += along * bq[k] + across * virtual_shape[i, j, k]
            for l in range(k + 1):  # lower triangle, mirrored below
                M[f0 + k, f0 + l] += bq[k] * bq[l]
    # Link i's elastic block holds only these terms so far (its coordinates become active columns after its
    # own pass, and M_ff is added after this call): mirror the lower triangle.
    for k in range(me):
        for l in range(k):
            M[f0 + l, f0 + k] = M[f0 + k, f0 + l]
    hth = 2.0 * thetad * (-qdgq + uud) + wqdhqd
    return -0.5 * qhq, sxd, sxdd, -qgq + uu, hth


@numba.njit(cache=True)
def compute_all_terms(q, qd, lengths, mass, first_moment, j0, sbar, sxb, mff, tip_w, tip_s, h_tip, h_mass,
                      h_moment, virtual_shape, virtual_h, quadratic, bending_weight, bending_slope, bending_curvature,
                      gravity, motor, M, V, G, jo, jt, scratch, active):
    """M(q), V(q, q') and g(q) of Eq. 4 into M, V, G (``flexarm.model`` docstring); jo, jt, scratch,
    active are scratch (``new_workspace``). Arguments after qd: ``*model.kernel``."""
    n = lengths.shape[0]
    me = sbar.shape[1]
    M[:, :] = 0.0
    V[:] = 0.0
    G[:] = 0.0
    jo[:, :] = 0.0  # Jacobian of the current frame origin
    jt[:] = 0.0  # Jacobian of the current frame angle
    mq = scratch[0]  # M_ff q_f of the current link
    hq = scratch[1]  # quadratic geometry: Hm q_f (minus the axial row of dS/dq_f)
    row = scratch[2]  # its addition to the angle-elastic inertia row
    hf = scratch[3]  # its addition to the elastic velocity-product forces (scratch[4:6]: the sums' own)
    htq = scratch[6]  # H(L) q_f
    na = 0  # active[:na]: columns where jo or jt can be non-zero
    theta = 0.0
    thetad = 0.0
    gam0 = 0.0  # velocity-product acceleration of the frame origin
    gam1 = 0.0
    gth = 0.0  # velocity-product angular acceleration of the frame (quadratic geometry: the tip tangent's)
    for i in range(n):
        theta += q[i]
        thetad += qd[i]
        jt[i] = 1.0
        active[na] = i
        na += 1
        c = np.cos(theta)
        s = np.sin(theta)
        f0 = n + i * me
        sy = 0.0
        syd = 0.0
        qmq = 0.0
        qdmq = 0.0
        for k in range(me):
            sy += sbar[i, k] * q[f0 + k]
            syd += sbar[i, k] * qd[f0 + k]
            acc = 0.0
            for l in range(me):
                acc += mff[i, k, l] * q[f0 + l]
            mq[k] = acc
            qmq += q[f0 + k] * acc
            qdmq += qd[f0 + k] * acc
        sx = first_moment[i]
        jth = j0[i] + qmq
        if quadratic:
            # Exact kinetic energy of the mass points p(x) = (x + u, w), u = -1/2 q^T H(x) q: what it adds to the
            # linear terms (module docstring, "Quadratic geometry").
            sx_add, sxd, sxdd, j_add, hth = _foreshortening_terms(i, f0, q, qd, thetad, h_mass, h_moment,
                                                                  virtual_shape, virtual_h, M, hq, row, hf,
                                                                  scratch[4], scratch[5])
            sx += sx_add
            jth += j_add
        rs0 = c * sx - s * sy  # R S (world first moment)
        rs1 = s * sx + c * sy
        ers0 = -rs1  # E R S
        ers1 = rs0
        rey0 = -s  # R e_y
        rey1 = c
        m = mass[i]
        # Body generalized forces M_i gamma_i + h_i (origin, angle, elastic) and gravity forces Q_i.
        fo0 = m * gam0 - thetad * thetad * rs0 + 2.0 * thetad * syd * (-c)
        fo1 = m * gam1 - thetad * thetad * rs1 + 2.0 * thetad * syd * (-s)
        fth = ers0 * gam0 + ers1 * gam1 + 2.0 * thetad * qdmq
        rey_gam = rey0 * gam0 + rey1 * gam1
        qo0 = m * gravity[0]
        qo1 = m * gravity[1]
        qth = gravity[0] * ers0 + gravity[1] * ers1
        rey_g = gravity[0] * rey0 + gravity[1] * rey1
        rex_gam = 0.0
        rex_g = 0.0
        if quadratic:  # h_o += 2 theta' S_x' E R e_x + S_x'' R e_x, and M_i gamma_i of the angle's gth
            fo0 += 2.0 * thetad * sxd * (-s) + sxdd * c + ers0 * gth
            fo1 += 2.0 * thetad * sxd * c + sxdd * s + ers1 * gth
            fth += hth + jth * gth
            rex_gam = c * gam0 + s * gam1
            rex_g = c * gravity[0] + s * gravity[1]
        for ia in range(na):
            a = active[ia]
            ja0 = jo[0, a]
            ja1 = jo[1, a]
            jta = jt[a]
            V[a] += ja0 * fo0 + ja1 * fo1 + jta * fth
            G[a] -= ja0 * qo0 + ja1 * qo1 + jta * qth
            for ib in range(na):
                b = active[ib]
                M[a, b] += (m * (ja0 * jo[0, b] + ja1 * jo[1, b]) + ers0 * (ja0 * jt[b] + jta * jo[0, b])
                            + ers1 * (ja1 * jt[b] + jta * jo[1, b]) + jth * jta * jt[b])
            proj = ja0 * rey0 + ja1 * rey1
            for k in range(me):
                cpl = proj * sbar[i, k] + jta * sxb[i, k]
                M[a, f0 + k] += cpl
                M[f0 + k, a] += cpl
            if quadratic:  # the origin-elastic block dS/dq has the axial row -hq^T
                projx = ja0 * c + ja1 * s
                for k in range(me):
                    cpl = jta * row[k] - projx * hq[k]
                    M[a, f0 + k] += cpl
                    M[f0 + k, a] += cpl
        for k in range(me):
            V[f0 + k] += sbar[i, k] * rey_gam - thetad * thetad * mq[k]
            G[f0 + k] -= sbar[i, k] * rey_g
            for l in range(me):
                M[f0 + k, f0 + l] += mff[i, k, l]
        if quadratic:  # includes the centrifugal stiffening theta'^2 sum m x H q; axial parts of M_of^T gamma, g
            for k in range(me):
                V[f0 + k] += hf[k] - hq[k] * rex_gam + (sxb[i, k] + row[k]) * gth
                G[f0 + k] += hq[k] * rex_g
            for b in range(bending_weight.shape[1]):  # d/dq of 1/2 int EI w''^2 w'^2
                ws = 0.0
                wc = 0.0
                for k in range(me):
                    ws += bending_slope[i, b, k] * q[f0 + k]
                    wc += bending_curvature[i, b, k] * q[f0 + k]
                e = bending_weight[i, b] * wc * ws
                for k in range(me):
                    G[f0 + k] += e * (ws * bending_curvature[i, b, k] + wc * bending_slope[i, b, k])
        if i + 1 == n:
            break
        # Frame of link i+1: origin at the deformed tip, angle turned by the tip slope. Only the coordinates
        # with a non-zero tip weight enter (the tip node's two for the nodal linear model).
        wt = 0.0
        wtd = 0.0
        slope = 0.0
        sloped = 0.0
        for k in range(me):
            if tip_w[i, k] != 0.0:
                wt += tip_w[i, k] * q[f0 + k]
                wtd += tip_w[i, k] * qd[f0 + k]
            if tip_s[i, k] != 0.0:
                slope += tip_s[i, k] * q[f0 + k]
                sloped += tip_s[i, k] * qd[f0 + k]
        ux = lengths[i]
        if quadratic:  # foreshortened tip: x = L - 1/2 q^T H(L) q, rate uxd, velocity part of x'' uxdd
            qhtq, qdhtq, qdhtqd = _forms(h_tip[i], q, qd, f0, htq, scratch[4])
            uxd = -qdhtq
            uxdd = -qdhtqd
            ux -= 0.5 * qhtq
        rd0 = c * ux - s * wt
        rd1 = s * ux + c * wt
        for ia in range(na):
            a = active[ia]
            jo[0, a] += -rd1 * jt[a]
            jo[1, a] += rd0 * jt[a]
        gam0 += -thetad * thetad * rd0 + 2.0 * thetad * wtd * (-c)
        gam1 += -thetad * thetad * rd1 + 2.0 * thetad * wtd * (-s)
        if quadratic:
            gam0 += 2.0 * thetad * uxd * (-s) + uxdd * c - rd1 * gth
            gam1 += 2.0 * thetad * uxd * c + uxdd * s + rd0 * gth
            # Joint i+1 turns with the tip tangent of the foreshortened link, (1 + u'(L), w'(L)) =
            # (1 - s^2/2, s): angle phi(s) = atan2(s, 1 - s^2/2), so phi' = phi_s s', phi'' = phi_s s'' + phi_ss s'^2.
            quartic = 1.0 + 0.25 * slope**4
            phi_s = (1.0 + 0.5 * slope * slope) / quartic
            phi_ss = slope * (1.0 - slope * slope - 0.25 * slope**4) / (quartic * quartic)
        for k in range(me):
            axial = quadratic and htq[k] != 0.0
            if tip_w[i, k] != 0.0 or tip_s[i, k] != 0.0 or axial:
                col = f0 + k
                if tip_w[i, k] != 0.0:
                    jo[0, col] += rey0 * tip_w[i, k]
                    jo[1, col] += rey1 * tip_w[i, k]
                if axial:
                    jo[0, col] -= c * htq[k]
                    jo[1, col] -= s * htq[k]
                jt[col] = tip_s[i, k] * phi_s if quadratic else tip_s[i, k]
                active[na] = col
                na += 1
        if quadratic:
            theta += np.arctan2(slope, 1.0 - 0.5 * slope * slope)
            thetad += phi_s * sloped
            gth += phi_ss * sloped * sloped
        else:
            theta += slope
            thetad += sloped
    for i in range(n):  # geared motors: reflected rotor inertia on the relative joint rate (constant)
        M[i, i] += motor[i]


@numba.njit(cache=True)
def all_terms(q, qd, *kernel):
    """(M, V, G) of ``compute_all_terms`` in a fresh workspace; arguments after qd: ``*model.kernel``."""
    M, V, G, jo, jt, scratch, active = new_workspace(q.shape[0], kernel[0].shape[0])  # kernel[0]: lengths
    compute_all_terms(q, qd, *kernel, M, V, G, jo, jt, scratch, active)
    return M, V, G


@numba.njit(cache=True)
def _terms_batch(q, qd, M, V, G, *kernel):
    work = new_workspace(q.shape[1], kernel[0].shape[0])  # kernel[0]: lengths
    for k in range(q.shape[0]):
        compute_all_terms(q[k], qd[k], *kernel, M[k], V[k], G[k], work[3], work[4], work[5], work[6])


@numba.njit(cache=True)
def _frames(q, lengths, tip_w, tip_s, h_tip, quadratic, origins, angles):
    """Joint positions o_1..o_n, the exact tip o_{n+1}, and frame angles theta_1..theta_n for a batch of q."""
    n = lengths.shape[0]
    me = tip_w.shape[1]
    for k in range(q.shape[0]):
        theta = 0.0
        ox = 0.0
        oy = 0.0
        for i in range(n):
            theta += q[k, i]
            origins[k, i, 0] = ox
            origins[k, i, 1] = oy
            angles[k, i] = theta
            f0 = n + i * me
            wt = 0.0
            slope = 0.0
            ux = lengths[i]
            for j in range(me):
                if tip_w[i, j] != 0.0:
                    wt += tip_w[i, j] * q[k, f0 + j]
                if tip_s[i, j] != 0.0:
                    slope += tip_s[i, j] * q[k, f0 + j]
                if quadratic:
                    for l in range(me):
                        ux -= 0.5 * q[k, f0 + j] * h_tip[i, j, l] * q[k, f0 + l]
            c = np.cos(theta)
            s = np.sin(theta)
            ox += c * ux - s * wt
            oy += s * ux + c * wt
            theta += np.arctan2(slope, 1.0 - 0.5 * slope * slope) if quadratic else slope
        origins[k, n, 0] = ox
        origins[k, n, 1] = oy


def dynamics_terms(model: Model, q, qd):
    """M(q), V(q, q') and g(q) of Eq. 4 in one pass; q, qd of shape (n_dof,) or (samples, n_dof)."""
    q = np.ascontiguousarray(q, dtype=float)
    qd = np.ascontiguousarray(qd, dtype=float)
    batch = q.reshape(-1, model.n_dof)
    shape = batch.shape[0]
    M = np.empty((shape, model.n_dof, model.n_dof))
    V = np.empty((shape, model.n_dof))
    G = np.empty((shape, model.n_dof))
    _terms_batch(batch, qd.reshape(-1, model.n_dof), M, V, G, *model.kernel)
    if q.ndim == 1:
        return M[0], V[0], G[0]
    return M, V, G


def mass_matrix(model: Model, q) -> np.ndarray:
    """Inertia matrix M(q) of Eqs. 4-5 (symmetric positive definite)."""
    return dynamics_terms(model, q, np.zeros_like(np.asarray(q, float)))[0]


def coriolis_centrifugal(model: Model, q, qd) -> np.ndarray:
    """Coriolis and centrifugal vector V(q, q') of Eqs. 4-5."""
    return dynamics_terms(model, q, qd)[1]


def gravity_forces(model: Model, q) -> np.ndarray:
    """g(q) = dU/dq of the potential beyond 1/2 q^T K q: gravity (zero for the default horizontal arm) and, for
    the quadratic geometry, the fourth-order bending energy 1/2 int EI w''^2 w'^2."""
    return dynamics_terms(model, q, np.zeros_like(np.asarray(q, float)))[2]


def nonlinear_effects(model: Model, q, qd) -> np.ndarray:
    """V(q, q') + g(q): every non-inertial, non-elastic term of the equations of motion."""
    _, V, G = dynamics_terms(model, q, qd)
    return V + G


def elastic_forces(model: Model, q, qd) -> np.ndarray:
    """D q' + K q: the internal elastic and structural-damping forces (the paper's G(q, q'), Eq. 5)."""
    return np.asarray(qd) @ model.damping.T + np.asarray(q) @ model.stiffness.T


def input_matrix(model: Model) -> np.ndarray:
    """B of Eq. 4: B_r = I, B_f = 0 (actuators at the joints only)."""
    return np.eye(model.n_dof, model.n_links)


def forward_dynamics(model: Model, q, qd, tau) -> np.ndarray:
    """q'' from Eq. 4 for joint torques tau (batched like ``dynamics_terms``)."""
    M, V, G = dynamics_terms(model, q, qd)
    rhs = -(V + G + elastic_forces(model, q, qd))
    rhs[..., : model.n_links] += tau
    return np.linalg.solve(M, rhs[..., None])[..., 0]


def partition(model: Model, M, V=None):
    """Split M into (M_rr, M_rf, M_ff) and, if given, V into (V_r, V_f), as in Eq. 5."""
    r, f = model.rigid, model.elastic
    blocks = (M[..., r, r], M[..., r, f], M[..., f, f])
    if V is None:
        return blocks
    return blocks + (V[..., r], V[..., f])


# ---------------------------------------------------------------------------------------------- energy

def kinetic_energy(model: Model, q, qd) -> np.ndarray:
    M = mass_matrix(model, q)
    qd = np.asarray(qd, float)
    return 0.5 * np.einsum("...i,...ij,...j->...", qd, M, qd)


def potential_energy(model: Model, q) -> np.ndarray:
    """Elastic strain energy 1/2 q^T K q (+ 1/2 int EI w''^2 w'^2 for the quadratic geometry) plus the gravity
    potential -sum g.(m o_i + R_i S_i(q_f))."""
    q = np.asarray(q, float)
    strain = 0.5 * np.einsum("...i,ij,...j->...", q, model.stiffness, q)
    n, me = model.n_links, model.n_link_dof
    qf = q[..., n:].reshape(q.shape[:-1] + (n, me))
    kernel = model.kernel
    slope = np.einsum("ibk,...ik->...ib", kernel.bending_slope, qf)
    curvature = np.einsum("ibk,...ik->...ib", kernel.bending_curvature, qf)
    strain = strain + 0.5 * np.einsum("ib,...ib->...", kernel.bending_weight, (slope * curvature) ** 2)
    if not model.gravity.any():
        return strain
    origins, angles = frames(model, q)
    sy = np.einsum("...ik,ik->...i", qf, model.shape_integral)
    c, s = np.cos(angles), np.sin(angles)
    sx = model.first_moment - 0.5 * np.einsum("...ik,ikl,...il->...i", qf, model.kernel.foreshortening_mass, qf)
    rs = np.stack([c * sx - s * sy, s * sx + c * sy], -1)
    return strain - ((model.mass[:, None] * origins[..., :n, :] + rs) @ model.gravity).sum(-1)


def total_energy(model: Model, q, qd) -> np.ndarray:
    return kinetic_energy(model, q, qd) + potential_energy(model, q)


def dissipated_power(model: Model, qd) -> np.ndarray:
    """Power drawn by structural damping, q'^T D q' (>= 0)."""
    qd = np.asarray(qd, float)
    return np.einsum("...i,ij,...j->...", qd, model.damping, qd)


# ------------------------------------------------------------------------------------------ kinematics

def frames(model: Model, q):
    """Joint positions and exact tip, shape (..., n+1, 2), and frame angles theta_i, shape (..., n)."""
    q = np.asarray(q, float)
    batch = np.ascontiguousarray(q.reshape(-1, model.n_dof))
    origins = np.empty((batch.shape[0], model.n_links + 1, 2))
    angles = np.empty((batch.shape[0], model.n_links))
    _frames(batch, model.lengths, model.tip_deflection, model.tip_slope, model.foreshortening_tip,
            model.kernel.quadratic, origins, angles)
    return origins.reshape(q.shape[:-1] + origins.shape[1:]), angles.reshape(q.shape[:-1] + (model.n_links,))


def tip_position(model: Model, q) -> np.ndarray:
    """Exact end-effector position from joint angles and FEM deformation, shape (..., 2)."""
    return frames(model, q)[0][..., -1, :]


def modified_joint_angles(model: Model, q) -> np.ndarray:
    """y = q_r + Gamma q_f (Eq. 1)."""
    q = np.asarray(q, float)
    return q[..., model.rigid] + q[..., model.elastic] @ model.gamma.T


def joint_angles_from_modified(model: Model, y, qf) -> np.ndarray:
    """Inverse of Eq. 1: q_r = y - Gamma q_f."""
    return np.asarray(y, float) - np.asarray(qf, float) @ model.gamma.T


def approximate_tip(model: Model, y) -> np.ndarray:
    """r(y) of Eq. 2 with absolute chord angles Y = cumsum(y)."""
    big_y = np.cumsum(np.asarray(y, float), axis=-1)
    return np.stack([(model.lengths * np.cos(big_y)).sum(-1), (model.lengths * np.sin(big_y)).sum(-1)], -1)


def tip_deflections(model: Model, q) -> np.ndarray:
    """Elastic tip deflection w_i(L_i) of each link (m), shape (..., n)."""
    return np.asarray(q, float)[..., model.elastic] @ model.tip_deflection_map.T


def locked_joint_frequencies(model: Model, q_r) -> np.ndarray:
    """Natural frequencies (Hz) of the whole arm with the joints locked at q_r and no deformation."""
    from scipy.linalg import eigh

    q = np.zeros(model.n_dof)
    q[model.rigid] = q_r
    f = model.elastic
    omega2 = eigh(model.stiffness[f, f], mass_matrix(model, q)[f, f], eigvals_only=True)
    return np.sqrt(np.maximum(omega2, 0.0)) / (2 * np.pi)
