/* shim_api.h - the FMI functions both shims implement alike, written once: forwarding a call (FWDC, FWD) and
 * the FMU state functions over the set of handles an instance created (shim_python.h). The including file
 * (fmu_shim.c, fmu_shim3.c) first includes its FMI version's names (fmi2_names.h, fmi3_names.h: ST, ST_OK,
 * ST_WARNING, ST_ERROR, ST_FATAL, EXPORT, INSTANCE, STATE, BYTE, GET_STATE, SET_STATE, FREE_STATE, STATE_SIZE,
 * SERIALIZE_STATE, DESERIALIZE_STATE) and defines its instance type W (fields real, worst, dead,
 * states, fx) and refuse(W *, fmt, ...), which logs an error of the shim's own and returns ST_ERROR. */
#ifndef FLEXARM_SHIM_API_H
#define FLEXARM_SHIM_API_H

#define SHIM_PASTE_(a, b) a##b
#define SHIM_PASTE(a, b) SHIM_PASTE_(a, b)
#define SHIM_TYPE(f) SHIM_PASTE(f, TYPE)     /* the function type the FMI headers declare: fmi3GetFMUStateTYPE */
#define SHIM_STR_(x) #x
#define SHIM_STR(x) SHIM_STR_(x)

/* FX_BLOCK_FUNCTION (fast_exchange.h): the instance's block for a portable FMU's runtime server */
EXPORT const FastExchange *flexarmFastExchangeBlock(void *c) {
    const W *w = c;
    return w && !w->dead && w->fx.header ? &w->fx : NULL;
}

/* A forwarded call: the worst status logged during it is returned if worse than the wrapper's (header of
 * fmu_shim.c / fmu_shim3.c), and after a fatal the instance refuses every call. params: full parameter list
 * starting with INSTANCE c; args: argument list of the real call; check: statements run before the call
 * (they may return a refusal) */
#define FWDC(name, params, args, check)                                      \
    EXPORT ST name params {                                                  \
        static SHIM_TYPE(name) *f = NULL;                                    \
        if (!f) f = (SHIM_TYPE(name) *)shim_sym(SHIM_STR(name));             \
        if (!c) return ST_ERROR;                                             \
        if (!f) return ST_FATAL;                                             \
        W *w = (W *)c;                                                       \
        if (w->dead) return ST_FATAL;                                        \
        check                                                                \
        w->worst = ST_OK;                                                    \
        ST r = f args;                                                       \
        if (w->worst > r) r = w->worst;                                      \
        if (r == ST_FATAL) w->dead = 1;                                      \
        return r;                                                            \
    }
#define FWD(name, params, args) FWDC(name, params, args, )

#define KNOWN_STATE(fn, s)                                                                                     \
    if (!(s)) return refuse(w, fn ": the FMU state is NULL");                                                 \
    if (state_index(&w->states, s) < 0) return refuse(w, fn ": FMU state %p was not created by this instance or was freed", (void *)(s));

static SHIM_TYPE(FREE_STATE) *real_free_state(void) {
    static SHIM_TYPE(FREE_STATE) *f = NULL;
    if (!f) f = (SHIM_TYPE(FREE_STATE) *)shim_sym(SHIM_STR(FREE_STATE));
    return f;
}

/* a new handle from the wrapper: kept if the call succeeded, freed otherwise (a refused state is Python's None) */
static ST adopt_state(W *w, ST r, STATE fresh, STATE *s, const char *fn) {
    SHIM_TYPE(FREE_STATE) *free_state = real_free_state();
    if (r > ST_WARNING || !fresh) {
        if (fresh && free_state) free_state(w->real, &fresh);
        return r > ST_WARNING ? r : refuse(w, "%s: no state was created", fn);
    }
    int old = *s ? state_index(&w->states, *s) : -1;
    if (old >= 0) {                        /* FMI 2.0 and 3.0: a non-NULL *FMUState is overwritten (reused) */
        if (free_state) free_state(w->real, s);
        state_drop(&w->states, old);
    }
    if (state_add(&w->states, fresh) != 0) {
        if (free_state) free_state(w->real, &fresh);
        return refuse(w, "%s: out of memory", fn);
    }
    *s = fresh;
    return r;
}

