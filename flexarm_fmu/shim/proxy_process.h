/* proxy_process.h - a portable FMU's runtime process as its proxy sees it: started, called, ended. Shared by the
 * FMI 2.0 proxy (fmu_proxy.c) and the FMI 3.0 proxy (fmu_proxy3.c); included by exactly one .c file per binary.
 *
 * runtime_start: a Unix socket pair and the server resources/runtime/bin/fmu-server (fmu_server.c /
 * fmu_server3.c) started with posix_spawn, through the dynamic loader when the file lost its executable bit
 * (zip extractors drop it), in the host's environment without PYTHON*, NUMBA_*, FMU_LIBPYTHON, LD_PRELOAD and
 * LD_LIBRARY_PATH (a host that preloads its own libpython, as pythonfmu's README suggests, must not hand it
 * to the FMU) plus the bundled interpreter's PYTHONHOME and library folder; its standard output goes to the
 * host's standard error. runtime_call: one request, the LOG replies handed to the proxy's log function, the
 * RESULT's status; a runtime that is gone (EOF) makes this call and every later one an error naming its exit
 * status or signal, never a signal to the host (MSG_NOSIGNAL) or a hang. runtime_close: the connection
 * closed (the server exits on EOF), the process reaped, killed if it lingers.
 *
 * mirror_get / mirror_set: Real outputs and inputs served in the host's process from the mirror of the slave's
 * fast-exchange block that came with the last reply (proxy_wire.h), as the in-process shim serves them from
 * the block itself (fast_exchange.h); the inputs so stored go to the runtime in front of the next request. */
#ifndef FLEXARM_PROXY_PROCESS_H
#define FLEXARM_PROXY_PROCESS_H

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

#ifndef LIBPYTHON_SONAME
#define LIBPYTHON_SONAME "libpython3.so"
#endif
#define DYNAMIC_LOADER "/lib64/ld-linux-x86-64.so.2"
#ifndef REPLY_SPIN_NS
#define REPLY_SPIN_NS 200000         /* how long the proxy polls for a reply before it blocks (proxy_wire.h) */
#endif
#define RUNTIME_ERROR 3              /* fmi2Error and fmi3Error */

extern char **environ;

/* the slave's fast-exchange block as the last reply left it, and the inputs stored since */
typedef struct {
    int present, get_ready, set_ready, set_clears_get;
    int broken;                          /* a reply did not check out: every call goes to the runtime */
    uint32_t n_vr, n_outputs;
    int32_t *slots;                      /* n_vr input slots, then n_vr output slots (-1: not served) */
    double *outputs;                     /* n_outputs */
    Buf deferred_vr, deferred_values;    /* u32 value references, f64 values */
    uint32_t n_deferred;
} Mirror;

#define MAX_DEFERRED 4096                /* inputs stored before a write goes to the runtime itself */

typedef struct {
    int fd;
    pid_t pid;
    int dead;                            /* the runtime process is gone: every call is refused */
    Buf out, in, sent;                   /* sent: the deferred inputs and the request, as written */
    Rd rd;                               /* the last RESULT, after its status */
    Mirror mx;
    void *owner;                         /* the proxy's instance, for log */
    void (*log)(void *owner, int status, const char *category, const char *message);
} Runtime;

static void runtime_say(Runtime *r, int status, const char *fmt, ...) {
    char buf[2048];
    va_list ap; va_start(ap, fmt); vsnprintf(buf, sizeof buf, fmt, ap); va_end(ap);
    r->log(r->owner, status, status >= RUNTIME_ERROR ? "logStatusError" : "logStatusWarning", buf);
}

/* the runtime's end: its exit status, reaped within ~1 s (it may still be exiting) */
static void describe_end(Runtime *r, char *why, size_t n) {
    int status = 0;
    pid_t got = 0;
    for (int i = 0; i < 100 && got == 0; i++) {
        got = waitpid(r->pid, &status, WNOHANG);
        if (got == 0) { struct timespec ts = {0, 10000000}; nanosleep(&ts, NULL); }
    }
    if (got == r->pid && WIFSIGNALED(status)) snprintf(why, n, "was killed by signal %d", WTERMSIG(status));
    else if (got == r->pid) snprintf(why, n, "exited with status %d", WEXITSTATUS(status));
    else snprintf(why, n, "closed its connection");
    if (got == r->pid) r->pid = 0;
}

/* 1 if the outputs vr[0..n-1] were copied to v from the mirror */
static int mirror_get(const Runtime *r, const uint32_t vr[], size_t n, double v[]) {
    const Mirror *m = &r->mx;
    if (r->dead || m->broken || !m->present || !m->get_ready) return 0;
    const int32_t *slot = m->slots + m->n_vr;
    for (size_t i = 0; i < n; i++)
        if (vr[i] >= m->n_vr || slot[vr[i]] < 0 || (uint32_t)slot[vr[i]] >= m->n_outputs) return 0;
    for (size_t i = 0; i < n; i++) v[i] = m->outputs[slot[vr[i]]];
    return 1;
}

/* 1 if the inputs vr[0..n-1] were stored for the next request */
static int mirror_set(Runtime *r, const uint32_t vr[], size_t n, const double v[]) {
    Mirror *m = &r->mx;
    if (r->dead || m->broken || !m->present || !m->set_ready || n > MAX_DEFERRED - m->n_deferred) return 0;
    for (size_t i = 0; i < n; i++)
        if (vr[i] >= m->n_vr || m->slots[vr[i]] < 0) return 0;
    size_t had_vr = m->deferred_vr.n, had_values = m->deferred_values.n;
    if (buf_put(&m->deferred_vr, vr, n * sizeof *vr) || buf_put(&m->deferred_values, v, n * sizeof *v)) {
        m->deferred_vr.n = had_vr;
        m->deferred_values.n = had_values;
        return 0;
    }
    m->n_deferred += (uint32_t)n;
    if (m->set_clears_get) m->get_ready = 0;
    return 1;
}

