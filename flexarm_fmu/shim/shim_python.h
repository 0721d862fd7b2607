/* shim_python.h - what the FMI 2.0 shim (fmu_shim.c, pythonfmu 0.7.0) and the FMI 3.0 shim (fmu_shim3.c,
 * pythonfmu3 0.3.4) share: loading libpython and the real wrapper, the interpreter's life, the order of
 * teardown at process exit, the set of FMU state handles an instance created, and reading the `problem` of a
 * decoded state. Included by exactly one .c file per shim: everything here is static, so two shims in one
 * process (two FMUs, or an FMI 2.0 and an FMI 3.0 FMU) keep their own copies.
 *
 * Both wrappers have no NEEDED entry for libpython and expect the Py* symbols to be global already (true
 * inside a Python process, false in a C/C++ host -> "undefined symbol: _Py_NoneStruct"). On first use a shim
 *   1. if Py_IsInitialized is not visible globally, dlopen()s libpython with RTLD_NOW|RTLD_GLOBAL
 *      (path: $FMU_LIBPYTHON, else the build-time absolute path, else the soname via the loader path),
 *      and, if PYTHONHOME is unset, sets it to the build-time sys.base_prefix;
 *      RTLD_GLOBAL is what lets numpy / math extension modules resolve PyFloat_Type etc.;
 *   2. starts Python if nobody has (below, a);
 *   3. dlopen()s the real wrapper <dir-of-this-.so>/<id>.pythonfmu.so with RTLD_NOW|RTLD_LOCAL and looks its
 *      functions up by name (shim_sym).
 *
 * Process teardown. Both wrappers keep the interpreter in a file-scope `std::shared_ptr<PyState> pyState`
 * (PySlaveInstance.cpp) AND reset it from `__attribute__((destructor)) onLibraryUnload()` ->
 * `finalizePythonInterpreter() { pyState = nullptr; }`. On exit() glibc first runs the __cxa_atexit entries
 * (the shared_ptr's static destructor: drops the last reference, ~PyState -> Py_Finalize, operator delete of
 * the 128-byte control block) and only then _dl_fini -> onLibraryUnload, whose `pyState = nullptr` releases the
 * stale control-block pointer again: a use-after-free decrement of the freed chunk's use_count, i.e. of the
 * malloc free-list `bk` pointer. The next free() that walks that bin aborts ("free(): corrupted unsorted
 * chunks", seen in libgfortran's close_units with pythonfmu 0.7.0). Whether it aborts depends only on heap
 * state. pythonfmu3's PyState also starts Python on a thread of its own and finalises it there. The shim
 * therefore
 *   a. starts Python itself when the host has not (Py_InitializeEx(0) + PyEval_SaveThread, before the wrapper
 *      is loaded), so the wrapper's PyState always finds an initialised interpreter and never owns/finalises
 *      it (pythonfmu3's PyState thread then ends at once);
 *   b. registers an atexit handler *after* loading the wrapper (atexit is LIFO, so it runs before the
 *      wrapper's static destructor) that calls the wrapper's exported finalizePythonInterpreter() while the
 *      shared_ptr is still alive; the later static destructor and onLibraryUnload then see an empty pointer;
 *   c. in that handler, if (a) started Python, finalises it once (Py_FinalizeEx). The shim is linked with
 *      -z nodelete, so this runs only at process exit, never when a host dlclose()s one FMU while another
 *      still uses the interpreter.
 * Inside a Python process (fmpy) Python is already initialised: (a) and (c) do nothing, (b) only drops the
 * wrapper's PyState (which owns no interpreter) and never calls into Python.
 */
#ifndef FLEXARM_SHIM_PYTHON_H
#define FLEXARM_SHIM_PYTHON_H

#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <stdarg.h>
#include <string.h>
#include <wchar.h>

#ifndef LIBPYTHON_PATH
#define LIBPYTHON_PATH ""
#endif
#ifndef PYTHONHOME_DEFAULT
#define PYTHONHOME_DEFAULT ""
#endif
#ifndef LIBPYTHON_SONAME
#define LIBPYTHON_SONAME "libpython3.so"
#endif
#ifndef BUILD_PYTHON
#define BUILD_PYTHON ""                       /* "X.Y" of the building interpreter */
#endif
#define PORTABLE_ADVICE "build the FMU with `flexarm build --portable`, which carries its own Python"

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
    /* (b) reset the wrapper's static shared_ptr<PyState> while it is still alive (see header) */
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

