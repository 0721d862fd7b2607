/* fmu_proxy.c - binaries/linux64/<id>.so of a portable FMI 2.0 FMU: the slave runs out of the host's process.
 *
 * The FMU carries its own Python (resources/runtime/python: libpython, the standard library and the packages
 * the slave imports) and the in-process FMU binary it would otherwise ship (resources/runtime/fmu/<id>.so, the
 * libpython shim fmu_shim.c, beside pythonfmu's <id>.pythonfmu.so). fmi2Instantiate starts the runtime server
 * (resources/runtime/bin/fmu-server, fmu_server.c) as a process of its own with that Python, connected by a
 * Unix socket pair (proxy_process.h); every fmi2 call is one request and one reply (proxy_wire.h). So:
 *   - the host needs no Python, and a Python host of any version keeps its own interpreter and packages: the
 *     FMU's interpreter never shares a process (or its symbols) with the host's;
 *   - when the runtime dies, the call that finds it gone returns fmi2Error with a log line naming the exit
 *     status or signal, and so does every later call; the host is never signalled or hung;
 *   - what the host hands over is checked here before it is sent: NULL component, NULL arrays with n > 0, and
 *     the buffer sizes; FMU state handles are the runtime's own and are checked there (fmu_shim.c);
 *   - fmi2GetReal of computed outputs and fmi2SetReal of inputs are answered here when the slave allows it,
 *     from the mirror of its block that comes with every reply (proxy_process.h): a co-simulation step then
 *     costs one round trip, its fmi2DoStep. */
#include "proxy_process.h"
#include "fmi2Functions.h"

typedef struct {
    Runtime rt;
    fmi2CallbackFunctions cb;
    char name[256];
    char **strings;                      /* fmi2GetString's results: valid until the next call */
    char *string_text;
} P;

static void host_log(void *owner, int status, const char *category, const char *message) {
    P *p = owner;
    if (p->cb.logger) p->cb.logger(p->cb.componentEnvironment, p->name, (fmi2Status)status, category, "%s", message);
}

static fmi2Status refuse(P *p, const char *fmt, ...) {
    char buf[1024];
    va_list ap; va_start(ap, fmt); vsnprintf(buf, sizeof buf, fmt, ap); va_end(ap);
    host_log(p, fmi2Error, "logStatusError", buf);
    return fmi2Error;
}

static fmi2Status call(P *p, const char *fn) { return (fmi2Status)runtime_call(&p->rt, fn, fmi2Pending); }

/* begin a request; NULL component: the caller returns fmi2Error */
#define BEGIN(op) if (!c) return fmi2Error; P *p = (P *)c; buf_begin(&p->rt.out, op)
#define NULL_ARRAYS(fn, n, a, b) if ((n) > 0 && (!(a) || !(b))) return refuse(p, fn ": NULL value reference or value array for %zu variables", (size_t)(n))

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

static void free_proxy(P *p) {
    runtime_close(&p->rt);
    free(p->strings); free(p->string_text);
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
    p->cb = *functions;
    p->rt.owner = p;
    p->rt.log = host_log;
    snprintf(p->name, sizeof p->name, "%s", name);
    char err[8192];
    if (runtime_start(&p->rt, err, sizeof err)) {
        refuse(p, "fmi2Instantiate: %s", err);
        free_proxy(p);
        return NULL;
    }
    buf_begin(&p->rt.out, OP_INSTANTIATE);
    put_str(&p->rt.out, name); put_str(&p->rt.out, guid); put_str(&p->rt.out, resources);
    put_i32(&p->rt.out, fmuType); put_i32(&p->rt.out, visible); put_i32(&p->rt.out, loggingOn);
    if (call(p, "fmi2Instantiate") > fmi2Warning) { free_proxy(p); return NULL; }
    return (fmi2Component)p;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    P *p = (P *)c;
    if (!p->rt.dead) {
        buf_begin(&p->rt.out, OP_FREE_INSTANCE);
        call(p, "fmi2FreeInstance");
    }
    free_proxy(p);
}

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    BEGIN(OP_SET_DEBUG_LOGGING);
    if (n > 0 && !cat) return refuse(p, "fmi2SetDebugLogging: NULL categories for %zu categories", n);
    put_i32(&p->rt.out, on);
    put_u32(&p->rt.out, (uint32_t)n);
    for (size_t i = 0; i < n; i++) put_str(&p->rt.out, cat[i]);
    return call(p, "fmi2SetDebugLogging");
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0,
                                           fmi2Boolean sd, fmi2Real t1) {
    BEGIN(OP_SETUP_EXPERIMENT);
    put_i32(&p->rt.out, td); put_f64(&p->rt.out, tol); put_f64(&p->rt.out, t0); put_i32(&p->rt.out, sd); put_f64(&p->rt.out, t1);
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
    const void *items = get_items(&p->rt.rd, n, size);
    if (!items) return refuse(p, "the FMU's runtime sent %zu values short", n);
    memcpy(v, items, n * size);
    return st;
}

