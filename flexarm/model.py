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
packs the kernels' arrays in ``model.kernel`` (``KernelData``); the algorithms are functions of (model, state)
that run compiled kernels with no Python loops: ``flexarm.dynamics`` (M, V, g, forward dynamics, energies) and
``flexarm.kinematics`` (frames, tip, Eq. 1 and Eq. 2), re-exported here. The compiled kernels
(``flexarm.kernels``) are public for compiled callers: ``compute_all_terms(q, qd, *model.kernel,
*new_workspace(n_dof, n_links))`` writes M, V, g into a workspace allocated once (Pinocchio's Data),
``all_terms(q, qd, *model.kernel)`` returns them, and ``flexarm.integrator.acceleration`` solves Eq. 4 for q''.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .beam import LinkFEM, clamped_free_frequencies, link_fem
from .dynamics import (coriolis_centrifugal, dissipated_power, dynamics_terms, elastic_forces, forward_dynamics,
                       gravity_forces, input_matrix, kinetic_energy, locked_joint_frequencies, mass_matrix,
                       nonlinear_effects, partition, potential_energy, total_energy)
from .kernels import KernelData, all_terms, compute_all_terms, new_workspace
from .kinematics import (approximate_tip, frames, joint_angles_from_modified, modified_joint_angles, tip_deflections,
                         tip_position)
from .params import ArmParameters
from .reduction import craig_bampton_basis

__all__ = ["Model", "KernelData", "build_model", "plant_modes", "PLANT_CUTOFF_HZ", "expand_to_nodal",
           # the algorithms (flexarm.dynamics, flexarm.kinematics) and kernels (flexarm.kernels) on the model
           "dynamics_terms", "mass_matrix", "coriolis_centrifugal", "gravity_forces", "nonlinear_effects",
           "elastic_forces", "input_matrix", "forward_dynamics", "partition", "kinetic_energy", "potential_energy",
           "total_energy", "dissipated_power", "locked_joint_frequencies", "frames", "tip_position",
           "modified_joint_angles", "joint_angles_from_modified", "approximate_tip", "tip_deflections",
           "compute_all_terms", "all_terms", "new_workspace"]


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
    return Model(params=p, links=links, n_links=n, n_link_dof=me, n_dof=ndof, modes=modes,
                 basis=np.ascontiguousarray(basis), lengths=kernel.lengths, mass=mass, first_moment=first_moment,
                 j0=j0, shape_integral=kernel.shape_integral, shape_moment=kernel.shape_moment,
                 mass_ff=kernel.mass_ff, tip_deflection=kernel.tip_deflection, tip_slope=kernel.tip_slope,
                 foreshortening_tip=kernel.foreshortening_tip, gravity=kernel.gravity, stiffness=stiffness,
                 damping=damping, gamma=gamma, tip_deflection_map=tip_w_map, tip_slope_map=tip_s_map,
                 motor_inertia=kernel.motor_inertia, kernel=kernel)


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
