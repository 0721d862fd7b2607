/* host3.c - minimal FMI 3.0 co-simulation master (C, no Python): plant + controller, Gauss-Seidel.
 * Usage: ./host3 <plant_unzip_dir> <controller_unzip_dir> [steps=1000] [h=0.001] [t0=0] [--bad]
 * Loads <dir>/binaries/x86_64-linux/<modelIdentifier>.so with dlopen(RTLD_NOW|RTLD_LOCAL).
 * --bad: after the loop, bad input through the C API to the plant, each case printed as "BAD <case> status=<s>",
 * then one more plant step ("AFTER status=<s>": the instance is still usable), then terminate and free.
 * build: gcc -O2 -Wall -o host3 host3.c -ldl -I../../flexarm_fmu/shim/fmi
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"
#include "md.h"

typedef struct {
    void *lib;
    fmi3Instance c;
    char name[64];
    char md[65536];
    fmi3InstantiateCoSimulationTYPE *inst; fmi3FreeInstanceTYPE *free_;
    fmi3EnterInitializationModeTYPE *enter; fmi3ExitInitializationModeTYPE *exit_;
    fmi3GetFloat64TYPE *getF; fmi3SetFloat64TYPE *setF; fmi3DoStepTYPE *step; fmi3TerminateTYPE *term;
} Fmu;

static void logger(fmi3InstanceEnvironment env, fmi3Status st, fmi3String cat, fmi3String msg) {
    printf("  [log %s status=%d %s] %s\n", (const char *)env, st, cat ? cat : "", msg);
}

#define CHECK(call) do { fmi3Status s_ = (call); if (s_ > fmi3Warning) { \
    fprintf(stderr, "FAILED %s -> status %d\n", #call, s_); exit(3); } } while (0)
#define SYM(lib, s) sym_or_exit(lib, s)

static void *sym_or_exit(void *lib, const char *s) {
    void *f = dlsym(lib, s);
    if (!f) { fprintf(stderr, "missing %s\n", s); exit(1); }
    return f;
}

static void load(Fmu *f, const char *dir, const char *name) {
    char path[4096], id[256], token[128];
    read_md(dir, f->md, sizeof f->md);
    if (attr(f->md, "modelIdentifier", id, sizeof id) || attr(f->md, "instantiationToken", token, sizeof token)) exit(1);
    snprintf(path, sizeof path, "%s/binaries/x86_64-linux/%s.so", dir, id);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) { fprintf(stderr, "dlopen failed: %s\n", dlerror()); exit(1); }
    f->inst = SYM(f->lib, "fmi3InstantiateCoSimulation"); f->free_ = SYM(f->lib, "fmi3FreeInstance");
    f->enter = SYM(f->lib, "fmi3EnterInitializationMode"); f->exit_ = SYM(f->lib, "fmi3ExitInitializationMode");
    f->getF = SYM(f->lib, "fmi3GetFloat64"); f->setF = SYM(f->lib, "fmi3SetFloat64");
    f->step = SYM(f->lib, "fmi3DoStep"); f->term = SYM(f->lib, "fmi3Terminate");
    char resources[4200]; snprintf(resources, sizeof resources, "%s/resources/", dir);  /* FMI 3.0: a path */
    snprintf(f->name, sizeof f->name, "%s", name);
    f->c = f->inst(name, token, resources, fmi3False, fmi3True, fmi3False, fmi3False, NULL, 0, f->name, logger, NULL);
    if (!f->c) { fprintf(stderr, "fmi3InstantiateCoSimulation(%s) returned NULL\n", name); exit(1); }
    printf("loaded %s (%s, token %s)\n", name, id, token);
}

static fmi3Status do_step(Fmu *f, double t, double h) {
    fmi3Boolean event, terminate, early;
    fmi3Float64 last;
    return f->step(f->c, t, h, fmi3True, &event, &terminate, &early, &last);
}

