/* fmu_proxy3.c - binaries/x86_64-linux/<id>.so of a portable FMI 3.0 FMU: the slave runs out of the host's
 * process. The FMI 3.0 counterpart of fmu_proxy.c: fmi3InstantiateCoSimulation starts the runtime server
 * (resources/runtime/bin/fmu-server, fmu_server3.c, proxy_process.h), which runs the in-process FMI 3.0 binary
 * (resources/runtime/fmu/<id>.so: fmu_shim3.c and pythonfmu3's <id>.pythonfmu.so) on the FMU's own Python;
 * every forwarded call is one request and one reply (proxy_wire.h). What the host hands over is checked here
 * before it is sent (NULL instance, NULL arrays with n > 0, the DoStep output pointers, buffer sizes); the
 * functions the in-process shim refuses are refused here alike, without a round trip (fmi3_refused.h); FMU
 * state handles are the runtime's own and are checked there. fmi3GetFloat64 of computed outputs and
 * fmi3SetFloat64 of inputs are answered from the mirror of the slave's block where it allows
 * (proxy_process.h), as in fmu_proxy.c. */
#include "proxy_process.h"
#include "fmi3Functions.h"

typedef struct {
    Runtime rt;
    fmi3InstanceEnvironment env;         /* the host's, for its logMessage */
    fmi3LogMessageCallback log;          /* the host's logMessage (FMI 3.0 allows NULL) */
    char **strings;                      /* fmi3GetString's results: valid until the next call */
    char *string_text;
} P;

static void host_log(void *owner, int status, const char *category, const char *message) {
    P *p = owner;
    if (p->log) p->log(p->env, (fmi3Status)status, category, message);
}

static fmi3Status refuse(P *p, const char *fmt, ...) {
    char buf[1024];
    va_list ap; va_start(ap, fmt); vsnprintf(buf, sizeof buf, fmt, ap); va_end(ap);
    host_log(p, fmi3Error, "logStatusError", buf);
    return fmi3Error;
}

static fmi3Status call(P *p, const char *fn) { return (fmi3Status)runtime_call(&p->rt, fn, fmi3Fatal); }

#define BEGIN(op) if (!c) return fmi3Error; P *p = (P *)c; buf_begin(&p->rt.out, op)
#define NULL_ARRAYS(fn, n, a, b) if ((n) > 0 && (!(a) || !(b))) return refuse(p, "%s: NULL value reference or value array for %zu variables", fn, (size_t)(n))
#define TOO_MANY(fn, n) if ((n) > WIRE_MAX_MESSAGE / 16) return refuse(p, "%s: %zu values is more than this FMU has", fn, (size_t)(n))

FMI3_Export const char *fmi3GetVersion(void) { return fmi3Version; }

static void free_proxy(P *p) {
    runtime_close(&p->rt);
    free(p->strings); free(p->string_text);
    free(p);
}

FMI3_Export fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
    const fmi3ValueReference requiredIntermediateVariables[], size_t nRequiredIntermediateVariables,
    fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage,
    fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)intermediateUpdate;              /* no intermediate variables: never called */
    if (!instanceName || !instantiationToken || !resourcePath ||
        (nRequiredIntermediateVariables > 0 && !requiredIntermediateVariables)) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: instanceName, instantiationToken and resourcePath must not be "
                       "NULL (nor requiredIntermediateVariables with nRequiredIntermediateVariables > 0)");
        return NULL;
    }
    P *p = calloc(1, sizeof *p);
    if (!p) return NULL;
    p->env = instanceEnvironment;
    p->log = logMessage;
    p->rt.owner = p;
    p->rt.log = host_log;
    char err[8192];
    if (nRequiredIntermediateVariables > WIRE_MAX_MESSAGE / 16 || runtime_start(&p->rt, err, sizeof err)) {
        refuse(p, "fmi3InstantiateCoSimulation: %s", nRequiredIntermediateVariables > WIRE_MAX_MESSAGE / 16
               ? "too many requiredIntermediateVariables" : err);
        free_proxy(p);
        return NULL;
    }
    buf_begin(&p->rt.out, OP3_INSTANTIATE);
    put_str(&p->rt.out, instanceName); put_str(&p->rt.out, instantiationToken); put_str(&p->rt.out, resourcePath);
    put_i32(&p->rt.out, visible); put_i32(&p->rt.out, loggingOn); put_i32(&p->rt.out, eventModeUsed);
    put_i32(&p->rt.out, earlyReturnAllowed);
    put_u32(&p->rt.out, (uint32_t)nRequiredIntermediateVariables);
    buf_put(&p->rt.out, requiredIntermediateVariables,
            nRequiredIntermediateVariables * sizeof *requiredIntermediateVariables);
    if (call(p, "fmi3InstantiateCoSimulation") > fmi3Warning) { free_proxy(p); return NULL; }
    return (fmi3Instance)p;
}

