/* A third-party native host for the tests: loads a native FMU's shared library with dlopen
 * (no Python in the process) and runs it through FMI 2.0 or FMI 3.0, as co-simulation or as
 * model exchange with its own fixed-step RK4 over the derivatives.
 *
 *   host <2|3> <cs|me|twin|state> <library.so> <token> <h> <T> <state vrs> <input vrs> <inputs> [vr=value ...]
 *
 * <state vrs> "2,3,4,5,6,7", <input vrs> "0,1", <inputs> "10,1" (held for the whole run);
 * vr=value sets a Real parameter before initialisation. Prints the states at T (%.17g),
 * one line per instance, and "allocations <n>": heap allocations made after initialisation
 * (compiled with -DCOUNT_ALLOCATIONS, which interposes malloc, calloc and realloc).
 * twin: two instances stepped in turn, the second with tau inputs negated.
 * state: CS, at T/2 serialize the FMU state, run to T, deserialize and restore it, run to T
 * again (both lines must be equal), then feed damaged states (each must be rejected); the
 * allocations counted are those of fmi2GetFMUstate.
 * time (FMI 2.0): CS, prints "median_ns <n>", the median wall time of one fmi2DoStep.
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

#define MAX_VARS 64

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

static void *lib;
static void *sym(const char *name) {
    void *p = dlsym(lib, name);
    if (!p) { fprintf(stderr, "missing symbol %s\n", name); exit(2); }
    return p;
}
#define LOAD(T, name) T name = (T)sym(#name)

static int errors_logged = 0;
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

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e9 + ts.tv_nsec;
}

static int by_value(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double median(double *values, long n) {
    qsort(values, (size_t)n, sizeof *values, by_value);
    return values[n / 2];
}

static void fail(const char *what, int status) {
    fprintf(stderr, "FAILED: %s returned %d\n", what, status);
    exit(1);
}
#define OK(call) do { int s_ = (int)(call); if (s_ != 0) fail(#call, s_); } while (0)

static unsigned state_vr[MAX_VARS], input_vr[MAX_VARS], param_vr[MAX_VARS];
static double inputs[MAX_VARS], params[MAX_VARS];
static size_t n_states, n_inputs, n_params;

static size_t parse_list(const char *text, unsigned *vr, double *value) {
    size_t n = 0;
    char *copy = strdup(text), *save = NULL;
    for (char *tok = strtok_r(copy, ",", &save); tok && n < MAX_VARS; tok = strtok_r(NULL, ",", &save), n++) {
        if (vr) vr[n] = (unsigned)strtoul(tok, NULL, 10);
        if (value) value[n] = strtod(tok, NULL);
    }
    free(copy);
    return n;
}

/* ---------------------------------------------------------------- FMI 2.0 */

typedef struct {
    fmi2InstantiateTYPE *instantiate; fmi2FreeInstanceTYPE *free_instance; fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init; fmi2ExitInitializationModeTYPE *exit_init;
    fmi2SetRealTYPE *set_real; fmi2GetRealTYPE *get_real; fmi2DoStepTYPE *do_step; fmi2TerminateTYPE *terminate;
    fmi2SetTimeTYPE *set_time; fmi2SetContinuousStatesTYPE *set_x; fmi2GetDerivativesTYPE *get_dx;
    fmi2GetContinuousStatesTYPE *get_x; fmi2NewDiscreteStatesTYPE *new_discrete;
    fmi2EnterContinuousTimeModeTYPE *enter_ct; fmi2CompletedIntegratorStepTYPE *completed;
    fmi2GetFMUstateTYPE *get_state; fmi2SetFMUstateTYPE *set_state; fmi2FreeFMUstateTYPE *free_state;
    fmi2SerializedFMUstateSizeTYPE *state_size; fmi2SerializeFMUstateTYPE *serialize;
    fmi2DeSerializeFMUstateTYPE *deserialize;
} Api2;

