"""The dynamics algorithms on a ``flexarm.model.Model`` (paper Eqs. 4, 5): M(q), V(q, q'), g(q), the
forward dynamics, the energies and the locked-joint frequencies, each one call of the compiled kernels over a
state or a batch of states."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import eigh

from .kernels import _terms_batch
from .kinematics import frames

if TYPE_CHECKING:
    from .model import Model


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


def locked_joint_frequencies(model: Model, q_r) -> np.ndarray:
    """Natural frequencies (Hz) of the whole arm with the joints locked at q_r and no deformation."""
    q = np.zeros(model.n_dof)
    q[model.rigid] = q_r
    f = model.elastic
    omega2 = eigh(model.stiffness[f, f], mass_matrix(model, q)[f, f], eigvals_only=True)
    return np.sqrt(np.maximum(omega2, 0.0)) / (2 * np.pi)
