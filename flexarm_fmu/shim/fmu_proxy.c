/* fmu_proxy.c - binaries/linux64/<id>.so of a portable FMI 2.0 FMU: the slave runs out of the host's process.
 *
 * The FMU carries its own Python (resources/runtime/python: libpython, the standard library and the packages
 * the slave imports) and the in-process FMU binary it would otherwise ship (resources/runtime/fmu/<id>.so, the
 * libpython shim fmu_shim.c, beside pythonfmu's <id>.pythonfmu.so). fmi2Instantiate starts the runtime server
 * (resources/runtime/bin/fmu-server, fmu_server.c) as a process of its own with that Python, connected by a
 * Unix socket pair; every fmi2 call is one request and one reply (proxy_wire.h). So:
 *   - the host needs no Python, and a Python host of any version keeps its own interpreter and packages: the
 *     FMU's interpreter never shares a process (or its symbols) with the host's;
 *   - when the runtime dies, the call that finds it gone returns fmi2Error with a log line naming the exit
 *     status or signal, and so does every later call; the host is never signalled (MSG_NOSIGNAL) or hung;
 *   - what the host hands over is checked here before it is sent: NULL component, NULL arrays with n > 0, and
 *     the buffer sizes; FMU state handles are the runtime's own and are checked there (fmu_shim.c);
 *   - the server's environment is the host's without PYTHON*, NUMBA_*, FMU_LIBPYTHON, LD_PRELOAD and
 *     LD_LIBRARY_PATH (a host that preloads its own libpython, as pythonfmu's README suggests, must not hand it
 *     to the FMU), plus the bundled interpreter's PYTHONHOME and library folder; its standard output goes to
 *     the host's standard error.
 * The server may lack its executable bit (zip extractors drop it): then it is started through the dynamic
 * loader, which needs none. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <signal.h>
#include <spawn.h>
#include <stdarg.h>
#include <stdio.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include "proxy_wire.h"
#include "fmi2Functions.h"

#ifndef LIBPYTHON_SONAME
#define LIBPYTHON_SONAME "libpython3.so"
#endif
#define DYNAMIC_LOADER "/lib64/ld-linux-x86-64.so.2"
#ifndef REPLY_SPIN_NS
#define REPLY_SPIN_NS 200000         /* how long the proxy polls for a reply before it blocks (proxy_wire.h) */
#endif

extern char **environ;

typedef struct {
    int fd;
    pid_t pid;
    int dead;                            /* the runtime process is gone: every call is refused */
    fmi2CallbackFunctions cb;
    char name[256];
    Buf out, in;
    Rd rd;
    char **strings;                      /* fmi2GetString's results: valid until the next call */
    char *string_text;
} P;

static void say(P *p, fmi2Status st, const char *fmt, ...) {
    char buf[2048];
    va_list ap; va_start(ap, fmt); vsnprintf(buf, sizeof buf, fmt, ap); va_end(ap);
    if (p->cb.logger) p->cb.logger(p->cb.componentEnvironment, p->name, st,
                                   st >= fmi2Error ? "logStatusError" : "logStatusWarning", "%s", buf);
}

static fmi2Status refuse(P *p, const char *fmt, ...) {
    char buf[1024];
    va_list ap; va_start(ap, fmt); vsnprintf(buf, sizeof buf, fmt, ap); va_end(ap);
    say(p, fmi2Error, "%s", buf);
    return fmi2Error;
}

/* the runtime's end: its exit status, reaped within ~1 s (it may still be exiting) */
static void describe_end(P *p, char *why, size_t n) {
    int status = 0;
    pid_t got = 0;
    for (int i = 0; i < 100 && got == 0; i++) {
        got = waitpid(p->pid, &status, WNOHANG);
        if (got == 0) { struct timespec ts = {0, 10000000}; nanosleep(&ts, NULL); }
    }
    if (got == p->pid && WIFSIGNALED(status)) snprintf(why, n, "was killed by signal %d", WTERMSIG(status));
    else if (got == p->pid) snprintf(why, n, "exited with status %d", WEXITSTATUS(status));
    else snprintf(why, n, "closed its connection");
    if (got == p->pid) p->pid = 0;
}