static Api2 load2(void) {
    Api2 a;
    a.instantiate = (fmi2InstantiateTYPE *)sym("fmi2Instantiate");
    a.free_instance = (fmi2FreeInstanceTYPE *)sym("fmi2FreeInstance");
    a.setup = (fmi2SetupExperimentTYPE *)sym("fmi2SetupExperiment");
    a.enter_init = (fmi2EnterInitializationModeTYPE *)sym("fmi2EnterInitializationMode");
    a.exit_init = (fmi2ExitInitializationModeTYPE *)sym("fmi2ExitInitializationMode");
    a.set_real = (fmi2SetRealTYPE *)sym("fmi2SetReal");
    a.get_real = (fmi2GetRealTYPE *)sym("fmi2GetReal");
    a.do_step = (fmi2DoStepTYPE *)sym("fmi2DoStep");
    a.terminate = (fmi2TerminateTYPE *)sym("fmi2Terminate");
    a.set_time = (fmi2SetTimeTYPE *)sym("fmi2SetTime");
    a.set_x = (fmi2SetContinuousStatesTYPE *)sym("fmi2SetContinuousStates");
    a.get_dx = (fmi2GetDerivativesTYPE *)sym("fmi2GetDerivatives");
    a.get_x = (fmi2GetContinuousStatesTYPE *)sym("fmi2GetContinuousStates");
    a.new_discrete = (fmi2NewDiscreteStatesTYPE *)sym("fmi2NewDiscreteStates");
    a.enter_ct = (fmi2EnterContinuousTimeModeTYPE *)sym("fmi2EnterContinuousTimeMode");
    a.completed = (fmi2CompletedIntegratorStepTYPE *)sym("fmi2CompletedIntegratorStep");
    a.get_state = (fmi2GetFMUstateTYPE *)sym("fmi2GetFMUstate");
    a.set_state = (fmi2SetFMUstateTYPE *)sym("fmi2SetFMUstate");
    a.free_state = (fmi2FreeFMUstateTYPE *)sym("fmi2FreeFMUstate");
    a.state_size = (fmi2SerializedFMUstateSizeTYPE *)sym("fmi2SerializedFMUstateSize");
    a.serialize = (fmi2SerializeFMUstateTYPE *)sym("fmi2SerializeFMUstate");
    a.deserialize = (fmi2DeSerializeFMUstateTYPE *)sym("fmi2DeSerializeFMUstate");
    return a;
}

static void *host_calloc(size_t n, size_t m) { return calloc(n, m); }
static void host_free(void *p) { free(p); }
static const fmi2CallbackFunctions callbacks2 = {logger2, host_calloc, host_free, NULL, NULL};