FMI3_Export void fmi3FreeInstance(fmi3Instance c) {
    if (!c) return;
    P *p = (P *)c;
    if (!p->rt.dead) {
        buf_begin(&p->rt.out, OP_FREE_INSTANCE);
        call(p, "fmi3FreeInstance");
    }
    free_proxy(p);
}

FMI3_Export fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[]) {
    BEGIN(OP_SET_DEBUG_LOGGING);
    if (n > 0 && !cat) return refuse(p, "fmi3SetDebugLogging: NULL categories for %zu categories", n);
    TOO_MANY("fmi3SetDebugLogging", n);
    put_i32(&p->rt.out, on);
    put_u32(&p->rt.out, (uint32_t)n);
    for (size_t i = 0; i < n; i++) put_str(&p->rt.out, cat[i]);
    return call(p, "fmi3SetDebugLogging");
}

FMI3_Export fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0,
                                                   fmi3Boolean sd, fmi3Float64 t1) {
    BEGIN(OP3_ENTER_INITIALIZATION);
    put_i32(&p->rt.out, td); put_f64(&p->rt.out, tol); put_f64(&p->rt.out, t0); put_i32(&p->rt.out, sd);
    put_f64(&p->rt.out, t1);
    return call(p, "fmi3EnterInitializationMode");
}

#define PLAIN(fn, op) FMI3_Export fmi3Status fn(fmi3Instance c) { BEGIN(op); return call(p, #fn); }
PLAIN(fmi3ExitInitializationMode, OP_EXIT_INITIALIZATION)
PLAIN(fmi3EnterConfigurationMode, OP3_ENTER_CONFIGURATION)
PLAIN(fmi3ExitConfigurationMode, OP3_EXIT_CONFIGURATION)
PLAIN(fmi3EnterStepMode, OP3_ENTER_STEP)
PLAIN(fmi3Terminate, OP_TERMINATE)
PLAIN(fmi3Reset, OP_RESET)

FMI3_Export fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean nsp, fmi3Boolean *event,
                                  fmi3Boolean *terminate, fmi3Boolean *early, fmi3Float64 *last) {
    BEGIN(OP3_DO_STEP);
    if (!event || !terminate || !early || !last)
        return refuse(p, "fmi3DoStep: eventHandlingNeeded, terminateSimulation, earlyReturn and lastSuccessfulTime "
                         "must not be NULL");
    put_f64(&p->rt.out, t); put_f64(&p->rt.out, h); put_i32(&p->rt.out, nsp);
    fmi3Status st = call(p, "fmi3DoStep");
    int32_t e = get_i32(&p->rt.rd), te = get_i32(&p->rt.rd), er = get_i32(&p->rt.rd);
    double l = get_f64(&p->rt.rd);
    *event = p->rt.rd.bad ? fmi3False : e != 0;
    *terminate = p->rt.rd.bad ? fmi3False : te != 0;
    *early = p->rt.rd.bad ? fmi3False : er != 0;
    if (!p->rt.rd.bad) *last = l;
    return st;
}

/* get/set of n values of a type (item size bytes, 0: strings) */
static fmi3Status get_values(fmi3Instance c, const char *fn, int type, const fmi3ValueReference vr[], size_t nvr,
                             void *v, size_t nv) {
    BEGIN(OP3_GET_VALUES);
    NULL_ARRAYS(fn, nvr, vr, v);
    if (type == VT_FLOAT64 && nv == nvr && mirror_get(&p->rt, vr, nvr, v)) return fmi3OK;  /* the mirror */
    TOO_MANY(fn, nvr > nv ? nvr : nv);
    put_i32(&p->rt.out, type);
    put_u32(&p->rt.out, (uint32_t)nvr);
    buf_put(&p->rt.out, vr, nvr * sizeof *vr);
    put_u64(&p->rt.out, nv);
    fmi3Status st = call(p, fn);
    if (st > fmi3Warning) return st;
    if (type != VT_STRING) {
        const void *items = get_items(&p->rt.rd, nv, VT_SIZE[type]);
        if (!items) return refuse(p, "%s: the FMU's runtime sent %zu values short", fn, nv);
        memcpy(v, items, nv * VT_SIZE[type]);
        return st;
    }
    size_t start = p->rt.rd.off, total = 0;     /* strings: copied out, valid until the next call */
    for (size_t i = 0; i < nv; i++) { uint32_t k = get_u32(&p->rt.rd); get_items(&p->rt.rd, k, 1); total += k + 1; }
    if (p->rt.rd.bad) return refuse(p, "%s: the FMU's runtime sent %zu strings short", fn, nv);
    char **strings = realloc(p->strings, (nv ? nv : 1) * sizeof *strings);
    if (strings) p->strings = strings;
    char *text = realloc(p->string_text, total ? total : 1);
    if (text) p->string_text = text;
    if (!strings || !text) return refuse(p, "%s: out of memory", fn);
    p->rt.rd.off = start;
    for (size_t i = 0; i < nv; i++) {
        uint32_t k = get_u32(&p->rt.rd);
        memcpy(text, get_items(&p->rt.rd, k, 1), k);
        text[k] = '\0';
        ((fmi3String *)v)[i] = text;
        text += k + 1;
    }
    return st;
}

