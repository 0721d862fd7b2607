/* fmu_shim3.c - drop-in binaries/x86_64-linux/<id>.so for pythonfmu3 0.3.4 FMUs (FMI 3.0 co-simulation).
 *
 * Loading libpython and pythonfmu3's real binary <id>.pythonfmu.so, starting and finalising Python and the
 * order of teardown at process exit: shim_python.h (pythonfmu3 keeps pythonfmu's static shared_ptr<PyState>
 * and its onLibraryUnload, and exports finalizePythonInterpreter too); forwarding and the FMU state functions:
 * shim_api.h. Both are shared with the FMI 2.0 shim, fmu_shim.c.
 * This file exports every fmi3* function the wrapper exports and
 *   1. forwards the co-simulation API (instantiation, initialisation, get/set of the value types the wrapper
 *      implements, doStep, terminate, reset, FMU state), wrapping the instance: the shim's own logMessage
 *      records the worst status the slave logged during a call (Fmi3Slave.log(msg, Fmi3Status.error)), and
 *      the call returns max(real status, worst logged status). pythonfmu3 gives setters no status of their
 *      own, so this is what lets a rejected parameter return fmi3Error from fmi3SetFloat64 itself.
 *   2. answers fmi3Error with a log line, without calling the wrapper, where the wrapper would take the host
 *      or the instance down: its unimplemented functions throw a C++ exception through the C API
 *      (std::logic_error "... not implemented": std::terminate, the host aborts) - Float32, (U)Int8, (U)Int16,
 *      UInt32, Binary and Clock values, clock intervals and shifts, variable dependencies, adjoint derivatives,
 *      fmi3EvaluateDiscreteStates, fmi3ActivateModelPartition, fmi3InstantiateScheduledExecution - and the
 *      Model Exchange and event-mode functions call slave methods a co-simulation slave does not have
 *      (AttributeError: fmi3Fatal, the instance is released). These FMUs are co-simulation only, without
 *      event mode (hasEventMode = false), and have no variables of those types; get/set of such a type with
 *      no value references is fmi3OK.
 *   3. after an fmi3Fatal, refuses further calls and skips the real fmi3FreeInstance: pythonfmu3 has already
 *      released the Python objects (cleanPyObject) and would release them again.
 *   4. checks what pythonfmu3 would dereference blindly: a NULL instance, NULL arrays with n > 0, nValues
 *      other than nValueReferences (every variable is a scalar; the wrapper writes nValues results from a
 *      list of nValueReferences), NULL instance name, token or resource path, or a resource path that is not
 *      this FMU's resources folder (resource_folder.h; fmi3InstantiateCoSimulation returns NULL), NULL output
 *      pointers of fmi3DoStep (which sets eventHandlingNeeded and earlyReturn to false: the wrapper leaves
 *      them unset), and the FMU state handles as the FMI 2.0 shim does: it keeps the
 *      handles this instance created (fmi3GetFMUState, fmi3DeserializeFMUState) and refuses any other (NULL,
 *      freed, another instance's); fmi3FreeFMUState sets the handle to NULL (a NULL handle is ignored,
 *      FMI 3.0), fmi3FreeInstance frees the handles still held, fmi3SerializeFMUState checks the buffer size,
 *      and a state object the slave decoded with a `problem` is logged, freed and answered with fmi3Error.
 *   5. runs the wrapper with logging always on, so that the worst status is seen even when the host switched
 *      logging off, and forwards to the host's logMessage (which FMI 3.0 allows to be NULL) what it asked for:
 *      everything with logging on, warnings and worse with logging off (log categories are not filtered).
 *   6. imports the slave module itself before the wrapper does (slave_import_problem): where
 *      that fails (a module the host's Python lacks) pythonfmu3 would crash the host; instead one fmi3Error
 *      line names the exception and instantiation returns NULL.
 *   7. hands fmi3EnterInitializationMode's startTime to the slave (pythonfmu3 drops it) through fmi3SetFloat64
 *      of START_TIME_VR just before, so the FMU runs from the master's start time as the FMI 2.0 one does.
 *   8. serves fmi3GetFloat64 of computed outputs and fmi3SetFloat64 of inputs from the slave's own arrays when
 *      the slave allows it, without entering Python (fast_exchange.h): most of a co-simulation step's calls;
 *      and accepts the doStep of a slave that only advances its clock, which completes it at its next call.
 *      The block is exported (flexarmFastExchangeBlock) for the runtime server of a portable FMU.
 *   A log message without text only counts for the call's status: the slave's fmi3Error for a refusal it
 *   explained before (not passed on).
 */