static fmi2Component start2(const Api2 *a, const char *name, fmi2Type type, const char *token, double sign) {
    fmi2Component c = a->instantiate(name, type, token, "", &callbacks2, fmi2False, fmi2False);
    if (!c) fail("fmi2Instantiate", -1);
    OK(a->setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    OK(a->enter_init(c));
    if (n_params) OK(a->set_real(c, param_vr, n_params, params));
    double u[MAX_VARS];
    for (size_t i = 0; i < n_inputs; i++) u[i] = sign * inputs[i];
    OK(a->set_real(c, input_vr, n_inputs, u));
    OK(a->exit_init(c));
    if (type == fmi2ModelExchange) {
        fmi2EventInfo info;
        OK(a->new_discrete(c, &info));
        OK(a->enter_ct(c));
    }
    return c;
}

/* One RK4 step of the ME instance from t with step h. */
static void rk4_2(const Api2 *a, fmi2Component c, double t, double h) {
    double x[MAX_VARS], k[4][MAX_VARS], y[MAX_VARS];
    const double stage[4] = {0.0, 0.5, 0.5, 1.0};
    OK(a->get_x(c, x, n_states));
    for (int s = 0; s < 4; s++) {
        for (size_t i = 0; i < n_states; i++) y[i] = s ? x[i] + stage[s] * h * k[s - 1][i] : x[i];
        OK(a->set_time(c, t + stage[s] * h));
        OK(a->set_x(c, y, n_states));
        OK(a->get_dx(c, k[s], n_states));
    }
    for (size_t i = 0; i < n_states; i++) y[i] = x[i] + h / 6.0 * (k[0][i] + 2 * k[1][i] + 2 * k[2][i] + k[3][i]);
    OK(a->set_time(c, t + h));
    OK(a->set_x(c, y, n_states));
    fmi2Boolean event, terminate;
    OK(a->completed(c, fmi2True, &event, &terminate));
}

static void advance2(const Api2 *a, fmi2Component c, fmi2Type type, double t0, double h, long steps) {
    for (long k = 0; k < steps; k++) {
        double t = t0 + k * h;
        if (type == fmi2CoSimulation) OK(a->do_step(c, t, h, fmi2True));
        else rk4_2(a, c, t, h);
    }
}

static void print2(const Api2 *a, fmi2Component c) {
    double x[MAX_VARS];
    OK(a->get_real(c, state_vr, n_states, x));
    for (size_t i = 0; i < n_states; i++) printf("%s%.17g", i ? " " : "", x[i]);
    printf("\n");
}

static int run2(const char *mode, const char *token, double h, long steps) {
    Api2 a = load2();
    fmi2Type type = strcmp(mode, "me") == 0 ? fmi2ModelExchange : fmi2CoSimulation;
    fmi2Component c = start2(&a, "host", type, token, 1.0);
    if (strcmp(mode, "state") == 0) {
        long half = steps / 2;
        advance2(&a, c, type, 0.0, h, half);
        fmi2FMUstate state = NULL, restored = NULL;
        size_t size;
        counting = 1; /* the state object is allocated: proves the counter sees the FMU's calls */
        OK(a.get_state(c, &state));
        counting = 0;
        OK(a.state_size(c, state, &size));
        fmi2Byte *bytes = malloc(size);
        OK(a.serialize(c, state, bytes, size));
        OK(a.free_state(c, &state));
        advance2(&a, c, type, half * h, h, steps - half);
        print2(&a, c);
        OK(a.deserialize(c, bytes, size, &restored));
        OK(a.set_state(c, restored));
        advance2(&a, c, type, half * h, h, steps - half);
        print2(&a, c);
        /* damaged states: truncated, one byte flipped anywhere, a garbage block */
        int rejected = 0, tried = 0;
        fmi2FMUstate bad = NULL;
        for (size_t cut = 0; cut < size; cut += 7, tried++) rejected += a.deserialize(c, bytes, cut, &bad) == fmi2Error;
        for (size_t i = 0; i < size; i += 3, tried++) {
            bytes[i] ^= 0x5A;
            rejected += a.deserialize(c, bytes, size, &bad) == fmi2Error;
            bytes[i] ^= 0x5A;
        }
        fmi2Byte garbage[256];
        for (size_t i = 0; i < sizeof garbage; i++) garbage[i] = (fmi2Byte)(i * 37 + 11);
        rejected += a.deserialize(c, garbage, sizeof garbage, &bad) == fmi2Error;
        tried++;
        printf("rejected %d of %d\n", rejected, tried);
        OK(a.free_state(c, &restored));
        OK(a.free_state(c, &bad));
        free(bytes);
    } else if (strcmp(mode, "time") == 0) {
        double *ns = malloc(sizeof *ns * (size_t)steps);
        for (long k = 0; k < steps; k++) {
            double t0 = now_ns();
            OK(a.do_step(c, k * h, h, fmi2True));
            ns[k] = now_ns() - t0;
        }
        printf("median_ns %.0f\n", median(ns, steps));
        free(ns);
    } else if (strcmp(mode, "twin") == 0) {
        fmi2Component d = start2(&a, "twin", type, token, -1.0);
        for (long k = 0; k < steps; k++) {
            OK(a.do_step(c, k * h, h, fmi2True));
            OK(a.do_step(d, k * h, h, fmi2True));
        }
        print2(&a, c);
        print2(&a, d);
        OK(a.terminate(d));
        a.free_instance(d);
    } else {
        counting = 1;
        advance2(&a, c, type, 0.0, h, steps);
        counting = 0;
        print2(&a, c);
    }
    OK(a.terminate(c));
    a.free_instance(c);
    return 0;
}

/* ---------------------------------------------------------------- FMI 3.0 */

typedef struct {
    fmi3InstantiateCoSimulationTYPE *instantiate_cs; fmi3InstantiateModelExchangeTYPE *instantiate_me;
    fmi3FreeInstanceTYPE *free_instance; fmi3EnterInitializationModeTYPE *enter_init;
    fmi3ExitInitializationModeTYPE *exit_init; fmi3SetFloat64TYPE *set; fmi3GetFloat64TYPE *get;
    fmi3DoStepTYPE *do_step; fmi3TerminateTYPE *terminate; fmi3SetTimeTYPE *set_time;
    fmi3SetContinuousStatesTYPE *set_x; fmi3GetContinuousStateDerivativesTYPE *get_dx;
    fmi3GetContinuousStatesTYPE *get_x; fmi3UpdateDiscreteStatesTYPE *update_discrete;
    fmi3EnterContinuousTimeModeTYPE *enter_ct; fmi3CompletedIntegratorStepTYPE *completed;
} Api3;

static Api3 load3(void) {
    Api3 a;
    a.instantiate_cs = (fmi3InstantiateCoSimulationTYPE *)sym("fmi3InstantiateCoSimulation");
    a.instantiate_me = (fmi3InstantiateModelExchangeTYPE *)sym("fmi3InstantiateModelExchange");
    a.free_instance = (fmi3FreeInstanceTYPE *)sym("fmi3FreeInstance");
    a.enter_init = (fmi3EnterInitializationModeTYPE *)sym("fmi3EnterInitializationMode");
    a.exit_init = (fmi3ExitInitializationModeTYPE *)sym("fmi3ExitInitializationMode");
    a.set = (fmi3SetFloat64TYPE *)sym("fmi3SetFloat64");
    a.get = (fmi3GetFloat64TYPE *)sym("fmi3GetFloat64");
    a.do_step = (fmi3DoStepTYPE *)sym("fmi3DoStep");
    a.terminate = (fmi3TerminateTYPE *)sym("fmi3Terminate");
    a.set_time = (fmi3SetTimeTYPE *)sym("fmi3SetTime");
    a.set_x = (fmi3SetContinuousStatesTYPE *)sym("fmi3SetContinuousStates");
    a.get_dx = (fmi3GetContinuousStateDerivativesTYPE *)sym("fmi3GetContinuousStateDerivatives");
    a.get_x = (fmi3GetContinuousStatesTYPE *)sym("fmi3GetContinuousStates");
    a.update_discrete = (fmi3UpdateDiscreteStatesTYPE *)sym("fmi3UpdateDiscreteStates");
    a.enter_ct = (fmi3EnterContinuousTimeModeTYPE *)sym("fmi3EnterContinuousTimeMode");
    a.completed = (fmi3CompletedIntegratorStepTYPE *)sym("fmi3CompletedIntegratorStep");
    return a;
}

static fmi3Instance start3(const Api3 *a, const char *name, int me, const char *token, double sign) {
    fmi3Instance c = me ? a->instantiate_me(name, token, NULL, fmi3False, fmi3False, NULL, logger3)
                        : a->instantiate_cs(name, token, NULL, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0,
                                            NULL, logger3, NULL);
    if (!c) fail("fmi3Instantiate", -1);
    OK(a->enter_init(c, fmi3False, 0.0, 0.0, fmi3False, 0.0));
    if (n_params) OK(a->set(c, param_vr, n_params, params, n_params));
    double u[MAX_VARS];
    for (size_t i = 0; i < n_inputs; i++) u[i] = sign * inputs[i];
    OK(a->set(c, input_vr, n_inputs, u, n_inputs));
    OK(a->exit_init(c));
    if (me) {
        fmi3Boolean more, terminate, nominals, values, defined;
        fmi3Float64 next;
        OK(a->update_discrete(c, &more, &terminate, &nominals, &values, &defined, &next));
        OK(a->enter_ct(c));
    }
    return c;
}

static void rk4_3(const Api3 *a, fmi3Instance c, double t, double h) {
    double x[MAX_VARS], k[4][MAX_VARS], y[MAX_VARS];
    const double stage[4] = {0.0, 0.5, 0.5, 1.0};
    OK(a->get_x(c, x, n_states));
    for (int s = 0; s < 4; s++) {
        for (size_t i = 0; i < n_states; i++) y[i] = s ? x[i] + stage[s] * h * k[s - 1][i] : x[i];
        OK(a->set_time(c, t + stage[s] * h));
        OK(a->set_x(c, y, n_states));
        OK(a->get_dx(c, k[s], n_states));
    }
    for (size_t i = 0; i < n_states; i++) y[i] = x[i] + h / 6.0 * (k[0][i] + 2 * k[1][i] + 2 * k[2][i] + k[3][i]);
    OK(a->set_time(c, t + h));
    OK(a->set_x(c, y, n_states));
    fmi3Boolean event, terminate;
    OK(a->completed(c, fmi3True, &event, &terminate));
}

static void step3(const Api3 *a, fmi3Instance c, int me, double t, double h) {
    if (me) {
        rk4_3(a, c, t, h);
        return;
    }
    fmi3Boolean event, terminate, early;
    fmi3Float64 last;
    OK(a->do_step(c, t, h, fmi3True, &event, &terminate, &early, &last));
}

static void print3(const Api3 *a, fmi3Instance c) {
    double x[MAX_VARS];
    OK(a->get(c, state_vr, n_states, x, n_states));
    for (size_t i = 0; i < n_states; i++) printf("%s%.17g", i ? " " : "", x[i]);
    printf("\n");
}

static int run3(const char *mode, const char *token, double h, long steps) {
    Api3 a = load3();
    int me = strcmp(mode, "me") == 0;
    fmi3Instance c = start3(&a, "host", me, token, 1.0);
    if (strcmp(mode, "twin") == 0) {
        fmi3Instance d = start3(&a, "twin", 0, token, -1.0);
        for (long k = 0; k < steps; k++) {
            step3(&a, c, 0, k * h, h);
            step3(&a, d, 0, k * h, h);
        }
        print3(&a, c);
        print3(&a, d);
        OK(a.terminate(d));
        a.free_instance(d);
    } else {
        counting = 1;
        for (long k = 0; k < steps; k++) step3(&a, c, me, k * h, h);
        counting = 0;
        print3(&a, c);
    }
    OK(a.terminate(c));
    a.free_instance(c);
    return 0;
}

int main(int argc, char **argv) {
    if (argc < 10) {
        fprintf(stderr, "usage: host <2|3> <cs|me|twin|state> <library.so> <token> <h> <T> <state vrs> "
                        "<input vrs> <inputs> [vr=value ...]\n");
        return 2;
    }
    lib = dlopen(argv[3], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 2;
    }
    double h = strtod(argv[5], NULL), T = strtod(argv[6], NULL);
    long steps = lround(T / h);
    n_states = parse_list(argv[7], state_vr, NULL);
    n_inputs = parse_list(argv[8], input_vr, NULL);
    if (parse_list(argv[9], NULL, inputs) != n_inputs) return 2;
    for (int i = 10; i < argc && n_params < MAX_VARS; i++, n_params++) {
        param_vr[n_params] = (unsigned)strtoul(argv[i], NULL, 10);
        params[n_params] = strtod(strchr(argv[i], '=') + 1, NULL);
    }
    int rc = argv[1][0] == '2' ? run2(argv[2], argv[4], h, steps) : run3(argv[2], argv[4], h, steps);
    printf("allocations %ld\n", allocations);
    printf("errors %d\n", errors_logged);
    dlclose(lib);
    return rc;
}
