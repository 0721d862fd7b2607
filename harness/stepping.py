"""The master's fixed-step loop, compiled: the FMI calls of every communication step made from machine code
through the function pointers fmpy loaded, the outputs passed on and the rows recorded without Python in
between.

``harness.master.simulate_system`` lays the step out once as a plan of calls (``Call``) over one float64
array of values: each read fills its stretch of it, each write first gathers its inputs from it (by
index), each recorded column is copied from it. ``StepLoop.run`` then runs communication points k_first ..
k_last in one compiled call and returns where it stopped, so the master keeps its wall-clock and progress
checks between chunks and names a failing call by its index in the plan.

The calls are made with the interpreter lock held (a compiled function holds it), as a Python host's
ctypes calls with ``PyDLL`` would: a Python FMU in this process then finds the lock already taken
(``PyGILState_Ensure`` returns at once) instead of waiting for it after every call.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

# Call kinds (the first column of a plan)
GET_REAL, SET_REAL, DO_STEP, GET_FLOAT64, SET_FLOAT64, DO_STEP_FMI3 = range(6)
FMI_WARNING = 1  # fmi2Warning / fmi3Warning: worse ends the run


class Call(NamedTuple):
    """One FMI call of a step: ``kind``; the function's and the instance's addresses; for a get or set the
    value references (address, count) and where its values sit in the master's value array (offset); for a
    set, which values it takes (``gather``: indices into the value array, or None when they are the values
    at its offset already)."""

    kind: int
    function: int
    instance: int
    vrs: int = 0
    n: int = 0
    offset: int = 0
    gather: np.ndarray | None = None


_PTR = ir.IntType(8).as_pointer()
_STATUS = ir.IntType(32)  # fmi2Status, fmi3Status: C enums (int)


def _pointer(builder, value):
    return builder.inttoptr(value, _PTR)


def _by_version(builder, fmi3, fmi3_call, fmi2_call):
    """The status of the call ``fmi3_call()`` emits if ``fmi3`` is true at run time, else of ``fmi2_call()``'s."""
    with builder.if_else(fmi3) as (then, otherwise):
        with then:
            status3 = fmi3_call()
            block3 = builder.block
        with otherwise:
            status2 = fmi2_call()
            block2 = builder.block
    status = builder.phi(_STATUS)
    status.add_incoming(status3, block3)
    status.add_incoming(status2, block2)
    return status


@intrinsic
def _get_or_set(typingctx, function, instance, vrs, n, values, fmi3):
    """fmi2GetReal/fmi2SetReal(instance, vrs, n, values), or with ``fmi3`` fmi3Get/SetFloat64(instance, vrs, n,
    values, n), at these addresses; returns the status."""
    sig = types.int32(types.intp, types.intp, types.intp, types.intp, types.intp, types.boolean)

    def codegen(context, builder, signature, args):
        function, instance, vrs, n, values, fmi3 = args
        size = ir.IntType(64)
        fmi2_type = ir.FunctionType(_STATUS, [_PTR, _PTR, size, _PTR])
        fmi3_type = ir.FunctionType(_STATUS, [_PTR, _PTR, size, _PTR, size])
        arguments = [_pointer(builder, instance), _pointer(builder, vrs), n, _pointer(builder, values)]
        return _by_version(builder, fmi3,
                           lambda: builder.call(builder.inttoptr(function, fmi3_type.as_pointer()), arguments + [n]),
                           lambda: builder.call(builder.inttoptr(function, fmi2_type.as_pointer()), arguments))

    return sig, codegen


@intrinsic
def _do_step(typingctx, function, instance, t, h, fmi3, flags, last_time):
    """fmi2DoStep(instance, t, h, noSetFMUStatePriorToCurrentPoint = true), or with ``fmi3`` fmi3DoStep(instance,
    t, h, true, &eventHandlingNeeded, &terminateSimulation, &earlyReturn, &lastSuccessfulTime) with the flags
    at ``flags`` (3 bytes) and the time at ``last_time``; returns the status."""
    sig = types.int32(types.intp, types.intp, types.float64, types.float64, types.boolean, types.intp, types.intp)

    def codegen(context, builder, signature, args):
        function, instance, t, h, fmi3, flags, last_time = args
        double, byte, integer = ir.DoubleType(), ir.IntType(8), ir.IntType(32)
        fmi2_type = ir.FunctionType(_STATUS, [_PTR, double, double, integer])
        fmi3_type = ir.FunctionType(_STATUS, [_PTR, double, double, byte, _PTR, _PTR, _PTR, _PTR])
        def fmi3_call():
            base = _pointer(builder, flags)
            return builder.call(builder.inttoptr(function, fmi3_type.as_pointer()),
                                [_pointer(builder, instance), t, h, ir.Constant(byte, 1), base,
                                 builder.gep(base, [ir.Constant(integer, 1)]),
                                 builder.gep(base, [ir.Constant(integer, 2)]), _pointer(builder, last_time)])

        return _by_version(builder, fmi3, fmi3_call,
                           lambda: builder.call(builder.inttoptr(function, fmi2_type.as_pointer()),
                                                [_pointer(builder, instance), t, h, ir.Constant(integer, 1)]))

    return sig, codegen


