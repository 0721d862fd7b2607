"""Independent closed-form rigid model of a planar n-link arm of uniform slender rods.

Other tests use it as the rigid-limit check of the flexible FEM model, so it
imports nothing from ``flexarm``.

Conventions: ``q_1`` is the absolute angle of link 1 from the X axis and
``q_i`` (i > 1) is the angle of link i relative to link i−1.  The absolute
angle is therefore ``θ_i = q_1 + … + q_i``.  ``τ_i`` acts between link i−1
and link i and is conjugate to ``q_i``.  Hub i is a rotor of inertia
``J_h,i`` that turns with ``θ_i``; its mass is not modelled.  An optional
point payload ``M_p`` sits at the tip of the last link.  The equations of
motion are ``M(q) q̈ + C(q, q̇) + G(q) = τ``.

Every point used (centroid of link i, or the tip) lies at
``Σ_j ℓ_pj u(θ_j)``, where ``u(θ) = (cos θ, sin θ)``.  The lever arm ``ℓ_pj``
is ``L_j`` for a link before the point and ``L_i/2`` for the point's own
link.  So ``∂r_p/∂q = [ℓ_pj u'(θ_j)]_j S``, with S the lower-triangular
ones matrix ``∂θ/∂q``.  ``u'' = −u`` gives the derivative of that Jacobian
in closed form.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp

__all__ = [
    "RigidArmParams",
    "christoffel",
    "coriolis",
    "forward_dynamics",
    "gravity",
    "kinetic_energy",
    "mass_matrix",
    "mass_matrix_derivative",
    "potential_energy",
    "simulate",
]


@dataclass(frozen=True)
class RigidArmParams:
    """Arm data in SI units.  The defaults are the paper's Table 1 arm.

    hub_inertia defaults to zeros; gravity is the in-plane vector (g_x, g_y)
    in m/s².
    """

    lengths: tuple[float, ...] = (4.5, 4.0, 3.5)
    areas: tuple[float, ...] = (0.0028, 0.0020, 0.0008)
    density: float = 8253.0
    hub_inertia: tuple[float, ...] | None = None
    payload: float = 0.0
    gravity: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        lengths = tuple(float(v) for v in self.lengths)
        areas = tuple(float(v) for v in self.areas)
        n = len(lengths)
        hubs = (0.0,) * n if self.hub_inertia is None else tuple(float(v) for v in self.hub_inertia)
        if n == 0 or len(areas) != n or len(hubs) != n:
            raise ValueError(f"lengths, areas and hub_inertia need one entry per link, got {n}, {len(areas)}, {len(hubs)}")
        if min(lengths) <= 0.0 or min(areas) <= 0.0 or self.density <= 0.0:
            raise ValueError("lengths, areas and density must be > 0")
        if min(hubs) < 0.0 or self.payload < 0.0:
            raise ValueError("hub_inertia and payload must be >= 0")
        if len(self.gravity) != 2:
            raise ValueError(f"gravity must be an in-plane 2-vector, got {self.gravity!r}")
        # Store canonical tuples so that the frozen instance is hashable and
        # safe to share.
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "areas", areas)
        object.__setattr__(self, "hub_inertia", hubs)
        object.__setattr__(self, "payload", float(self.payload))
        object.__setattr__(self, "gravity", (float(self.gravity[0]), float(self.gravity[1])))

    @property
    def n(self) -> int:
        return len(self.lengths)

    @property
    def masses(self) -> np.ndarray:
        """Link masses ``ρ A_i L_i``."""
        return self.density * np.asarray(self.areas) * np.asarray(self.lengths)

    @property
    def centroidal_inertias(self) -> np.ndarray:
        """Slender-rod inertias ``m_i L_i² / 12`` about each centroid."""
        return self.masses * np.asarray(self.lengths) ** 2 / 12.0


def _lever_arms(p: RigidArmParams) -> np.ndarray:
    """(n+1, n) matrix ℓ: rows 0..n−1 are the link centroids, row n is the tip."""
    L = np.asarray(p.lengths)
    ell = np.tril(np.tile(L, (p.n + 1, 1)), k=-1)
    ell[np.arange(p.n), np.arange(p.n)] = L / 2.0
    ell[p.n] = L
    return ell


def _point_masses(p: RigidArmParams) -> np.ndarray:
    return np.append(p.masses, p.payload)


def _angles(q: np.ndarray) -> np.ndarray:
    return np.cumsum(q)


def _jacobians(q: np.ndarray, p: RigidArmParams) -> np.ndarray:
    """(n+1, 2, n) translational Jacobians of the centroids and the tip."""
    th = _angles(q)
    du = np.stack([-np.sin(th), np.cos(th)])  # u'(θ_j), shape (2, n)
    S = np.tril(np.ones((p.n, p.n)))
    return (_lever_arms(p)[:, None, :] * du[None, :, :]) @ S


def _jacobian_derivatives(q: np.ndarray, p: RigidArmParams) -> np.ndarray:
    """(n, n+1, 2, n) array of ∂J_p/∂q_k, indexed [k, p]."""
    th = _angles(q)
    u = np.stack([np.cos(th), np.sin(th)])
    S = np.tril(np.ones((p.n, p.n)))
    base = -(_lever_arms(p)[:, None, :] * u[None, :, :])  # ℓ_pj u''(θ_j)
    # Column j depends on q_k only through θ_j, and only when k ≤ j.
    mask = np.triu(np.ones((p.n, p.n)))  # mask[k, j] = [k ≤ j]
    return (base[None, :, :, :] * mask[:, None, None, :]) @ S


def _rotational_inertia_matrix(p: RigidArmParams) -> np.ndarray:
    # J_ωi = row i of S; Σ_i (I_ci + J_h,i) S_iᵀ S_i is constant in q.
    S = np.tril(np.ones((p.n, p.n)))
    w = p.centroidal_inertias + np.asarray(p.hub_inertia)
    return S.T @ (w[:, None] * S)


def mass_matrix(q, p: RigidArmParams) -> np.ndarray:
    """M(q) = Σ_i m_i J_viᵀJ_vi + (I_ci + J_h,i) J_ωiᵀJ_ωi + M_p J_tipᵀJ_tip, shape (n, n)."""
    q = np.asarray(q, dtype=float)
    J = _jacobians(q, p)
    return np.einsum("p,pai,paj->ij", _point_masses(p), J, J) + _rotational_inertia_matrix(p)


def mass_matrix_derivative(q, p: RigidArmParams) -> np.ndarray:
    """Analytic ∂M_ij/∂q_k, returned as D[i, j, k], shape (n, n, n)."""
    q = np.asarray(q, dtype=float)
    J = _jacobians(q, p)
    dJ = _jacobian_derivatives(q, p)
    half = np.einsum("p,kpai,paj->ijk", _point_masses(p), dJ, J)
    return half + half.transpose(1, 0, 2)


def christoffel(q, p: RigidArmParams) -> np.ndarray:
    """Christoffel symbols Γ[i, j, k] = ½(∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i)."""
    D = mass_matrix_derivative(q, p)
    return 0.5 * (D + D.transpose(0, 2, 1) - D.transpose(2, 0, 1))


def coriolis(q, qd, p: RigidArmParams) -> np.ndarray:
    """Coriolis/centrifugal vector C_i = Σ_jk Γ_ijk q̇_j q̇_k, shape (n,)."""
    qd = np.asarray(qd, dtype=float)
    return np.einsum("ijk,j,k->i", christoffel(q, p), qd, qd)


def gravity(q, p: RigidArmParams) -> np.ndarray:
    """Generalised gravity G = ∂V/∂q = −Σ m_p J_pᵀ g, shape (n,)."""
    J = _jacobians(np.asarray(q, dtype=float), p)
    return -np.einsum("p,pai,a->i", _point_masses(p), J, np.asarray(p.gravity))


def kinetic_energy(q, qd, p: RigidArmParams) -> float:
    """T = ½ q̇ᵀ M(q) q̇."""
    qd = np.asarray(qd, dtype=float)
    return 0.5 * float(qd @ mass_matrix(q, p) @ qd)


def potential_energy(q, p: RigidArmParams) -> float:
    """V = −Σ m_p g·r_p, with the first joint at the origin."""
    th = _angles(np.asarray(q, dtype=float))
    r = _lever_arms(p) @ np.stack([np.cos(th), np.sin(th)], axis=1)  # (n+1, 2)
    return -float(_point_masses(p) @ (r @ np.asarray(p.gravity)))


def forward_dynamics(q, qd, tau, p: RigidArmParams) -> np.ndarray:
    """q̈ = M⁻¹(τ − C − G)."""
    rhs = np.asarray(tau, dtype=float) - coriolis(q, qd, p) - gravity(q, p)
    return np.linalg.solve(mass_matrix(q, p), rhs)


def simulate(
    q0,
    qd0,
    tau_fn: Callable[[float, np.ndarray, np.ndarray], np.ndarray],
    t_span: tuple[float, float],
    p: RigidArmParams,
    t_eval=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate with DOP853 (rtol 1e-10, atol 1e-12).

    ``tau_fn(t, q, qd)`` returns the joint torques.  The result is
    ``(t, q, qd)`` with q and qd of shape (len(t), n).
    """
    n = p.n

    def rhs(t, x):
        q, qd = x[:n], x[n:]
        return np.concatenate([qd, forward_dynamics(q, qd, tau_fn(t, q, qd), p)])

    x0 = np.concatenate([np.asarray(q0, dtype=float), np.asarray(qd0, dtype=float)])
    sol = solve_ivp(rhs, t_span, x0, method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t_eval)
    if not sol.success:
        raise RuntimeError(f"rigid-arm integration failed: {sol.message}")
    return sol.t, sol.y[:n].T, sol.y[n:].T