/* (a) start the interpreter ourselves (if nobody has), the way the wrappers' PyState would, minus signal handlers */
static int start_python(void) {
    py_int_void is_init = (py_int_void)pysym("Py_IsInitialized");
    if (!is_init) {
        snprintf(g_err, sizeof g_err, "fmu_shim: Py_IsInitialized not found after loading libpython");
        return -1;
    }
    if (is_init()) {                       /* a Python process or a host that embeds Python: not ours */
        /* the wrapper is compiled against BUILD_PYTHON's ABI: another X.Y would run it on wrong structures */
        const char *(*get_version)(void) = (const char *(*)(void))pysym("Py_GetVersion");
        const char *v = get_version ? get_version() : "";
        size_t n = strlen(BUILD_PYTHON);
        if (n && (strncmp(v, BUILD_PYTHON, n) != 0 || (v[n] >= '0' && v[n] <= '9'))) {
            snprintf(g_err, sizeof g_err, "fmu_shim: this FMU was built for Python %s and the host runs Python %.20s; "
                     "run it from a Python %s host with the packages of resources/requirements.txt, or "
                     PORTABLE_ADVICE, BUILD_PYTHON, v, BUILD_PYTHON);
            return -1;
        }
        return 0;
    }
    void (*set_name)(const wchar_t *) = (void (*)(const wchar_t *))pysym("Py_SetProgramName");
    void (*init_ex)(int) = (void (*)(int))pysym("Py_InitializeEx");
    py_ptr_void save = (py_ptr_void)pysym("PyEval_SaveThread");
    if (!init_ex || !save) {
        snprintf(g_err, sizeof g_err, "fmu_shim: Py_InitializeEx/PyEval_SaveThread not found in libpython");
        return -1;
    }
    if (set_name) set_name(L"./PythonFMU");   /* as both wrappers do */
    init_ex(0);                               /* 0: leave the host's signal handlers alone */
    if (!is_init()) {
        snprintf(g_err, sizeof g_err, "fmu_shim: Py_InitializeEx failed");
        return -1;
    }
    g_py_main_ts = save();                    /* release the GIL: the wrappers use PyGILState_Ensure per call */
    return 0;
}

static void load_all(void) {
    if (!dlsym(RTLD_DEFAULT, "Py_IsInitialized")) {
        const char *cands[3] = {getenv("FMU_LIBPYTHON"), LIBPYTHON_PATH, LIBPYTHON_SONAME};
        void *py = NULL;
        for (int i = 0; i < 3 && !py; i++)
            if (cands[i] && cands[i][0]) py = dlopen(cands[i], RTLD_NOW | RTLD_GLOBAL);
        if (!py) {
            snprintf(g_err, sizeof g_err, "fmu_shim: cannot load libpython (%s): %s; this FMU needs Python %s with the "
                     "packages of resources/requirements.txt, or " PORTABLE_ADVICE, LIBPYTHON_PATH, dlerror(), BUILD_PYTHON);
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

/* the real wrapper's function `name` (NULL, with the reason on stderr, if the wrapper could not be loaded) */
static void *shim_sym(const char *name) {
    pthread_once(&g_once, load_all);
    if (!g_real) {
        fprintf(stderr, "%s\n", g_err);
        return NULL;
    }
    return dlsym(g_real, name);
}

/* The FMU state handles one instance created and has not freed (the wrappers' handles are PyObject pointers:
 * a handle the shim does not know is never passed on). */
typedef struct {
    void **items;
    size_t n, cap;
} StateSet;

static int state_index(const StateSet *set, const void *s) {
    for (size_t i = 0; i < set->n; i++) if (set->items[i] == s) return (int)i;
    return -1;
}

static int state_add(StateSet *set, void *s) {
    if (set->n == set->cap) {
        size_t cap = set->cap ? 2 * set->cap : 8;
        void **grown = realloc(set->items, cap * sizeof *grown);
        if (!grown) return -1;
        set->items = grown;
        set->cap = cap;
    }
    set->items[set->n++] = s;
    return 0;
}

static void state_drop(StateSet *set, int i) { set->items[i] = set->items[--set->n]; }

/* The `problem` text of a state object the slave decoded from bytes (NULL: none), copied into buf. The slave's
 * _fmu_state_from_bytes (flexarm_fmu.state_format) runs without an instance to log to, so a refusal comes back
 * as a state object carrying the reason; Python C API, resolved at run time like the rest. */
static const char *state_problem(void *s, char *buf, size_t size) {
    int (*ensure)(void) = (int (*)(void))pysym("PyGILState_Ensure");
    void (*release)(int) = (void (*)(int))pysym("PyGILState_Release");
    void *(*getattr)(void *, const char *) = (void *(*)(void *, const char *))pysym("PyObject_GetAttrString");
    const char *(*utf8)(void *) = (const char *(*)(void *))pysym("PyUnicode_AsUTF8");
    void (*decref)(void *) = (void (*)(void *))pysym("Py_DecRef");
    void (*clear)(void) = (void (*)(void))pysym("PyErr_Clear");
    if (!ensure || !release || !getattr || !utf8 || !decref || !clear) return NULL;
    const char *found = NULL;
    int gil = ensure();
    void *problem = getattr(s, "problem");
    if (problem) {
        const char *text = utf8(problem);  /* NULL for None (not a str) */
        if (text) { snprintf(buf, size, "%s", text); found = buf; }
        decref(problem);
    }
    clear();
    release(gil);
    return found;
}

/* n values passed as NULL arrays (the wrappers would read or write them) */
#define NULLS(n, a, b) ((n) > 0 && (!(a) || !(b)))

#endif
