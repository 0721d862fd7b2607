/* proxy_wire.h - the messages between a portable FMU's proxy (fmu_proxy.c, loaded by the host) and its runtime
 * server (fmu_server.c, a process of its own running the FMU's bundled Python), over a Unix socket pair.
 *
 * A message is a u32 byte count, then that many bytes: a u32 code, then the code's fields in order, each in the
 * machine's byte order (both ends are one machine): u32, i32, f64, u64 as they are; a string as u32 length +
 * bytes (no NUL); an array as its items. The proxy sends one request (code: the FMI function, OP_*) and reads
 * replies until the RESULT: any number of LOG messages (status i32, category, message), then RESULT (status i32
 * + the function's outputs). Everything read is checked against the message's length: a short or oversized
 * message is an error, never a read past the buffer. Included by exactly one .c file per binary.
 *
 * The mirror of the slave's fast-exchange block (fast_exchange.h): before each RESULT the server sends an
 * EXCHANGE reply, i32 present (0: no block, the proxy drops its mirror; else:) i32 get_ready, i32 set_ready,
 * i32 set_clears_get, i32 tables (1: the slot tables follow: u32 n_vr, n_vr i32 input slots, n_vr i32 output
 * slots; 0: the proxy keeps the ones it has), u32 n (0 unless get_ready), n f64 outputs. The Real inputs the
 * proxy served from its mirror travel as DEFERRED_SET (u32 n, n u32 value references, n f64 values) in front
 * of its next request, in the same write; the server answers it with nothing. */
#ifndef FLEXARM_PROXY_WIRE_H
#define FLEXARM_PROXY_WIRE_H

#include <errno.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/types.h>
#include <sched.h>
#include <time.h>
#include <unistd.h>

enum {
    OP_INSTANTIATE = 1, OP_FREE_INSTANCE, OP_SET_DEBUG_LOGGING, OP_SETUP_EXPERIMENT, OP_ENTER_INITIALIZATION,
    OP_EXIT_INITIALIZATION, OP_TERMINATE, OP_RESET, OP_GET_REAL, OP_GET_INTEGER, OP_GET_BOOLEAN, OP_GET_STRING,
    OP_SET_REAL, OP_SET_INTEGER, OP_SET_BOOLEAN, OP_SET_STRING, OP_GET_STATE, OP_SET_STATE, OP_FREE_STATE,
    OP_STATE_SIZE, OP_SERIALIZE_STATE, OP_DESERIALIZE_STATE, OP_DIRECTIONAL_DERIVATIVE, OP_SET_INPUT_DERIVATIVES,
    OP_GET_OUTPUT_DERIVATIVES, OP_DO_STEP, OP_CANCEL_STEP, OP_GET_STATUS, OP_GET_REAL_STATUS,
    OP_GET_INTEGER_STATUS, OP_GET_BOOLEAN_STATUS, OP_GET_STRING_STATUS,
    /* FMI 3.0 only (FMI 3.0 shares the life-cycle and FMU state codes above) */
    OP3_INSTANTIATE = 40, OP3_ENTER_INITIALIZATION, OP3_ENTER_CONFIGURATION, OP3_EXIT_CONFIGURATION,
    OP3_ENTER_STEP, OP3_DO_STEP, OP3_GET_VALUES, OP3_SET_VALUES, OP3_DIRECTIONAL_DERIVATIVE,
    OP3_OUTPUT_DERIVATIVES,
    OP_DEFERRED_SET = 60,
    REPLY_LOG = 100, REPLY_RESULT = 101, REPLY_EXCHANGE = 102
};

/* FMI 3.0 value types of OP3_GET_VALUES / OP3_SET_VALUES, and their item sizes (String: u32 length + bytes) */
enum { VT_FLOAT64, VT_INT32, VT_INT64, VT_UINT64, VT_BOOLEAN, VT_STRING };
static const size_t VT_SIZE[] = {8, 4, 8, 8, 1, 0};

#define WIRE_MAX_MESSAGE (1u << 30)   /* 1 GiB: a longer length field is garbage, not a message */

typedef struct {
    unsigned char *p;
    size_t n, cap;
} Buf;

typedef struct {
    const unsigned char *p;
    size_t n, off;
    int bad;                           /* a read went past the end: every later read fails too */
} Rd;

static int buf_put(Buf *b, const void *d, size_t n) {
    if (b->n + n > b->cap) {
        size_t cap = b->cap ? b->cap : 256;
        while (cap < b->n + n) cap *= 2;
        unsigned char *grown = realloc(b->p, cap);
        if (!grown) return -1;
        b->p = grown;
        b->cap = cap;
    }
    if (n && d) memcpy(b->p + b->n, d, n);   /* d NULL: room only (recv_msg fills it) */
    b->n += n;
    return 0;
}

