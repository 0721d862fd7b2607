"""FlexArmPlant: the planar n-link flexible arm (FEM, paper Table 1 + geared motors) as an FMI 2.0 slave.

Thin adapter: the physics is ``flexarm.plant.ArmPlant`` (the component the in-process loop steps), the
variables are the table ``interface.PLANT``, the FMI glue is ``glue``. tau is held over each communication
step and the plant is advanced over whatever step the master asks. The model is built from the parameters
at initialisation. Its outputs carry ``measurement_time``, the instant they belong to (the plant's time),
which tells a controller fed by them how old they are.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import flexarm
from flexarm.integrator import IntegratorError, PlantState
from flexarm.model import PLANT_CUTOFF_HZ, build_model, plant_modes
from flexarm.params import ArmParameters
from flexarm.plant import ArmPlant, PlantOutputs

from . import glue

# FMU parameter -> ArmParameters field (youngs_modulus and density: one value for all links)
ARM_FIELDS = {"payload_mass": "payload_mass", "n_elements": "n_elements", "geometry": "geometry",
              "damping_ratio": "damping_ratio",
              "length": "lengths", "area": "areas", "youngs_modulus": "youngs_modulus", "density": "density",
              "motor_inertia": "motor_inertia"}


class PlantFmuOutputs(NamedTuple):
    """The plant's outputs and the instant they belong to (s), which masters pass to the controller."""

    q: np.ndarray
    dq: np.ndarray
    tip: np.ndarray
    y: np.ndarray
    w_tip: np.ndarray
    measurement_time: np.ndarray  # (1,)


