"""``flexarm build`` (the FMUs, their FMI 3.0 versions, the SSP and the loop FMU) and ``flexarm ssp``."""

from __future__ import annotations

from pathlib import Path

from . import options

GEOMETRIES = ("linear", "quadratic")
DEFAULT_PLANT_GEOMETRY = "quadratic"  # harness.fmu_build.PLANT_GEOMETRY (tests/test_cli.py checks they agree)


def register(commands) -> None:
    build = commands.add_parser("build", help="build the plant and controller FMUs (FMI 2.0 and 3.0), FlexArmLoop.fmu "
                                              "and FlexArmLoop.ssp")
    build.add_argument("--out", default=options.DEFAULT_FMUS, help="output directory (default dist/)")
    options.add_arm_options(build, elements_default=None, several_paths=True)
    build.add_argument("--plant-geometry", choices=GEOMETRIES, default=DEFAULT_PLANT_GEOMETRY,
                       help="the plant's link kinematics: quadratic (foreshortening, the default) or linear (the "
                            "paper's floating-frame model)")
    build.add_argument("--inversion-geometry", choices=GEOMETRIES, default=None,
                       help="the model stage 1 inverts (default: the plant's geometry; linear with a quadratic plant "
                            "is the paper's linear inversion on the more exact plant)")
    build.add_argument("--payload", type=options.non_negative_float, default=None,
                       help="the plant's default payload_mass in kg, unknown to the controller (default: the arm's "
                            "payload_mass, known to both)")
    build.add_argument("--trajectory", metavar="FILE", help="bake this trajectory file (flexarm trajectory --out) "
                                                            "into the controller as trajectory 0 instead of computing "
                                                            "stage 1 for the circle")
    build.add_argument("--payloads", default=None, metavar="KG,KG,...|START:STOP:COUNT",
                       help="the payload family the controller schedules its feedforward on (default 0,2.5,5)")
    build.add_argument("--cache", metavar="DIR", default=None,
                       help="build cache: trajectories and compiled kernels (default OUT/cache)")
    build.add_argument("--portable", action="store_true",
                       help="FMUs that carry their own Python and run it out of the host's process: for machines "
                            "without the building Python (larger, ~4x the per-step cost)")
    build.set_defaults(func=cmd_build)

    ssp = commands.add_parser("ssp", help="write the SSP of the closed loop from built FMUs")
    options.add_fmus_option(ssp)
    ssp.add_argument("--out", default=None, help="the SSP file (default FMUS/FlexArmLoop.ssp)")
    ssp.set_defaults(func=cmd_ssp)


def build_arguments(args) -> dict:
    """The keyword arguments of ``harness.fmu_build.build_all`` the options describe, checked before anything is
    built."""
    from flexarm.trajectory import load_trajectory

    if any(item.partition("=")[0].strip() == "geometry" for item in args.arm_set):
        raise ValueError("--arm geometry=...: the geometry is chosen per model, with --plant-geometry and "
                         "--inversion-geometry")
    cache = Path(args.cache) if args.cache else Path(args.out) / "cache"
    if args.trajectory:
        given = [flag for flag, value in (("--payloads", args.payloads), ("--duration", args.duration),
                                          ("--inversion-geometry", args.inversion_geometry)) if value is not None]
        if given:
            raise ValueError(f"{', '.join(given)} choose(s) stage 1; --trajectory FILE gives it already")
        nominal = load_trajectory(args.trajectory).arm
        arm, paths, settings = options.arm_and_paths(args, base=nominal)
        if arm != nominal.replace(n_elements=arm.n_elements):
            raise ValueError("--arm changes the arm the trajectory file was computed for; compute a new one")
        plant_arm = arm.replace(geometry=args.plant_geometry,
                                payload_mass=arm.payload_mass if args.payload is None else args.payload)
        return dict(trajectory=args.trajectory, more_paths=paths[1:], plant_arm=plant_arm, cache_dir=cache,
                    settings=settings, portable=args.portable)
    arm, paths, settings = options.arm_and_paths(args)
    nominal = arm.replace(geometry=args.inversion_geometry or args.plant_geometry)
    plant_arm = arm.replace(geometry=args.plant_geometry,
                            payload_mass=arm.payload_mass if args.payload is None else args.payload)
    return dict(nominal=nominal, circle=paths[0], more_paths=paths[1:], plant_arm=plant_arm, cache_dir=cache,
                settings=settings, payloads=payload_list(args.payloads), portable=args.portable)


def cmd_build(args) -> int:
    from harness.fmu_build import build_all

    arguments = build_arguments(args)
    options.writable_dir(args.out)
    built = build_all(args.out, **arguments)
    for fmus in (built["fmi2"], built["fmi3"]):
        for role in ("plant", "controller"):
            print(f"{fmus[role]['path']}  guid {fmus[role]['guid']}  ({fmus[role]['seconds']:.1f} s)")
    print(f"{built['ssp']}  (both FMUs, their connections and parameter values)")
    print(f"{built['loop']}  (plant and controller in one FMU, Gauss-Seidel inside)")
    plant, controller = (str(built["fmi2"][role]["path"]) for role in ("plant", "controller"))
    from harness.fmu_build.info import build_config

    for k, entry in enumerate(build_config(controller)["trajectories"]):
        print(f"trajectory_index = {k}: {entry['path']}, T = {entry['duration_s']:g} s, window "
              f"[{entry['window_s'][0]:g}, {entry['window_s'][1]:g}] s")
    print(f"{options.what_ran(plant, controller)}; plant payload {arguments['plant_arm'].payload_mass:g} kg; "
          f"total {built['seconds']:.1f} s")
    return 0


def payload_list(text: str | None) -> tuple[float, ...]:
    """--payloads: "0,1,2,3,4,5" or a range "START:STOP:COUNT" (COUNT evenly spaced values, both ends
    included); None: the default family."""
    import numpy as np

    from harness.fmu_build.trajectories import DEFAULT_PAYLOADS

    if text is None:
        return DEFAULT_PAYLOADS
    try:
        if ":" in text:
            start, stop, count = text.split(":")
            if int(count) < 1:
                raise ValueError
            values = tuple(float(v) for v in np.linspace(float(start), float(stop), int(count)))
        else:
            values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--payloads {text}: expected kg values like 0,2.5,5 or a range START:STOP:COUNT") from None
    if not all(np.isfinite(values)) or min(values) < 0:
        raise ValueError(f"--payloads {text}: payloads must be finite and >= 0 kg")
    return values


def cmd_ssp(args) -> int:
    from harness.ssp import write_ssp

    plant, controller = options.fmus(args)
    out = Path(args.out) if args.out else Path(plant).parent / "FlexArmLoop.ssp"
    options.writable_dir(out.parent)
    print(f"wrote {write_ssp(plant, controller, out)}")
    return 0
