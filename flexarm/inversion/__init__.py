"""Stage 1: stable inversion of the internal dynamics (paper Eq. 6) and the feedforward torque (Eq. 7).

Given the modified joint trajectory y(t) (from ``flexarm.ik``), substituting q_r = y - Gamma q_f (Eq. 1)
into the elastic rows of Eq. 5 leaves the internal dynamics of Eq. 6,

    r(q_f) := M_rf^T (y'' - Gamma q_f'') + M_ff q_f'' + V_f + g_f + D_ff q_f' + K_ff q_f = 0,

with every matrix evaluated at q = (y - Gamma q_f, q_f). Linearised at rest this is
A0 q_f'' + D q_f' + K q_f = forcing with A0 = M_ff - M_rf^T Gamma non-symmetric and indefinite: the internal
dynamics is hyperbolic but unstable (paper's arm, n_e = 2, slope weight 0.95: 9 unstable and 15 stable
eigenvalues, slowest decay rates 17 and 20 1/s). Integrating Eq. 6 forward diverges; the bounded solution is
non-causal (pre-actuation before t = 0, post-actuation after T).

Modules, one job each:

* ``settings``: the settings, tuning constants and errors;
* ``learning``: the learning operator (Eq. 6 linearised along a trial, solved with the dichotomy conditions)
  and the iterative learning of the bounded q_f;
* ``outputs``: the inversion model and output (Eq. 1's modified joint angles, or the exact tip), the
  candidates and their screening for hyperbolicity and impasse points;
* ``exact_tip``: stage 1 on one model and output, with the exact-tip outer loop, and Eq. 7;
* ``solve``: end to end (``build_trajectory``), the refusals and the shortest valid duration;
* ``replay``: tau_ff replayed open loop on a model;
* ``figures``: the acceptance figures of a trajectory (``stage1_figures``).
"""

from .exact_tip import StableInversion, equations_of_motion_residual, stable_inversion
from .figures import Stage1Figures, stage1_figures
from .learning import InternalDynamicsSolution, internal_dynamics_poles, solve_internal_dynamics
from .outputs import (InversionModel, OutputScreen, inversion_model, output_candidates, quasi_static_deflection,
                      screen_output)
from .replay import open_loop_replay, trajectory_inversion_model
from .settings import (WINDOW_END_TOLERANCE, ILCSettings, ImpasseError, InversionError, InversionSettings,
                       MotionTooFastError)
from .solve import build_trajectory, shortest_valid_duration, solve_payload_family

__all__ = ["InversionSettings", "ILCSettings", "InversionError", "MotionTooFastError", "ImpasseError",
           "WINDOW_END_TOLERANCE", "InversionModel", "inversion_model", "OutputScreen", "output_candidates",
           "screen_output", "quasi_static_deflection", "InternalDynamicsSolution", "internal_dynamics_poles",
           "solve_internal_dynamics", "StableInversion", "stable_inversion", "equations_of_motion_residual",
           "build_trajectory", "shortest_valid_duration", "solve_payload_family", "trajectory_inversion_model",
           "open_loop_replay", "Stage1Figures", "stage1_figures"]
