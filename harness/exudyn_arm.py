"""The planar n-link arm in Exudyn (C++ flexible multibody code): an independent large-deformation model.

Each link is a chain of ``ObjectANCFCable2D`` elements (absolute nodal coordinates on ``NodePoint2DSlope1``
nodes: planar Euler-Bernoulli beam with exact large rotations, axial strain and curvature, so foreshortening
and geometric stiffening come out of the kinematics, not out of a modelling choice). Joint i+1 is a
``ObjectJointRevolute2D`` between the tip node of link i and a separate root node of link i+1 (positions
coincide, rotations free); motor torque tau_i acts as a ``LoadTorqueVector`` on the root node of link i (+)
and on the tip node of link i-1 (-), so it turns link i against the tip cross-section of link i-1, exactly
as in ``flexarm.model``. Joint 1 pins the root node of link 1 to the ground. The relative joint angle is
the angle from the previous tip slope (or the x axis) to the link's root slope.

Torques are held over each step (set in a pre-step function), like ``flexarm.integrator.advance``; the
arm starts undeformed at rest. Exudyn's generalized-alpha (``spectralRadius`` as rho_inf), fixed step, one
thread. Used by harness.compare_exudyn and tests/test_exudyn_oracle.py (exudyn is a test dependency, the
``dev`` extra); no payload, motors, gravity or damping (the validation motions have none).
"""

from __future__ import annotations

import time

import exudyn as exu
import numpy as np
from exudyn.itemInterface import (LoadTorqueVector, MarkerBodyPosition, MarkerNodePosition, MarkerNodeRigid,
                                  NodePoint2DSlope1, ObjectANCFCable2D, ObjectGround, ObjectJointRevolute2D,
                                  SensorNode)
from exudyn.solver import ComputeODE2Eigenvalues

from flexarm.params import ArmParameters


def build_arm(params: ArmParameters, q0, n_elements: int):
    """(SystemContainer, mbs, handles) of the arm at rest in the joint configuration q0 (straight links)."""
    if params.payload_mass or any(params.motor_inertia) or any(params.hub_inertia) or any(params.gravity):
        raise ValueError("the Exudyn arm has no payload, motors, hubs or gravity")
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    ground = mbs.AddObject(ObjectGround(referencePosition=[0, 0, 0]))
    angles = np.cumsum(np.asarray(q0, float))
    origin = np.zeros(2)
    roots, tips, torque_loads = [], [], []
    for i in range(params.n_links):
        direction = np.array([np.cos(angles[i]), np.sin(angles[i])])
        length = params.lengths[i]
        le = length / n_elements
        # flexarm's links are inextensible; here the axial strain is stiff (first axial mode 0.25 kHz) and
        # critically damped on that mode, so its ringing neither pollutes the bending response nor slows
        # the time convergence (bending is unaffected: the damping acts on the axial strain rate only).
        rho_a, ea = params.density[i] * params.areas[i], params.youngs_modulus[i] * params.areas[i]
        axial_omega = np.pi / (2 * length) * np.sqrt(ea / rho_a)
        nodes = [mbs.AddNode(NodePoint2DSlope1(referenceCoordinates=[*(origin + k * le * direction), *direction]))
                 for k in range(n_elements + 1)]
        for a, b in zip(nodes[:-1], nodes[1:]):
            mbs.AddObject(ObjectANCFCable2D(
                length=le, massPerLength=rho_a, bendingStiffness=params.youngs_modulus[i] * params.second_moments[i],
                axialStiffness=ea, axialDamping=2.0 * ea / axial_omega, nodeNumbers=[a, b]))
        root_marker = mbs.AddMarker(MarkerNodePosition(nodeNumber=nodes[0]))
        if i == 0:
            anchor = mbs.AddMarker(MarkerBodyPosition(bodyNumber=ground, localPosition=[0, 0, 0]))
        else:
            anchor = mbs.AddMarker(MarkerNodePosition(nodeNumber=tips[-1]))
        mbs.AddObject(ObjectJointRevolute2D(markerNumbers=[anchor, root_marker]))
        loads = [mbs.AddLoad(LoadTorqueVector(markerNumber=mbs.AddMarker(MarkerNodeRigid(nodeNumber=nodes[0])),
                                              loadVector=[0, 0, 0]))]
        if i > 0:
            loads.append(mbs.AddLoad(LoadTorqueVector(
                markerNumber=mbs.AddMarker(MarkerNodeRigid(nodeNumber=tips[-1])), loadVector=[0, 0, 0])))
        torque_loads.append(loads)
        roots.append(nodes[0])
        tips.append(nodes[-1])
        origin = origin + length * direction
    return sc, mbs, dict(roots=roots, tips=tips, loads=torque_loads, q0=np.asarray(q0, float))