/* send p->out, forward LOG replies to the host's logger, return the RESULT's status (p->rd then at its outputs) */
static fmi2Status call(P *p, const char *fn) {
    if (p->dead) return refuse(p, "%s: the FMU's runtime process ended earlier; free this instance", fn);
    if (send_msg(p->fd, &p->out) == 0) {
        for (;;) {
            int code = recv_msg(p->fd, &p->in, &p->rd, REPLY_SPIN_NS);
            if (code == REPLY_LOG) {
                int32_t st = get_i32(&p->rd);
                uint32_t k = get_u32(&p->rd);
                const char *cat = get_items(&p->rd, k, 1);
                char category[256];
                snprintf(category, sizeof category, "%.*s", cat ? (int)k : 0, cat ? cat : "");
                uint32_t m = get_u32(&p->rd);
                const char *msg = get_items(&p->rd, m, 1);
                if (p->cb.logger && !p->rd.bad)
                    p->cb.logger(p->cb.componentEnvironment, p->name, (fmi2Status)st, category, "%.*s", (int)m, msg);
                continue;
            }
            if (code == REPLY_RESULT) {
                int32_t st = get_i32(&p->rd);
                return st >= fmi2OK && st <= fmi2Pending ? (fmi2Status)st : fmi2Error;
            }
            break;
        }
    }
    p->dead = 1;
    char why[128];
    int pid = (int)p->pid;
    describe_end(p, why, sizeof why);
    return refuse(p, "%s: the FMU's runtime process (pid %d) %s", fn, pid, why);
}

/* begin a request; NULL component: the caller returns fmi2Error */
#define BEGIN(op) if (!c) return fmi2Error; P *p = (P *)c; buf_begin(&p->out, op)
#define NULL_ARRAYS(fn, n, a, b) if ((n) > 0 && (!(a) || !(b))) return refuse(p, fn ": NULL value reference or value array for %zu variables", (size_t)(n))

static int self_path(char *out, size_t n) {
    Dl_info info;
    if (!dladdr((void *)&self_path, &info) || !info.dli_fname) return -1;
    snprintf(out, n, "%s", info.dli_fname);
    return 0;
}

/* the server's environment: the host's, less what would point the bundled Python elsewhere, plus its home */
#define ENV_ENTRY 4500
static char **server_environment(const char *home, const char *libpython, char h[ENV_ENTRY], char l[ENV_ENTRY],
                                 char d[ENV_ENTRY]) {
    size_t n = 0;
    while (environ && environ[n]) n++;
    char **env = calloc(n + 6, sizeof *env);
    if (!env) return NULL;
    size_t k = 0;
    for (size_t i = 0; i < n; i++) {
        const char *e = environ[i];
        if (!strncmp(e, "PYTHON", 6) || !strncmp(e, "NUMBA_", 6) || !strncmp(e, "LD_PRELOAD=", 11)
            || !strncmp(e, "LD_LIBRARY_PATH=", 16) || !strncmp(e, "FMU_LIBPYTHON=", 14)) continue;
        env[k++] = (char *)e;
    }
    snprintf(h, ENV_ENTRY, "PYTHONHOME=%s", home);
    snprintf(l, ENV_ENTRY, "FMU_LIBPYTHON=%s", libpython);
    snprintf(d, ENV_ENTRY, "LD_LIBRARY_PATH=%s/lib", home);   /* the libraries the bundle carries */
    env[k++] = h;
    env[k++] = l;
    env[k++] = d;
    env[k++] = "PYTHONNOUSERSITE=1";
    env[k++] = "PYTHONDONTWRITEBYTECODE=1";
    return env;
}

