/* fmi3_refused.h - the FMI 3.0 functions a flexarm FMU answers with fmi3Error and a log line, without calling
 * pythonfmu3 (see fmu_shim3.c, item 2: its unimplemented functions throw a C++ exception through the C API, the
 * Model Exchange and event-mode ones call slave methods a co-simulation slave does not have), the value types
 * it has no variables of, and the Model Exchange and Scheduled Execution instantiations. Shared by the in-process
 * shim (fmu_shim3.c) and the portable FMU's proxy (fmu_proxy3.c); the includer defines
 * REFUSE_CALL(instance, text): log text as an fmi3Error of that instance and return fmi3Error. */
#ifndef FLEXARM_FMI3_REFUSED_H
#define FLEXARM_FMI3_REFUSED_H

#define REFUSE(name, params, why)                                            \
    FMI3_Export fmi3Status name params {                                     \
        return c ? REFUSE_CALL(c, #name ": " why) : fmi3Error;               \
    }

/* a type the FMU has no variables of, and the wrapper does not implement */
#define NO_VALUES(T)                                                                                  \
    FMI3_Export fmi3Status fmi3Get##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3##T v[], \
                                      size_t nv) {                                                    \
        (void)vr; (void)v; (void)nv;                                                                  \
        if (!c) return fmi3Error;                                                                     \
        return nvr ? REFUSE_CALL(c, "fmi3Get" #T ": this FMU has no " #T " variables") : fmi3OK;       \
    }                                                                                                 \
    FMI3_Export fmi3Status fmi3Set##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,       \
                                      const fmi3##T v[], size_t nv) {                                 \
        (void)vr; (void)v; (void)nv;                                                                  \
        if (!c) return fmi3Error;                                                                     \
        return nvr ? REFUSE_CALL(c, "fmi3Set" #T ": this FMU has no " #T " variables") : fmi3OK;       \
    }
#define VALUE_TYPES_NONE(X) X(Float32) X(Int8) X(UInt8) X(Int16) X(UInt16) X(UInt32)
VALUE_TYPES_NONE(NO_VALUES)

FMI3_Export fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                                      fmi3String resourcePath, fmi3Boolean visible,
                                                      fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                                      fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    if (logMessage)
        logMessage(env, fmi3Error, "logStatusError",
                   "fmi3InstantiateModelExchange: this FMU supports co-simulation only");
    return NULL;
}

FMI3_Export fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
    fmi3ClockUpdateCallback clockUpdate, fmi3LockPreemptionCallback lockPreemption,
    fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage)
        logMessage(env, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: this FMU supports co-simulation only");
    return NULL;
}

/* ---------------------------------------------------------------- refused (item 2) */
#define NOT_IMPLEMENTED "not supported by this FMU (pythonfmu3 0.3.4 does not implement it)"
#define NO_EVENT_MODE "not supported: this FMU has no event mode (hasEventMode = false)"
#define CO_SIMULATION_ONLY "a Model Exchange function; this FMU supports co-simulation only"
REFUSE(fmi3GetBinary, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, size_t sizes[], fmi3Binary v[],
                       size_t nv), "this FMU has no Binary variables")
REFUSE(fmi3SetBinary, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const size_t sizes[],
                       const fmi3Binary v[], size_t nv), "this FMU has no Binary variables")
REFUSE(fmi3GetClock, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Clock v[]),
       "this FMU has no clocks")
REFUSE(fmi3SetClock, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock v[]),
       "this FMU has no clocks")
REFUSE(fmi3GetIntervalDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[],
                                fmi3IntervalQualifier q[]), "this FMU has no clocks")
REFUSE(fmi3GetIntervalFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 n[],
                                 fmi3UInt64 r[], fmi3IntervalQualifier q[]), "this FMU has no clocks")
REFUSE(fmi3GetShiftDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[]),
       "this FMU has no clocks")
REFUSE(fmi3GetShiftFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 n[],
                              fmi3UInt64 r[]), "this FMU has no clocks")
REFUSE(fmi3SetIntervalDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[]),
       "this FMU has no clocks")
REFUSE(fmi3SetIntervalFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 n[],
                                 const fmi3UInt64 r[]), "this FMU has no clocks")
REFUSE(fmi3SetShiftDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[]),
       "this FMU has no clocks")
REFUSE(fmi3SetShiftFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 n[],
                              const fmi3UInt64 r[]), "this FMU has no clocks")
REFUSE(fmi3ActivateModelPartition, (fmi3Instance c, fmi3ValueReference clock, fmi3Float64 t), "this FMU has no clocks")
REFUSE(fmi3GetNumberOfVariableDependencies, (fmi3Instance c, fmi3ValueReference vr, size_t *n), NOT_IMPLEMENTED)
REFUSE(fmi3GetVariableDependencies, (fmi3Instance c, fmi3ValueReference vr, size_t ed[], fmi3ValueReference iv[],
                                     size_t ei[], fmi3DependencyKind k[], size_t n), NOT_IMPLEMENTED)
REFUSE(fmi3GetAdjointDerivative, (fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[],
                                  size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 d[], size_t nd),
       NOT_IMPLEMENTED)
REFUSE(fmi3EnterEventMode, (fmi3Instance c), NO_EVENT_MODE)
REFUSE(fmi3EvaluateDiscreteStates, (fmi3Instance c), NO_EVENT_MODE)
REFUSE(fmi3UpdateDiscreteStates, (fmi3Instance c, fmi3Boolean *update, fmi3Boolean *terminate, fmi3Boolean *nominals,
                                  fmi3Boolean *values, fmi3Boolean *defined, fmi3Float64 *next), NO_EVENT_MODE)
REFUSE(fmi3EnterContinuousTimeMode, (fmi3Instance c), CO_SIMULATION_ONLY)
REFUSE(fmi3CompletedIntegratorStep, (fmi3Instance c, fmi3Boolean nsp, fmi3Boolean *event, fmi3Boolean *terminate),
       CO_SIMULATION_ONLY)
REFUSE(fmi3SetTime, (fmi3Instance c, fmi3Float64 t), CO_SIMULATION_ONLY)
REFUSE(fmi3SetContinuousStates, (fmi3Instance c, const fmi3Float64 x[], size_t n), CO_SIMULATION_ONLY)
REFUSE(fmi3GetContinuousStates, (fmi3Instance c, fmi3Float64 x[], size_t n), CO_SIMULATION_ONLY)
REFUSE(fmi3GetContinuousStateDerivatives, (fmi3Instance c, fmi3Float64 dx[], size_t n), CO_SIMULATION_ONLY)
REFUSE(fmi3GetNominalsOfContinuousStates, (fmi3Instance c, fmi3Float64 x[], size_t n), CO_SIMULATION_ONLY)
REFUSE(fmi3GetEventIndicators, (fmi3Instance c, fmi3Float64 z[], size_t n), CO_SIMULATION_ONLY)
REFUSE(fmi3GetNumberOfEventIndicators, (fmi3Instance c, size_t *n), CO_SIMULATION_ONLY)
REFUSE(fmi3GetNumberOfContinuousStates, (fmi3Instance c, size_t *n), CO_SIMULATION_ONLY)

#endif