static fmi3Status set_values(fmi3Instance c, const char *fn, int type, const fmi3ValueReference vr[], size_t nvr,
                             const void *v, size_t nv) {
    BEGIN(OP3_SET_VALUES);
    NULL_ARRAYS(fn, nvr, vr, v);
    if (type == VT_FLOAT64 && nv == nvr && mirror_set(&p->rt, vr, nvr, v)) return fmi3OK;
    TOO_MANY(fn, nvr > nv ? nvr : nv);
    put_i32(&p->rt.out, type);
    put_u32(&p->rt.out, (uint32_t)nvr);
    buf_put(&p->rt.out, vr, nvr * sizeof *vr);
    put_u64(&p->rt.out, nv);
    if (type == VT_STRING) {
        for (size_t i = 0; i < nv; i++) {
            const char *s = ((const fmi3String *)v)[i];
            if (!s) return refuse(p, "%s: value %zu is NULL", fn, i);
            put_str(&p->rt.out, s);
        }
    } else {
        buf_put(&p->rt.out, v, nv * VT_SIZE[type]);
    }
    return call(p, fn);
}

#define VALUES(T, code)                                                                                        \
    FMI3_Export fmi3Status fmi3Get##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3##T v[],    \
                                      size_t nv) { return get_values(c, "fmi3Get" #T, code, vr, nvr, v, nv); }   \
    FMI3_Export fmi3Status fmi3Set##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,               \
                                      const fmi3##T v[], size_t nv) { return set_values(c, "fmi3Set" #T, code, vr, nvr, v, nv); }
VALUES(Float64, VT_FLOAT64)
VALUES(Int32, VT_INT32)
VALUES(Int64, VT_INT64)
VALUES(UInt64, VT_UINT64)
VALUES(Boolean, VT_BOOLEAN)
VALUES(String, VT_STRING)

#include "fmi3_names.h"
#include "proxy_state.h"

FMI3_Export fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu,
                                                    const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[],
                                                    size_t ns, fmi3Float64 d[], size_t nd) {
    BEGIN(OP3_DIRECTIONAL_DERIVATIVE);
    NULL_ARRAYS("fmi3GetDirectionalDerivative", nu, u, u);
    NULL_ARRAYS("fmi3GetDirectionalDerivative", nk, k, k);
    NULL_ARRAYS("fmi3GetDirectionalDerivative", ns, s, s);
    NULL_ARRAYS("fmi3GetDirectionalDerivative", nd, d, d);
    TOO_MANY("fmi3GetDirectionalDerivative", nu + nk + ns + nd);
    put_u32(&p->rt.out, (uint32_t)nu); buf_put(&p->rt.out, u, nu * sizeof *u);
    put_u32(&p->rt.out, (uint32_t)nk); buf_put(&p->rt.out, k, nk * sizeof *k);
    put_u32(&p->rt.out, (uint32_t)ns); buf_put(&p->rt.out, s, ns * sizeof *s);
    put_u32(&p->rt.out, (uint32_t)nd);
    fmi3Status st = call(p, "fmi3GetDirectionalDerivative");
    if (st > fmi3Warning) return st;
    const void *items = get_items(&p->rt.rd, nd, sizeof *d);
    if (!items) return refuse(p, "fmi3GetDirectionalDerivative: the FMU's runtime sent %zu values short", nd);
    memcpy(d, items, nd * sizeof *d);
    return st;
}

FMI3_Export fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                                const fmi3Int32 o[], fmi3Float64 v[], size_t nv) {
    BEGIN(OP3_OUTPUT_DERIVATIVES);
    NULL_ARRAYS("fmi3GetOutputDerivatives", nvr, vr, o);
    NULL_ARRAYS("fmi3GetOutputDerivatives", nv, v, v);
    TOO_MANY("fmi3GetOutputDerivatives", nvr + nv);
    put_u32(&p->rt.out, (uint32_t)nvr);
    buf_put(&p->rt.out, vr, nvr * sizeof *vr); buf_put(&p->rt.out, o, nvr * sizeof *o);
    put_u32(&p->rt.out, (uint32_t)nv);
    fmi3Status st = call(p, "fmi3GetOutputDerivatives");
    if (st > fmi3Warning) return st;
    const void *items = get_items(&p->rt.rd, nv, sizeof *v);
    if (!items) return refuse(p, "fmi3GetOutputDerivatives: the FMU's runtime sent %zu values short", nv);
    memcpy(v, items, nv * sizeof *v);
    return st;
}

/* refused without a round trip, as the in-process shim refuses them */
#define REFUSE_CALL(c, text) refuse((P *)(c), "%s", text)
#include "fmi3_refused.h"