static pid_t start_server(const char *so, int child_fd, char *err, size_t errn) {
    char root[4096], server[4300], inner[4400], home[4300], libpython[4400], fd[16];
    snprintf(root, sizeof root, "%s", so);
    for (int up = 0; up < 3; up++) {              /* <root>/binaries/linux64/<id>.so */
        char *slash = strrchr(root, '/');
        if (!slash) { snprintf(err, errn, "cannot find the FMU's root from %s", so); return -1; }
        *slash = '\0';
    }
    const char *id = strrchr(so, '/') + 1;
    snprintf(server, sizeof server, "%s/resources/runtime/bin/fmu-server", root);
    snprintf(inner, sizeof inner, "%s/resources/runtime/fmu/%s", root, id);
    snprintf(home, sizeof home, "%s/resources/runtime/python", root);
    snprintf(libpython, sizeof libpython, "%s/lib/%s", home, LIBPYTHON_SONAME);
    snprintf(fd, sizeof fd, "%d", 3);
    struct stat st;
    if (stat(server, &st) || stat(inner, &st) || stat(libpython, &st)) {
        snprintf(err, errn, "the FMU's runtime is incomplete: %s, %s or %s is missing", server, inner, libpython);
        return -1;
    }
    if (access(server, X_OK)) chmod(server, 0755);   /* best effort; else the loader starts it */
    int direct = access(server, X_OK) == 0;
    char *argv_direct[] = {server, fd, inner, NULL};
    char *argv_loader[] = {DYNAMIC_LOADER, server, fd, inner, NULL};
    char home_entry[ENV_ENTRY], libpython_entry[ENV_ENTRY], path_entry[ENV_ENTRY];
    char **env = server_environment(home, libpython, home_entry, libpython_entry, path_entry);
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_adddup2(&actions, child_fd, 3);
    posix_spawn_file_actions_adddup2(&actions, 2, 1);
    pid_t pid = -1;
    int rc = env ? posix_spawn(&pid, direct ? server : DYNAMIC_LOADER, &actions, NULL,
                               direct ? argv_direct : argv_loader, env) : ENOMEM;
    posix_spawn_file_actions_destroy(&actions);
    free(env);
    if (rc) { snprintf(err, errn, "cannot start %s: %s", server, strerror(rc)); return -1; }
    return pid;
}

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

static void free_proxy(P *p) {
    if (p->fd >= 0) close(p->fd);
    if (p->pid > 0) {                                   /* it exits on EOF; reap it, kill it if it lingers */
        int status;
        pid_t got = 0;
        for (int i = 0; i < 200 && (got = waitpid(p->pid, &status, WNOHANG)) == 0; i++) {
            struct timespec ts = {0, 10000000}; nanosleep(&ts, NULL);
        }
        if (got == 0) { kill(p->pid, SIGKILL); waitpid(p->pid, &status, 0); }
    }
    free(p->out.p); free(p->in.p); free(p->strings); free(p->string_text);
    free(p);
}

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                                          fmi2String resources, const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn) {
    if (!functions || !functions->logger) return NULL;    /* FMI 2.0: the logger is mandatory */
    const char *name = instanceName ? instanceName : "";
    if (fmuType != fmi2CoSimulation || !resources || !guid) {
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                          "fmi2Instantiate: %s", fmuType != fmi2CoSimulation
                          ? "this FMU supports co-simulation only (fmuType must be fmi2CoSimulation)"
                          : "fmuResourceLocation and fmuGUID must not be NULL");
        return NULL;
    }
    P *p = calloc(1, sizeof *p);
    if (!p) return NULL;
    p->fd = -1;
    p->cb = *functions;
    snprintf(p->name, sizeof p->name, "%s", name);
    char so[4096], err[8192];
    int fds[2];
    if (self_path(so, sizeof so)) { refuse(p, "fmi2Instantiate: cannot find this FMU's binary (dladdr)"); free_proxy(p); return NULL; }
    if (socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, fds)) {
        refuse(p, "fmi2Instantiate: socketpair: %s", strerror(errno));
        free_proxy(p);
        return NULL;
    }
    p->pid = start_server(so, fds[1], err, sizeof err);
    close(fds[1]);
    p->fd = fds[0];
    if (p->pid < 0) {
        p->pid = 0;
        refuse(p, "fmi2Instantiate: %s", err);
        free_proxy(p);
        return NULL;
    }
    buf_begin(&p->out, OP_INSTANTIATE);
    put_str(&p->out, name); put_str(&p->out, guid); put_str(&p->out, resources);
    put_i32(&p->out, fmuType); put_i32(&p->out, visible); put_i32(&p->out, loggingOn);
    if (call(p, "fmi2Instantiate") > fmi2Warning) { free_proxy(p); return NULL; }
    return (fmi2Component)p;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    P *p = (P *)c;
    if (!p->dead) {
        buf_begin(&p->out, OP_FREE_INSTANCE);
        call(p, "fmi2FreeInstance");
    }
    free_proxy(p);
}

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    BEGIN(OP_SET_DEBUG_LOGGING);
    if (n > 0 && !cat) return refuse(p, "fmi2SetDebugLogging: NULL categories for %zu categories", n);
    put_i32(&p->out, on);
    put_u32(&p->out, (uint32_t)n);
    for (size_t i = 0; i < n; i++) put_str(&p->out, cat[i]);
    return call(p, "fmi2SetDebugLogging");
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0,
                                           fmi2Boolean sd, fmi2Real t1) {
    BEGIN(OP_SETUP_EXPERIMENT);
    put_i32(&p->out, td); put_f64(&p->out, tol); put_f64(&p->out, t0); put_i32(&p->out, sd); put_f64(&p->out, t1);
    return call(p, "fmi2SetupExperiment");
}

