/* A small native host for the closed loop of both native FMUs (tests, benchmarks): loads the
 * plant's and the controller's shared libraries with dlopen (no Python in the process) and runs
 * them as co-simulation, FMI 2.0 or 3.0, in the master's Gauss-Seidel order: the controller steps
 * on the plant's outputs, then the plant on the controller's command.
 *
 *   closed_loop <2|3> <log|twin|time|state> <plant.so> <plant token> <controller.so> <controller token>
 *               <h> <T> <plant outputs> <plant inputs> <controller inputs> <controller outputs> [assignment ...]
 *
 * The four lists are value references "0,1,2": the plant's state outputs (x, y, psi, u, v, r)
 * feed the controller's inputs in order, the controller's outputs (tau_u, tau_r) the plant's
 * inputs. Assignments before initialisation: p<vr>=<real> (plant), c<vr>=<real>, ci<vr>=<int>,
 * cs<vr>=<string> (controller); with the prefix B: they apply to the second loop of `twin` only.
 *
 * log:   one line a step, "t x y psi u v r tau_u tau_r" (%.17g), before the step's exchange.
 * twin:  two loops stepped in turn (the second with the B: assignments), lines "A ..." and "B ...".
 * time:  "controller_ns <median> <p99> <max> <steps over twice the median> <slowest step>", the same of
 *        "controller_cpu_ns" (the thread's CPU time) and "plant_ns", "wall_s <total>" over the run.
 * state: at T/2 both FMU states are serialized; the run goes on to T, both are restored, and the
 *        run again to T: the two last lines must be equal.
 * setup: no run; the allocations counted are those of initialisation (the controller sets its
 *        solvers up then), which proves that the counter sees the FMUs' allocations.
 * Then "allocations <n>": heap allocations while stepping (with -DCOUNT_ALLOCATIONS, which
 * interposes malloc, calloc and realloc), and "errors <n>": messages of status Error or worse.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"

#define MAX_VARS 16
#define MAX_ASSIGN 64

#ifdef COUNT_ALLOCATIONS
extern void *__libc_malloc(size_t);
extern void *__libc_calloc(size_t, size_t);
extern void *__libc_realloc(void *, size_t);
static int counting = 0;
static long allocations = 0;
void *malloc(size_t n) { allocations += counting; return __libc_malloc(n); }
void *calloc(size_t n, size_t m) { allocations += counting; return __libc_calloc(n, m); }
void *realloc(void *p, size_t n) { allocations += counting; return __libc_realloc(p, n); }
#else
static int counting = 0;
static long allocations = 0;
#endif

static int errors_logged = 0;

static void fail(const char *what, int status) {
    fprintf(stderr, "FAILED: %s returned %d\n", what, status);
    exit(1);
}
#define OK(call) do { int s_ = (int)(call); if (s_ > 1) fail(#call, s_); } while (0)

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    (void)env;
    if (status >= fmi2Error) errors_logged++;
    fprintf(stderr, "[%s %d %s] %s\n", name, (int)status, category, message);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    if (status >= fmi3Error) errors_logged++;
    fprintf(stderr, "[%d %s] %s\n", (int)status, category, message);
}

static void *host_calloc(size_t n, size_t m) { return calloc(n, m); }
static void host_free(void *p) { free(p); }
static const fmi2CallbackFunctions callbacks2 = {logger2, host_calloc, host_free, NULL, NULL};

/* One FMU instance of either version behind one set of functions. */
typedef struct {
    int version;
    void *lib, *inst;
    union {
        struct {
            fmi2InstantiateTYPE *instantiate; fmi2FreeInstanceTYPE *free_instance; fmi2SetupExperimentTYPE *setup;
            fmi2EnterInitializationModeTYPE *enter_init; fmi2ExitInitializationModeTYPE *exit_init;
            fmi2SetRealTYPE *set_real; fmi2GetRealTYPE *get_real; fmi2SetIntegerTYPE *set_integer;
            fmi2SetStringTYPE *set_string; fmi2DoStepTYPE *do_step; fmi2TerminateTYPE *terminate;
            fmi2GetFMUstateTYPE *get_state; fmi2SetFMUstateTYPE *set_state; fmi2FreeFMUstateTYPE *free_state;
            fmi2SerializedFMUstateSizeTYPE *state_size; fmi2SerializeFMUstateTYPE *serialize;
            fmi2DeSerializeFMUstateTYPE *deserialize;
        } f2;
        struct {
            fmi3InstantiateCoSimulationTYPE *instantiate; fmi3FreeInstanceTYPE *free_instance;
            fmi3EnterInitializationModeTYPE *enter_init; fmi3ExitInitializationModeTYPE *exit_init;
            fmi3SetFloat64TYPE *set_real; fmi3GetFloat64TYPE *get_real; fmi3SetInt32TYPE *set_integer;
            fmi3SetStringTYPE *set_string; fmi3DoStepTYPE *do_step; fmi3TerminateTYPE *terminate;
            fmi3GetFMUStateTYPE *get_state; fmi3SetFMUStateTYPE *set_state; fmi3FreeFMUStateTYPE *free_state;
            fmi3SerializedFMUStateSizeTYPE *state_size; fmi3SerializeFMUStateTYPE *serialize;
            fmi3DeserializeFMUStateTYPE *deserialize;
        } f3;
    } f;
} Unit;

