/* server_loop.h - what the runtime servers of portable FMUs share (fmu_server.c for FMI 2.0, fmu_server3.c for
 * FMI 3.0): the connection to the proxy, LOG replies, string arrays of a request, and the loop that reads one
 * request, lets the FMI version's dispatch answer it and sends the RESULT. Included by exactly one .c file. */
#ifndef FLEXARM_SERVER_LOOP_H
#define FLEXARM_SERVER_LOOP_H

#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include "proxy_wire.h"
#include "fast_exchange.h"

#ifndef REQUEST_SPIN_NS
#define REQUEST_SPIN_NS 50000        /* how long the server polls for the next request before it blocks */
#endif
static int g_fd = -1;
static Buf g_log;                       /* LOG replies are built here: a log may come during any call */

/* a LOG reply to the proxy, now (a log may come during any call) */
static void send_log(int st, const char *cat, const char *text) {
    buf_begin(&g_log, REPLY_LOG);
    put_i32(&g_log, st);
    put_str(&g_log, cat);
    put_str(&g_log, text);
    if (send_msg(g_fd, &g_log)) _exit(0);   /* the proxy is gone */
}

/* n strings of the request as NUL-terminated copies (freed by the caller with free(*out) and free(out)) */
static const char **get_strings(Rd *r, uint32_t n) {
    const char **items = calloc(n ? n : 1, sizeof *items);
    size_t total = 0, start = r->off;
    for (uint32_t i = 0; i < n && !r->bad; i++) { uint32_t k = get_u32(r); get_items(r, k, 1); total += k + 1; }
    char *text = malloc(total ? total : 1);
    if (!items || !text || r->bad) { free(items); free(text); r->bad = 1; return NULL; }
    r->off = start;
    char *at = text;
    for (uint32_t i = 0; i < n; i++) {
        uint32_t k = get_u32(r);
        memcpy(at, get_items(r, k, 1), k);
        at[k] = '\0';
        items[i] = at;
        at += k + 1;
    }
    items[0] = n ? items[0] : text;        /* so that free(items[0]) frees text even for n = 0 */
    return items;
}
static void free_strings(const char **items) { if (items) { free((void *)items[0]); free(items); } }


static void server_error(const char *fmt, ...) {
    char text[1024];
    va_list ap; va_start(ap, fmt); vsnprintf(text, sizeof text, fmt, ap); va_end(ap);
    send_log(3, "logStatusError", text);                   /* fmi2Error, fmi3Error */
}

#define FREED (-1)                      /* dispatch's answer to FREE_INSTANCE: reply OK, then end */

/* The instance's fast-exchange block as the server sees it (the shim's, NULL: none), and how the FMI version
 * writes Real inputs otherwise (fmi2SetReal, fmi3SetFloat64), returning the status. */
typedef struct {
    const FastExchange *(*block)(void);
    int (*set_real)(const uint32_t vr[], size_t n, const double v[]);
} Exchange;

#define FX_MAX_VR (1 << 20)             /* more value references than that is not a block of these FMUs */
static const int64_t *g_tables_sent;    /* the block whose slot tables the proxy holds (NULL: none) */
static uint32_t g_n_outputs;            /* its number of output slots */
static int g_deferred_refused;          /* a deferred write was refused: the next RESULT says so */

