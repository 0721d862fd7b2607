"""Compiled kernels of the floating-frame FEM dynamics (``flexarm.model`` docstring: Eqs. 1, 2, 4, 5).

One evaluation of M, V and g (``compute_all_terms``) is a single sweep over the links from the base, each link
in named passes (``compiled_pass``: inlined by numba into the kernel, ``flexarm.compiled``):

* ``_link_body``: the link's body terms at its coordinates, the shape integrals S, J and M_ff q_f; for the
  quadratic geometry ``_foreshortening_terms`` adds what the foreshortening adds to them;
* ``_scatter_link``: its body generalized forces M_i gamma_i + h_i, gravity forces and mass matrix, mapped
  through the chain Jacobians into M, V and g; for the quadratic geometry ``_foreshortening_scatter`` adds
  the axial couplings and forces and ``_bending_forces`` the fourth-order bending force;
* ``_next_frame``: the frame of the next link at the deformed tip (for the quadratic geometry the
  foreshortened one, ``_forms``), its chain Jacobians and velocity-product accelerations.

Between the passes the sweep carries the frame (angle, rate, the velocity-product accelerations of origin
and angle) and the chain Jacobians jo, jt with their active columns. Each link touches only the columns its
frame depends on (earlier joints and the coordinates of earlier tips), so the cost is
O(n^2 + n * n_link_dof^2) for the nodal model.

The kernel compiles without reference counting (tests/test_compiled.py checks it). Numba binds each array
argument of an inlined pass to a new variable, with an incref and a decref, and llvmlite's refprune removes
such a pair only where no other decref and no path that raises lies between them; left in, the pairs of
every pass and link make an evaluation of the paper arm's M, V, g take 1.6 times as long. So no pass calls
anything that can raise (``np.divide``, not ``/``, which checks for a zero divisor; no separately compiled
kernel), no array is last used inside a branch of a pass (the quadratic geometry's additions that need
arrays of their own are passes of their own, which the kernel calls under ``if quadratic``), and the loop
over the links has one exit (a ``break`` would give every array a decref at each).

Workspace (Pinocchio's Data): ``new_workspace`` allocates the outputs M, V, G and the kernel's scratch once;
an algorithm that evaluates the terms many times (the integrator's Newton loop) allocates it once per call.
The kernels take the model's constant arrays as ``*model.kernel`` (``KernelData``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .compiled import compiled_kernel, compiled_pass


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



@compiled_kernel
def new_workspace(n_dof, n_links):
    """(M, V, G, origin Jacobian (2, n_dof), angle Jacobian (n_dof,), link scratch (7, n_link_dof), active
    columns (n_dof,)): the arrays ``compute_all_terms`` writes."""
    n_link_dof = (n_dof - n_links) // n_links
    return (np.empty((n_dof, n_dof)), np.empty(n_dof), np.empty(n_dof), np.empty((2, n_dof)), np.empty(n_dof),
            np.empty((7, n_link_dof)), np.empty(n_dof, np.int64))


@compiled_pass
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


@compiled_pass
def _foreshortening_terms(i, f0, q, qd, thetad, h_mass, h_moment, virtual_shape, virtual_h, M, hq, row, hf, bq, bqd):
    """What the quadratic geometry adds to link i's body terms (``flexarm.model`` docstring): returns (sum m u,
    sum m u', velocity part of sum m u'', sum m (2 x u + u^2), addition to h_theta); fills hq = sum m H q, row
    (angle-elastic inertia), hf (elastic velocity-product forces) and adds sum m (H q)(H q)^T to the elastic
    block of M. The parts linear in H come from Hm and Hx, the bilinear ones from the compressed points (B_j,
    n_j)."""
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


@compiled_pass
def _link_body(i, f0, q, qd, first_moment, j0, sbar, mff, mq):
    """Body terms of link i at its coordinates (starting at f0): fills mq = M_ff q_f and returns (S_x, S_y,
    S_y', q_f'^T M_ff q_f, J); the quadratic geometry adds ``_foreshortening_terms``."""
    me = sbar.shape[1]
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
    return first_moment[i], sy, syd, qdmq, j0[i] + qmq


@compiled_pass
def _scatter_link(i, f0, c, s, thetad, sx, sy, syd, qdmq, jth, sxd, sxdd, hth, gam0, gam1, gth, mass, sbar, sxb,
                  mff, gravity, quadratic, mq, jo, jt, active, na, M, V, G):
    """Link i's body generalized forces M_i gamma_i + h_i and gravity forces Q_i, and its body mass matrix M_i,
    mapped through the chain Jacobians jo, jt (active columns ``active[:na]``) into M, V and G:
    M += J_i^T M_i J_i, V += J_i^T (M_i gamma_i + h_i), G -= J_i^T Q_i. The quadratic geometry's body terms
    (sxd, sxdd, hth, gth) enter the origin and angle forces here, its elastic ones ``_foreshortening_scatter``."""
    me = sbar.shape[1]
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
    if quadratic:  # h_o += 2 theta' S_x' E R e_x + S_x'' R e_x, and M_i gamma_i of the angle's gth
        fo0 += 2.0 * thetad * sxd * (-s) + sxdd * c + ers0 * gth
        fo1 += 2.0 * thetad * sxd * c + sxdd * s + ers1 * gth
        fth += hth + jth * gth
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
    for k in range(me):
        V[f0 + k] += sbar[i, k] * rey_gam - thetad * thetad * mq[k]
        G[f0 + k] -= sbar[i, k] * rey_g
        for l in range(me):
            M[f0 + k, f0 + l] += mff[i, k, l]


@compiled_pass
def _foreshortening_scatter(i, f0, c, s, gam0, gam1, gth, sxb, gravity, hq, row, hf, jo, jt, active, na, M, V, G):
    """What the quadratic geometry adds to link i's scatter after ``_scatter_link``: the axial row -hq^T of
    the origin-elastic block dS/dq and the angle-elastic row into M; the elastic forces' centrifugal stiffening
    theta'^2 sum m x H q (in hf) and axial parts of M_of^T gamma and g into V and G."""
    me = hq.shape[0]
    for ia in range(na):  # the origin-elastic block dS/dq has the axial row -hq^T
        a = active[ia]
        jta = jt[a]
        projx = jo[0, a] * c + jo[1, a] * s
        for k in range(me):
            cpl = jta * row[k] - projx * hq[k]
            M[a, f0 + k] += cpl
            M[f0 + k, a] += cpl
    rex_gam = c * gam0 + s * gam1
    rex_g = c * gravity[0] + s * gravity[1]
    for k in range(me):  # includes the centrifugal stiffening theta'^2 sum m x H q; axial parts of M_of^T gamma, g
        V[f0 + k] += hf[k] - hq[k] * rex_gam + (sxb[i, k] + row[k]) * gth
        G[f0 + k] += hq[k] * rex_g