static void *sym(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) {
        fprintf(stderr, "missing symbol %s\n", name);
        exit(2);
    }
    return p;
}

#define BIND2(field, name) u->f.f2.field = (fmi2##name##TYPE *)sym(u->lib, "fmi2" #name)
#define BIND3(field, name) u->f.f3.field = (fmi3##name##TYPE *)sym(u->lib, "fmi3" #name)

static void unit_open(Unit *u, int version, void *lib, const char *name, const char *token) {
    u->version = version;
    u->lib = lib;
    if (version == 2) {
        BIND2(instantiate, Instantiate); BIND2(free_instance, FreeInstance); BIND2(setup, SetupExperiment);
        BIND2(enter_init, EnterInitializationMode); BIND2(exit_init, ExitInitializationMode);
        BIND2(set_real, SetReal); BIND2(get_real, GetReal); BIND2(set_integer, SetInteger);
        BIND2(set_string, SetString); BIND2(do_step, DoStep); BIND2(terminate, Terminate);
        BIND2(get_state, GetFMUstate); BIND2(set_state, SetFMUstate); BIND2(free_state, FreeFMUstate);
        BIND2(state_size, SerializedFMUstateSize); BIND2(serialize, SerializeFMUstate);
        BIND2(deserialize, DeSerializeFMUstate);
        u->inst = u->f.f2.instantiate(name, fmi2CoSimulation, token, "", &callbacks2, fmi2False, fmi2False);
        if (!u->inst) fail("fmi2Instantiate", -1);
        OK(u->f.f2.setup(u->inst, fmi2False, 0.0, 0.0, fmi2False, 0.0));
        OK(u->f.f2.enter_init(u->inst));
    } else {
        BIND3(instantiate, InstantiateCoSimulation); BIND3(free_instance, FreeInstance);
        BIND3(enter_init, EnterInitializationMode); BIND3(exit_init, ExitInitializationMode);
        BIND3(set_real, SetFloat64); BIND3(get_real, GetFloat64); BIND3(set_integer, SetInt32);
        BIND3(set_string, SetString); BIND3(do_step, DoStep); BIND3(terminate, Terminate);
        BIND3(get_state, GetFMUState); BIND3(set_state, SetFMUState); BIND3(free_state, FreeFMUState);
        BIND3(state_size, SerializedFMUStateSize); BIND3(serialize, SerializeFMUState);
        BIND3(deserialize, DeserializeFMUState);
        u->inst = u->f.f3.instantiate(name, token, NULL, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL,
                                      logger3, NULL);
        if (!u->inst) fail("fmi3InstantiateCoSimulation", -1);
        OK(u->f.f3.enter_init(u->inst, fmi3False, 0.0, 0.0, fmi3False, 0.0));
    }
}

static void set_reals(Unit *u, const unsigned *vr, size_t n, const double *values) {
    if (u->version == 2) OK(u->f.f2.set_real(u->inst, vr, n, values));
    else OK(u->f.f3.set_real(u->inst, vr, n, values, n));
}

static void get_reals(Unit *u, const unsigned *vr, size_t n, double *values) {
    if (u->version == 2) OK(u->f.f2.get_real(u->inst, vr, n, values));
    else OK(u->f.f3.get_real(u->inst, vr, n, values, n));
}

