"""``flexarm modes``, ``flexarm trajectory`` (stage 1) and ``flexarm interface``: the model and its interfaces."""

from __future__ import annotations

import json
import time

from flexarm_fmu import interface

from . import options


def register(commands) -> None:
    modes = commands.add_parser("modes", help="natural frequencies of the arm and of each link")
    modes.add_argument("--elements", type=options.positive_int, default=2,
                       help="Hermite elements per link (default 2)")
    modes.add_argument("--joints", type=float, nargs="+", default=None,
                       help="joint angles in rad (default 0.3 0.6 0.9 ...)")
    modes.add_argument("--payload", type=options.non_negative_float, default=0.0, help="tip payload (kg)")
    modes.add_argument("--json", action="store_true")
    modes.set_defaults(func=cmd_modes)

    traj = commands.add_parser("trajectory", help="stage 1: stable-inversion trajectory file (Figs. 3-6)")
    options.add_arm_options(traj)
    traj.add_argument("--out", help="write the trajectory file (.npz)")
    traj.add_argument("--plot", metavar="DIR", help="write Figs. 3-6 as PNG into DIR")
    traj.add_argument("--json", action="store_true")
    traj.set_defaults(func=cmd_trajectory)

    iface = commands.add_parser("interface", help="the FMUs' variables (inputs, outputs, parameters) for n links")
    iface.add_argument("--links", type=options.positive_int, default=3, help="number of links (default 3)")
    iface.add_argument("--json", action="store_true", help="every variable with type, causality, unit")
    iface.set_defaults(func=cmd_interface)


def default_joints(n_links: int) -> list[float]:
    return [3 * (i + 1) / 10 for i in range(n_links)]  # 0.3, 0.6, 0.9, ... rad


def cmd_modes(args) -> int:
    from flexarm.beam import clamped_free_frequencies
    from flexarm.model import build_model, locked_joint_frequencies
    from flexarm.params import ArmParameters

    model = build_model(ArmParameters(n_elements=args.elements, payload_mass=args.payload))
    joints = default_joints(model.n_links) if args.joints is None else args.joints
    if len(joints) != model.n_links:
        raise ValueError(f"--joints needs {model.n_links} angles, got {len(joints)}")
    result = {
        "n_elements": model.params.n_elements,
        "joints_rad": list(joints),
        "payload_kg": model.params.payload_mass,
        "arm_hz": locked_joint_frequencies(model, joints).tolist(),
        "links_hz": [clamped_free_frequencies(link).tolist() for link in model.links],
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"Arm with joints locked at {joints} rad, n_e = {result['n_elements']}, "
          f"payload {result['payload_kg']} kg: natural frequencies (Hz)")
    print("  " + " ".join(f"{f:.4g}" for f in result["arm_hz"]))
    for i, freqs in enumerate(result["links_hz"], 1):
        print(f"Link {i} alone, clamped-free (Hz): " + " ".join(f"{f:.4g}" for f in freqs))
    return 0