def cantilever_frequencies(params: ArmParameters, link: int, n_elements: int, n_modes: int) -> np.ndarray:
    """Lowest bending frequencies (Hz) of one link of the Exudyn arm clamped at its root (root node's position
    and slope fixed), from Exudyn's eigenvalue solver: the n_modes lowest, all below the first axial mode
    sqrt(E / rho) / (4 L) (0.28 kHz for link 1), so none of them is axial."""
    one = ArmParameters(lengths=(params.lengths[link],), areas=(params.areas[link],),
                        youngs_modulus=params.youngs_modulus[link], density=params.density[link],
                        second_moments=(params.second_moments[link],))
    _, mbs, _ = build_arm(one, [0.0], n_elements)
    mbs.Assemble()
    values, _ = ComputeODE2Eigenvalues(mbs, constrainedCoordinates=[0, 1, 2, 3], ignoreAlgebraicEquations=True)
    frequencies = np.sqrt(np.sort(np.abs(values))[:n_modes]) / (2 * np.pi)
    axial = np.sqrt(params.youngs_modulus[link] / params.density[link]) / (4 * params.lengths[link])
    if frequencies[-1] >= axial:
        raise ValueError(f"{n_modes} bending modes reach the first axial mode ({axial:.4g} Hz)")
    return frequencies


def _cubic_hermite(xi, le):
    """Cubic Hermite functions of an ANCF cable element on [0, 1] (node a position, slope, node b position,
    slope) and their first and second derivatives along the element (written out here, independently of
    flexarm)."""
    n = np.stack([1 - 3 * xi**2 + 2 * xi**3, le * (xi - 2 * xi**2 + xi**3), 3 * xi**2 - 2 * xi**3, le * (xi**3 - xi**2)], -1)
    dn = np.stack([(-6 * xi + 6 * xi**2) / le, 1 - 4 * xi + 3 * xi**2, (6 * xi - 6 * xi**2) / le, 3 * xi**2 - 2 * xi], -1)
    ddn = np.stack([(-6 + 12 * xi) / le**2, (-4 + 6 * xi) / le, (6 - 12 * xi) / le**2, (6 * xi - 2) / le], -1)
    return n, dn, ddn


def arm_energy(params: ArmParameters, n_elements: int, coordinates, velocities) -> np.ndarray:
    """Kinetic + strain energy of the Exudyn arm from all node coordinates (reference + displacement) and
    velocities, shape (samples, links, nodes, 4): 1/2 int rho A |r'|^2 + EA/2 (|r'| - 1)^2 + EI/2 kappa^2 with
    kappa = (r' x r'') / |r'|^3 over each cubic element, 7 Gauss points."""
    xi, weights = np.polynomial.legendre.leggauss(7)
    xi = 0.5 * (xi + 1)
    energy = np.zeros(coordinates.shape[0])
    for i in range(params.n_links):
        le = params.lengths[i] / n_elements
        n, dn, ddn = _cubic_hermite(xi, le)  # (points, 4): weights of (r_a, r'_a, r_b, r'_b)
        rho_a = params.density[i] * params.areas[i]
        ea = params.youngs_modulus[i] * params.areas[i]
        ei = params.youngs_modulus[i] * params.second_moments[i]
        for e in range(n_elements):
            a, b = coordinates[:, i, e], coordinates[:, i, e + 1]
            va, vb = velocities[:, i, e], velocities[:, i, e + 1]

            def field(shape, p, q):  # r(xi) (samples, points, 2) from the two nodes' (position, slope)
                return (shape[None, :, 0, None] * p[:, None, :2] + shape[None, :, 1, None] * p[:, None, 2:]
                        + shape[None, :, 2, None] * q[:, None, :2] + shape[None, :, 3, None] * q[:, None, 2:])

            velocity = field(n, va, vb)
            d1, d2 = field(dn, a, b), field(ddn, a, b)
            stretch = np.linalg.norm(d1, axis=-1)
            kappa = (d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]) / stretch**3
            density = 0.5 * rho_a * (velocity**2).sum(-1) + 0.5 * ea * (stretch - 1) ** 2 + 0.5 * ei * kappa**2
            energy += 0.5 * le * density @ weights
    return energy


