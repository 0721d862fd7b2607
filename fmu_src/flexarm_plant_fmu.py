"""FlexArmPlant: the planar 3-link flexible arm (FEM, paper Table 1 + geared motors) as an FMI 2.0 slave.

Thin adapter: the physics is flexarm.model / flexarm.integrator (vendored under an FMU-unique package name
at build time; the imports below are rewritten by build_fmu.py). tau is held over each communication step
and the plant is advanced with flexarm.integrator.advance over whatever step the master asks.
"""
BUILD_CONFIG = {}  # filled in by build_fmu.py

import fmi_glue as glue  # noqa: E402  (rewritten at build time)

_RES = glue.prepare_resources(__file__, BUILD_CONFIG)

import numpy as np  # noqa: E402
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String  # noqa: E402,F401

import flexarm  # noqa: E402  (rewritten at build time)
from flexarm.integrator import IntegratorError, IntegratorSettings, PlantState, advance, initial_state  # noqa: E402
from flexarm.model import build_model, modified_joint_angles, tip_deflections, tip_position  # noqa: E402
from flexarm.params import ArmParameters  # noqa: E402

_P, _O, _I = Fmi2Causality.parameter, Fmi2Causality.output, Fmi2Causality.input
_FIXED = Fmi2Variability.fixed
_N = 3