#include "shim_python.h"
#include "fmi3Functions.h"
#include "fast_exchange.h"
#include "resource_folder.h"

typedef struct {
    fmi3Instance real;
    fmi3InstanceEnvironment env;       /* the host's, for its logMessage */
    fmi3LogMessageCallback log;        /* the host's logMessage (may be NULL) */
    fmi3Status worst;
    int dead;                          /* a call returned fmi3Fatal: pythonfmu3 already released the Python objects */
    int logging_on;                    /* the host's fmi3Instantiate / fmi3SetDebugLogging choice */
    StateSet states;                   /* the FMU state handles this instance created and has not freed */
    FastExchange fx;                   /* the slave's Float64 inputs and outputs (fast_exchange.h; item 8) */
    int fx_seen;                       /* the slave published its block (once per slave) */
} W;

static void shim_logger(fmi3InstanceEnvironment env, fmi3Status st, fmi3String cat, fmi3String msg) {
    W *w = (W *)env;
    if (st > w->worst) w->worst = st;
    if (cat && !strcmp(cat, FX_CATEGORY)) {  /* the slave's block (item 8): never passed on */
        if (!w->fx_seen && msg) { w->fx_seen = 1; fx_adopt(&w->fx, msg); }
        return;
    }
    if (!msg || !msg[0]) return;       /* no text: the status of a refusal the slave explained before */
    if (!w->log || (!w->logging_on && st < fmi3Warning)) return;
    w->log(w->env, st, cat, msg ? msg : "");
}

/* an fmi3Error of the shim itself: logged to the host (always) and returned */
static fmi3Status refuse(W *w, const char *fmt, ...) {
    char buf[1024];
    va_list ap; va_start(ap, fmt); vsnprintf(buf, sizeof buf, fmt, ap); va_end(ap);
    if (w->log) w->log(w->env, fmi3Error, "logStatusError", buf);
    return fmi3Error;
}

#define R ((W *)c)->real
#include "fmi3_names.h"
#include "shim_api.h"                      /* FWDC, FWD and the FMU state functions (item 4) */

/* ---------------------------------------------------------------- values (item 4: array checks) */
/* pythonfmu3 0.3.4 drops fmi3EnterInitializationMode's startTime: the shim hands it to the slave before, as the
 * value of this value reference, which no variable has and which the host may not use (item 7; flexarm_fmu.fmi3_slave) */
