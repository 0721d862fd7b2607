/* fmu_server.c - the runtime process of a portable FMI 2.0 FMU: resources/runtime/bin/fmu-server.
 *
 *   fmu-server FD INNER_SO
 *
 * Started by the FMU's proxy binary (fmu_proxy.c) once per fmi2Instantiate, with the bundled Python's
 * PYTHONHOME and FMU_LIBPYTHON set. It loads INNER_SO, the in-process libpython shim (fmu_shim.c), which loads
 * the bundled libpython, starts it and runs pythonfmu's wrapper: the slave runs here exactly as in an
 * in-process FMU, in an interpreter of its own. It serves the proxy's requests on socket FD (proxy_wire.h)
 * until fmi2FreeInstance or until the proxy's end closes (the host exited), then ends at once with _exit (no
 * interpreter teardown that could hang). The slave's log messages go back to the proxy as LOG replies during
 * the call that logged them; the slave's standard output goes to the host's standard error. */
#include "server_loop.h"
#include "fmi2Functions.h"

static void server_logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status st, fmi2String cat,
                          fmi2String msg, ...) {
    (void)env; (void)inst;
    char text[16384];
    va_list ap; va_start(ap, msg); vsnprintf(text, sizeof text, msg ? msg : "", ap); va_end(ap);
    send_log(st, cat, text);
}

#define FUNCTIONS(X) X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetDebugLogging) X(fmi2SetupExperiment)   \
    X(fmi2EnterInitializationMode) X(fmi2ExitInitializationMode) X(fmi2Terminate) X(fmi2Reset) X(fmi2GetReal) \
    X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString) X(fmi2SetReal) X(fmi2SetInteger) X(fmi2SetBoolean)   \
    X(fmi2SetString) X(fmi2GetFMUstate) X(fmi2SetFMUstate) X(fmi2FreeFMUstate) X(fmi2SerializedFMUstateSize)  \
    X(fmi2SerializeFMUstate) X(fmi2DeSerializeFMUstate) X(fmi2GetDirectionalDerivative)                      \
    X(fmi2SetRealInputDerivatives) X(fmi2GetRealOutputDerivatives) X(fmi2DoStep) X(fmi2CancelStep)           \
    X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus) X(fmi2GetBooleanStatus) X(fmi2GetStringStatus)
#define DECLARE(name) static name##TYPE *p_##name;
FUNCTIONS(DECLARE)

static fmi2Component comp = NULL;
static FxBlockFunction *p_block;     /* the shim's block of the instance (fast_exchange.h) */

static const char *load(const char *path) {
    void *inner = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!inner) return dlerror();
#define RESOLVE(name) if (!(p_##name = (name##TYPE *)dlsym(inner, #name))) return "missing " #name;
    FUNCTIONS(RESOLVE)
    p_block = (FxBlockFunction *)dlsym(inner, FX_BLOCK_FUNCTION);   /* optional */
    return NULL;
}

static const FastExchange *block(void) { return p_block && comp ? p_block(comp) : NULL; }
static int set_real(const uint32_t vr[], size_t n, const double v[]) { return comp ? p_fmi2SetReal(comp, vr, n, v) : fmi2Error; }