class FlexArmPlant(glue.FlexarmSlave, Fmi2Slave):
    description = ("Planar 3-link flexible arm (Euler-Bernoulli FEM, paper Table 1, geared joint motors); "
                   "inputs joint torques, outputs joint states and the exact FEM tip")
    default_experiment = glue.default_experiment(BUILD_CONFIG)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.rep = glue.Reporter(self, "FlexArmPlant")
        arm = BUILD_CONFIG.get("arm") or ArmParameters().to_dict()
        self.payload_mass = float(arm["payload_mass"])
        self.n_elements = int(arm["n_elements"])
        self.damping_ratio = float(arm["damping_ratio"])
        self.length = [float(v) for v in arm["lengths"]]
        self.area = [float(v) for v in arm["areas"]]
        self.youngs_modulus = float(arm["youngs_modulus"][0])
        self.density = float(arm["density"][0])
        self.motor_inertia = [float(v) for v in arm["motor_inertia"]]
        self.q0 = [float(v) for v in BUILD_CONFIG.get("q0", [0.0] * _N)]
        self._base_arm = dict(arm)
        self.tau = np.zeros(_N)
        self.flexarm_version = flexarm.__version__
        self._rejected = {}  # variable name -> message, for parameters refused by a setter
        self._init_error = None
        self._model = None
        self._state = None
        self._t0 = float(BUILD_CONFIG.get("start_time", 0.0))
        self._settings = IntegratorSettings()
        self._rest_outputs()

        reg = glue.register
        for i in range(_N):
            reg(self, Real, f"tau[{i + 1}]", _I, unit="N.m", description=f"joint torque {i + 1} (held over the step)",
                start=0.0, getter=lambda i=i: self.tau[i], setter=lambda v, i=i: self._set_tau(i, v))
        for i in range(_N):
            reg(self, Real, f"q[{i + 1}]", _O, unit="rad", description=f"joint angle {i + 1} (relative)",
                getter=lambda i=i: self._out[i])
        for i in range(_N):
            reg(self, Real, f"dq[{i + 1}]", _O, unit="rad/s", description=f"joint rate {i + 1}",
                getter=lambda i=i: self._out[_N + i])
        reg(self, Real, "tip_x", _O, unit="m", description="exact FEM end-effector x", getter=lambda: self._out[2 * _N])
        reg(self, Real, "tip_y", _O, unit="m", description="exact FEM end-effector y",
            getter=lambda: self._out[2 * _N + 1])
        for i in range(_N):
            reg(self, Real, f"y[{i + 1}]", _O, unit="rad", description=f"modified joint angle {i + 1} (Eq. 1)",
                getter=lambda i=i: self._out[2 * _N + 2 + i])
        for i in range(_N):
            reg(self, Real, f"w_tip[{i + 1}]", _O, unit="m", description=f"elastic tip deflection of link {i + 1}",
                getter=lambda i=i: self._out[3 * _N + 2 + i])
        reg(self, String, "flexarm_version", _O, description="version of the vendored flexarm package",
            getter=lambda: self.flexarm_version)
        reg(self, Real, "payload_mass", _P, unit="kg", description="tip point mass", variability=_FIXED,
            getter=lambda: self.payload_mass, setter=lambda v: self.set_scalar("payload_mass", v, ">=0", "kg"))
        reg(self, Integer, "n_elements", _P, description="Hermite beam elements per link (>= 1)", variability=_FIXED,
            getter=lambda: self.n_elements, setter=self._set_n_elements)
        reg(self, Real, "damping_ratio", _P, unit="1", description="structural damping ratio of the first "
            "clamped-free mode of each link, in [0, 1)", variability=_FIXED,
            getter=lambda: self.damping_ratio, setter=lambda v: self.set_scalar("damping_ratio", v, "[0,1)", "1"))
        for i in range(_N):
            reg(self, Real, f"q0[{i + 1}]", _P, unit="rad", description=f"initial joint angle {i + 1} (at rest)",
                variability=_FIXED, getter=lambda i=i: self.q0[i],
                setter=lambda v, i=i: self.set_item("q0", i, v, "finite", "rad"))
        for i in range(_N):
            reg(self, Real, f"length[{i + 1}]", _P, unit="m", description=f"length of link {i + 1} (Table 1)",
                variability=_FIXED, getter=lambda i=i: self.length[i],
                setter=lambda v, i=i: self.set_item("length", i, v, ">0", "m"))
        for i in range(_N):
            reg(self, Real, f"area[{i + 1}]", _P, unit="m2", description=f"cross-section area of link {i + 1} "
                "(Table 1; solid circular section)", variability=_FIXED, getter=lambda i=i: self.area[i],
                setter=lambda v, i=i: self.set_item("area", i, v, ">0", "m2"))
        reg(self, Real, "youngs_modulus", _P, unit="Pa", description="Young's modulus of all links (Table 1)",
            variability=_FIXED, getter=lambda: self.youngs_modulus,
            setter=lambda v: self.set_scalar("youngs_modulus", v, ">0", "Pa"))
        reg(self, Real, "density", _P, unit="kg/m3", description="mass density of all links (Table 1)",
            variability=_FIXED, getter=lambda: self.density,
            setter=lambda v: self.set_scalar("density", v, ">0", "kg/m3"))
        for i in range(_N):
            reg(self, Real, f"motor_inertia[{i + 1}]", _P, unit="kg.m2", description=f"reflected geared-motor "
                f"inertia of joint {i + 1}", variability=_FIXED, getter=lambda i=i: self.motor_inertia[i],
                setter=lambda v, i=i: self.set_item("motor_inertia", i, v, ">=0", "kg.m2"))
        self.bind_slots(outputs={name: slot for slot, name in enumerate(self.OUTPUTS)},
                        inputs={f"tau[{i + 1}]": i for i in range(_N)})

    OUTPUTS = tuple(f"{v}[{i + 1}]" for v in ("q", "dq") for i in range(_N)) + ("tip_x", "tip_y") + tuple(
        f"{v}[{i + 1}]" for v in ("y", "w_tip") for i in range(_N))  # the layout of self._out

    def _output_array(self):
        return self._out

    def _input_array(self):
        return self.tau  # checked at doStep

    def _inputs_changed(self):
        pass

    # ------------------------------------------------------------------------------------ setters
    REJECTED_CONSEQUENCE = "doStep will fail until a valid value is set"

    def _parameters_changed(self):
        pass  # the model is (re)built from the parameters at initialisation

    def _set_n_elements(self, v):
        if isinstance(v, bool) or int(v) != v or v < 1:
            msg = f"n_elements = {v!r} rejected: must be an integer >= 1 (keeping {self.n_elements})"
            self._rejected["n_elements"] = msg
            return self.rep.error(msg)
        self._rejected.pop("n_elements", None)
        self.n_elements = int(v)

    def _set_tau(self, i, v):
        self.tau[i] = v  # checked at doStep (a setter cannot refuse the step)

    # ------------------------------------------------------------------------------------ model
    def _arm(self) -> ArmParameters:
        data = dict(self._base_arm)
        data.update(lengths=list(self.length), areas=list(self.area), youngs_modulus=self.youngs_modulus,
                    density=self.density, motor_inertia=list(self.motor_inertia), n_elements=self.n_elements,
                    damping_ratio=self.damping_ratio, payload_mass=self.payload_mass, second_moments=None)
        return ArmParameters.from_dict(data)

    # Every output in one array, filled once per step: [q, dq, tip_x, tip_y, y, w_tip]
    def _rest_outputs(self):
        """Outputs before initialisation: the arm at rest and undeformed at q0."""
        q = np.array(self.q0, float)
        angles = np.cumsum(q)
        lengths = np.array(self.length)
        self._out = np.concatenate([q, np.zeros(_N), [np.sum(lengths * np.cos(angles)),
                                                      np.sum(lengths * np.sin(angles))], q, np.zeros(_N)])

    def _update_outputs(self):
        q = self._state.q
        out = np.empty(4 * _N + 2)
        out[:_N] = q[:_N]
        out[_N:2 * _N] = self._state.qd[:_N]
        out[2 * _N:2 * _N + 2] = tip_position(self._model, q)
        out[2 * _N + 2:3 * _N + 2] = modified_joint_angles(self._model, q)
        out[3 * _N + 2:] = tip_deflections(self._model, q)
        self._out = out

    def _build(self):
        arm = self._arm()
        if self._model is None or self._model.params != arm:
            self._model = build_model(arm)
        return arm

    # ------------------------------------------------------------------------------------ FMI calls
    def setup_experiment(self, start_time, stop_time, tolerance):
        self._t0 = float(start_time)

    def enter_initialization_mode(self):
        self.rep.info(f"flexarm {flexarm.__version__} from {flexarm.__name__}")

    def exit_initialization_mode(self):
        if self._rejected:
            self._init_error = "invalid parameter(s): " + "; ".join(self._rejected.values())
            return self.rep.error(self._init_error)
        try:
            arm = self._build()
            self._state = initial_state(self._model, np.array(self.q0, float), time=self._t0)
            self._update_outputs()
            self._init_error = None
            self.rep.info(f"initialised: n_dof = {self._model.n_dof}, arm hash {arm.parameter_hash()[:16]}, "
                          f"payload {arm.payload_mass} kg, t0 = {self._t0} s")
        except Exception as exc:  # ValueError from ArmParameters / build_model, IntegratorError, ...
            self._init_error = f"initialisation failed: {type(exc).__name__}: {exc}"
            self._model = self._state = None
            return self.rep.error(self._init_error)
        return True

    def do_step(self, current_time, step_size):
        if self._rejected:
            return self.rep.error("doStep refused: invalid parameter(s): " + "; ".join(self._rejected.values()))
        if self._state is None:
            return self.rep.error(f"doStep refused: {self._init_error or 'the plant is not initialised'}")
        bad = glue.check_step(current_time, step_size)
        if bad:
            return self.rep.error(f"doStep refused: {bad}")
        tau = self.tau.copy()
        try:
            new = advance(self._model, self._state, tau, float(step_size), self._settings)
        except ValueError as exc:  # advance refuses a non-finite tau (the step was checked above)
            return self.rep.error(f"doStep at t = {current_time:.6g} s refused: input {exc}")
        except IntegratorError as exc:
            return self.rep.discard(f"doStep from t = {current_time:.6g} s over {step_size:.6g} s discarded "
                                    f"with tau = {tau.tolist()} N.m: {exc}")
        except Exception as exc:
            return self.rep.error(f"doStep from t = {current_time:.6g} s failed with tau = {tau.tolist()} N.m: "
                                  f"{type(exc).__name__}: {exc}")
        new.time = float(current_time) + float(step_size)
        self._state = new
        self._update_outputs()
        return True

    # ------------------------------------------------------------------------------------ FMU state
    _PARAMS = ("payload_mass", "n_elements", "damping_ratio", "youngs_modulus", "density")
    _LISTS = ("length", "area", "motor_inertia", "q0")

    def _get_fmu_state(self):
        return {"vector": None if self._state is None else self._state.to_vector(),
                "tau": self.tau.copy(), "t0": self._t0, "rejected": dict(self._rejected),
                "init_error": self._init_error,
                "params": {k: getattr(self, k) for k in self._PARAMS},
                "lists": {k: list(getattr(self, k)) for k in self._LISTS}}

    def _set_fmu_state(self, state):
        for k, v in state["params"].items():
            setattr(self, k, v)
        for k, v in state["lists"].items():
            setattr(self, k, list(v))
        self.tau = np.array(state["tau"], float)
        self._t0 = state["t0"]
        self._rejected = dict(state["rejected"])
        self._init_error = state["init_error"]
        if state["vector"] is None:
            self._state = None
            self._rest_outputs()
            return
        try:
            self._build()
            self._state = PlantState.from_vector(np.array(state["vector"], float), self._model.n_dof,
                                                 self._model.n_links)
            self._update_outputs()
        except Exception as exc:
            self._state = None
            self._init_error = f"setFMUstate failed: {type(exc).__name__}: {exc}"
            self.rep.error(self._init_error)