#define PLAIN(fn, op) FMI2_Export fmi2Status fn(fmi2Component c) { BEGIN(op); return call(p, #fn); }
PLAIN(fmi2EnterInitializationMode, OP_ENTER_INITIALIZATION)
PLAIN(fmi2ExitInitializationMode, OP_EXIT_INITIALIZATION)
PLAIN(fmi2Terminate, OP_TERMINATE)
PLAIN(fmi2Reset, OP_RESET)
PLAIN(fmi2CancelStep, OP_CANCEL_STEP)

static int too_many(P *p, const char *fn, size_t n) {
    if (n <= WIRE_MAX_MESSAGE / 16) return 0;
    refuse(p, "%s: %zu values is more than this FMU has", fn, n);
    return 1;
}

/* the n values of a RESULT (item size bytes each) into v */
static fmi2Status take(P *p, fmi2Status st, void *v, size_t n, size_t size) {
    if (st > fmi2Warning) return st;
    const void *items = get_items(&p->rd, n, size);
    if (!items) return refuse(p, "the FMU's runtime sent %zu values short", n);
    memcpy(v, items, n * size);
    return st;
}

#define GETTER(fn, op, T)                                                                       \
    FMI2_Export fmi2Status fn(fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[]) { \
        BEGIN(op);                                                                              \
        NULL_ARRAYS(#fn, n, vr, v);                                                             \
        if (too_many(p, #fn, n)) return fmi2Error;                                              \
        put_u32(&p->out, (uint32_t)n);                                                          \
        buf_put(&p->out, vr, n * sizeof *vr);                                                   \
        return take(p, call(p, #fn), v, n, sizeof(T));                                          \
    }
GETTER(fmi2GetReal, OP_GET_REAL, fmi2Real)
GETTER(fmi2GetInteger, OP_GET_INTEGER, fmi2Integer)
GETTER(fmi2GetBoolean, OP_GET_BOOLEAN, fmi2Boolean)

#define SETTER(fn, op, T)                                                                             \
    FMI2_Export fmi2Status fn(fmi2Component c, const fmi2ValueReference vr[], size_t n, const T v[]) { \
        BEGIN(op);                                                                                    \
        NULL_ARRAYS(#fn, n, vr, v);                                                                   \
        if (too_many(p, #fn, n)) return fmi2Error;                                                    \
        put_u32(&p->out, (uint32_t)n);                                                                \
        buf_put(&p->out, vr, n * sizeof *vr);                                                         \
        buf_put(&p->out, v, n * sizeof(T));                                                           \
        return call(p, #fn);                                                                          \
    }
SETTER(fmi2SetReal, OP_SET_REAL, fmi2Real)
SETTER(fmi2SetInteger, OP_SET_INTEGER, fmi2Integer)
SETTER(fmi2SetBoolean, OP_SET_BOOLEAN, fmi2Boolean)

FMI2_Export fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    BEGIN(OP_GET_STRING);
    NULL_ARRAYS("fmi2GetString", n, vr, v);
    if (too_many(p, "fmi2GetString", n)) return fmi2Error;
    put_u32(&p->out, (uint32_t)n);
    buf_put(&p->out, vr, n * sizeof *vr);
    fmi2Status st = call(p, "fmi2GetString");
    if (st > fmi2Warning) return st;
    /* copy the strings out of the reply: they must stay valid until the next call */
    size_t start = p->rd.off, total = 0;
    for (size_t i = 0; i < n; i++) { uint32_t k = get_u32(&p->rd); get_items(&p->rd, k, 1); total += k + 1; }
    if (p->rd.bad) return refuse(p, "fmi2GetString: the FMU's runtime sent %zu strings short", n);
    char **strings = realloc(p->strings, (n ? n : 1) * sizeof *strings);
    if (strings) p->strings = strings;
    char *text = realloc(p->string_text, total ? total : 1);
    if (text) p->string_text = text;
    if (!strings || !text) return refuse(p, "fmi2GetString: out of memory");
    p->rd.off = start;
    for (size_t i = 0; i < n; i++) {
        uint32_t k = get_u32(&p->rd);
        memcpy(text, get_items(&p->rd, k, 1), k);
        text[k] = '\0';
        v[i] = text;
        text += k + 1;
    }
    return st;
}

FMI2_Export fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    BEGIN(OP_SET_STRING);
    NULL_ARRAYS("fmi2SetString", n, vr, v);
    if (too_many(p, "fmi2SetString", n)) return fmi2Error;
    for (size_t i = 0; i < n; i++) if (!v[i]) return refuse(p, "fmi2SetString: value %zu is NULL", i);
    put_u32(&p->out, (uint32_t)n);
    buf_put(&p->out, vr, n * sizeof *vr);
    for (size_t i = 0; i < n; i++) put_str(&p->out, v[i]);
    return call(p, "fmi2SetString");
}

/* FMU state handles are the runtime's own pointers, passed through and checked there */
static fmi2Status state_call(fmi2Component c, int op, fmi2FMUstate *s, const char *fn) {
    BEGIN(op);
    if (!s) return refuse(p, "%s: the FMUState pointer is NULL", fn);
    put_u64(&p->out, (uint64_t)(uintptr_t)*s);
    fmi2Status st = call(p, fn);
    uint64_t handle = get_u64(&p->rd);
    if (!p->rd.bad && st != fmi2Fatal && !p->dead) *s = (fmi2FMUstate)(uintptr_t)handle;
    return st;
}
FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return state_call(c, OP_GET_STATE, s, "fmi2GetFMUstate"); }
FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    if (c && (!s || !*s)) return fmi2OK;                  /* FMI 2.0: a NULL state is ignored */
    return state_call(c, OP_FREE_STATE, s, "fmi2FreeFMUstate");
}
FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    BEGIN(OP_SET_STATE);
    put_u64(&p->out, (uint64_t)(uintptr_t)s);
    return call(p, "fmi2SetFMUstate");
}
FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    BEGIN(OP_STATE_SIZE);
    if (!n) return refuse(p, "fmi2SerializedFMUstateSize: the size pointer is NULL");
    put_u64(&p->out, (uint64_t)(uintptr_t)s);
    fmi2Status st = call(p, "fmi2SerializedFMUstateSize");
    uint64_t size = get_u64(&p->rd);
    if (st <= fmi2Warning && !p->rd.bad) *n = (size_t)size;
    return st;
}
FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    BEGIN(OP_SERIALIZE_STATE);
    if (n > 0 && !b) return refuse(p, "fmi2SerializeFMUstate: the buffer is NULL");
    put_u64(&p->out, (uint64_t)(uintptr_t)s);
    put_u64(&p->out, n);
    fmi2Status st = call(p, "fmi2SerializeFMUstate");
    if (st > fmi2Warning) return st;
    uint64_t k = get_u64(&p->rd);
    const void *bytes = get_items(&p->rd, (size_t)k, 1);
    if (!bytes || k > n) return refuse(p, "fmi2SerializeFMUstate: the FMU's runtime sent %llu bytes for a buffer of %zu",
                                       (unsigned long long)k, n);
    memcpy(b, bytes, (size_t)k);
    return st;
}
FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    BEGIN(OP_DESERIALIZE_STATE);
    if (!s) return refuse(p, "fmi2DeSerializeFMUstate: the FMUState pointer is NULL");
    if (n > 0 && !b) return refuse(p, "fmi2DeSerializeFMUstate: the byte array is NULL");
    if (n > WIRE_MAX_MESSAGE / 2) return refuse(p, "fmi2DeSerializeFMUstate: %zu bytes is not a state of this FMU", n);
    put_u64(&p->out, (uint64_t)(uintptr_t)*s);
    put_u64(&p->out, n);
    buf_put(&p->out, b, n);
    fmi2Status st = call(p, "fmi2DeSerializeFMUstate");
    uint64_t handle = get_u64(&p->rd);
    if (st <= fmi2Warning && !p->rd.bad) *s = (fmi2FMUstate)(uintptr_t)handle;
    return st;
}

FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                                    const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                                    fmi2Real df[]) {
    BEGIN(OP_DIRECTIONAL_DERIVATIVE);
    NULL_ARRAYS("fmi2GetDirectionalDerivative", nu, u, dv);
    NULL_ARRAYS("fmi2GetDirectionalDerivative", nz, z, df);
    if (too_many(p, "fmi2GetDirectionalDerivative", nu + nz)) return fmi2Error;
    put_u32(&p->out, (uint32_t)nu); buf_put(&p->out, u, nu * sizeof *u);
    put_u32(&p->out, (uint32_t)nz); buf_put(&p->out, z, nz * sizeof *z);
    buf_put(&p->out, dv, nu * sizeof *dv);
    return take(p, call(p, "fmi2GetDirectionalDerivative"), df, nz, sizeof *df);
}

FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                   const fmi2Integer o[], const fmi2Real v[]) {
    BEGIN(OP_SET_INPUT_DERIVATIVES);
    NULL_ARRAYS("fmi2SetRealInputDerivatives", n, vr, v);
    NULL_ARRAYS("fmi2SetRealInputDerivatives", n, o, v);
    if (too_many(p, "fmi2SetRealInputDerivatives", n)) return fmi2Error;
    put_u32(&p->out, (uint32_t)n);
    buf_put(&p->out, vr, n * sizeof *vr); buf_put(&p->out, o, n * sizeof *o); buf_put(&p->out, v, n * sizeof *v);
    return call(p, "fmi2SetRealInputDerivatives");
}

FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                    const fmi2Integer o[], fmi2Real v[]) {
    BEGIN(OP_GET_OUTPUT_DERIVATIVES);
    NULL_ARRAYS("fmi2GetRealOutputDerivatives", n, vr, v);
    NULL_ARRAYS("fmi2GetRealOutputDerivatives", n, o, v);
    if (too_many(p, "fmi2GetRealOutputDerivatives", n)) return fmi2Error;
    put_u32(&p->out, (uint32_t)n);
    buf_put(&p->out, vr, n * sizeof *vr); buf_put(&p->out, o, n * sizeof *o);
    return take(p, call(p, "fmi2GetRealOutputDerivatives"), v, n, sizeof *v);
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nsp) {
    BEGIN(OP_DO_STEP);
    put_f64(&p->out, t); put_f64(&p->out, h); put_i32(&p->out, nsp);
    return call(p, "fmi2DoStep");
}