#define START_TIME_VR 2147483647u
static int uses_start_time_vr(const fmi3ValueReference vr[], size_t nvr) {
    for (size_t i = 0; i < nvr; i++) if (vr[i] == START_TIME_VR) return 1;
    return 0;
}
#define CHECK_VALUES(name)                                                                              \
    if (NULLS(nvr, vr, v)) return refuse(w, #name ": NULL value reference or value array for %zu variables", nvr); \
    if (uses_start_time_vr(vr, nvr)) return refuse(w, #name ": value reference %u is no variable of this FMU", START_TIME_VR); \
    if (nv != nvr) return refuse(w, #name ": nValues = %zu for %zu value references (every variable of this " \
                                 "FMU is a scalar)", nv, nvr);
#define FWD_VALUES(T)                                                                                 \
    FWDC(fmi3Get##T, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3##T v[], size_t nv), \
         (R, vr, nvr, v, nv), CHECK_VALUES(fmi3Get##T))                                               \
    FWDC(fmi3Set##T, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3##T v[], size_t nv), \
         (R, vr, nvr, v, nv), CHECK_VALUES(fmi3Set##T))
#define VALUE_TYPES_FORWARDED(X) X(Int32) X(Int64) X(UInt64) X(Boolean) X(String)
VALUE_TYPES_FORWARDED(FWD_VALUES)
/* Float64: served from the slave's block where it allows (item 8) */
FWDC(fmi3GetFloat64, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv),
     (R, vr, nvr, v, nv), CHECK_VALUES(fmi3GetFloat64) if (fx_get(&w->fx, vr, nvr, v)) return fmi3OK;)
FWDC(fmi3SetFloat64, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[], size_t nv),
     (R, vr, nvr, v, nv), CHECK_VALUES(fmi3SetFloat64) if (fx_set(&w->fx, vr, nvr, v)) return fmi3OK;)

/* Import the slave module the way the wrapper is about to (its name in <resources>/slavemodule.txt, the
 * resources folder on sys.path): NULL when it imports (it stays in sys.modules for the wrapper), else the
 * exception ("ModuleNotFoundError: No module named 'numba'") in buf. pythonfmu3 0.3.4 crashes the host
 * (SIGSEGV) on a slave module that fails to import, so the shim tries first (item 6). Python C API, resolved at
 * run time like the rest; NULL as well when slavemodule.txt cannot be read (the wrapper then says so). */
static const char *slave_import_problem(const char *resources, char *buf, size_t size) {
    char path[4096], name[512] = "";
    snprintf(path, sizeof path, "%s/slavemodule.txt", resources);
    FILE *f = fopen(path, "r");
    if (!f) return NULL;
    if (!fgets(name, sizeof name, f)) name[0] = '\0';
    fclose(f);
    name[strcspn(name, " \t\r\n")] = '\0';
    if (!name[0]) return NULL;
    int (*ensure)(void) = (int (*)(void))pysym("PyGILState_Ensure");
    void (*release)(int) = (void (*)(int))pysym("PyGILState_Release");
    void *(*dict_new)(void) = (void *(*)(void))pysym("PyDict_New");
    void *(*from_string)(const char *) = (void *(*)(const char *))pysym("PyUnicode_FromString");
    int (*set_item)(void *, const char *, void *) = (int (*)(void *, const char *, void *))pysym("PyDict_SetItemString");
    void *(*get_item)(void *, const char *) = (void *(*)(void *, const char *))pysym("PyDict_GetItemString");
    void *(*run)(const char *, int, void *, void *) = (void *(*)(const char *, int, void *, void *))pysym("PyRun_String");
    const char *(*utf8)(void *) = (const char *(*)(void *))pysym("PyUnicode_AsUTF8");
    void (*decref)(void *) = (void (*)(void *))pysym("Py_DecRef");
    void (*clear)(void) = (void (*)(void))pysym("PyErr_Clear");
    if (!ensure || !release || !dict_new || !from_string || !set_item || !get_item || !run || !utf8 || !decref || !clear)
        return NULL;
    static const char code[] =
        "import importlib, sys\n"
        "if RESOURCES not in sys.path:\n    sys.path.insert(0, RESOURCES)\n"
        "try:\n    importlib.import_module(NAME)\n    problem = ''\n"
        "except BaseException as exc:\n    problem = f'{type(exc).__name__}: {exc}'\n";
    const char *found = NULL;
    int gil = ensure();
    void *globals = dict_new();
    void *res = from_string(resources), *mod = from_string(name);
    if (globals && res && mod && set_item(globals, "RESOURCES", res) == 0 && set_item(globals, "NAME", mod) == 0) {
        void *done = run(code, 257 /* Py_file_input */, globals, globals);
        void *problem = done ? get_item(globals, "problem") : NULL;   /* borrowed */
        const char *text = problem ? utf8(problem) : NULL;
        if (text && text[0]) { snprintf(buf, size, "%s", text); found = buf; }
        if (done) decref(done);
    }
    if (res) decref(res);
    if (mod) decref(mod);
    if (globals) decref(globals);
    clear();
    release(gil);
    return found;
}

/* ---------------------------------------------------------------- life cycle */
FMI3_Export const char *fmi3GetVersion(void) { return fmi3Version; }

FMI3_Export fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
    const fmi3ValueReference requiredIntermediateVariables[], size_t nRequiredIntermediateVariables,
    fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage,
    fmi3IntermediateUpdateCallback intermediateUpdate) {
    static fmi3InstantiateCoSimulationTYPE *f = NULL;
    (void)intermediateUpdate;              /* no intermediate variables: never called */
    if (!instanceName || !instantiationToken || !resourcePath ||
        NULLS(nRequiredIntermediateVariables, requiredIntermediateVariables, requiredIntermediateVariables)) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: instanceName, instantiationToken and resourcePath must not be "
                       "NULL (nor requiredIntermediateVariables with nRequiredIntermediateVariables > 0)");
        return NULL;
    }
    char folder[4096];
    if (!resource_folder(resourcePath, 0, folder, sizeof folder)) {
        if (logMessage) {
            char line[4400];
            snprintf(line, sizeof line, "fmi3InstantiateCoSimulation: resourcePath \"%.4096s\" is not this FMU's "
                     "resources folder (the path of the extracted FMU's resources folder)", resourcePath);
            logMessage(instanceEnvironment, fmi3Error, "logStatusError", line);
        }
        return NULL;
    }
    if (!f) f = (fmi3InstantiateCoSimulationTYPE *)shim_sym("fmi3InstantiateCoSimulation");
    if (!f) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", g_err);
        return NULL;
    }
    char problem[2048];
    if (slave_import_problem(resourcePath, problem, sizeof problem)) {   /* item 6 */
        if (logMessage) {
            char line[2600];
            snprintf(line, sizeof line, "fmi3InstantiateCoSimulation: the slave cannot be imported in the host's Python "
                     "(%s): install the packages of resources/requirements.txt (built with Python %s), or "
                     PORTABLE_ADVICE, problem, BUILD_PYTHON);
            logMessage(instanceEnvironment, fmi3Error, "logStatusError", line);
        }
        return NULL;
    }
    W *w = calloc(1, sizeof *w);
    if (!w) return NULL;
    w->env = instanceEnvironment;
    w->log = logMessage;
    w->logging_on = loggingOn;
    w->real = f(instanceName, instantiationToken, resourcePath, visible, fmi3True, eventModeUsed,
                earlyReturnAllowed, requiredIntermediateVariables, nRequiredIntermediateVariables, w, shim_logger,
                NULL);
    if (!w->real) { free(w); return NULL; }
    return (fmi3Instance)w;
}