def cmd_trajectory(args) -> int:
    from flexarm.inversion import build_trajectory, stage1_figures
    from flexarm.paths import summary
    from flexarm.trajectory import save_trajectory

    params, path, settings = options.arm_and_path(args)
    if args.out:
        options.writable_file(args.out, (".npz",))
    if args.plot:
        options.writable_dir(args.plot)
    start = time.perf_counter()
    trajectory = build_trajectory(params, path, settings=settings)
    wall = time.perf_counter() - start
    figures = stage1_figures(trajectory, path)
    record = trajectory.metadata["inversion"]
    # the circle as the file records it; another path in words, with its record but for the samples of a
    # t,x,y file (they are in the file's metadata)
    recorded = ({"circle": trajectory.metadata["circle"]} if "circle" in trajectory.metadata else
                {"path": {**{k: v for k, v in trajectory.metadata["path"].items() if k != "samples"},
                          "summary": summary(path)}})
    result = {
        "duration_s": path.duration,
        "n_elements": params.n_elements,
        "arm": params.to_dict(),
        **recorded,
        "inversion": {key: record[key] for key in ("model", "fixed_interface_modes", "coordinates_per_link",
                                                  "gamma_slope_weight", "output", "decay_rate_1_s")},
        "window_s": list(figures.window_s),
        "max_qdd": figures.max_joint_acceleration,
        "max_tip_deflection_m": figures.tip_deflection_max_m.tolist(),
        "ilc_iterations": figures.ilc_trials,
        "residual": figures.residual,
        "tip_error_max_m": figures.tip_error_m,
        "replay_tip_error_max_m": figures.replay_error_m,
        "rigid_tip_error_max_m": figures.rigid_error_m,
        "wall_s": wall,
    }
    if args.out:
        save_trajectory(trajectory, args.out)
        result["file"] = str(args.out)
    if args.plot:
        from flexarm.plots import plot_trajectory

        result["plots"] = [str(p) for p in plot_trajectory(trajectory, args.plot, figures.replay_tip)]
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"stage 1: {params.n_links}-link arm, {summary(path)} in T = {path.duration:g} s, window "
          f"[{trajectory.t_start:g}, {trajectory.t_end:g}] s, n_e = {params.n_elements} ({wall:.1f} s)")
    modes = record["fixed_interface_modes"]
    model_text = "nodal model" if modes is None else f"Craig-Bampton model, {modes} fixed-interface modes per link"
    print(f"  inverted: {record['output']} output on the {model_text}, Gamma slope weight "
          f"{record['gamma_slope_weight']:g}, internal dynamics decay >= {record['decay_rate_1_s']:.3g} 1/s")
    print(f"  max |q_rd''| = {result['max_qdd']:.3g} rad/s^2 (the paper assumes c = 7)")
    print("  max elastic tip deflection per link: "
          + ", ".join(f"{w * 1e3:.1f} mm" for w in result["max_tip_deflection_m"]))
    print(f"  iterative learning: {result['ilc_iterations']} trials, Eq. 5 elastic residual {result['residual']:.2e}; "
          f"exact FEM tip {result['tip_error_max_m']:.2e} m off the path")
    print(f"  open-loop replay (tau_ff only): max exact tip error {result['replay_tip_error_max_m'] * 1e3:.3g} mm")
    print(f"  rigid inverse baseline:          max exact tip error {result['rigid_tip_error_max_m'] * 1e3:.3g} mm")
    for key in ("file", "plots"):
        if key in result:
            print(f"  {key}: {result[key]}")
    return 0


def cmd_interface(args) -> int:
    """The FMUs' interfaces for an arm of ``--links`` links, from the interface table."""
    if args.json:
        print(json.dumps({role: [{"name": v.name, "type": v.signal.type, "causality": v.signal.causality,
                                  "variability": v.signal.variability, "unit": v.signal.unit,
                                  "description": v.description}
                                 for v in interface.variables(role, args.links)] for role in interface.ROLES}))
    else:
        print(interface.markdown_table(args.links))
    return 0


def print_summary() -> None:
    """What the main job shows first: the model of Table 1 and its spectrum."""
    from flexarm.beam import clamped_free_frequencies
    from flexarm.model import build_model, locked_joint_frequencies
    from flexarm.params import PAPER_ARM

    model = build_model(PAPER_ARM)
    p = model.params
    print(f"flexarm: {p.n_links}-link planar flexible manipulator (paper Table 1), floating-frame FEM")
    print(f"  geared joint motors, reflected inertia {p.motor_inertia} kg m^2 (see flexarm/params.py)")
    for i in range(p.n_links):
        print(f"  link {i + 1}: L = {p.lengths[i]} m, A = {p.areas[i]} m^2, I = {p.second_moments[i]:.4g} m^4, "
              f"mass = {model.links[i].mass:.4g} kg, first clamped-free mode "
              f"{clamped_free_frequencies(model.links[i])[0]:.4g} Hz")
    print(f"  {p.n_elements} Hermite elements per link -> {model.n_dof} DOF "
          f"({model.n_links} rigid + {model.n_elastic} elastic)")
    joints = default_joints(p.n_links)
    hz = locked_joint_frequencies(model, joints)
    print(f"  locked-joint arm modes at {tuple(joints)} rad: {hz[0]:.4g} ... {hz[-1]:.4g} Hz")
