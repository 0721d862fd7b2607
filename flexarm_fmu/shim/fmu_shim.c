/* fmu_shim.c - drop-in binaries/linux64/<id>.so for pythonfmu 0.7.0 FMUs (FMI 2.0).
 *
 * Loading libpython and pythonfmu's real binary <id>.pythonfmu.so, starting and finalising Python and the
 * order of teardown at process exit: shim_python.h; forwarding and the FMU state functions: shim_api.h (both
 * shared with the FMI 3.0 shim, fmu_shim3.c). This file
 *   1. forwards every fmi2* call to it, wrapping the component: the shim's own logger callback records the worst
 *      status the slave logged (Fmi2Slave.log(msg, Fmi2Status.error)) during a call, and the call returns
 *      max(real status, worst logged status). That lets a pythonfmu setter reject a value with fmi2Error.
 *   2. after an fmi2Fatal, refuses further calls and skips the real fmi2FreeInstance (pythonfmu double free).
 *   3. checks what pythonfmu would dereference blindly and answers fmi2Error with a log line instead: a NULL
 *      component, NULL arrays with n > 0, NULL callbacks or resources, a resource location that is not this
 *      FMU's resources folder (resource_folder.h), a Model Exchange instantiation, and the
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
 *   5. says what a host lacks as an fmi2Error, never a crash or an fmi2Fatal: no libpython to load, a Python
 *      host of another X.Y than the build's (whose ABI the wrapper was compiled against: refused before the
 *      wrapper is loaded), a module the slave needs that the host's Python lacks (pythonfmu's fatal
 *      ImportError traceback is replaced by one line naming the module and what to install).
 *   6. serves fmi2GetReal of computed outputs and fmi2SetReal of inputs from the slave's own arrays when the
 *      slave allows it, without entering Python (fast_exchange.h): most of a co-simulation step's calls; and
 *      accepts the doStep of a slave that only advances its clock, which completes it at its next call.
 *      The block is exported (flexarmFastExchangeBlock) for the runtime server of a portable FMU.
 */
#include "shim_python.h"
#include "fmi2Functions.h"
#include "fast_exchange.h"
#include "resource_folder.h"

typedef struct {
    fmi2Component real;
    fmi2CallbackFunctions cb;          /* copy given to the real wrapper, logger/env replaced */
    fmi2CallbackFunctions orig;
    fmi2Status worst;
    int dead;                          /* a call returned fmi2Fatal: pythonfmu already released the Python object */
    int logging_on;                    /* the host's fmi2Instantiate / fmi2SetDebugLogging choice */
    int instantiating;                 /* inside the real fmi2Instantiate */
    char missing[128];                 /* the module whose import failed while instantiating ("": none) */
    char name[256];                    /* instance name, for the shim's own log lines */
    StateSet states;                   /* the FMU state handles this instance created and has not freed */
    FastExchange fx;                   /* the slave's Real inputs and outputs (fast_exchange.h; item 6) */
    int fx_seen;                       /* the slave published its block (once per slave) */
} W;

static void shim_logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status st, fmi2String cat,
                        fmi2String msg, ...) {
    W *w = (W *)env;
    if (st > w->worst) w->worst = st;
    char buf[8192];
    va_list ap; va_start(ap, msg); vsnprintf(buf, sizeof buf, msg ? msg : "", ap); va_end(ap);
    if (cat && !strcmp(cat, FX_CATEGORY)) {  /* the slave's block (item 6): never passed on */
        if (!w->fx_seen) { w->fx_seen = 1; fx_adopt(&w->fx, buf); }
        return;
    }
    const char *missing = w->instantiating && st == fmi2Fatal ? strstr(buf, "No module named '") : NULL;
    if (missing) {                     /* said once, as an fmi2Error, by fmi2Instantiate (item 5) */
        missing += strlen("No module named '");
        snprintf(w->missing, sizeof w->missing, "%.*s", (int)strcspn(missing, "'\\"), missing);
        return;
    }
    if (!buf[0]) return;               /* no text: the status of a refusal the slave explained before */
    if (!w->orig.logger || (!w->logging_on && st < fmi2Warning)) return;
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
/* get/set of n values: refuse NULL arrays (pythonfmu would read them), then ``served`` (may return early) */
#define FWDAX(name, T, served)                                                                 \
    FWDC(name, (fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[]), (R, vr, n, v), \
         if (NULLS(n, vr, v)) return refuse(w, #name ": NULL value reference or value array for %zu variables", n); \
         served)
#define FWDA(name, T) FWDAX(name, T, )
/* fmi2GetReal / fmi2SetReal: served from the slave's block where it allows (item 6) */
#define FWDR(name, T, fast) FWDAX(name, T, if (fast(&w->fx, vr, n, v)) return fmi2OK;)
#define R ((W *)c)->real
#include "fmi2_names.h"
#include "shim_api.h"                      /* FWDC, FWD and the FMU state functions (item 3) */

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
    char folder[4096], location[4200];
    if (!resource_folder(resources, 1, folder, sizeof folder)) {
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                          "fmi2Instantiate: fmuResourceLocation \"%s\" is not this FMU's resources folder (a file "
                          "URI of the extracted FMU's resources folder, e.g. file:///tmp/fmu/resources)", resources);
        return NULL;
    }
    snprintf(location, sizeof location, "file://%s", folder);
    if (!f) f = (fmi2InstantiateTYPE *)shim_sym("fmi2Instantiate");
    if (!f) {
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError", "%s", g_err);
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
    w->instantiating = 1;
    w->real = f(name, fmuType, guid, location, &w->cb, visible, fmi2True);
    w->instantiating = 0;
    if (!w->real) {
        if (w->missing[0]) {
            const char *(*get_version)(void) = (const char *(*)(void))pysym("Py_GetVersion");
            functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                              "fmi2Instantiate: the host's Python %.6s has no module '%s', which this FMU needs: "
                              "install the packages of resources/requirements.txt (built with Python %s), or "
                              PORTABLE_ADVICE, get_version ? get_version() : "?", w->missing, BUILD_PYTHON);
        }
        free(w);
        return NULL;
    }
    return (fmi2Component)w;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c) {
    static fmi2FreeInstanceTYPE *f = NULL;
    static fmi2FreeFMUstateTYPE *free_state = NULL;
    if (!f) f = (fmi2FreeInstanceTYPE *)shim_sym("fmi2FreeInstance");
    if (!free_state) free_state = real_free_state();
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
FWDC(fmi2Reset, (fmi2Component c), (R), w->fx.header = NULL; w->fx_seen = 0;)  /* a new slave publishes anew */
FWDR(fmi2GetReal, fmi2Real, fx_get)
FWDA(fmi2GetInteger, fmi2Integer)
FWDA(fmi2GetBoolean, fmi2Boolean)
FWDA(fmi2GetString, fmi2String)
FWDR(fmi2SetReal, const fmi2Real, fx_set)
FWDA(fmi2SetInteger, const fmi2Integer)
FWDA(fmi2SetBoolean, const fmi2Boolean)
FWDA(fmi2SetString, const fmi2String)

FWD(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real df[]), (R, u, nu, z, nz, dv, df))
FWD(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]), (R, vr, n, o, v))
FWD(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]), (R, vr, n, o, v))
FWDC(fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nsp), (R, t, h, nsp),
     if (fx_step(&w->fx, t, h)) return fmi2OK;)  /* a step the slave completes at its next call (item 6) */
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