FMI3_Export void fmi3FreeInstance(fmi3Instance c) {
    static fmi3FreeInstanceTYPE *f = NULL;
    static fmi3FreeFMUStateTYPE *free_state = NULL;
    if (!f) f = (fmi3FreeInstanceTYPE *)shim_sym("fmi3FreeInstance");
    if (!free_state) free_state = real_free_state();
    if (!c) return;
    W *w = (W *)c;
    if (f && !w->dead) {                   /* after a fatal, leak instead (item 3) */
        for (size_t i = 0; free_state && i < w->states.n; i++) free_state(w->real, &w->states.items[i]);
        f(w->real);
    }
    free(w->states.items);
    free(c);
}

FMI3_Export fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[]) {
    (void)n; (void)cat;
    if (!c) return fmi3Error;
    ((W *)c)->logging_on = on;             /* the wrapper keeps logging: see the header, item 5 */
    return fmi3OK;
}

static fmi3Status hand_start_time(W *w, fmi3Float64 t0) {
    static fmi3SetFloat64TYPE *set = NULL;
    if (!set) set = (fmi3SetFloat64TYPE *)shim_sym("fmi3SetFloat64");
    if (!set) return fmi3Fatal;
    const fmi3ValueReference vr = START_TIME_VR;
    w->worst = fmi3OK;
    fmi3Status r = set(w->real, &vr, 1, &t0, 1);
    if (w->worst > r) r = w->worst;
    if (r == fmi3Fatal) w->dead = 1;
    return r;
}
FWDC(fmi3EnterInitializationMode, (fmi3Instance c, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0, fmi3Boolean sd,
                                   fmi3Float64 t1), (R, td, tol, t0, sd, t1),
     fmi3Status handed = hand_start_time(w, t0);
     if (handed > fmi3Warning) return handed;)
FWD(fmi3ExitInitializationMode, (fmi3Instance c), (R))
FWD(fmi3EnterConfigurationMode, (fmi3Instance c), (R))
FWD(fmi3ExitConfigurationMode, (fmi3Instance c), (R))
FWD(fmi3EnterStepMode, (fmi3Instance c), (R))
FWD(fmi3Terminate, (fmi3Instance c), (R))
FWDC(fmi3Reset, (fmi3Instance c), (R), w->fx.header = NULL; w->fx_seen = 0;)  /* a new slave publishes anew */
FWDC(fmi3DoStep, (fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean nsp, fmi3Boolean *event,
                  fmi3Boolean *terminate, fmi3Boolean *early, fmi3Float64 *last), (R, t, h, nsp, event, terminate, early, last),
     if (!event || !terminate || !early || !last)
         return refuse(w, "fmi3DoStep: eventHandlingNeeded, terminateSimulation, earlyReturn and lastSuccessfulTime "
                          "must not be NULL");
     *event = fmi3False; *terminate = fmi3False; *early = fmi3False;
     if (fx_step(&w->fx, t, h)) { *last = t + h; return fmi3OK; })  /* completed by the slave later (item 8) */
/* the wrapper answers these with a logged fmi3Error itself */
FWD(fmi3GetDirectionalDerivative, (fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[],
                                   size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 d[], size_t nd),
    (R, u, nu, k, nk, s, ns, d, nd))
FWD(fmi3GetOutputDerivatives, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 o[],
                               fmi3Float64 v[], size_t nv), (R, vr, nvr, o, v, nv))

/* refused without calling the wrapper (item 2) */
#define REFUSE_CALL(c, text) refuse((W *)(c), "%s", text)
#include "fmi3_refused.h"