static void set_integer(Unit *u, unsigned vr, int value) {
    if (u->version == 2) OK(u->f.f2.set_integer(u->inst, &vr, 1, &value));
    else OK(u->f.f3.set_integer(u->inst, &vr, 1, &value, 1));
}

static void set_string(Unit *u, unsigned vr, const char *value) {
    if (u->version == 2) OK(u->f.f2.set_string(u->inst, &vr, 1, &value));
    else OK(u->f.f3.set_string(u->inst, &vr, 1, &value, 1));
}

static void exit_init(Unit *u) {
    if (u->version == 2) OK(u->f.f2.exit_init(u->inst));
    else OK(u->f.f3.exit_init(u->inst));
}

static void do_step(Unit *u, double t, double h) {
    if (u->version == 2) {
        OK(u->f.f2.do_step(u->inst, t, h, fmi2True));
        return;
    }
    fmi3Boolean event, terminate, early;
    fmi3Float64 last;
    OK(u->f.f3.do_step(u->inst, t, h, fmi3True, &event, &terminate, &early, &last));
}

static void unit_close(Unit *u) {
    if (u->version == 2) {
        OK(u->f.f2.terminate(u->inst));
        u->f.f2.free_instance(u->inst);
    } else {
        OK(u->f.f3.terminate(u->inst));
        u->f.f3.free_instance(u->inst);
    }
}

/* The serialized FMU state of u (malloc'ed; *size its length). */
static unsigned char *save_state(Unit *u, size_t *size) {
    void *state = NULL;
    unsigned char *bytes;
    if (u->version == 2) {
        OK(u->f.f2.get_state(u->inst, &state));
        OK(u->f.f2.state_size(u->inst, state, size));
        bytes = malloc(*size);
        OK(u->f.f2.serialize(u->inst, state, (fmi2Byte *)bytes, *size));
        OK(u->f.f2.free_state(u->inst, &state));
    } else {
        OK(u->f.f3.get_state(u->inst, &state));
        OK(u->f.f3.state_size(u->inst, state, size));
        bytes = malloc(*size);
        OK(u->f.f3.serialize(u->inst, state, bytes, *size));
        OK(u->f.f3.free_state(u->inst, &state));
    }
    return bytes;
}

static void restore_state(Unit *u, const unsigned char *bytes, size_t size) {
    void *state = NULL;
    if (u->version == 2) {
        OK(u->f.f2.deserialize(u->inst, (const fmi2Byte *)bytes, size, &state));
        OK(u->f.f2.set_state(u->inst, state));
        OK(u->f.f2.free_state(u->inst, &state));
    } else {
        OK(u->f.f3.deserialize(u->inst, bytes, size, &state));
        OK(u->f.f3.set_state(u->inst, state));
        OK(u->f.f3.free_state(u->inst, &state));
    }
}

/* ---------------------------------------------------------------- the closed loop */

static unsigned plant_out[MAX_VARS], plant_in[MAX_VARS], ctrl_in[MAX_VARS], ctrl_out[MAX_VARS];
static size_t n_state, n_command;
static char *assignments[MAX_ASSIGN];
static int n_assignments;

typedef struct {
    Unit plant, controller;
    double x[MAX_VARS], tau[MAX_VARS];
} Loop;

static size_t parse_list(const char *text, unsigned *vr) {
    size_t n = 0;
    for (const char *p = text; *p && n < MAX_VARS; n++) {
        vr[n] = (unsigned)strtoul(p, (char **)&p, 10);
        if (*p == ',') p++;
    }
    return n;
}

/* Apply the assignments (those with B: too when second). */
static void assign(Loop *loop, int second) {
    for (int i = 0; i < n_assignments; i++) {
        const char *a = assignments[i];
        if (strncmp(a, "B:", 2) == 0) {
            if (!second) continue;
            a += 2;
        }
        const char *eq = strchr(a, '=');
        if (!eq) fail("assignment without '='", 2);
        if (a[0] == 'p') {
            double value = strtod(eq + 1, NULL);
            unsigned vr = (unsigned)strtoul(a + 1, NULL, 10);
            set_reals(&loop->plant, &vr, 1, &value);
        } else if (strncmp(a, "cs", 2) == 0) {
            set_string(&loop->controller, (unsigned)strtoul(a + 2, NULL, 10), eq + 1);
        } else if (strncmp(a, "ci", 2) == 0) {
            set_integer(&loop->controller, (unsigned)strtoul(a + 2, NULL, 10), atoi(eq + 1));
        } else {
            double value = strtod(eq + 1, NULL);
            unsigned vr = (unsigned)strtoul(a + 1, NULL, 10);
            set_reals(&loop->controller, &vr, 1, &value);
        }
    }
}