/* an EXCHANGE reply into the mirror; 0 if it does not check out (the mirror is then dropped) */
static int mirror_take(Mirror *m, Rd *rd) {
    m->present = get_i32(rd);
    if (!m->present) { m->n_vr = 0; return !rd->bad; }
    m->get_ready = get_i32(rd); m->set_ready = get_i32(rd); m->set_clears_get = get_i32(rd);
    if (get_i32(rd)) {
        uint32_t n_vr = get_u32(rd);
        const int32_t *slots = get_items(rd, 2 * (size_t)n_vr, sizeof *slots);
        int32_t *copy = slots ? realloc(m->slots, (2 * (size_t)n_vr + 1) * sizeof *copy) : NULL;
        if (!copy) return 0;
        memcpy(copy, slots, 2 * (size_t)n_vr * sizeof *copy);
        m->slots = copy;
        m->n_vr = n_vr;
    }
    uint32_t n = get_u32(rd);
    const double *outputs = get_items(rd, n, sizeof *outputs);
    if (!outputs) return 0;
    if (n > m->n_outputs || !m->outputs) {
        double *grown = realloc(m->outputs, (n + 1) * sizeof *grown);
        if (!grown) return 0;
        m->outputs = grown;
    }
    memcpy(m->outputs, outputs, n * sizeof *outputs);
    if (m->get_ready) m->n_outputs = n;
    return !rd->bad;
}

/* r->out as written: behind the inputs the mirror stored, in one write */
static int send_request(Runtime *r) {
    Mirror *m = &r->mx;
    if (!m->n_deferred) return send_msg(r->fd, &r->out);
    Buf *b = &r->sent;
    buf_begin(b, OP_DEFERRED_SET);
    put_u32(b, m->n_deferred);
    buf_put(b, m->deferred_vr.p, m->deferred_vr.n);
    buf_put(b, m->deferred_values.p, m->deferred_values.n);
    buf_seal(b);
    buf_seal(&r->out);
    int grown = buf_put(b, r->out.p, r->out.n);
    m->n_deferred = 0;
    m->deferred_vr.n = m->deferred_values.n = 0;
    return grown ? -1 : send_all(r->fd, b->p, b->n);
}

/* send r->out, hand LOG replies to r->log, return the RESULT's status (r->rd then at its outputs); status
 * values outside OK..max_status are an error */
static int runtime_call(Runtime *r, const char *fn, int max_status) {
    if (r->dead) {
        runtime_say(r, RUNTIME_ERROR, "%s: the FMU's runtime process ended earlier; free this instance", fn);
        return RUNTIME_ERROR;
    }
    r->mx.get_ready = r->mx.set_ready = 0;   /* until the reply says what this call left */
    if (send_request(r) == 0) {
        for (;;) {
            int code = recv_msg(r->fd, &r->in, &r->rd, REPLY_SPIN_NS);
            if (code == REPLY_EXCHANGE) {
                if (!mirror_take(&r->mx, &r->rd)) r->mx.broken = 1;
                continue;
            }
            if (code == REPLY_LOG) {
                int32_t st = get_i32(&r->rd);
                char category[256], message[16384];
                get_str(&r->rd, category, sizeof category);
                get_str(&r->rd, message, sizeof message);
                if (!r->rd.bad) r->log(r->owner, st, category, message);
                continue;
            }
            if (code == REPLY_RESULT) {
                int32_t st = get_i32(&r->rd);
                return st >= 0 && st <= max_status ? st : RUNTIME_ERROR;
            }
            break;
        }
    }
    r->dead = 1;
    r->mx.present = 0;
    char why[128];
    int pid = (int)r->pid;
    describe_end(r, why, sizeof why);
    runtime_say(r, RUNTIME_ERROR, "%s: the FMU's runtime process (pid %d) %s", fn, pid, why);
    return RUNTIME_ERROR;
}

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

/* start the runtime server of the FMU this binary belongs to; 0, or -1 with the reason in err */
static int runtime_start(Runtime *r, char *err, size_t errn) {
    char so[4096];
    int fds[2];
    r->fd = -1;
    if (self_path(so, sizeof so)) { snprintf(err, errn, "cannot find this FMU's binary (dladdr)"); return -1; }
    if (socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, fds)) {
        snprintf(err, errn, "socketpair: %s", strerror(errno));
        return -1;
    }
    r->pid = start_server(so, fds[1], err, errn);
    close(fds[1]);
    r->fd = fds[0];
    if (r->pid < 0) { r->pid = 0; return -1; }
    return 0;
}

static void runtime_close(Runtime *r) {
    if (r->fd >= 0) close(r->fd);
    if (r->pid > 0) {                                   /* it exits on EOF; reap it, kill it if it lingers */
        int status;
        pid_t got = 0;
        for (int i = 0; i < 200 && (got = waitpid(r->pid, &status, WNOHANG)) == 0; i++) {
            struct timespec ts = {0, 10000000}; nanosleep(&ts, NULL);
        }
        if (got == 0) { kill(r->pid, SIGKILL); waitpid(r->pid, &status, 0); }
    }
    free(r->out.p); free(r->in.p); free(r->sent.p);
    free(r->mx.slots); free(r->mx.outputs); free(r->mx.deferred_vr.p); free(r->mx.deferred_values.p);
}

#endif
