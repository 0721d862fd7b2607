/* fmu_shim.c - drop-in binaries/linux64/<id>.so for pythonfmu 0.7.0 FMUs (FMI 2.0).
 *
 * Loading libpython and pythonfmu's real binary <id>.pythonfmu.so, starting and finalising Python and the
 * order of teardown at process exit: shim_python.h (shared with the FMI 3.0 shim, fmu_shim3.c). This file
 *   1. forwards every fmi2* call to it, wrapping the component: the shim's own logger callback records the worst
 *      status the slave logged (Fmi2Slave.log(msg, Fmi2Status.error)) during a call, and the call returns
 *      max(real status, worst logged status). That lets a pythonfmu setter reject a value with fmi2Error.
 *   2. after an fmi2Fatal, refuses further calls and skips the real fmi2FreeInstance (pythonfmu double free).
 *   3. checks what pythonfmu would dereference blindly and answers fmi2Error with a log line instead: a NULL
 *      component, NULL arrays with n > 0, NULL callbacks or resources, a Model Exchange instantiation, and the
 *      FMU state handles: it keeps the handles this instance created (fmi2GetFMUstate, fmi2DeSerializeFMUstate)
 *      and refuses any other (NULL, freed, another instance's) in fmi2SetFMUstate, fmi2FreeFMUstate and the
 *      serialisation calls; fmi2FreeFMUstate sets the handle to NULL (a second free is then a no-op, FMI 2.0),
 *      fmi2FreeInstance frees the handles still held, fmi2SerializeFMUstate checks the buffer size.
 *      Bytes that fmi2DeSerializeFMUstate refuses come back from the slave as a state object with a `problem`
 *      text (flexarm_fmu.state_format, decoded without an instance to log to): the shim reads it, logs it,
 *      frees the object and returns fmi2Error.
 *   4. runs the wrapper with logging always on, so that the worst status is seen even when the host switched
 *      logging off, and forwards to the host's logger what it asked for: everything with logging on, warnings
 *      and worse with logging off (log categories are not filtered).
 */
#include "shim_python.h"
#include "fmi2Functions.h"

typedef struct {
    fmi2Component real;
    fmi2CallbackFunctions cb;          /* copy given to the real wrapper, logger/env replaced */
    fmi2CallbackFunctions orig;
    fmi2Status worst;
    int dead;                          /* a call returned fmi2Fatal: pythonfmu already released the Python object */
    int logging_on;                    /* the host's fmi2Instantiate / fmi2SetDebugLogging choice */
    char name[256];                    /* instance name, for the shim's own log lines */
    StateSet states;                   /* the FMU state handles this instance created and has not freed */
} W;

static void shim_logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status st, fmi2String cat,
                        fmi2String msg, ...) {
    W *w = (W *)env;
    if (st > w->worst) w->worst = st;
    if (!w->orig.logger || (!w->logging_on && st < fmi2Warning)) return;
    char buf[8192];
    va_list ap; va_start(ap, msg); vsnprintf(buf, sizeof buf, msg ? msg : "", ap); va_end(ap);
    w->orig.logger(w->orig.componentEnvironment, inst, st, cat, "%s", buf);
}

/* an fmi2Error of the shim itself: logged to the host (always) and returned */
static fmi2Status refuse(W *w, const char *fmt, ...) {
    char buf[1024];
    va_list ap; va_start(ap, fmt); vsnprintf(buf, sizeof buf, fmt, ap); va_end(ap);
    if (w->orig.logger) w->orig.logger(w->orig.componentEnvironment, w->name, fmi2Error, "logStatusError", "%s", buf);
    return fmi2Error;
}

