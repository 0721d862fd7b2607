/* fmu_shim.c - drop-in binaries/linux64/<id>.so for pythonfmu FMUs.
 *
 * pythonfmu's libpythonfmu-export.so has no NEEDED entry for libpython and expects the Py* symbols to be
 * global already (true inside a Python process, false in a C/C++ host -> "undefined symbol: _Py_NoneStruct").
 * This shim, on first use:
 *   1. if Py_IsInitialized is not visible globally, dlopen()s libpython with RTLD_NOW|RTLD_GLOBAL
 *      (path: $FMU_LIBPYTHON, else the build-time absolute path, else the soname via the loader path),
 *      and, if PYTHONHOME is unset, sets it to the build-time sys.base_prefix,
 *   2. dlopen()s the real wrapper <dir-of-this-.so>/<id>.pythonfmu.so with RTLD_NOW|RTLD_LOCAL,
 *   3. forwards every fmi2* call to it, wrapping the component: the shim's own logger callback records the worst
 *      status the slave logged (Fmi2Slave.log(msg, Fmi2Status.error)) during a call, and the call returns
 *      max(real status, worst logged status). That lets a pythonfmu setter reject a value with fmi2Error.
 *   4. after an fmi2Fatal, refuses further calls and skips the real fmi2FreeInstance (pythonfmu double free).
 *   5. checks what pythonfmu would dereference blindly and answers fmi2Error with a log line instead: a NULL
 *      component, NULL arrays with n > 0, NULL callbacks or resources, a Model Exchange instantiation, and the
 *      FMU state handles: it keeps the handles this instance created (fmi2GetFMUstate, fmi2DeSerializeFMUstate)
 *      and refuses any other (NULL, freed, another instance's) in fmi2SetFMUstate, fmi2FreeFMUstate and the
 *      serialisation calls; fmi2FreeFMUstate sets the handle to NULL (a second free is then a no-op, FMI 2.0),
 *      fmi2FreeInstance frees the handles still held, fmi2SerializeFMUstate checks the buffer size.
 *      Bytes that fmi2DeSerializeFMUstate refuses come back from the slave as a state object with a `problem`
 *      text (flexarm_fmu.state_format, decoded without an instance to log to): the shim reads it (Python C
 *      API, resolved at run time like the rest), logs it, frees the object and returns fmi2Error.
 *   6. runs the wrapper with logging always on, so that the worst status is seen even when the host switched
 *      logging off, and forwards to the host's logger what it asked for: everything with logging on, warnings
 *      and worse with logging off (log categories are not filtered).
 * RTLD_GLOBAL for libpython is what lets numpy / math extension modules resolve PyFloat_Type etc.
 *
 * Process teardown. pythonfmu 0.7.0 keeps the interpreter in a file-scope `std::shared_ptr<PyState> pyState`
 * (PySlaveInstance.cpp) AND resets it from `__attribute__((destructor)) onLibraryUnload()` ->
 * `finalizePythonInterpreter() { pyState = nullptr; }`. On exit() glibc first runs the __cxa_atexit entries
 * (the shared_ptr's static destructor: drops the last reference, ~PyState -> Py_Finalize, operator delete of
 * the 128-byte control block) and only then _dl_fini -> onLibraryUnload, whose `pyState = nullptr` releases the
 * stale control-block pointer again: a use-after-free decrement of the freed chunk's use_count, i.e. of the
 * malloc free-list `bk` pointer. The next free() that walks that bin aborts ("free(): corrupted unsorted
 * chunks", seen in libgfortran's close_units). Whether it aborts depends only on heap state, so it showed up
 * with the controller (scipy) and both FMUs, not the plant alone, with or without fmi2FreeInstance.
 * The shim therefore
 *   a. starts Python itself when the host has not (Py_InitializeEx(0) + PyEval_SaveThread, before pythonfmu
 *      is loaded), so pythonfmu's PyState always finds an initialised interpreter and never owns/finalises it;
 *   b. registers an atexit handler *after* loading the wrapper (atexit is LIFO, so it runs before the
 *      wrapper's static destructor) that calls the wrapper's exported finalizePythonInterpreter() while the
 *      shared_ptr is still alive; the later static destructor and onLibraryUnload then see an empty pointer;
 *   c. in that handler, if (a) started Python, finalises it once (Py_FinalizeEx). The shim is linked with
 *      -z nodelete, so this runs only at process exit, never when a host dlclose()s one FMU while another
 *      still uses the interpreter.
 * Inside a Python process (fmpy) Python is already initialised: (a) and (c) do nothing, (b) only drops the
 * wrapper's PyState (which owns no interpreter) and never calls into Python.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <stdarg.h>
#include <string.h>
#include <wchar.h>
#include "fmi2Functions.h"

#ifndef LIBPYTHON_PATH
#define LIBPYTHON_PATH ""
#endif
#ifndef PYTHONHOME_DEFAULT
#define PYTHONHOME_DEFAULT ""
#endif
#ifndef LIBPYTHON_SONAME
#define LIBPYTHON_SONAME "libpython3.so"
#endif

static void *g_real = NULL;
static char g_err[2048] = "";
static pthread_once_t g_once = PTHREAD_ONCE_INIT;

/* libpython entry points, resolved at run time (the shim is not linked against libpython) */
typedef int (*py_int_void)(void);
typedef void *(*py_ptr_void)(void);
static void *g_py_main_ts = NULL;      /* main thread state saved by PyEval_SaveThread; non-NULL: we own Python */
static void (*g_real_finalize)(void) = NULL;   /* the wrapper's finalizePythonInterpreter() */

