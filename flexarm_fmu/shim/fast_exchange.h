/* fast_exchange.h - Real inputs and outputs served by the shims themselves, without entering Python.
 *
 * A co-simulation step of these FMUs is a read of every output, a write of every input and a doStep per FMU.
 * Reads of outputs that are already computed and writes of inputs that only store a value need no Python: the
 * slave (flexarm_fmu.glue.FastExchange) publishes a block of its own memory, and the shim answers such calls
 * from it. The block is three arrays of the slave, kept alive by it:
 *   header  int64[FX_HEADER + 2 n_vr]: the fields below, then the input slot and the output slot of each value
 *           reference 0 .. n_vr-1 (-1: not a Real input / output, or not served here);
 *   inputs  float64: the slave's input slots themselves;
 *   outputs float64: the outputs as the slave last published them.
 * The slave says when the shim may serve: get_ready (the outputs are current and reading them has no side
 * effect) and set_ready (writing an input only stores it); it sets both at the end of each call it handles
 * (Python), so they follow its FMI state machine. A write the shim serves counts `generation` up (the slave
 * compares it with the generation its outputs were computed at), sets `watched_set` if it writes `watched_vr`,
 * and, with set_clears_get (outputs that depend on the inputs), clears get_ready. Anything else (another
 * variable, a mode the flags do not allow, a value reference out of range) goes to the slave as before.
 *
 * The address comes in a log message of category FX_CATEGORY from the slave (its first), which the shim's
 * logger takes out of the stream; the header must carry FX_MAGIC and its own address. The block is dropped at
 * fmi2Reset / fmi3Reset (the wrapper then makes a new slave, which publishes its own) and never used after an
 * instance turned fatal or was freed.
 *
 * Steps: a slave whose doStep only advances its clock (the controller, once the torque of the step
 * was read) sets step_ready with its time, its largest step and its time tolerance; the shim then accepts a
 * doStep from that time over a valid step itself (fx_step): it records the step as pending, clears step_ready
 * and get_ready (the outputs belong to the old time), and the slave completes the step first thing in the next
 * call it handles, exactly as it would have in the doStep. Any other doStep goes to the slave as before.
 *
 * In a portable FMU the shim runs in the runtime server's process, away from the host's: the shims export the
 * block of an instance (FX_BLOCK_FUNCTION), the server sends what it allows with every reply and takes the
 * writes the proxy stored (server_loop.h), and the proxy serves the host's calls from that mirror
 * (proxy_process.h), so that a step costs one round trip per doStep instead of one per call. */
#ifndef FLEXARM_FAST_EXCHANGE_H
#define FLEXARM_FAST_EXCHANGE_H

#include <stdint.h>
#include <stdlib.h>
#include <math.h>
#include <string.h>

#define FX_CATEGORY "flexarmFastExchange"
#define FX_MAGIC 0x31756d6678656c66LL   /* "flexfmu1", little-endian */
enum { FX_MAGIC_FIELD, FX_SELF, FX_GET_READY, FX_SET_READY, FX_SET_CLEARS_GET, FX_GENERATION, FX_WATCHED_VR,
       FX_WATCHED_SET, FX_N_VR, FX_STEP_READY, FX_TIME, FX_MAX_STEP, FX_TIME_TOLERANCE, FX_PENDING, FX_PENDING_T,
       FX_PENDING_H, FX_HEADER };  /* FX_TIME .. FX_TIME_TOLERANCE, FX_PENDING_T, FX_PENDING_H hold doubles */

typedef struct {
    int64_t *header;
    double *inputs;
    double *outputs;
} FastExchange;

/* the shims' export: the block of an instance, NULL when it has none or may not be used */
#define FX_BLOCK_FUNCTION "flexarmFastExchangeBlock"
typedef const FastExchange *FxBlockFunction(void *instance);

/* the block of the message "<header> <inputs> <outputs>" (hexadecimal addresses); 0 if it does not check out */
static inline int fx_adopt(FastExchange *fx, const char *msg) {
    unsigned long long h = 0, in = 0, out = 0;
    if (sscanf(msg, "%llx %llx %llx", &h, &in, &out) != 3 || !h || !in || !out) return 0;
    int64_t *header = (int64_t *)(uintptr_t)h;
    if (header[FX_MAGIC_FIELD] != FX_MAGIC || (uint64_t)header[FX_SELF] != h || header[FX_N_VR] < 0) return 0;
    fx->header = header;
    fx->inputs = (double *)(uintptr_t)in;
    fx->outputs = (double *)(uintptr_t)out;
    return 1;
}

/* 1 if the outputs of vr[0..n-1] were copied to values from the block */
static inline int fx_get(const FastExchange *fx, const unsigned int vr[], size_t n, double values[]) {
    const int64_t *h = fx->header;
    if (!h || !h[FX_GET_READY]) return 0;
    const int64_t n_vr = h[FX_N_VR], *slot = h + FX_HEADER + n_vr;
    for (size_t i = 0; i < n; i++)
        if (vr[i] >= (uint64_t)n_vr || slot[vr[i]] < 0) return 0;
    for (size_t i = 0; i < n; i++) values[i] = fx->outputs[slot[vr[i]]];
    return 1;
}

/* 1 if the inputs vr[0..n-1] were stored from values in the block */
static inline int fx_set(const FastExchange *fx, const unsigned int vr[], size_t n, const double values[]) {
    int64_t *h = fx->header;
    if (!h || !h[FX_SET_READY]) return 0;
    const int64_t n_vr = h[FX_N_VR], *slot = h + FX_HEADER;
    for (size_t i = 0; i < n; i++)
        if (vr[i] >= (uint64_t)n_vr || slot[vr[i]] < 0) return 0;
    for (size_t i = 0; i < n; i++) {
        fx->inputs[slot[vr[i]]] = values[i];
        if ((int64_t)vr[i] == h[FX_WATCHED_VR]) h[FX_WATCHED_SET] = 1;
    }
    h[FX_GENERATION] += 1;
    if (h[FX_SET_CLEARS_GET]) h[FX_GET_READY] = 0;
    return 1;
}

static inline double fx_double(const int64_t *h, int field) { double d; memcpy(&d, h + field, sizeof d); return d; }
static inline void fx_set_double(int64_t *h, int field, double d) { memcpy(h + field, &d, sizeof d); }

/* 1 if the doStep from t over step was accepted as the slave's pending step (see "Steps" above) */
static inline int fx_step(const FastExchange *fx, double t, double step) {
    int64_t *h = fx->header;
    if (!h || !h[FX_STEP_READY] || h[FX_PENDING]) return 0;
    double time = fx_double(h, FX_TIME);
    if (!(isfinite(t) && isfinite(step) && step > 0.0 && step <= fx_double(h, FX_MAX_STEP))) return 0;
    double scale = fabs(time) > 1.0 ? fabs(time) : 1.0;
    if (!(fabs(t - time) <= fx_double(h, FX_TIME_TOLERANCE) * scale)) return 0;
    fx_set_double(h, FX_PENDING_T, t);
    fx_set_double(h, FX_PENDING_H, step);
    h[FX_PENDING] = 1;
    h[FX_STEP_READY] = 0;
    h[FX_GET_READY] = 0;
    return 1;
}

#endif