#define FWD0(ret, name, errval)                                              \
    FMI2_Export ret name(void) {                                             \
        static ret (*f)(void) = NULL;                                        \
        if (!f) f = (ret(*)(void))shim_sym(#name);                           \
        return f ? f() : errval;                                             \
    }
/* params: full parameter list starting with fmi2Component c; args: argument list after the component;
 * check: statements run before the call (they may return a refusal) */
#define FWDC(name, params, args, check)                                      \
    FMI2_Export fmi2Status name params {                                     \
        static name##TYPE *f = NULL;                                         \
        if (!f) f = (name##TYPE *)shim_sym(#name);                           \
        if (!c) return fmi2Error;                                            \
        if (!f) return fmi2Fatal;                                            \
        W *w = (W *)c;                                                       \
        if (w->dead) return fmi2Fatal;                                       \
        check                                                                \
        w->worst = fmi2OK;                                                   \
        fmi2Status r = f args;                                               \
        if (w->worst > r) r = w->worst;                                      \
        if (r == fmi2Fatal) w->dead = 1;                                     \
        return r;                                                            \
    }
#define FWD(name, params, args) FWDC(name, params, args, )
/* get/set of n values: refuse NULL arrays (pythonfmu would read them) */
#define FWDA(name, T)                                                                          \
    FWDC(name, (fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[]), (R, vr, n, v), \
         if (NULLS(n, vr, v)) return refuse(w, #name ": NULL value reference or value array for %zu variables", n);)
#define R ((W *)c)->real

FWD0(const char *, fmi2GetTypesPlatform, "default")
FWD0(const char *, fmi2GetVersion, "2.0")

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                                          fmi2String resources, const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn) {
    static fmi2InstantiateTYPE *f = NULL;
    if (!functions || !functions->logger) return NULL;    /* FMI 2.0: the logger is mandatory */
    const char *name = instanceName ? instanceName : "";
    if (fmuType != fmi2CoSimulation || !resources || !guid) {
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                          "fmi2Instantiate: %s", fmuType != fmi2CoSimulation
                          ? "this FMU supports co-simulation only (fmuType must be fmi2CoSimulation)"
                          : "fmuResourceLocation and fmuGUID must not be NULL");
        return NULL;
    }
    if (!f) f = (fmi2InstantiateTYPE *)shim_sym("fmi2Instantiate");
    if (!f) {
        functions->logger(functions->componentEnvironment, name, fmi2Fatal, "logStatusFatal", "%s", g_err);
        return NULL;
    }
    W *w = calloc(1, sizeof *w);
    if (!w) return NULL;
    w->orig = *functions;
    w->cb = *functions;
    w->cb.logger = shim_logger;
    w->cb.componentEnvironment = w;
    w->logging_on = loggingOn != fmi2False;
    snprintf(w->name, sizeof w->name, "%s", name);
    w->real = f(name, fmuType, guid, resources, &w->cb, visible, fmi2True);
    if (!w->real) { free(w); return NULL; }
    return (fmi2Component)w;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c) {
    static fmi2FreeInstanceTYPE *f = NULL;
    static fmi2FreeFMUstateTYPE *free_state = NULL;
    if (!f) f = (fmi2FreeInstanceTYPE *)shim_sym("fmi2FreeInstance");
    if (!free_state) free_state = (fmi2FreeFMUstateTYPE *)shim_sym("fmi2FreeFMUstate");
    if (!c) return;
    W *w = (W *)c;
    /* pythonfmu 0.7.0 frees the Python object when it reports fmi2Fatal and frees it again in
     * fmi2FreeInstance -> heap corruption / random segfaults later. After a fatal, leak instead. */
    if (f && !w->dead) {
        for (size_t i = 0; free_state && i < w->states.n; i++) free_state(w->real, &w->states.items[i]);
        f(w->real);
    }
    free(w->states.items);
    free(c);
}

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)n; (void)cat;
    if (!c) return fmi2Error;
    ((W *)c)->logging_on = on != fmi2False;   /* the wrapper keeps logging: see the header, item 4 */
    return fmi2OK;
}

