/* host.c - minimal FMI 2.0 co-simulation master (C, no Python): plant + controller, Gauss-Seidel.
 * Usage: ./host <plant_unzip_dir> <controller_unzip_dir> [steps=1000] [h=0.001] [t0=0]
 *        ./host --loop <loop_unzip_dir> [steps] [h] [t0]   (one FMU with outputs q[1..3], tip_x, tip_y: stepped)
 * Loads <dir>/binaries/linux64/<modelIdentifier>.so with dlopen(RTLD_NOW|RTLD_LOCAL).
 * build: gcc -O2 -Wall -o host host.c -ldl -I../../flexarm_fmu/shim/fmi
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"
#include "md.h"

typedef struct {
    void *lib;
    fmi2Component c;
    char md[65536];
    fmi2InstantiateTYPE *inst; fmi2FreeInstanceTYPE *free_;
    fmi2SetupExperimentTYPE *setup; fmi2EnterInitializationModeTYPE *enter; fmi2ExitInitializationModeTYPE *exit_;
    fmi2GetRealTYPE *getR; fmi2SetRealTYPE *setR; fmi2DoStepTYPE *step; fmi2TerminateTYPE *term;
} Fmu;

static void logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status st, fmi2String cat, fmi2String msg, ...) {
    (void)env;
    char buf[8192]; va_list ap; va_start(ap, msg); vsnprintf(buf, sizeof buf, msg, ap); va_end(ap);
    printf("  [log %s status=%d %s] %s\n", inst, st, cat ? cat : "", buf);
}
static const fmi2CallbackFunctions CB = {logger, calloc, free, NULL, NULL};

static fmi2ValueReference vr_of(const Fmu *f, const char *name) { return vr_in(f->md, name); }
#define CHECK(call) do { fmi2Status s_ = (call); if (s_ > fmi2Warning) { \
    fprintf(stderr, "FAILED %s -> status %d\n", #call, s_); exit(3); } } while (0)

static void load(Fmu *f, const char *dir, const char *name) {
    char path[4096], id[256], guid[128];
    read_md(dir, f->md, sizeof f->md);
    if (attr(f->md, "modelIdentifier", id, sizeof id) || attr(f->md, "guid", guid, sizeof guid)) exit(1);
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, id);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) { fprintf(stderr, "dlopen failed: %s\n", dlerror()); exit(1); }
#define SYM(field, s) if (!(f->field = dlsym(f->lib, s))) { fprintf(stderr, "missing %s\n", s); exit(1); }
    SYM(inst, "fmi2Instantiate") SYM(free_, "fmi2FreeInstance") SYM(setup, "fmi2SetupExperiment")
    SYM(enter, "fmi2EnterInitializationMode") SYM(exit_, "fmi2ExitInitializationMode") SYM(getR, "fmi2GetReal")
    SYM(setR, "fmi2SetReal") SYM(step, "fmi2DoStep") SYM(term, "fmi2Terminate")
    char uri[4200]; snprintf(uri, sizeof uri, "file://%s/resources", dir);
    f->c = f->inst(name, fmi2CoSimulation, guid, uri, &CB, fmi2False, fmi2True);
    if (!f->c) { fprintf(stderr, "fmi2Instantiate(%s) returned NULL\n", name); exit(1); }
    printf("loaded %s (%s, guid %s)\n", name, id, guid);
}

static int run_loop(int argc, char **argv) { /* the closed loop as one FMU (FlexArmLoop.fmu): step it */
    int steps = argc > 3 ? atoi(argv[3]) : 1000; double h = argc > 4 ? atof(argv[4]) : 1e-3; double t0 = argc > 5 ? atof(argv[5]) : 0.0;
    static Fmu L;
    load(&L, argv[2], "loop");
    fmi2ValueReference out[5] = {vr_of(&L, "q[1]"), vr_of(&L, "q[2]"), vr_of(&L, "q[3]"), vr_of(&L, "tip_x"),
                                 vr_of(&L, "tip_y")};
    CHECK(L.setup(L.c, fmi2False, 0.0, t0, fmi2True, t0 + steps * h));
    CHECK(L.enter(L.c));
    CHECK(L.exit_(L.c));
    for (int n = 0; n < steps; n++) CHECK(L.step(L.c, t0 + n * h, h, fmi2True));
    double y[5];
    CHECK(L.getR(L.c, out, 5, y));
    printf("FINAL %.17g %.17g %.17g %.17g %.17g\n", y[0], y[1], y[2], y[3], y[4]);
    CHECK(L.term(L.c)); L.free_(L.c);
    printf("OK %d steps\n", steps);
    fflush(stdout);
    return 0;
}

