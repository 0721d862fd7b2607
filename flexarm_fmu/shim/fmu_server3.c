/* fmu_server3.c - the runtime process of a portable FMI 3.0 FMU: resources/runtime/bin/fmu-server.
 *
 *   fmu-server FD INNER_SO
 *
 * The FMI 3.0 counterpart of fmu_server.c, started by fmu_proxy3.c: it loads INNER_SO, the in-process FMI 3.0
 * shim (fmu_shim3.c, which loads the bundled libpython and pythonfmu3's binary) and serves the proxy's requests
 * (server_loop.h, proxy_wire.h) until fmi3FreeInstance or until the proxy's end closes. */
#include "server_loop.h"
#include "fmi3Functions.h"

static void server_log(fmi3InstanceEnvironment env, fmi3Status st, fmi3String cat, fmi3String msg) {
    (void)env;
    send_log(st, cat ? cat : "", msg ? msg : "");
}

#define FUNCTIONS(X) X(fmi3InstantiateCoSimulation) X(fmi3FreeInstance) X(fmi3SetDebugLogging)                  \
    X(fmi3EnterInitializationMode) X(fmi3ExitInitializationMode) X(fmi3EnterConfigurationMode)                \
    X(fmi3ExitConfigurationMode) X(fmi3EnterStepMode) X(fmi3Terminate) X(fmi3Reset) X(fmi3DoStep)            \
    X(fmi3GetFloat64) X(fmi3SetFloat64) X(fmi3GetInt32) X(fmi3SetInt32) X(fmi3GetInt64) X(fmi3SetInt64)       \
    X(fmi3GetUInt64) X(fmi3SetUInt64) X(fmi3GetBoolean) X(fmi3SetBoolean) X(fmi3GetString) X(fmi3SetString)   \
    X(fmi3GetFMUState) X(fmi3SetFMUState) X(fmi3FreeFMUState) X(fmi3SerializedFMUStateSize)                   \
    X(fmi3SerializeFMUState) X(fmi3DeserializeFMUState) X(fmi3GetDirectionalDerivative)                      \
    X(fmi3GetOutputDerivatives)
#define DECLARE(name) static name##TYPE *p_##name;
FUNCTIONS(DECLARE)

static fmi3Instance instance = NULL;
static FxBlockFunction *p_block;     /* the shim's block of the instance (fast_exchange.h) */

static const char *load(const char *path) {
    void *inner = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!inner) return dlerror();
#define RESOLVE(name) if (!(p_##name = (name##TYPE *)dlsym(inner, #name))) return "missing " #name;
    FUNCTIONS(RESOLVE)
    p_block = (FxBlockFunction *)dlsym(inner, FX_BLOCK_FUNCTION);   /* optional */
    return NULL;
}

static const FastExchange *block(void) { return p_block && instance ? p_block(instance) : NULL; }
static int set_real(const uint32_t vr[], size_t n, const double v[]) { return instance ? p_fmi3SetFloat64(instance, vr, n, v, n) : fmi3Error; }

static fmi3Status get_values(int32_t type, const fmi3ValueReference *vr, size_t nvr, void *v, size_t nv) {
    switch (type) {
    case VT_FLOAT64: return p_fmi3GetFloat64(instance, vr, nvr, v, nv);
    case VT_INT32: return p_fmi3GetInt32(instance, vr, nvr, v, nv);
    case VT_INT64: return p_fmi3GetInt64(instance, vr, nvr, v, nv);
    case VT_UINT64: return p_fmi3GetUInt64(instance, vr, nvr, v, nv);
    case VT_BOOLEAN: return p_fmi3GetBoolean(instance, vr, nvr, v, nv);
    default: return p_fmi3GetString(instance, vr, nvr, v, nv);
    }
}

static fmi3Status set_values(int32_t type, const fmi3ValueReference *vr, size_t nvr, const void *v, size_t nv) {
    switch (type) {
    case VT_FLOAT64: return p_fmi3SetFloat64(instance, vr, nvr, v, nv);
    case VT_INT32: return p_fmi3SetInt32(instance, vr, nvr, v, nv);
    case VT_INT64: return p_fmi3SetInt64(instance, vr, nvr, v, nv);
    case VT_UINT64: return p_fmi3SetUInt64(instance, vr, nvr, v, nv);
    case VT_BOOLEAN: return p_fmi3SetBoolean(instance, vr, nvr, v, nv);
    default: return p_fmi3SetString(instance, vr, nvr, v, nv);
    }
}