static void *pysym(const char *name) { return dlsym(RTLD_DEFAULT, name); }

static void shim_atexit(void) {
    /* (b) reset pythonfmu's static shared_ptr<PyState> while it is still alive (see header) */
    if (g_real_finalize) { g_real_finalize(); g_real_finalize = NULL; }
    /* (c) finalise the interpreter this shim started, once */
    if (g_py_main_ts) {
        py_int_void is_init = (py_int_void)pysym("Py_IsInitialized");
        void (*restore)(void *) = (void (*)(void *))pysym("PyEval_RestoreThread");
        py_int_void fin = (py_int_void)pysym("Py_FinalizeEx");
        void *ts = g_py_main_ts;
        g_py_main_ts = NULL;
        if (is_init && restore && fin && is_init()) {
            fflush(NULL);
            restore(ts);
            fin();
        }
    }
}

/* (a) start the interpreter ourselves (if nobody has), the way pythonfmu's PyState would, minus signal handlers */
static int start_python(void) {
    py_int_void is_init = (py_int_void)pysym("Py_IsInitialized");
    if (!is_init) {
        snprintf(g_err, sizeof g_err, "fmu_shim: Py_IsInitialized not found after loading libpython");
        return -1;
    }
    if (is_init()) return 0;               /* a Python process or a host that embeds Python: not ours */
    void (*set_name)(const wchar_t *) = (void (*)(const wchar_t *))pysym("Py_SetProgramName");
    void (*init_ex)(int) = (void (*)(int))pysym("Py_InitializeEx");
    py_ptr_void save = (py_ptr_void)pysym("PyEval_SaveThread");
    if (!init_ex || !save) {
        snprintf(g_err, sizeof g_err, "fmu_shim: Py_InitializeEx/PyEval_SaveThread not found in libpython");
        return -1;
    }
    if (set_name) set_name(L"./PythonFMU");   /* as pythonfmu does */
    init_ex(0);                               /* 0: leave the host's signal handlers alone */
    if (!is_init()) {
        snprintf(g_err, sizeof g_err, "fmu_shim: Py_InitializeEx failed");
        return -1;
    }
    g_py_main_ts = save();                    /* release the GIL: pythonfmu uses PyGILState_Ensure per call */
    return 0;
}