int main(int argc, char **argv) {
    if (argc >= 3 && strcmp(argv[1], "--loop") == 0) return run_loop(argc, argv);
    if (argc < 3) { fprintf(stderr, "usage: %s plant_dir ctrl_dir [steps] [h] [t0] [payload_kg]\n", argv[0]); return 1; }
    int steps = argc > 3 ? atoi(argv[3]) : 1000; double h = argc > 4 ? atof(argv[4]) : 1e-3; double t0 = argc > 5 ? atof(argv[5]) : 0.0;
    double payload = argc > 6 ? atof(argv[6]) : -1.0;   /* < 0: the plant's own */
    static Fmu P, C;
    load(&P, argv[1], "plant"); load(&C, argv[2], "controller");
    const char *qn[7] = {"q[1]", "q[2]", "q[3]", "dq[1]", "dq[2]", "dq[3]", "measurement_time"}, *tn[3] = {"tau[1]", "tau[2]", "tau[3]"};
    fmi2ValueReference p_q[7], c_q[7], c_tau[3], p_tau[3], p_tip[2] = {vr_of(&P, "tip_x"), vr_of(&P, "tip_y")};
    for (int i = 0; i < 7; i++) { p_q[i] = vr_of(&P, qn[i]); c_q[i] = vr_of(&C, qn[i]); }
    for (int i = 0; i < 3; i++) { c_tau[i] = vr_of(&C, tn[i]); p_tau[i] = vr_of(&P, tn[i]); }
    Fmu *all[2] = {&P, &C};
    if (payload >= 0) { fmi2ValueReference m = vr_of(&P, "payload_mass"); CHECK(P.setR(P.c, &m, 1, &payload)); }
    for (int k = 0; k < 2; k++) {
        CHECK(all[k]->setup(all[k]->c, fmi2False, 0.0, t0, fmi2True, t0 + steps * h));
        CHECK(all[k]->enter(all[k]->c));
        CHECK(all[k]->exit_(all[k]->c));
    }
    double y[7], tau[3], tip[2], t = t0;
    for (int n = 0; n < steps; n++) {           /* Gauss-Seidel: plant out -> ctrl in -> ctrl out -> plant in */
        CHECK(P.getR(P.c, p_q, 7, y));
        CHECK(C.setR(C.c, c_q, 7, y));
        CHECK(C.getR(C.c, c_tau, 3, tau));
        CHECK(P.setR(P.c, p_tau, 3, tau));
        CHECK(P.step(P.c, t, h, fmi2True));
        CHECK(C.step(C.c, t, h, fmi2True));
        t = t0 + (n + 1) * h;
        if (steps >= 4 && (n + 1) % (steps / 4) == 0) {  /* 4 progress lines (none for fewer steps) */
            CHECK(P.getR(P.c, p_q, 7, y)); CHECK(P.getR(P.c, p_tip, 2, tip));
            printf("t=%.3f q=[%.5f %.5f %.5f] tau=[%.4f %.4f %.4f] tip=(%.4f, %.4f)\n", t, y[0], y[1], y[2],
                   tau[0], tau[1], tau[2], tip[0], tip[1]);
        }
    }
    CHECK(P.getR(P.c, p_q, 7, y)); CHECK(P.getR(P.c, p_tip, 2, tip));
    printf("FINAL %.17g %.17g %.17g %.17g %.17g\n", y[0], y[1], y[2], tip[0], tip[1]);
    for (int k = 0; k < 2; k++) { CHECK(all[k]->term(all[k]->c)); all[k]->free_(all[k]->c); }
    printf("OK %d steps\n", steps);
    fflush(stdout);
    return 0;
}