static int dispatch(int op, Rd *r, Buf *out) {
    fmi3Status st = fmi3OK;
    if (op != OP3_INSTANTIATE && !instance) {
        server_error("fmu-server: request %d before fmi3InstantiateCoSimulation", op);
        return fmi3Error;
    }
    switch (op) {
    case OP3_INSTANTIATE: {
        char name[1024], token[1024], resources[8192];
        get_str(r, name, sizeof name); get_str(r, token, sizeof token); get_str(r, resources, sizeof resources);
        int32_t visible = get_i32(r), logging = get_i32(r), event_mode = get_i32(r), early = get_i32(r);
        uint32_t n = get_u32(r);
        const fmi3ValueReference *required = get_items(r, n, sizeof *required);
        if (instance || r->bad) return fmi3Error;
        instance = p_fmi3InstantiateCoSimulation(name, token, resources, visible, logging, event_mode, early,
                                                 required, n, NULL, server_log, NULL);
        return instance ? fmi3OK : fmi3Error;
    }
    case OP_FREE_INSTANCE:
        p_fmi3FreeInstance(instance);
        return FREED;
    case OP_SET_DEBUG_LOGGING: {
        int32_t on = get_i32(r);
        uint32_t n = get_u32(r);
        const char **cats = get_strings(r, n);
        st = cats ? p_fmi3SetDebugLogging(instance, on, n, n ? cats : NULL) : fmi3Error;
        free_strings(cats);
        return st;
    }
    case OP3_ENTER_INITIALIZATION: {
        int32_t td = get_i32(r);
        double tol = get_f64(r), t0 = get_f64(r);
        int32_t sd = get_i32(r);
        double t1 = get_f64(r);
        return r->bad ? fmi3Error : p_fmi3EnterInitializationMode(instance, td, tol, t0, sd, t1);
    }
    case OP_EXIT_INITIALIZATION: return p_fmi3ExitInitializationMode(instance);
    case OP3_ENTER_CONFIGURATION: return p_fmi3EnterConfigurationMode(instance);
    case OP3_EXIT_CONFIGURATION: return p_fmi3ExitConfigurationMode(instance);
    case OP3_ENTER_STEP: return p_fmi3EnterStepMode(instance);
    case OP_TERMINATE: return p_fmi3Terminate(instance);
    case OP_RESET: return p_fmi3Reset(instance);
    case OP3_DO_STEP: {
        double t = get_f64(r), h = get_f64(r);
        int32_t nsp = get_i32(r);
        fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
        fmi3Float64 last = t;
        if (r->bad) return fmi3Error;
        st = p_fmi3DoStep(instance, t, h, nsp, &event, &terminate, &early, &last);
        put_i32(out, event); put_i32(out, terminate); put_i32(out, early); put_f64(out, last);
        return st;
    }
    case OP3_GET_VALUES: {
        int32_t type = get_i32(r);
        uint32_t nvr = get_u32(r);
        const fmi3ValueReference *vr = get_items(r, nvr, sizeof *vr);
        uint64_t nv = get_u64(r);
        if (!vr || type < VT_FLOAT64 || type > VT_STRING || nv > WIRE_MAX_MESSAGE / 16) return fmi3Error;
        size_t size = type == VT_STRING ? sizeof(fmi3String) : VT_SIZE[type];
        void *v = calloc(nv ? nv : 1, size);
        if (!v) return fmi3Error;
        st = get_values(type, vr, nvr, v, (size_t)nv);
        if (st <= fmi3Warning) {
            if (type == VT_STRING) for (uint64_t i = 0; i < nv; i++) put_str(out, ((fmi3String *)v)[i]);
            else buf_put(out, v, nv * size);
        }
        free(v);
        return st;
    }
    case OP3_SET_VALUES: {
        int32_t type = get_i32(r);
        uint32_t nvr = get_u32(r);
        const fmi3ValueReference *vr = get_items(r, nvr, sizeof *vr);
        uint64_t nv = get_u64(r);
        if (!vr || type < VT_FLOAT64 || type > VT_STRING || nv > WIRE_MAX_MESSAGE / 16) return fmi3Error;
        if (type == VT_STRING) {
            const char **v = get_strings(r, (uint32_t)nv);
            st = v ? set_values(type, vr, nvr, v, (size_t)nv) : fmi3Error;
            free_strings(v);
            return st;
        }
        const void *v = get_items(r, (size_t)nv, VT_SIZE[type]);
        return v || !nv ? set_values(type, vr, nvr, v, (size_t)nv) : fmi3Error;
    }
    case OP_GET_STATE: case OP_FREE_STATE: case OP_DESERIALIZE_STATE: {
        fmi3FMUState s = (fmi3FMUState)(uintptr_t)get_u64(r);
        if (op == OP_DESERIALIZE_STATE) {
            uint64_t k = get_u64(r);
            const fmi3Byte *bytes = get_items(r, (size_t)k, 1);
            st = bytes || !k ? p_fmi3DeserializeFMUState(instance, bytes, (size_t)k, &s) : fmi3Error;
        } else {
            st = op == OP_GET_STATE ? p_fmi3GetFMUState(instance, &s) : p_fmi3FreeFMUState(instance, &s);
        }
        put_u64(out, (uint64_t)(uintptr_t)s);
        return st;
    }
    case OP_SET_STATE: return p_fmi3SetFMUState(instance, (fmi3FMUState)(uintptr_t)get_u64(r));
    case OP_STATE_SIZE: {
        size_t size = 0;
        st = p_fmi3SerializedFMUStateSize(instance, (fmi3FMUState)(uintptr_t)get_u64(r), &size);
        put_u64(out, size);
        return st;
    }
    case OP_SERIALIZE_STATE: {
        fmi3FMUState s = (fmi3FMUState)(uintptr_t)get_u64(r);
        uint64_t host_size = get_u64(r);
        size_t needed = 0;
        st = p_fmi3SerializedFMUStateSize(instance, s, &needed);   /* the inner shim checks s first */
        fmi3Byte *bytes = st <= fmi3Warning ? malloc(needed ? needed : 1) : NULL;
        if (st <= fmi3Warning && !bytes) st = fmi3Error;
        if (bytes) st = p_fmi3SerializeFMUState(instance, s, bytes, (size_t)host_size);  /* it checks the size */
        if (bytes && st <= fmi3Warning) { put_u64(out, needed); buf_put(out, bytes, needed); }
        free(bytes);
        return st;
    }
    case OP3_DIRECTIONAL_DERIVATIVE: {
        uint32_t nu = get_u32(r);
        const fmi3ValueReference *u = get_items(r, nu, sizeof *u);
        uint32_t nk = get_u32(r);
        const fmi3ValueReference *k = get_items(r, nk, sizeof *k);
        uint32_t ns = get_u32(r);
        const fmi3Float64 *seed = get_items(r, ns, sizeof *seed);
        uint32_t nd = get_u32(r);
        fmi3Float64 *d = !r->bad ? calloc(nd ? nd : 1, sizeof *d) : NULL;
        st = d ? p_fmi3GetDirectionalDerivative(instance, u, nu, k, nk, seed, ns, d, nd) : fmi3Error;
        if (d && st <= fmi3Warning) buf_put(out, d, nd * sizeof *d);
        free(d);
        return st;
    }
    case OP3_OUTPUT_DERIVATIVES: {
        uint32_t nvr = get_u32(r);
        const fmi3ValueReference *vr = get_items(r, nvr, sizeof *vr);
        const fmi3Int32 *order = get_items(r, nvr, sizeof *order);
        uint32_t nv = get_u32(r);
        fmi3Float64 *v = !r->bad ? calloc(nv ? nv : 1, sizeof *v) : NULL;
        st = v ? p_fmi3GetOutputDerivatives(instance, vr, nvr, order, v, nv) : fmi3Error;
        if (v && st <= fmi3Warning) buf_put(out, v, nv * sizeof *v);
        free(v);
        return st;
    }
    default:
        server_error("fmu-server: unknown request %d", op);
        return fmi3Error;
    }
}

int main(int argc, char **argv) {
    static const Exchange exchange = {block, set_real};
    return serve(argc, argv, load, dispatch, &exchange);
}