static void loop_open(Loop *loop, int version, void *plant_lib, const char *plant_token, void *ctrl_lib,
                      const char *ctrl_token, const char *name, int second) {
    char plant_name[64], ctrl_name[64];
    snprintf(plant_name, sizeof plant_name, "%s_plant", name);
    snprintf(ctrl_name, sizeof ctrl_name, "%s_controller", name);
    unit_open(&loop->plant, version, plant_lib, plant_name, plant_token);
    unit_open(&loop->controller, version, ctrl_lib, ctrl_name, ctrl_token);
    assign(loop, second);
    exit_init(&loop->plant);
    get_reals(&loop->plant, plant_out, n_state, loop->x);  /* the plant's initial state */
    set_reals(&loop->controller, ctrl_in, n_state, loop->x);
    exit_init(&loop->controller);
}

static double elapsed_ns(const struct timespec *from, const struct timespec *to) {
    return (to->tv_sec - from->tv_sec) * 1e9 + (to->tv_nsec - from->tv_nsec);
}

/* One exchange at t: controller on the plant's state, then the plant on the command. The
 * controller's exchange also in this thread's CPU time (controller_cpu_ns: without the time
 * the thread waited while other processes ran). */
static void loop_step(Loop *loop, double t, double h, double *controller_ns, double *plant_ns,
                      double *controller_cpu_ns) {
    struct timespec a, b, c, cpu_a, cpu_b;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &cpu_a);
    clock_gettime(CLOCK_MONOTONIC, &a);
    set_reals(&loop->controller, ctrl_in, n_state, loop->x);
    do_step(&loop->controller, t, h);
    get_reals(&loop->controller, ctrl_out, n_command, loop->tau);
    clock_gettime(CLOCK_MONOTONIC, &b);
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &cpu_b);
    if (controller_cpu_ns) *controller_cpu_ns = elapsed_ns(&cpu_a, &cpu_b);
    set_reals(&loop->plant, plant_in, n_command, loop->tau);
    do_step(&loop->plant, t, h);
    get_reals(&loop->plant, plant_out, n_state, loop->x);
    clock_gettime(CLOCK_MONOTONIC, &c);
    if (controller_ns) *controller_ns = elapsed_ns(&a, &b);
    if (plant_ns) *plant_ns = elapsed_ns(&b, &c);
}

static void print_line(const char *prefix, double t, const double *x, const double *tau) {
    printf("%s%.17g", prefix, t);
    for (size_t i = 0; i < n_state; i++) printf(" %.17g", x[i]);
    for (size_t i = 0; i < n_command; i++) printf(" %.17g", tau[i]);
    printf("\n");
}

