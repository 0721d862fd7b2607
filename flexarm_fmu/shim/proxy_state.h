/* proxy_state.h - the FMU state functions of both proxies (fmu_proxy.c, fmu_proxy3.c), written once over names
 * the including file gives first: its FMI version's names (fmi2_names.h, fmi3_names.h), and BEGIN(op),
 * refuse(p, fmt, ...) and call(p, fn). The handles are the runtime's own
 * pointers, passed through and checked there (fmu_shim.c, fmu_shim3.c: shim_api.h). */
#ifndef FLEXARM_PROXY_STATE_H
#define FLEXARM_PROXY_STATE_H

#define PROXY_STR_(x) #x
#define PROXY_STR(x) PROXY_STR_(x)

static ST state_call(INSTANCE c, int op, STATE *s, const char *fn) {
    BEGIN(op);
    if (!s) return refuse(p, "%s: the FMUState pointer is NULL", fn);
    put_u64(&p->rt.out, (uint64_t)(uintptr_t)*s);
    ST st = call(p, fn);
    uint64_t handle = get_u64(&p->rt.rd);
    if (!p->rt.rd.bad && st != ST_FATAL && !p->rt.dead) *s = (STATE)(uintptr_t)handle;
    return st;
}
EXPORT ST GET_STATE(INSTANCE c, STATE *s) { return state_call(c, OP_GET_STATE, s, PROXY_STR(GET_STATE)); }
EXPORT ST FREE_STATE(INSTANCE c, STATE *s) {
    if (c && (!s || !*s)) return ST_OK;                  /* FMI 2.0 and 3.0: a NULL state is ignored */
    return state_call(c, OP_FREE_STATE, s, PROXY_STR(FREE_STATE));
}
EXPORT ST SET_STATE(INSTANCE c, STATE s) {
    BEGIN(OP_SET_STATE);
    put_u64(&p->rt.out, (uint64_t)(uintptr_t)s);
    return call(p, PROXY_STR(SET_STATE));
}
EXPORT ST STATE_SIZE(INSTANCE c, STATE s, size_t *n) {
    BEGIN(OP_STATE_SIZE);
    if (!n) return refuse(p, PROXY_STR(STATE_SIZE) ": the size pointer is NULL");
    put_u64(&p->rt.out, (uint64_t)(uintptr_t)s);
    ST st = call(p, PROXY_STR(STATE_SIZE));
    uint64_t size = get_u64(&p->rt.rd);
    if (st <= ST_WARNING && !p->rt.rd.bad) *n = (size_t)size;
    return st;
}
EXPORT ST SERIALIZE_STATE(INSTANCE c, STATE s, BYTE b[], size_t n) {
    BEGIN(OP_SERIALIZE_STATE);
    if (n > 0 && !b) return refuse(p, PROXY_STR(SERIALIZE_STATE) ": the buffer is NULL");
    put_u64(&p->rt.out, (uint64_t)(uintptr_t)s);
    put_u64(&p->rt.out, n);
    ST st = call(p, PROXY_STR(SERIALIZE_STATE));
    if (st > ST_WARNING) return st;
    uint64_t k = get_u64(&p->rt.rd);
    const void *bytes = get_items(&p->rt.rd, (size_t)k, 1);
    if (!bytes || k > n) return refuse(p, PROXY_STR(SERIALIZE_STATE) ": the FMU's runtime sent %llu bytes for a buffer of %zu",
                                       (unsigned long long)k, n);
    memcpy(b, bytes, (size_t)k);
    return st;
}
EXPORT ST DESERIALIZE_STATE(INSTANCE c, const BYTE b[], size_t n, STATE *s) {
    BEGIN(OP_DESERIALIZE_STATE);
    if (!s) return refuse(p, PROXY_STR(DESERIALIZE_STATE) ": the FMUState pointer is NULL");
    if (n > 0 && !b) return refuse(p, PROXY_STR(DESERIALIZE_STATE) ": the byte array is NULL");
    if (n > WIRE_MAX_MESSAGE / 2) return refuse(p, PROXY_STR(DESERIALIZE_STATE) ": %zu bytes is not a state of this FMU", n);
    put_u64(&p->rt.out, (uint64_t)(uintptr_t)*s);
    put_u64(&p->rt.out, n);
    buf_put(&p->rt.out, b, n);
    ST st = call(p, PROXY_STR(DESERIALIZE_STATE));
    uint64_t handle = get_u64(&p->rt.rd);
    if (st <= ST_WARNING && !p->rt.rd.bad) *s = (STATE)(uintptr_t)handle;
    return st;
}

#endif