/* ``served``: a Real call answered from the mirror of the slave's block (proxy_process.h), else nothing */
#define GETTER(fn, op, T, served)                                                               \
    FMI2_Export fmi2Status fn(fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[]) { \
        BEGIN(op);                                                                              \
        NULL_ARRAYS(#fn, n, vr, v);                                                             \
        served                                                                                  \
        if (too_many(p, #fn, n)) return fmi2Error;                                              \
        put_u32(&p->rt.out, (uint32_t)n);                                                          \
        buf_put(&p->rt.out, vr, n * sizeof *vr);                                                   \
        return take(p, call(p, #fn), v, n, sizeof(T));                                          \
    }
GETTER(fmi2GetReal, OP_GET_REAL, fmi2Real, if (mirror_get(&p->rt, vr, n, v)) return fmi2OK;)
GETTER(fmi2GetInteger, OP_GET_INTEGER, fmi2Integer, )
GETTER(fmi2GetBoolean, OP_GET_BOOLEAN, fmi2Boolean, )

#define SETTER(fn, op, T, served)                                                                     \
    FMI2_Export fmi2Status fn(fmi2Component c, const fmi2ValueReference vr[], size_t n, const T v[]) { \
        BEGIN(op);                                                                                    \
        NULL_ARRAYS(#fn, n, vr, v);                                                                   \
        served                                                                                        \
        if (too_many(p, #fn, n)) return fmi2Error;                                                    \
        put_u32(&p->rt.out, (uint32_t)n);                                                                \
        buf_put(&p->rt.out, vr, n * sizeof *vr);                                                         \
        buf_put(&p->rt.out, v, n * sizeof(T));                                                           \
        return call(p, #fn);                                                                          \
    }
SETTER(fmi2SetReal, OP_SET_REAL, fmi2Real, if (mirror_set(&p->rt, vr, n, v)) return fmi2OK;)
SETTER(fmi2SetInteger, OP_SET_INTEGER, fmi2Integer, )
SETTER(fmi2SetBoolean, OP_SET_BOOLEAN, fmi2Boolean, )

FMI2_Export fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    BEGIN(OP_GET_STRING);
    NULL_ARRAYS("fmi2GetString", n, vr, v);
    if (too_many(p, "fmi2GetString", n)) return fmi2Error;
    put_u32(&p->rt.out, (uint32_t)n);
    buf_put(&p->rt.out, vr, n * sizeof *vr);
    fmi2Status st = call(p, "fmi2GetString");
    if (st > fmi2Warning) return st;
    /* copy the strings out of the reply: they must stay valid until the next call */
    size_t start = p->rt.rd.off, total = 0;
    for (size_t i = 0; i < n; i++) { uint32_t k = get_u32(&p->rt.rd); get_items(&p->rt.rd, k, 1); total += k + 1; }
    if (p->rt.rd.bad) return refuse(p, "fmi2GetString: the FMU's runtime sent %zu strings short", n);
    char **strings = realloc(p->strings, (n ? n : 1) * sizeof *strings);
    if (strings) p->strings = strings;
    char *text = realloc(p->string_text, total ? total : 1);
    if (text) p->string_text = text;
    if (!strings || !text) return refuse(p, "fmi2GetString: out of memory");
    p->rt.rd.off = start;
    for (size_t i = 0; i < n; i++) {
        uint32_t k = get_u32(&p->rt.rd);
        memcpy(text, get_items(&p->rt.rd, k, 1), k);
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
    put_u32(&p->rt.out, (uint32_t)n);
    buf_put(&p->rt.out, vr, n * sizeof *vr);
    for (size_t i = 0; i < n; i++) put_str(&p->rt.out, v[i]);
    return call(p, "fmi2SetString");
}

#include "fmi2_names.h"
#include "proxy_state.h"

FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                                    const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                                    fmi2Real df[]) {
    BEGIN(OP_DIRECTIONAL_DERIVATIVE);
    NULL_ARRAYS("fmi2GetDirectionalDerivative", nu, u, dv);
    NULL_ARRAYS("fmi2GetDirectionalDerivative", nz, z, df);
    if (too_many(p, "fmi2GetDirectionalDerivative", nu + nz)) return fmi2Error;
    put_u32(&p->rt.out, (uint32_t)nu); buf_put(&p->rt.out, u, nu * sizeof *u);
    put_u32(&p->rt.out, (uint32_t)nz); buf_put(&p->rt.out, z, nz * sizeof *z);
    buf_put(&p->rt.out, dv, nu * sizeof *dv);
    return take(p, call(p, "fmi2GetDirectionalDerivative"), df, nz, sizeof *df);
}

FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                   const fmi2Integer o[], const fmi2Real v[]) {
    BEGIN(OP_SET_INPUT_DERIVATIVES);
    NULL_ARRAYS("fmi2SetRealInputDerivatives", n, vr, v);
    NULL_ARRAYS("fmi2SetRealInputDerivatives", n, o, v);
    if (too_many(p, "fmi2SetRealInputDerivatives", n)) return fmi2Error;
    put_u32(&p->rt.out, (uint32_t)n);
    buf_put(&p->rt.out, vr, n * sizeof *vr); buf_put(&p->rt.out, o, n * sizeof *o); buf_put(&p->rt.out, v, n * sizeof *v);
    return call(p, "fmi2SetRealInputDerivatives");
}

FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                    const fmi2Integer o[], fmi2Real v[]) {
    BEGIN(OP_GET_OUTPUT_DERIVATIVES);
    NULL_ARRAYS("fmi2GetRealOutputDerivatives", n, vr, v);
    NULL_ARRAYS("fmi2GetRealOutputDerivatives", n, o, v);
    if (too_many(p, "fmi2GetRealOutputDerivatives", n)) return fmi2Error;
    put_u32(&p->rt.out, (uint32_t)n);
    buf_put(&p->rt.out, vr, n * sizeof *vr); buf_put(&p->rt.out, o, n * sizeof *o);
    return take(p, call(p, "fmi2GetRealOutputDerivatives"), v, n, sizeof *v);
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nsp) {
    BEGIN(OP_DO_STEP);
    put_f64(&p->rt.out, t); put_f64(&p->rt.out, h); put_i32(&p->rt.out, nsp);
    return call(p, "fmi2DoStep");
}

#define STATUS_GETTER(fn, op, T, get)                                                          \
    FMI2_Export fmi2Status fn(fmi2Component c, const fmi2StatusKind k, T *v) {                 \
        BEGIN(op);                                                                             \
        if (!v) return refuse(p, #fn ": the value pointer is NULL");                           \
        put_i32(&p->rt.out, k);                                                                   \
        fmi2Status st = call(p, #fn);                                                          \
        T value = (T)get(&p->rt.rd);                                                              \
        if (st <= fmi2Warning && !p->rt.rd.bad) *v = value;                                       \
        return st;                                                                             \
    }
STATUS_GETTER(fmi2GetStatus, OP_GET_STATUS, fmi2Status, get_i32)
STATUS_GETTER(fmi2GetRealStatus, OP_GET_REAL_STATUS, fmi2Real, get_f64)
STATUS_GETTER(fmi2GetIntegerStatus, OP_GET_INTEGER_STATUS, fmi2Integer, get_i32)
STATUS_GETTER(fmi2GetBooleanStatus, OP_GET_BOOLEAN_STATUS, fmi2Boolean, get_i32)

FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    BEGIN(OP_GET_STRING_STATUS);
    if (!v) return refuse(p, "fmi2GetStringStatus: the value pointer is NULL");
    put_i32(&p->rt.out, k);
    fmi2Status st = call(p, "fmi2GetStringStatus");
    if (st > fmi2Warning) return st;
    uint32_t n = get_u32(&p->rt.rd);
    const char *s = get_items(&p->rt.rd, n, 1);
    char *copy = realloc(p->string_text, n + 1);
    if (!s || !copy) return refuse(p, "fmi2GetStringStatus: no string in the reply");
    p->string_text = copy;
    memcpy(copy, s, n);
    copy[n] = '\0';
    *v = copy;
    return st;
}