@compiled_pass
def _bending_forces(i, f0, q, bending_weight, bending_slope, bending_curvature, G):
    """The quadratic geometry's d/dq of 1/2 int EI w''^2 w'^2 for link i, added to G."""
    me = bending_slope.shape[2]
    for b in range(bending_weight.shape[1]):
        ws = 0.0
        wc = 0.0
        for k in range(me):
            ws += bending_slope[i, b, k] * q[f0 + k]
            wc += bending_curvature[i, b, k] * q[f0 + k]
        e = bending_weight[i, b] * wc * ws
        for k in range(me):
            G[f0 + k] += e * (ws * bending_curvature[i, b, k] + wc * bending_slope[i, b, k])


@compiled_pass
def _next_frame(i, f0, q, qd, c, s, theta, thetad, gam0, gam1, gth, ux, uxd, uxdd, tip_w, tip_s, quadratic, htq,
                jo, jt, active, na):
    """Frame of link i+1: origin at the deformed tip (ux, w(L)) of link i, angle turned by its tip slope (the
    quadratic geometry: ux = L - 1/2 q^T H(L) q with rate uxd, velocity part of its second derivative uxdd and
    htq = H(L) q_f; ux = L for the linear one). Updates the chain Jacobians jo, jt and the active columns;
    returns (theta, theta', gamma_o (2), gth, na) of the new frame. Only the coordinates with a non-zero tip
    weight enter (the tip node's two for the nodal linear model)."""
    me = tip_w.shape[1]
    rey0 = -s  # R e_y
    rey1 = c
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
        # np.divide: a / b that cannot raise (quartic >= 1), so no reference counting (module docstring)
        phi_s = np.divide(1.0 + 0.5 * slope * slope, quartic)
        phi_ss = np.divide(slope * (1.0 - slope * slope - 0.25 * slope**4), quartic * quartic)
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
    return theta, thetad, gam0, gam1, gth, na