/* the EXCHANGE reply (proxy_wire.h) of the block fx */
static void put_exchange(Buf *b, const FastExchange *fx) {
    buf_begin(b, REPLY_EXCHANGE);
    const int64_t *h = fx ? fx->header : NULL;
    if (!h || h[FX_N_VR] < 0 || h[FX_N_VR] > FX_MAX_VR) {
        put_i32(b, 0);
        g_tables_sent = NULL;
        return;
    }
    uint32_t n_vr = (uint32_t)h[FX_N_VR];
    const int64_t *in = h + FX_HEADER, *out = in + n_vr;
    put_i32(b, 1);
    put_i32(b, h[FX_GET_READY] != 0); put_i32(b, h[FX_SET_READY] != 0); put_i32(b, h[FX_SET_CLEARS_GET] != 0);
    put_i32(b, h != g_tables_sent);
    if (h != g_tables_sent) {
        put_u32(b, n_vr);
        g_n_outputs = 0;
        for (uint32_t i = 0; i < n_vr; i++) put_i32(b, in[i] >= 0 && in[i] < INT32_MAX ? (int32_t)in[i] : -1);
        for (uint32_t i = 0; i < n_vr; i++) {
            int32_t slot = out[i] >= 0 && out[i] < FX_MAX_VR ? (int32_t)out[i] : -1;
            put_i32(b, slot);
            if (slot >= 0 && (uint32_t)slot >= g_n_outputs) g_n_outputs = (uint32_t)slot + 1;
        }
        g_tables_sent = h;
    }
    uint32_t n = h[FX_GET_READY] ? g_n_outputs : 0;
    put_u32(b, n);
    buf_put(b, fx->outputs, n * sizeof(double));
}

/* a DEFERRED_SET: written into the block as the in-process shim writes it (the proxy only defers what the
 * block allowed, and nothing changes the block between the reply it saw and this request), else handed to
 * the FMI function */
static void take_deferred(Rd *r, const Exchange *x) {
    uint32_t n = get_u32(r);
    const uint32_t *vr = get_items(r, n, sizeof *vr);
    const double *v = get_items(r, n, sizeof *v);
    if (!vr || !v) { g_deferred_refused = 1; return; }
    const FastExchange *fx = x->block();
    if (fx && fx_set(fx, vr, n, v)) return;
    if (x->set_real(vr, n, v) > 1) g_deferred_refused = 1;   /* worse than a warning */
}

/* Serve requests until FREE_INSTANCE or until the proxy's end closes. load(inner) loads the in-process FMU
 * binary and returns NULL or why it could not; dispatch(op, request, reply) answers one request, its outputs
 * appended to the reply, and returns the status (or FREED); x: the instance's block and Real writes. */
static int serve(int argc, char **argv, const char *(*load)(const char *inner),
                 int (*dispatch)(int op, Rd *r, Buf *out), const Exchange *x) {
    if (argc != 3) { fprintf(stderr, "usage: fmu-server FD INNER_SO (started by the FMU's binary)\n"); return 2; }
    g_fd = atoi(argv[1]);
    const char *load_error = load(argv[2]);
    Buf in = {0}, out = {0}, reply = {0};
    Rd r;
    for (;;) {
        int op = recv_msg(g_fd, &in, &r, REQUEST_SPIN_NS);
        if (op < 0) _exit(0);                                  /* the host closed the FMU or exited */
        if (op == OP_DEFERRED_SET) {
            if (!load_error) take_deferred(&r, x);
            continue;
        }
        buf_begin(&out, REPLY_RESULT);
        put_i32(&out, 0);                                      /* the status, patched below */
        int32_t status;
        if (load_error) {
            server_error("fmu-server: cannot load %s: %s", argv[2], load_error);
            status = 3;
        } else {
            status = dispatch(op, &r, &out);
            if (r.bad && status != FREED) {
                server_error("fmu-server: request %d was cut short", op);
                status = 3;
            }
        }
        if (g_deferred_refused && status != FREED) {
            server_error("fmu-server: a Real input the FMU's binary stored before this call was refused");
            if (status < 3) status = 3;
        }
        g_deferred_refused = 0;
        int32_t sent = status == FREED ? 0 : status;
        memcpy(out.p + 8, &sent, 4);
        buf_seal(&out);
        /* the block as this call left it (none after FREE: the instance is gone), then the RESULT, one write */
        put_exchange(&reply, status == FREED || load_error ? NULL : x->block());
        buf_seal(&reply);
        buf_put(&reply, out.p, out.n);
        if (send_all(g_fd, reply.p, reply.n) || status == FREED) _exit(0);
    }
}

#endif