EXPORT ST GET_STATE(INSTANCE c, STATE *s) {
    static SHIM_TYPE(GET_STATE) *f = NULL;
    if (!f) f = (SHIM_TYPE(GET_STATE) *)shim_sym(SHIM_STR(GET_STATE));
    if (!c) return ST_ERROR;
    W *w = (W *)c;
    if (!f || w->dead) return ST_FATAL;
    if (!s) return refuse(w, SHIM_STR(GET_STATE) ": the FMUState pointer is NULL");
    if (*s && state_index(&w->states, *s) < 0)
        return refuse(w, SHIM_STR(GET_STATE) ": *FMUState %p is neither NULL nor a state of this instance", (void *)*s);
    STATE fresh = NULL;
    w->worst = ST_OK;
    ST r = f(w->real, &fresh);
    if (w->worst > r) r = w->worst;
    if (r == ST_FATAL) { w->dead = 1; return r; }
    return adopt_state(w, r, fresh, s, SHIM_STR(GET_STATE));
}

FWDC(SET_STATE, (INSTANCE c, STATE s), (R, s), KNOWN_STATE(SHIM_STR(SET_STATE), s))

EXPORT ST FREE_STATE(INSTANCE c, STATE *s) {
    if (!c) return ST_ERROR;
    W *w = (W *)c;
    if (w->dead) return ST_FATAL;
    if (!s || !*s) return ST_OK;          /* FMI 2.0 and 3.0: a NULL state is ignored (so is a second free) */
    int i = state_index(&w->states, *s);
    if (i < 0) return refuse(w, SHIM_STR(FREE_STATE) ": FMU state %p was not created by this instance or was freed", (void *)*s);
    SHIM_TYPE(FREE_STATE) *f = real_free_state();
    if (!f) return ST_FATAL;
    f(w->real, s);
    state_drop(&w->states, i);
    *s = NULL;
    return ST_OK;
}

FWDC(STATE_SIZE, (INSTANCE c, STATE s, size_t *n), (R, s, n),
     KNOWN_STATE(SHIM_STR(STATE_SIZE), s)
     if (!n) return refuse(w, SHIM_STR(STATE_SIZE) ": the size pointer is NULL");)

EXPORT ST SERIALIZE_STATE(INSTANCE c, STATE s, BYTE b[], size_t n) {
    static SHIM_TYPE(SERIALIZE_STATE) *f = NULL;
    if (!f) f = (SHIM_TYPE(SERIALIZE_STATE) *)shim_sym(SHIM_STR(SERIALIZE_STATE));
    if (!c) return ST_ERROR;
    W *w = (W *)c;
    if (!f || w->dead) return ST_FATAL;
    KNOWN_STATE(SHIM_STR(SERIALIZE_STATE), s)
    size_t needed = 0;
    ST r = STATE_SIZE(c, s, &needed);
    if (r > ST_WARNING) return r;
    if (n < needed) return refuse(w, SHIM_STR(SERIALIZE_STATE) ": the buffer has %zu bytes, the state needs %zu", n, needed);
    if (needed > 0 && !b) return refuse(w, SHIM_STR(SERIALIZE_STATE) ": the buffer is NULL");
    w->worst = ST_OK;
    r = f(w->real, s, b, needed);          /* the wrappers copy as many bytes as they are told */
    if (w->worst > r) r = w->worst;
    if (r == ST_FATAL) w->dead = 1;
    return r;
}

EXPORT ST DESERIALIZE_STATE(INSTANCE c, const BYTE b[], size_t n, STATE *s) {
    static SHIM_TYPE(DESERIALIZE_STATE) *f = NULL;
    if (!f) f = (SHIM_TYPE(DESERIALIZE_STATE) *)shim_sym(SHIM_STR(DESERIALIZE_STATE));
    if (!c) return ST_ERROR;
    W *w = (W *)c;
    if (!f || w->dead) return ST_FATAL;
    if (!s) return refuse(w, SHIM_STR(DESERIALIZE_STATE) ": the FMUState pointer is NULL");
    if (n > 0 && !b) return refuse(w, SHIM_STR(DESERIALIZE_STATE) ": the byte array is NULL");
    if (*s && state_index(&w->states, *s) < 0)
        return refuse(w, SHIM_STR(DESERIALIZE_STATE) ": *FMUState %p is neither NULL nor a state of this instance", (void *)*s);
    static const BYTE none[1] = {0};
    STATE fresh = NULL;
    w->worst = ST_OK;
    ST r = f(w->real, n ? b : none, n, &fresh);
    if (w->worst > r) r = w->worst;
    if (r == ST_FATAL) { w->dead = 1; return r; }
    char why[2048];
    if (r <= ST_WARNING && fresh && state_problem(fresh, why, sizeof why)) {
        SHIM_TYPE(FREE_STATE) *free_state = real_free_state();
        if (free_state) free_state(w->real, &fresh);
        return refuse(w, SHIM_STR(DESERIALIZE_STATE) ": %s", why);
    }
    return adopt_state(w, r, fresh, s, SHIM_STR(DESERIALIZE_STATE));
}

#endif
