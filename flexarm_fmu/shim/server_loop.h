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

/* Serve requests until FREE_INSTANCE or until the proxy's end closes. load(inner) loads the in-process FMU
 * binary and returns NULL or why it could not; dispatch(op, request, reply) answers one request, its outputs
 * appended to the reply, and returns the status (or FREED). */
static int serve(int argc, char **argv, const char *(*load)(const char *inner),
                 int (*dispatch)(int op, Rd *r, Buf *out)) {
    if (argc != 3) { fprintf(stderr, "usage: fmu-server FD INNER_SO (started by the FMU's binary)\n"); return 2; }
    g_fd = atoi(argv[1]);
    const char *load_error = load(argv[2]);
    Buf in = {0}, out = {0};
    Rd r;
    for (;;) {
        int op = recv_msg(g_fd, &in, &r, REQUEST_SPIN_NS);
        if (op < 0) _exit(0);                                  /* the host closed the FMU or exited */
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
        int32_t sent = status == FREED ? 0 : status;
        memcpy(out.p + 8, &sent, 4);
        if (send_msg(g_fd, &out) || status == FREED) _exit(0);
    }
}

#endif