@numba.njit(cache=True)
def _exchange(plan, gathers, values):
    """The plan's gets and sets in order, each set first gathering its values. Returns (failing plan row or -1,
    status)."""
    values_at = values.ctypes.data
    for i in range(plan.shape[0]):
        kind = plan[i, 0]
        if kind == DO_STEP or kind == DO_STEP_FMI3:
            continue
        n, offset, first, last = plan[i, 4], plan[i, 5], plan[i, 6], plan[i, 7]
        for j in range(last - first):  # none unless a set gathers
            values[offset + j] = values[gathers[first + j]]
        status = _get_or_set(plan[i, 1], plan[i, 2], plan[i, 3], n, values_at + 8 * offset,
                             kind == GET_FLOAT64 or kind == SET_FLOAT64)
        if status > FMI_WARNING:
            return i, status
    return -1, 0


@numba.njit(cache=True)
def _run(plan, gathers, values, rows, columns, k_first, k_last, n_steps, start_time, step, scratch, last_time):
    """Communication points k_first .. k_last: the exchange, the row, then the steps (from t_k to t_k + step).
    Returns (k, failing plan row or -1, status)."""
    for k in range(k_first, k_last + 1):
        t = start_time + k * step
        failed, status = _exchange(plan, gathers, values)
        if failed >= 0:
            return k, failed, status
        rows[k, 0] = t
        for j in range(columns.shape[0]):
            rows[k, j + 1] = values[columns[j]]
        if k == n_steps:
            return k, -1, 0
        for i in range(plan.shape[0]):
            kind = plan[i, 0]
            if kind == DO_STEP or kind == DO_STEP_FMI3:
                status = _do_step(plan[i, 1], plan[i, 2], t, step, kind == DO_STEP_FMI3, scratch.ctypes.data,
                                  last_time.ctypes.data)
                if status > FMI_WARNING:
                    return k, i, status
    return k_last, -1, 0


class StepLoop:
    """A plan of ``calls`` (exchange calls in order, then the steps) over ``n_values`` values, and the value
    indices of the recorded ``columns``; ``run(k_first, k_last)`` fills ``rows`` (n_steps + 1 rows, time then
    the columns)."""

    def __init__(self, calls: list[Call], n_values: int, columns: list[int], n_steps: int, start_time: float,
                 step: float):
        gathers, plan = [], np.zeros((len(calls), 8), np.int64)
        for i, c in enumerate(calls):
            first = last = -1
            if c.gather is not None:
                first, last = len(gathers), len(gathers) + len(c.gather)
                gathers += [int(g) for g in c.gather]
            plan[i] = (c.kind, c.function, c.instance, c.vrs, c.n, c.offset, first, last)
        self.plan, self.gathers = plan, np.array(gathers, np.int64)
        self.values = np.zeros(n_values)
        self.columns = np.array(columns, np.int64)
        self.rows = np.empty((n_steps + 1, len(columns) + 1))
        self.n_steps, self.start_time, self.step = n_steps, float(start_time), float(step)
        self._scratch, self._last_time = np.zeros(3, np.uint8), np.zeros(1)

    def compile(self) -> None:
        """Compile (or load from numba's cache) the loop without running a step, so that no timed run pays it."""
        _run(self.plan, self.gathers, self.values, self.rows, self.columns, 1, 0, self.n_steps, self.start_time,
             self.step, self._scratch, self._last_time)

    def exchange(self, order: list[int]) -> tuple[int, int]:
        """The gets and sets of ``calls`` once, in the ``order`` given (indices into ``calls``): (the failing
        call's index in ``calls`` or -1, its status)."""
        failed, status = _exchange(self.plan[np.array(order, np.int64)], self.gathers, self.values)
        return (int(order[failed]) if failed >= 0 else -1), int(status)

    def run(self, k_first: int, k_last: int) -> tuple[int, int, int]:
        """Communication points k_first .. k_last (<= n_steps): (the last point reached, the failing call's index
        in ``calls`` or -1, its status)."""
        k, failed, status = _run(self.plan, self.gathers, self.values, self.rows, self.columns, k_first, k_last,
                                 self.n_steps, self.start_time, self.step, self._scratch, self._last_time)
        return int(k), int(failed), int(status)