/* host mistakes the FMU must answer with fmi3Error (3); pythonfmu3's own binary crashes on all but nvalues */
static void bad_input(Fmu *P, const fmi3ValueReference vr[6], double t, double h) {
    fmi3GetFMUStateTYPE *get_state = SYM(P->lib, "fmi3GetFMUState");
    fmi3SetFMUStateTYPE *set_state = SYM(P->lib, "fmi3SetFMUState");
    fmi3FreeFMUStateTYPE *free_state = SYM(P->lib, "fmi3FreeFMUState");
    fmi3GetFloat32TYPE *get_f32 = SYM(P->lib, "fmi3GetFloat32");
    double y[8];
    float y32[1];
    int not_a_state = 0;
    printf("BAD null-instance status=%d\n", P->getF(NULL, vr, 6, y, 6));
    printf("BAD null-array status=%d\n", P->getF(P->c, NULL, 6, y, 6));
    printf("BAD nvalues status=%d\n", P->getF(P->c, vr, 6, y, 8));
    printf("BAD unknown-state status=%d\n", set_state(P->c, (fmi3FMUState)&not_a_state));
    fmi3FMUState s = NULL;
    CHECK(get_state(P->c, &s));
    fmi3FMUState freed = s;
    CHECK(free_state(P->c, &s));
    printf("BAD freed-state status=%d\n", set_state(P->c, freed));
    printf("BAD float32 status=%d\n", get_f32(P->c, vr, 1, y32, 1));
    printf("BAD dostep-null status=%d\n", P->step(P->c, t, h, fmi3True, NULL, NULL, NULL, NULL));
    printf("AFTER status=%d\n", do_step(P, t, h));
}

int main(int argc, char **argv) {
    if (argc < 3) { fprintf(stderr, "usage: %s plant_dir ctrl_dir [steps] [h] [t0] [--bad | payload_kg]\n", argv[0]); return 1; }
    int steps = argc > 3 ? atoi(argv[3]) : 1000; double h = argc > 4 ? atof(argv[4]) : 1e-3; double t0 = argc > 5 ? atof(argv[5]) : 0.0;
    int bad = argc > 6 && strcmp(argv[6], "--bad") == 0;
    double payload = argc > 6 && !bad ? atof(argv[6]) : -1.0;   /* < 0: the plant's own */
    static Fmu P, C;
    load(&P, argv[1], "plant"); load(&C, argv[2], "controller");
    const char *qn[7] = {"q[1]", "q[2]", "q[3]", "dq[1]", "dq[2]", "dq[3]", "measurement_time"}, *tn[3] = {"tau[1]", "tau[2]", "tau[3]"};
    fmi3ValueReference p_q[7], c_q[7], c_tau[3], p_tau[3], p_tip[2] = {vr_in(P.md, "tip_x"), vr_in(P.md, "tip_y")};
    for (int i = 0; i < 7; i++) { p_q[i] = vr_in(P.md, qn[i]); c_q[i] = vr_in(C.md, qn[i]); }
    for (int i = 0; i < 3; i++) { c_tau[i] = vr_in(C.md, tn[i]); p_tau[i] = vr_in(P.md, tn[i]); }
    Fmu *all[2] = {&P, &C};
    if (payload >= 0) { fmi3ValueReference m = vr_in(P.md, "payload_mass"); CHECK(P.setF(P.c, &m, 1, &payload, 1)); }
    for (int k = 0; k < 2; k++) {
        CHECK(all[k]->enter(all[k]->c, fmi3False, 0.0, t0, fmi3True, t0 + steps * h));
        CHECK(all[k]->exit_(all[k]->c));
    }
    double y[7], tau[3], tip[2], t = t0;
    for (int n = 0; n < steps; n++) {           /* Gauss-Seidel: plant out -> ctrl in -> ctrl out -> plant in */
        CHECK(P.getF(P.c, p_q, 7, y, 7));
        CHECK(C.setF(C.c, c_q, 7, y, 7));
        CHECK(C.getF(C.c, c_tau, 3, tau, 3));
        CHECK(P.setF(P.c, p_tau, 3, tau, 3));
        CHECK(do_step(&P, t, h));
        CHECK(do_step(&C, t, h));
        t = t0 + (n + 1) * h;
        if (steps >= 4 && (n + 1) % (steps / 4) == 0) {
            CHECK(P.getF(P.c, p_q, 7, y, 7)); CHECK(P.getF(P.c, p_tip, 2, tip, 2));
            printf("t=%.3f q=[%.5f %.5f %.5f] tau=[%.4f %.4f %.4f] tip=(%.4f, %.4f)\n", t, y[0], y[1], y[2],
                   tau[0], tau[1], tau[2], tip[0], tip[1]);
        }
    }
    CHECK(P.getF(P.c, p_q, 7, y, 7)); CHECK(P.getF(P.c, p_tip, 2, tip, 2));
    printf("FINAL %.17g %.17g %.17g %.17g %.17g\n", y[0], y[1], y[2], tip[0], tip[1]);
    if (bad) bad_input(&P, p_q, t, h);
    for (int k = 0; k < 2; k++) { CHECK(all[k]->term(all[k]->c)); all[k]->free_(all[k]->c); }
    printf("OK %d steps\n", steps);
    fflush(stdout);
    return 0;
}