static void load_all(void) {
    if (!dlsym(RTLD_DEFAULT, "Py_IsInitialized")) {
        const char *cands[3] = {getenv("FMU_LIBPYTHON"), LIBPYTHON_PATH, LIBPYTHON_SONAME};
        void *py = NULL;
        for (int i = 0; i < 3 && !py; i++)
            if (cands[i] && cands[i][0]) py = dlopen(cands[i], RTLD_NOW | RTLD_GLOBAL);
        if (!py) {
            snprintf(g_err, sizeof g_err, "fmu_shim: cannot load libpython (%s): %s", LIBPYTHON_PATH, dlerror());
            return;
        }
        /* We are about to be the ones who start Python (start_python() below). Without PYTHONHOME the
         * embedded interpreter derives its prefix from "python3" on $PATH (e.g. /usr/bin/python3 -> Debian's
         * stdlib, mismatched with this libpython). Pin it to the building interpreter's base prefix. */
        if (!getenv("PYTHONHOME") && PYTHONHOME_DEFAULT[0]) setenv("PYTHONHOME", PYTHONHOME_DEFAULT, 0);
    }
    Dl_info info;
    if (!dladdr((void *)&load_all, &info) || !info.dli_fname) {
        snprintf(g_err, sizeof g_err, "fmu_shim: dladdr failed");
        return;
    }
    char path[4096];
    snprintf(path, sizeof path, "%s", info.dli_fname);
    size_t n = strlen(path);
    if (n > 3 && strcmp(path + n - 3, ".so") == 0) path[n - 3] = '\0';
    strncat(path, ".pythonfmu.so", sizeof path - strlen(path) - 1);
    if (start_python() != 0) return;
    g_real = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!g_real) {
        snprintf(g_err, sizeof g_err, "fmu_shim: cannot load %s: %s", path, dlerror());
        return;
    }
    /* after dlopen(g_real): LIFO, so this runs before the wrapper's static destructors */
    g_real_finalize = (void (*)(void))dlsym(g_real, "finalizePythonInterpreter");
    atexit(shim_atexit);
}

static void *sym(const char *name) {
    pthread_once(&g_once, load_all);
    if (!g_real) {
        fprintf(stderr, "%s\n", g_err);
        return NULL;
    }
    return dlsym(g_real, name);
}


typedef struct {
    fmi2Component real;
    fmi2CallbackFunctions cb;          /* copy given to the real wrapper, logger/env replaced */
    fmi2CallbackFunctions orig;
    fmi2Status worst;
    int dead;                          /* a call returned fmi2Fatal: pythonfmu already released the Python object */
    int logging_on;                    /* the host's fmi2Instantiate / fmi2SetDebugLogging choice */
    char name[256];                    /* instance name, for the shim's own log lines */
    fmi2FMUstate *states;              /* the FMU state handles this instance created and has not freed */
    size_t n_states, cap_states;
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

static int state_index(W *w, fmi2FMUstate s) {
    for (size_t i = 0; i < w->n_states; i++) if (w->states[i] == s) return (int)i;
    return -1;
}

static int state_add(W *w, fmi2FMUstate s) {
    if (w->n_states == w->cap_states) {
        size_t cap = w->cap_states ? 2 * w->cap_states : 8;
        fmi2FMUstate *grown = realloc(w->states, cap * sizeof *grown);
        if (!grown) return -1;
        w->states = grown;
        w->cap_states = cap;
    }
    w->states[w->n_states++] = s;
    return 0;
}

static void state_drop(W *w, int i) { w->states[i] = w->states[--w->n_states]; }

#define NULLS(n, a, b) ((n) > 0 && (!(a) || !(b)))
#define FWD0(ret, name, errval)                                              \
    FMI2_Export ret name(void) {                                             \
        static ret (*f)(void) = NULL;                                        \
        if (!f) f = (ret(*)(void))sym(#name);                                \
        return f ? f() : errval;                                             \
    }
/* params: full parameter list starting with fmi2Component c; args: argument list after the component;
 * check: statements run before the call (they may return a refusal) */
#define FWDC(name, params, args, check)                                      \
    FMI2_Export fmi2Status name params {                                     \
        static name##TYPE *f = NULL;                                         \
        if (!f) f = (name##TYPE *)sym(#name);                                \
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
    if (!f) f = (fmi2InstantiateTYPE *)sym("fmi2Instantiate");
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
    if (!f) f = (fmi2FreeInstanceTYPE *)sym("fmi2FreeInstance");
    if (!free_state) free_state = (fmi2FreeFMUstateTYPE *)sym("fmi2FreeFMUstate");
    if (!c) return;
    W *w = (W *)c;
    /* pythonfmu 0.7.0 frees the Python object when it reports fmi2Fatal and frees it again in
     * fmi2FreeInstance -> heap corruption / random segfaults later. After a fatal, leak instead. */
    if (f && !w->dead) {
        for (size_t i = 0; free_state && i < w->n_states; i++) free_state(w->real, &w->states[i]);
        f(w->real);
    }
    free(w->states);
    free(c);
}

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)n; (void)cat;
    if (!c) return fmi2Error;
    ((W *)c)->logging_on = on != fmi2False;   /* the wrapper keeps logging: see the header, item 6 */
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
    if (state_index(w, s) < 0) return refuse(w, fn ": FMU state %p was not created by this instance or was freed", (void *)(s));

static fmi2FreeFMUstateTYPE *real_free_state(void) {
    static fmi2FreeFMUstateTYPE *f = NULL;
    if (!f) f = (fmi2FreeFMUstateTYPE *)sym("fmi2FreeFMUstate");
    return f;
}

/* a new handle from the wrapper: kept if the call succeeded, freed otherwise (pythonfmu hands out None) */
static fmi2Status adopt_state(W *w, fmi2Status r, fmi2FMUstate fresh, fmi2FMUstate *s, const char *fn) {
    fmi2FreeFMUstateTYPE *free_state = real_free_state();
    if (r > fmi2Warning || !fresh) {
        if (fresh && free_state) free_state(w->real, &fresh);
        return r > fmi2Warning ? r : refuse(w, "%s: no state was created", fn);
    }
    int old = *s ? state_index(w, *s) : -1;
    if (old >= 0) {                        /* FMI 2.0: a non-NULL *FMUstate is overwritten (reused) */
        if (free_state) free_state(w->real, s);
        state_drop(w, old);
    }
    if (state_add(w, fresh) != 0) {
        if (free_state) free_state(w->real, &fresh);
        return refuse(w, "%s: out of memory", fn);
    }
    *s = fresh;
    return r;
}

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    static fmi2GetFMUstateTYPE *f = NULL;
    if (!f) f = (fmi2GetFMUstateTYPE *)sym("fmi2GetFMUstate");
    if (!c) return fmi2Error;
    W *w = (W *)c;
    if (!f || w->dead) return fmi2Fatal;
    if (!s) return refuse(w, "fmi2GetFMUstate: the FMUstate pointer is NULL");
    if (*s && state_index(w, *s) < 0)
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
    int i = state_index(w, *s);
    if (i < 0) return refuse(w, "fmi2FreeFMUstate: FMU state %p was not created by this instance or was freed", (void *)*s);
    fmi2FreeFMUstateTYPE *f = real_free_state();
    if (!f) return fmi2Fatal;
    f(w->real, s);
    state_drop(w, i);
    *s = NULL;
    return fmi2OK;
}

FWDC(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *n), (R, s, n),
     KNOWN_STATE("fmi2SerializedFMUstateSize", s)
     if (!n) return refuse(w, "fmi2SerializedFMUstateSize: the size pointer is NULL");)

FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    static fmi2SerializeFMUstateTYPE *f = NULL;
    if (!f) f = (fmi2SerializeFMUstateTYPE *)sym("fmi2SerializeFMUstate");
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

/* the `problem` text of a state object the slave decoded (NULL: none), copied into buf; Python C API */
static const char *state_problem(fmi2FMUstate s, char *buf, size_t size) {
    int (*ensure)(void) = (int (*)(void))pysym("PyGILState_Ensure");
    void (*release)(int) = (void (*)(int))pysym("PyGILState_Release");
    void *(*getattr)(void *, const char *) = (void *(*)(void *, const char *))pysym("PyObject_GetAttrString");
    const char *(*utf8)(void *) = (const char *(*)(void *))pysym("PyUnicode_AsUTF8");
    void (*decref)(void *) = (void (*)(void *))pysym("Py_DecRef");
    void (*clear)(void) = (void (*)(void))pysym("PyErr_Clear");
    if (!ensure || !release || !getattr || !utf8 || !decref || !clear) return NULL;
    const char *found = NULL;
    int gil = ensure();
    void *problem = getattr((void *)s, "problem");
    if (problem) {
        const char *text = utf8(problem);  /* NULL for None (not a str) */
        if (text) { snprintf(buf, size, "%s", text); found = buf; }
        decref(problem);
    }
    clear();
    release(gil);
    return found;
}

FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    static fmi2DeSerializeFMUstateTYPE *f = NULL;
    if (!f) f = (fmi2DeSerializeFMUstateTYPE *)sym("fmi2DeSerializeFMUstate");
    if (!c) return fmi2Error;
    W *w = (W *)c;
    if (!f || w->dead) return fmi2Fatal;
    if (!s) return refuse(w, "fmi2DeSerializeFMUstate: the FMUstate pointer is NULL");
    if (n > 0 && !b) return refuse(w, "fmi2DeSerializeFMUstate: the byte array is NULL");
    if (*s && state_index(w, *s) < 0)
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