static int by_value(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* "<label> <median> <p99> <max> <steps over twice the median> <the slowest step's index>" */
static void print_stats(const char *label, double *ns, long n) {
    long slowest = 0;
    for (long i = 1; i < n; i++)
        if (ns[i] > ns[slowest]) slowest = i;
    qsort(ns, (size_t)n, sizeof *ns, by_value);
    long over = 0;
    for (long i = 0; i < n; i++) over += ns[i] > 2.0 * ns[n / 2];
    printf("%s %.0f %.0f %.0f %ld %ld\n", label, ns[n / 2], ns[(long)(0.99 * (n - 1))], ns[n - 1], over, slowest);
}

int main(int argc, char **argv) {
    if (argc < 13) {
        fprintf(stderr, "usage: closed_loop <2|3> <log|twin|time|state> <plant.so> <plant token> <controller.so> "
                        "<controller token> <h> <T> <plant outputs> <plant inputs> <controller inputs> "
                        "<controller outputs> [assignment ...]\n");
        return 2;
    }
    int version = atoi(argv[1]);
    const char *mode = argv[2];
    void *plant_lib = dlopen(argv[3], RTLD_NOW | RTLD_LOCAL), *ctrl_lib = dlopen(argv[5], RTLD_NOW | RTLD_LOCAL);
    if (!plant_lib || !ctrl_lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 2;
    }
    double h = strtod(argv[7], NULL), T = strtod(argv[8], NULL);
    long steps = lround(T / h);
    n_state = parse_list(argv[9], plant_out);
    n_command = parse_list(argv[10], plant_in);
    if (parse_list(argv[11], ctrl_in) != n_state || parse_list(argv[12], ctrl_out) != n_command) return 2;
    for (int i = 13; i < argc && n_assignments < MAX_ASSIGN; i++) assignments[n_assignments++] = argv[i];

    Loop a, b;
    counting = strcmp(mode, "setup") == 0;
    loop_open(&a, version, plant_lib, argv[4], ctrl_lib, argv[6], "a", 0);
    counting = 0;
    if (strcmp(mode, "twin") == 0) loop_open(&b, version, plant_lib, argv[4], ctrl_lib, argv[6], "b", 1);
    if (strcmp(mode, "time") == 0) {
        double *ctrl_ns = malloc(sizeof *ctrl_ns * (size_t)steps), *plant_ns = malloc(sizeof *plant_ns * (size_t)steps);
        double *cpu_ns = malloc(sizeof *cpu_ns * (size_t)steps);
        struct timespec start, end;
        clock_gettime(CLOCK_MONOTONIC, &start);
        counting = 1;
        for (long k = 0; k < steps; k++) loop_step(&a, k * h, h, &ctrl_ns[k], &plant_ns[k], &cpu_ns[k]);
        counting = 0;
        clock_gettime(CLOCK_MONOTONIC, &end);
        print_stats("controller_ns", ctrl_ns, steps);
        print_stats("controller_cpu_ns", cpu_ns, steps);
        print_stats("plant_ns", plant_ns, steps);
        printf("wall_s %.9f\n", (end.tv_sec - start.tv_sec) + 1e-9 * (end.tv_nsec - start.tv_nsec));
        free(ctrl_ns);
        free(plant_ns);
        free(cpu_ns);
    } else if (strcmp(mode, "state") == 0) {
        long half = steps / 2;
        for (long k = 0; k < half; k++) loop_step(&a, k * h, h, NULL, NULL, NULL);
        size_t plant_size, ctrl_size;
        double x[MAX_VARS];
        memcpy(x, a.x, sizeof x);
        unsigned char *plant_state = save_state(&a.plant, &plant_size), *ctrl_state = save_state(&a.controller, &ctrl_size);
        for (int pass = 0; pass < 2; pass++) {
            for (long k = half; k < steps; k++) loop_step(&a, k * h, h, NULL, NULL, NULL);
            print_line("", steps * h, a.x, a.tau);
            restore_state(&a.plant, plant_state, plant_size);
            restore_state(&a.controller, ctrl_state, ctrl_size);
            memcpy(a.x, x, sizeof x);
        }
        free(plant_state);
        free(ctrl_state);
    } else if (strcmp(mode, "setup") != 0) {
        int twin = strcmp(mode, "twin") == 0;
        counting = 1;
        for (long k = 0; k < steps; k++) {
            double xa[MAX_VARS], xb[MAX_VARS];
            memcpy(xa, a.x, sizeof xa);
            loop_step(&a, k * h, h, NULL, NULL, NULL);
            if (twin) {
                memcpy(xb, b.x, sizeof xb);
                loop_step(&b, k * h, h, NULL, NULL, NULL);
            }
            counting = 0;
            print_line(twin ? "A " : "", k * h, xa, a.tau);
            if (twin) print_line("B ", k * h, xb, b.tau);
            counting = 1;
        }
        counting = 0;
    }
    unit_close(&a.plant);
    unit_close(&a.controller);
    if (strcmp(mode, "twin") == 0) {
        unit_close(&b.plant);
        unit_close(&b.controller);
    }
    printf("allocations %ld\n", allocations);
    printf("errors %d\n", errors_logged);
    dlclose(plant_lib);
    dlclose(ctrl_lib);
    return 0;
}