/* start a message: room for the length, then the code */
static void buf_begin(Buf *b, uint32_t code) {
    uint32_t zero = 0;
    b->n = 0;
    buf_put(b, &zero, 4);
    buf_put(b, &code, 4);
}
static void put_u32(Buf *b, uint32_t v) { buf_put(b, &v, 4); }
static void put_i32(Buf *b, int32_t v) { buf_put(b, &v, 4); }
static void put_u64(Buf *b, uint64_t v) { buf_put(b, &v, 8); }
static void put_f64(Buf *b, double v) { buf_put(b, &v, 8); }
static void put_str(Buf *b, const char *s) {
    uint32_t n = s ? (uint32_t)strlen(s) : 0;
    put_u32(b, n);
    buf_put(b, s, n);
}

static int rd_get(Rd *r, void *d, size_t n) {
    if (r->bad || r->n - r->off < n) { r->bad = 1; memset(d, 0, n); return -1; }
    memcpy(d, r->p + r->off, n);
    r->off += n;
    return 0;
}
static uint32_t get_u32(Rd *r) { uint32_t v; rd_get(r, &v, 4); return v; }
static int32_t get_i32(Rd *r) { int32_t v; rd_get(r, &v, 4); return v; }
static uint64_t get_u64(Rd *r) { uint64_t v; rd_get(r, &v, 8); return v; }
static double get_f64(Rd *r) { double v; rd_get(r, &v, 8); return v; }
/* a pointer to n items of size each inside the message (NULL if the message is shorter) */
static const void *get_items(Rd *r, size_t n, size_t size) {
    if (r->bad || (size && n > (r->n - r->off) / size)) { r->bad = 1; return NULL; }
    const void *p = r->p + r->off;
    r->off += n * size;
    return p;
}
/* a string copied into `out` (NUL-terminated, cut to size - 1) */
static void get_str(Rd *r, char *out, size_t size) {
    uint32_t n = get_u32(r);
    const char *s = get_items(r, n, 1);
    size_t k = s ? (n < size - 1 ? n : size - 1) : 0;
    if (k) memcpy(out, s, k);
    out[k] = '\0';
}

static int send_all(int fd, const unsigned char *p, size_t n) {
    while (n) {
        ssize_t k = send(fd, p, n, MSG_NOSIGNAL);   /* never SIGPIPE the host when the peer is gone */
        if (k < 0 && errno == EINTR) continue;
        if (k <= 0) return -1;
        p += k;
        n -= (size_t)k;
    }
    return 0;
}

/* Wait for the first byte of the next message by polling for up to spin_ns before blocking (0: block at once).
 * The proxy polls for the reply: the runtime usually answers within tens of microseconds, and waking a
 * blocked host costs about as much again. The runtime blocks: it waits on a host that may step other FMUs
 * first, and a polling runtime would take their core. */
static void await_message(int fd, long spin_ns) {
    if (spin_ns <= 0) return;
    struct timespec t0, t;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (;;) {
        unsigned char probe;
        ssize_t k = recv(fd, &probe, 1, MSG_PEEK | MSG_DONTWAIT);
        if (k != -1 || (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)) return;  /* data, EOF or error */
        clock_gettime(CLOCK_MONOTONIC, &t);
        if ((t.tv_sec - t0.tv_sec) * 1000000000L + (t.tv_nsec - t0.tv_nsec) > spin_ns) return;
        sched_yield();   /* a process with work on this core goes first */
    }
}

static int recv_all(int fd, unsigned char *p, size_t n) {
    while (n) {
        ssize_t k = recv(fd, p, n, 0);
        if (k < 0 && errno == EINTR) continue;
        if (k <= 0) return -1;                      /* 0: the peer closed its end (it exited) */
        p += k;
        n -= (size_t)k;
    }
    return 0;
}

/* a message's length field filled in: it is complete */
static void buf_seal(Buf *b) {
    uint32_t n = (uint32_t)(b->n - 4);
    memcpy(b->p, &n, 4);
}

static int send_msg(int fd, Buf *b) {
    buf_seal(b);
    return send_all(fd, b->p, b->n);
}

/* the next message into b, its reader in r positioned after the code; returns the code, -1 on EOF or garbage */
static int recv_msg(int fd, Buf *b, Rd *r, long spin_ns) {
    uint32_t n;
    await_message(fd, spin_ns);
    if (recv_all(fd, (unsigned char *)&n, 4) || n < 4 || n > WIRE_MAX_MESSAGE) return -1;
    b->n = 0;
    if (buf_put(b, NULL, n) || recv_all(fd, b->p, n)) return -1;
    r->p = b->p;
    r->n = n;
    r->off = 0;
    r->bad = 0;
    return (int)get_u32(r);
}

#endif