#define STATUS_GETTER(fn, op, T, get)                                                          \
    FMI2_Export fmi2Status fn(fmi2Component c, const fmi2StatusKind k, T *v) {                 \
        BEGIN(op);                                                                             \
        if (!v) return refuse(p, #fn ": the value pointer is NULL");                           \
        put_i32(&p->out, k);                                                                   \
        fmi2Status st = call(p, #fn);                                                          \
        T value = (T)get(&p->rd);                                                              \
        if (st <= fmi2Warning && !p->rd.bad) *v = value;                                       \
        return st;                                                                             \
    }
STATUS_GETTER(fmi2GetStatus, OP_GET_STATUS, fmi2Status, get_i32)
STATUS_GETTER(fmi2GetRealStatus, OP_GET_REAL_STATUS, fmi2Real, get_f64)
STATUS_GETTER(fmi2GetIntegerStatus, OP_GET_INTEGER_STATUS, fmi2Integer, get_i32)
STATUS_GETTER(fmi2GetBooleanStatus, OP_GET_BOOLEAN_STATUS, fmi2Boolean, get_i32)

FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    BEGIN(OP_GET_STRING_STATUS);
    if (!v) return refuse(p, "fmi2GetStringStatus: the value pointer is NULL");
    put_i32(&p->out, k);
    fmi2Status st = call(p, "fmi2GetStringStatus");
    if (st > fmi2Warning) return st;
    uint32_t n = get_u32(&p->rd);
    const char *s = get_items(&p->rd, n, 1);
    char *copy = realloc(p->string_text, n + 1);
    if (!s || !copy) return refuse(p, "fmi2GetStringStatus: no string in the reply");
    p->string_text = copy;
    memcpy(copy, s, n);
    copy[n] = '\0';
    *v = copy;
    return st;
}