def simulate(params: ArmParameters, q0, torque_of_t, t_end: float, h: float, n_elements: int,
             rho_inf: float = 0.9, held: bool = True, record_all_nodes: bool = False) -> dict:
    """Run the arm from rest at q0 under tau = torque_of_t(t_k) held over [t_k, t_k + h] (``held``; else the
    torque torque_of_t(t) of the instant the solver evaluates, a continuous input); returns times, relative
    joint angles q (steps + 1, n), the last link's tip position tip (steps + 1, 2), wall_s (solver only)."""
    sc, mbs, handles = build_arm(params, q0, n_elements)
    n = params.n_links
    sensors = {}
    for name, nodes in (("root", handles["roots"]), ("tip", handles["tips"])):
        sensors[name] = [mbs.AddSensor(SensorNode(nodeNumber=node, storeInternal=True, writeToFile=False,
                                                  outputVariableType=exu.OutputVariableType.Coordinates))
                         for node in nodes]
    reference = {name: [np.asarray(mbs.GetNodeParameter(node, "referenceCoordinates"), float) for node in nodes]
                 for name, nodes in (("root", handles["roots"]), ("tip", handles["tips"]))}
    link_nodes = [list(range(root, tip + 1)) for root, tip in zip(handles["roots"], handles["tips"])]
    every = {}
    if record_all_nodes:  # for the energy: each link's nodes, coordinates and their rates
        for kind in (exu.OutputVariableType.Coordinates, exu.OutputVariableType.Coordinates_t):
            every[kind] = [[mbs.AddSensor(SensorNode(nodeNumber=node, storeInternal=True, writeToFile=False,
                                                     outputVariableType=kind)) for node in nodes]
                           for nodes in link_nodes]

    def pre_step(mbs_, t):  # Exudyn passes the time at the END of the step about to be taken
        tau = np.asarray(torque_of_t(t - h), float)
        for i, loads in enumerate(handles["loads"]):
            mbs_.SetLoadParameter(loads[0], "loadVector", [0.0, 0.0, tau[i]])
            if len(loads) > 1:
                mbs_.SetLoadParameter(loads[1], "loadVector", [0.0, 0.0, -tau[i]])
        return True

    if held:
        mbs.SetPreStepUserFunction(pre_step)
    else:
        for i, loads in enumerate(handles["loads"]):
            for sign, load in zip((1.0, -1.0), loads):
                mbs.SetLoadParameter(load, "loadVectorUserFunction",
                                     lambda mbs_, t, vector, i=i, sign=sign: [0.0, 0.0, sign * torque_of_t(t)[i]])
    mbs.Assemble()
    settings = exu.SimulationSettings()
    steps = int(round(t_end / h))
    settings.timeIntegration.numberOfSteps = steps
    settings.timeIntegration.endTime = steps * h
    settings.timeIntegration.generalizedAlpha.spectralRadius = rho_inf
    settings.timeIntegration.generalizedAlpha.computeInitialAccelerations = True
    settings.timeIntegration.adaptiveStep = False
    # The residual of the stiff axial strain (EA ~ 1e8 N) has a round-off floor near 3e-7 of its norm.
    settings.timeIntegration.newton.relativeTolerance = 1e-6
    settings.timeIntegration.newton.absoluteTolerance = 1e-5  # N: at rest the initial residual is ~0
    settings.timeIntegration.verboseMode = 0
    settings.solution.file.write = False
    settings.solution.sensors.writePeriod = h
    settings.parallel.numberOfThreads = 1
    start = time.perf_counter()
    exu.SolveDynamic(mbs, settings, solverType=exu.DynamicSolverType.GeneralizedAlpha)
    wall = time.perf_counter() - start

    def node_coordinates(name, i):
        data = mbs.GetSensorStoredData(sensors[name][i])
        return data[:, 0], data[:, 1:] + reference[name][i]

    times, _ = node_coordinates("root", 0)
    slope_angle = {}
    for name in ("root", "tip"):
        slope_angle[name] = np.array([np.unwrap(np.arctan2(c[:, 3], c[:, 2]))
                                      for c in (node_coordinates(name, i)[1] for i in range(n))]).T
    previous = np.concatenate([np.zeros((len(times), 1)), slope_angle["tip"][:, :-1]], 1)
    q = slope_angle["root"] - previous
    tip = node_coordinates("tip", n - 1)[1][:, :2]
    result = dict(times=times, q=q, tip=tip, wall_s=wall, steps=steps)
    if record_all_nodes:
        coordinates = np.array([[mbs.GetSensorStoredData(sensor)[:, 1:]
                                 + np.asarray(mbs.GetNodeParameter(node, "referenceCoordinates"), float)
                                 for sensor, node in zip(sensors_, nodes)]
                                for sensors_, nodes in zip(every[exu.OutputVariableType.Coordinates], link_nodes)])
        rates = np.array([[mbs.GetSensorStoredData(sensor)[:, 1:] for sensor in sensors_]
                          for sensors_ in every[exu.OutputVariableType.Coordinates_t]])
        result["energy"] = arm_energy(params, n_elements, coordinates.transpose(2, 0, 1, 3), rates.transpose(2, 0, 1, 3))
    return result