FWD(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1), (R, td, tol, t0, sd, t1))
FWD(fmi2EnterInitializationMode, (fmi2Component c), (R))
FWD(fmi2ExitInitializationMode, (fmi2Component c), (R))
FWD(fmi2Terminate, (fmi2Component c), (R))
FWD(fmi2Reset, (fmi2Component c), (R))
FWDA(fmi2GetReal, fmi2Real)
FWDA(fmi2GetInteger, fmi2Integer)
FWDA(fmi2GetBoolean, fmi2Boolean)
FWDA(fmi2GetString, fmi2String)
FWDA(fmi2SetReal, const fmi2Real)
FWDA(fmi2SetInteger, const fmi2Integer)
FWDA(fmi2SetBoolean, const fmi2Boolean)
FWDA(fmi2SetString, const fmi2String)

#define KNOWN_STATE(fn, s)                                                                                     \
    if (!(s)) return refuse(w, fn ": the FMU state is NULL");                                                 \
    if (state_index(&w->states, s) < 0) return refuse(w, fn ": FMU state %p was not created by this instance or was freed", (void *)(s));

static fmi2FreeFMUstateTYPE *real_free_state(void) {
    static fmi2FreeFMUstateTYPE *f = NULL;
    if (!f) f = (fmi2FreeFMUstateTYPE *)shim_sym("fmi2FreeFMUstate");
    return f;
}

/* a new handle from the wrapper: kept if the call succeeded, freed otherwise (pythonfmu hands out None) */
static fmi2Status adopt_state(W *w, fmi2Status r, fmi2FMUstate fresh, fmi2FMUstate *s, const char *fn) {
    fmi2FreeFMUstateTYPE *free_state = real_free_state();
    if (r > fmi2Warning || !fresh) {
        if (fresh && free_state) free_state(w->real, &fresh);
        return r > fmi2Warning ? r : refuse(w, "%s: no state was created", fn);
    }
    int old = *s ? state_index(&w->states, *s) : -1;
    if (old >= 0) {                        /* FMI 2.0: a non-NULL *FMUstate is overwritten (reused) */
        if (free_state) free_state(w->real, s);
        state_drop(&w->states, old);
    }
    if (state_add(&w->states, fresh) != 0) {
        if (free_state) free_state(w->real, &fresh);
        return refuse(w, "%s: out of memory", fn);
    }
    *s = fresh;
    return r;
}

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    static fmi2GetFMUstateTYPE *f = NULL;
    if (!f) f = (fmi2GetFMUstateTYPE *)shim_sym("fmi2GetFMUstate");
    if (!c) return fmi2Error;
    W *w = (W *)c;
    if (!f || w->dead) return fmi2Fatal;
    if (!s) return refuse(w, "fmi2GetFMUstate: the FMUstate pointer is NULL");
    if (*s && state_index(&w->states, *s) < 0)
        return refuse(w, "fmi2GetFMUstate: *FMUstate %p is neither NULL nor a state of this instance", (void *)*s);
    fmi2FMUstate fresh = NULL;
    w->worst = fmi2OK;
    fmi2Status r = f(w->real, &fresh);
    if (w->worst > r) r = w->worst;
    if (r == fmi2Fatal) { w->dead = 1; return r; }
    return adopt_state(w, r, fresh, s, "fmi2GetFMUstate");
}

FWDC(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (R, s), KNOWN_STATE("fmi2SetFMUstate", s))

FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    if (!c) return fmi2Error;
    W *w = (W *)c;
    if (w->dead) return fmi2Fatal;
    if (!s || !*s) return fmi2OK;          /* FMI 2.0: a NULL state is ignored (so is a second free) */
    int i = state_index(&w->states, *s);
    if (i < 0) return refuse(w, "fmi2FreeFMUstate: FMU state %p was not created by this instance or was freed", (void *)*s);
    fmi2FreeFMUstateTYPE *f = real_free_state();
    if (!f) return fmi2Fatal;
    f(w->real, s);
    state_drop(&w->states, i);
    *s = NULL;
    return fmi2OK;
}