static int dispatch(int op, Rd *r, Buf *out) {
    static fmi2CallbackFunctions cb = {server_logger, calloc, free, NULL, NULL};
    fmi2Status st = fmi2OK;
    if (op != OP_INSTANTIATE && !comp) {
        server_error("fmu-server: request %d before fmi2Instantiate", op);
        return fmi2Error;
    }
    uint32_t n, nz;
    const fmi2ValueReference *vr;
    switch (op) {
    case OP_INSTANTIATE: {
        char name[1024], guid[1024], resources[8192];
        get_str(r, name, sizeof name); get_str(r, guid, sizeof guid); get_str(r, resources, sizeof resources);
        int32_t type = get_i32(r), visible = get_i32(r), logging = get_i32(r);
        if (comp || r->bad) { st = fmi2Error; break; }
        comp = p_fmi2Instantiate(name, (fmi2Type)type, guid, resources, &cb, visible, logging);
        st = comp ? fmi2OK : fmi2Error;
        break;
    }
    case OP_FREE_INSTANCE:
        p_fmi2FreeInstance(comp);
        return FREED;
    case OP_SET_DEBUG_LOGGING: {
        int32_t on = get_i32(r);
        n = get_u32(r);
        const char **cats = get_strings(r, n);
        st = cats ? p_fmi2SetDebugLogging(comp, on, n, n ? cats : NULL) : fmi2Error;
        free_strings(cats);
        break;
    }
    case OP_SETUP_EXPERIMENT: {
        int32_t td = get_i32(r);
        double tol = get_f64(r), t0 = get_f64(r);
        int32_t sd = get_i32(r);
        double t1 = get_f64(r);
        st = r->bad ? fmi2Error : p_fmi2SetupExperiment(comp, td, tol, t0, sd, t1);
        break;
    }
    case OP_ENTER_INITIALIZATION: st = p_fmi2EnterInitializationMode(comp); break;
    case OP_EXIT_INITIALIZATION: st = p_fmi2ExitInitializationMode(comp); break;
    case OP_TERMINATE: st = p_fmi2Terminate(comp); break;
    case OP_RESET: st = p_fmi2Reset(comp); break;
    case OP_CANCEL_STEP: st = p_fmi2CancelStep(comp); break;
    case OP_GET_REAL: case OP_GET_INTEGER: case OP_GET_BOOLEAN: case OP_GET_STRING: {
        n = get_u32(r);
        vr = get_items(r, n, sizeof *vr);
        size_t size = op == OP_GET_REAL ? sizeof(fmi2Real) : op == OP_GET_STRING ? sizeof(fmi2String) : 4;
        void *values = vr ? calloc(n ? n : 1, size) : NULL;
        if (!values) { st = fmi2Error; break; }
        st = op == OP_GET_REAL ? p_fmi2GetReal(comp, vr, n, values)
           : op == OP_GET_INTEGER ? p_fmi2GetInteger(comp, vr, n, values)
           : op == OP_GET_BOOLEAN ? p_fmi2GetBoolean(comp, vr, n, values)
           : p_fmi2GetString(comp, vr, n, values);
        if (st <= fmi2Warning) {
            if (op == OP_GET_STRING) for (uint32_t i = 0; i < n; i++) put_str(out, ((fmi2String *)values)[i]);
            else buf_put(out, values, n * size);
        }
        free(values);
        break;
    }
    case OP_SET_REAL: case OP_SET_INTEGER: case OP_SET_BOOLEAN: {
        n = get_u32(r);
        vr = get_items(r, n, sizeof *vr);
        const void *values = get_items(r, n, op == OP_SET_REAL ? sizeof(fmi2Real) : 4);
        if (!vr || !values) { st = fmi2Error; break; }
        st = op == OP_SET_REAL ? p_fmi2SetReal(comp, vr, n, values)
           : op == OP_SET_INTEGER ? p_fmi2SetInteger(comp, vr, n, values) : p_fmi2SetBoolean(comp, vr, n, values);
        break;
    }
    case OP_SET_STRING: {
        n = get_u32(r);
        vr = get_items(r, n, sizeof *vr);
        const char **values = vr ? get_strings(r, n) : NULL;
        st = values ? p_fmi2SetString(comp, vr, n, values) : fmi2Error;
        free_strings(values);
        break;
    }
    case OP_GET_STATE: case OP_FREE_STATE: case OP_DESERIALIZE_STATE: {
        fmi2FMUstate s = (fmi2FMUstate)(uintptr_t)get_u64(r);
        if (op == OP_DESERIALIZE_STATE) {
            uint64_t k = get_u64(r);
            const fmi2Byte *bytes = get_items(r, (size_t)k, 1);
            st = bytes || !k ? p_fmi2DeSerializeFMUstate(comp, bytes, (size_t)k, &s) : fmi2Error;
        } else {
            st = op == OP_GET_STATE ? p_fmi2GetFMUstate(comp, &s) : p_fmi2FreeFMUstate(comp, &s);
        }
        put_u64(out, (uint64_t)(uintptr_t)s);
        break;
    }
    case OP_SET_STATE: st = p_fmi2SetFMUstate(comp, (fmi2FMUstate)(uintptr_t)get_u64(r)); break;
    case OP_STATE_SIZE: {
        size_t size = 0;
        st = p_fmi2SerializedFMUstateSize(comp, (fmi2FMUstate)(uintptr_t)get_u64(r), &size);
        put_u64(out, size);
        break;
    }
    case OP_SERIALIZE_STATE: {
        fmi2FMUstate s = (fmi2FMUstate)(uintptr_t)get_u64(r);
        uint64_t host_size = get_u64(r);
        size_t needed = 0;
        st = p_fmi2SerializedFMUstateSize(comp, s, &needed);   /* the inner shim checks s first */
        fmi2Byte *bytes = st <= fmi2Warning ? malloc(needed ? needed : 1) : NULL;
        if (st <= fmi2Warning && !bytes) st = fmi2Error;
        if (bytes) st = p_fmi2SerializeFMUstate(comp, s, bytes, (size_t)host_size);  /* it checks the size */
        if (bytes && st <= fmi2Warning) { put_u64(out, needed); buf_put(out, bytes, needed); }
        free(bytes);
        break;
    }
    case OP_DIRECTIONAL_DERIVATIVE: {
        n = get_u32(r);
        vr = get_items(r, n, sizeof *vr);
        nz = get_u32(r);
        const fmi2ValueReference *z = get_items(r, nz, sizeof *z);
        const fmi2Real *dv = get_items(r, n, sizeof *dv);
        fmi2Real *df = !r->bad ? calloc(nz ? nz : 1, sizeof *df) : NULL;
        st = df ? p_fmi2GetDirectionalDerivative(comp, vr, n, z, nz, dv, df) : fmi2Error;
        if (df && st <= fmi2Warning) buf_put(out, df, nz * sizeof *df);
        free(df);
        break;
    }
    case OP_SET_INPUT_DERIVATIVES: case OP_GET_OUTPUT_DERIVATIVES: {
        n = get_u32(r);
        vr = get_items(r, n, sizeof *vr);
        const fmi2Integer *order = get_items(r, n, sizeof *order);
        if (op == OP_SET_INPUT_DERIVATIVES) {
            const fmi2Real *v = get_items(r, n, sizeof *v);
            st = r->bad ? fmi2Error : p_fmi2SetRealInputDerivatives(comp, vr, n, order, v);
            break;
        }
        fmi2Real *v = !r->bad ? calloc(n ? n : 1, sizeof *v) : NULL;
        st = v ? p_fmi2GetRealOutputDerivatives(comp, vr, n, order, v) : fmi2Error;
        if (v && st <= fmi2Warning) buf_put(out, v, n * sizeof *v);
        free(v);
        break;
    }
    case OP_DO_STEP: {
        double t = get_f64(r), h = get_f64(r);
        int32_t nsp = get_i32(r);
        st = r->bad ? fmi2Error : p_fmi2DoStep(comp, t, h, nsp);
        break;
    }
    case OP_GET_STATUS: case OP_GET_REAL_STATUS: case OP_GET_INTEGER_STATUS: case OP_GET_BOOLEAN_STATUS:
    case OP_GET_STRING_STATUS: {
        fmi2StatusKind kind = (fmi2StatusKind)get_i32(r);
        if (op == OP_GET_STATUS) { fmi2Status v = fmi2OK; st = p_fmi2GetStatus(comp, kind, &v); put_i32(out, v); }
        else if (op == OP_GET_REAL_STATUS) { fmi2Real v = 0; st = p_fmi2GetRealStatus(comp, kind, &v); put_f64(out, v); }
        else if (op == OP_GET_STRING_STATUS) { fmi2String v = ""; st = p_fmi2GetStringStatus(comp, kind, &v); put_str(out, v); }
        else {
            fmi2Integer v = 0;
            st = op == OP_GET_INTEGER_STATUS ? p_fmi2GetIntegerStatus(comp, kind, &v) : p_fmi2GetBooleanStatus(comp, kind, &v);
            put_i32(out, v);
        }
        break;
    }
    default:
        server_error("fmu-server: unknown request %d", op);
        st = fmi2Error;
    }
    return st;
}

int main(int argc, char **argv) {
    static const Exchange exchange = {block, set_real};
    return serve(argc, argv, load, dispatch, &exchange);
}