@compiled_kernel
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
    hf = scratch[3]  # its addition to the elastic velocity-product forces
    bq = scratch[4]  # the sums' own
    bqd = scratch[5]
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
        sx, sy, syd, qdmq, jth = _link_body(i, f0, q, qd, first_moment, j0, sbar, mff, mq)
        sxd = 0.0
        sxdd = 0.0
        hth = 0.0
        if quadratic:
            # Exact kinetic energy of the mass points p(x) = (x + u, w), u = -1/2 q^T H(x) q: what it adds to the
            # linear terms (``flexarm.model`` docstring, "Quadratic geometry").
            sx_add, sxd, sxdd, j_add, hth = _foreshortening_terms(i, f0, q, qd, thetad, h_mass, h_moment,
                                                                  virtual_shape, virtual_h, M, hq, row, hf, bq, bqd)
            sx += sx_add
            jth += j_add
        _scatter_link(i, f0, c, s, thetad, sx, sy, syd, qdmq, jth, sxd, sxdd, hth, gam0, gam1, gth, mass, sbar, sxb,
                      mff, gravity, quadratic, mq, jo, jt, active, na, M, V, G)
        if quadratic:
            _foreshortening_scatter(i, f0, c, s, gam0, gam1, gth, sxb, gravity, hq, row, hf, jo, jt, active, na, M,
                                    V, G)
            _bending_forces(i, f0, q, bending_weight, bending_slope, bending_curvature, G)
        if i + 1 < n:  # not a break: one exit of the loop (module docstring)
            ux = lengths[i]
            uxd = 0.0
            uxdd = 0.0
            if quadratic:  # foreshortened tip: x = L - 1/2 q^T H(L) q, rate uxd, velocity part of x'' uxdd
                qhtq, qdhtq, qdhtqd = _forms(h_tip[i], q, qd, f0, htq, bq)
                uxd = -qdhtq
                uxdd = -qdhtqd
                ux -= 0.5 * qhtq
            theta, thetad, gam0, gam1, gth, na = _next_frame(i, f0, q, qd, c, s, theta, thetad, gam0, gam1, gth, ux,
                                                             uxd, uxdd, tip_w, tip_s, quadratic, htq, jo, jt, active,
                                                             na)
    for i in range(n):  # geared motors: reflected rotor inertia on the relative joint rate (constant)
        M[i, i] += motor[i]


@compiled_kernel
def all_terms(q, qd, *kernel):
    """(M, V, G) of ``compute_all_terms`` in a fresh workspace; arguments after qd: ``*model.kernel``."""
    M, V, G, jo, jt, scratch, active = new_workspace(q.shape[0], kernel[0].shape[0])  # kernel[0]: lengths
    compute_all_terms(q, qd, *kernel, M, V, G, jo, jt, scratch, active)
    return M, V, G


@compiled_kernel
def _terms_batch(q, qd, M, V, G, *kernel):
    work = new_workspace(q.shape[1], kernel[0].shape[0])  # kernel[0]: lengths
    for k in range(q.shape[0]):
        compute_all_terms(q[k], qd[k], *kernel, M[k], V[k], G[k], work[3], work[4], work[5], work[6])


@compiled_kernel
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


@compiled_pass
def _plant_outputs(q, qd, gamma, tip_w_map, out):
    """What the plant reports at (q, qd) but the tip, in one pass, into ``out`` (4 n + 2): the joint angles and
    rates, the modified joint angles y = q_r + Gamma q_f (Eq. 1) and the tip deflections; the tip's two slots
    (2 n, 2 n + 1) are left to ``_frames`` (``plant_output_vector``)."""
    n, m = gamma.shape
    for i in range(n):
        out[i] = q[i]
        out[n + i] = qd[i]
        y = q[i]
        w = 0.0
        for j in range(m):
            y += gamma[i, j] * q[n + j]
            w += tip_w_map[i, j] * q[n + j]
        out[2 * n + 2 + i] = y
        out[3 * n + 2 + i] = w


@compiled_kernel
def plant_output_vector(q, qd, gamma, tip_w_map, lengths, tip_w, tip_s, h_tip, quadratic, out):
    """Everything the plant reports at (q, qd) into ``out`` (4 n + 2): ``_plant_outputs`` and the exact tip of
    ``_frames`` (the very computation ``flexarm.model.tip_position`` makes, so equal to the last bit)."""
    n = lengths.shape[0]
    _plant_outputs(q, qd, gamma, tip_w_map, out)
    origins, angles = np.empty((1, n + 1, 2)), np.empty((1, n))
    _frames(q.reshape(1, q.shape[0]), lengths, tip_w, tip_s, h_tip, quadratic, origins, angles)
    out[2 * n] = origins[0, n, 0]
    out[2 * n + 1] = origins[0, n, 1]