class FlexArmPlant(glue.FlexarmSlave):
    ROLE = "plant"
    OUTPUTS = PlantFmuOutputs
    REJECTED_CONSEQUENCE = "doStep will fail until a valid value is set"
    INPUTS_CHANGE_OUTPUTS = False  # tau acts through the next doStep

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = (f"Planar {self.n_links}-link flexible arm (Euler-Bernoulli FEM, paper Table 1, geared "
                            "joint motors); inputs joint torques, outputs joint states and the exact FEM tip")
        self._base_arm = dict(self.build["arm"])
        self._tau = self.input_view("tau")
        self._init_error = None
        self._model = None
        self._model_key = None  # (arm, modal_cutoff) the model was built for
        self._plant = None
        self._t0 = float(self.build["start_time"])
        self._out = self._rest_outputs()
        self._outputs_but_time = self._fx.outputs[:-1]  # what ArmPlant.write_outputs fills

    @staticmethod
    def initial_parameters(build) -> dict:
        arm = build["arm"]
        values = {"q0": [float(v) for v in build["q0"]], "modal_cutoff": PLANT_CUTOFF_HZ}
        for name, field in ARM_FIELDS.items():
            value = arm[field]
            if name in ("youngs_modulus", "density"):
                if len(set(value)) != 1:
                    raise ValueError(f"{field} = {value!r}: the plant FMU has one {name} for all links")
                value = value[0]
            values[name] = [float(v) for v in value] if isinstance(value, list) else value
        return values

    def initial_inputs(self, build):
        return np.zeros(self.n_links)

    # ------------------------------------------------------------------------------------ glue hooks
    def _output_array(self):
        return self._out

    def _published_outputs(self):
        return self._out

    def _parameters_changed(self):
        if self._plant is None:  # the model is (re)built from the parameters at initialisation
            self._out = self._rest_outputs()

    # ------------------------------------------------------------------------------------ model
    def _arm(self) -> ArmParameters:
        data = dict(self._base_arm, second_moments=None)
        data.update({field: self.parameters[name] for name, field in ARM_FIELDS.items()})
        return ArmParameters.from_dict(data)

    def _rest_outputs(self):
        """Outputs before initialisation: the arm at rest and undeformed at q0."""
        q = np.array(self.parameters["q0"], float)
        angles = np.cumsum(q)
        lengths = np.array(self.parameters["length"])
        tip = np.array([np.sum(lengths * np.cos(angles)), np.sum(lengths * np.sin(angles))])
        return self._packed(PlantOutputs(q, np.zeros(self.n_links), tip, q, np.zeros(self.n_links)), self._t0)

    def _packed(self, outputs: PlantOutputs, time: float) -> np.ndarray:
        return self.pack(PlantFmuOutputs(*outputs, np.array([time])))

    def _plant_outputs(self) -> np.ndarray:
        """The output array of the plant's current state (``ArmPlant.write_outputs`` and its time), written into the
        fast-exchange block's outputs (served from there without a copy; reads copy them)."""
        self._plant.write_outputs(self._outputs_but_time)
        self._fx.outputs[-1] = self._plant.state.time
        return self._fx.outputs

    def _build(self):
        arm = self._arm()
        key = (arm, self.parameters["modal_cutoff"])
        if self._model is None or self._model_key != key:  # a state restore reuses the model: no eigensolve
            self._model = build_model(arm, modes=plant_modes(arm, cutoff_hz=key[1]))  # reduced where faster
            self._model_key = key
        return arm

    # ------------------------------------------------------------------------------------ FMI hooks
    def _setup(self, start_time, stop_time, tolerance):
        self._t0 = start_time
        self._out = self._rest_outputs()
        return True

    def _enter_initialisation(self):
        self.rep.info(f"flexarm {flexarm.__version__} from {flexarm.__name__}")
        return True

    def _exit_initialisation(self):
        if self._rejected:
            self._init_error = "invalid parameter(s): " + "; ".join(self._rejected.values())
            return self.rep.error(self._init_error)
        try:
            arm = self._build()
            self._plant = ArmPlant(self._model, np.array(self.parameters["q0"], float), time=self._t0)
            self._out = self._plant_outputs()
            self._init_error = None
            self.rep.info(f"initialised: n_dof = {self._model.n_dof} ({self._model.modes or 'nodal'} coordinates "
                          f"per link), arm hash {arm.parameter_hash()[:16]}, "
                          f"payload {arm.payload_mass} kg, t0 = {self._t0} s")
        except Exception as exc:  # ValueError from ArmParameters / build_model, IntegratorError, ...
            self._init_error = f"initialisation failed: {type(exc).__name__}: {exc}"
            self._model = self._plant = None
            return self.rep.error(self._init_error)
        return True

    def _fmu_time(self):
        return self._t0 if self._plant is None else self._plant.state.time

    def _step(self, current_time, step_size):
        if self._rejected:
            return self.rep.error("doStep refused: invalid parameter(s): " + "; ".join(self._rejected.values()))
        if self._plant is None:
            return self.rep.error(f"doStep refused: {self._init_error or 'the plant is not initialised'}")
        tau = self._tau  # advance copies it
        try:
            self._plant.step(tau, step_size)
        except ValueError as exc:  # advance refuses a non-finite tau (the step was checked before)
            return self.rep.error(f"doStep at t = {current_time:.6g} s refused: input {exc}")
        except IntegratorError as exc:
            return self.rep.discard(f"doStep from t = {current_time:.6g} s over {step_size:.6g} s discarded "
                                    f"with tau = {tau.tolist()} N.m: {exc}")
        except Exception as exc:
            return self.rep.error(f"doStep from t = {current_time:.6g} s failed with tau = {tau.tolist()} N.m: "
                                  f"{type(exc).__name__}: {exc}")
        self._out = self._plant_outputs()
        return True

    # ------------------------------------------------------------------------------------ FMU state
    def _save(self):
        return {"state": None if self._plant is None else self._plant.state.to_vector(),
                "t0": np.array([self._t0]), "init_error": self._init_error}

    def _restore(self, values):
        vector, t0, init_error = values["state"], values["t0"], values["init_error"]
        if not (isinstance(t0, np.ndarray) and t0.shape == (1,) and np.isfinite(t0).all()):
            raise ValueError(f"t0 = {t0!r} is not one finite number")
        if not (init_error is None or isinstance(init_error, str)):
            raise ValueError(f"init_error = {init_error!r} is not text")
        self._t0, self._init_error = float(t0[0]), init_error
        if vector is None:
            self._plant = None
            self._out = self._rest_outputs()
            return
        if not (isinstance(vector, np.ndarray) and vector.dtype.kind == "f" and np.isfinite(vector).all()):
            raise ValueError("the plant state is not an array of finite numbers")
        self._build()
        plant = ArmPlant(self._model, np.array(self.parameters["q0"], float), time=self._t0)
        plant.restore(PlantState.from_vector(vector, self._model.n_dof, self._model.n_links))
        self._plant = plant
        self._out = self._plant_outputs()