FWDC(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *n), (R, s, n),
     KNOWN_STATE("fmi2SerializedFMUstateSize", s)
     if (!n) return refuse(w, "fmi2SerializedFMUstateSize: the size pointer is NULL");)

FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    static fmi2SerializeFMUstateTYPE *f = NULL;
    if (!f) f = (fmi2SerializeFMUstateTYPE *)shim_sym("fmi2SerializeFMUstate");
    if (!c) return fmi2Error;
    W *w = (W *)c;
    if (!f || w->dead) return fmi2Fatal;
    KNOWN_STATE("fmi2SerializeFMUstate", s)
    size_t needed = 0;
    fmi2Status r = fmi2SerializedFMUstateSize(c, s, &needed);
    if (r > fmi2Warning) return r;
    if (n < needed) return refuse(w, "fmi2SerializeFMUstate: the buffer has %zu bytes, the state needs %zu", n, needed);
    if (needed > 0 && !b) return refuse(w, "fmi2SerializeFMUstate: the buffer is NULL");
    w->worst = fmi2OK;
    r = f(w->real, s, b, needed);          /* pythonfmu copies as many bytes as it is told */
    if (w->worst > r) r = w->worst;
    if (r == fmi2Fatal) w->dead = 1;
    return r;
}

FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    static fmi2DeSerializeFMUstateTYPE *f = NULL;
    if (!f) f = (fmi2DeSerializeFMUstateTYPE *)shim_sym("fmi2DeSerializeFMUstate");
    if (!c) return fmi2Error;
    W *w = (W *)c;
    if (!f || w->dead) return fmi2Fatal;
    if (!s) return refuse(w, "fmi2DeSerializeFMUstate: the FMUstate pointer is NULL");
    if (n > 0 && !b) return refuse(w, "fmi2DeSerializeFMUstate: the byte array is NULL");
    if (*s && state_index(&w->states, *s) < 0)
        return refuse(w, "fmi2DeSerializeFMUstate: *FMUstate %p is neither NULL nor a state of this instance", (void *)*s);
    static const fmi2Byte none[1] = {0};
    fmi2FMUstate fresh = NULL;
    w->worst = fmi2OK;
    fmi2Status r = f(w->real, n ? b : none, n, &fresh);
    if (w->worst > r) r = w->worst;
    if (r == fmi2Fatal) { w->dead = 1; return r; }
    char why[2048];
    if (r <= fmi2Warning && fresh && state_problem(fresh, why, sizeof why)) {
        fmi2FreeFMUstateTYPE *free_state = real_free_state();
        if (free_state) free_state(w->real, &fresh);
        return refuse(w, "fmi2DeSerializeFMUstate: %s", why);
    }
    return adopt_state(w, r, fresh, s, "fmi2DeSerializeFMUstate");
}

FWD(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real df[]), (R, u, nu, z, nz, dv, df))
FWD(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]), (R, vr, n, o, v))
FWD(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]), (R, vr, n, o, v))
FWD(fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nsp), (R, t, h, nsp))
FWD(fmi2CancelStep, (fmi2Component c), (R))
FWDC(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (R, k, v),
     if (!v) return refuse(w, "fmi2GetStatus: the value pointer is NULL");)
FWDC(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (R, k, v),
     if (!v) return refuse(w, "fmi2GetRealStatus: the value pointer is NULL");)
FWDC(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (R, k, v),
     if (!v) return refuse(w, "fmi2GetIntegerStatus: the value pointer is NULL");)
FWDC(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (R, k, v),
     if (!v) return refuse(w, "fmi2GetBooleanStatus: the value pointer is NULL");)
FWDC(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (R, k, v),
     if (!v) return refuse(w, "fmi2GetStringStatus: the value pointer is NULL");)
