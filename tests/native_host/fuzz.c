/* A fuzzing host for the native FMUs (any model of fmus/c/models/, FMI 2.0 or 3.0): loads the
 * FMU's shared library with dlopen and
 *  1. calls every FMI function with NULL and extreme arguments (NULL instance, NULL arrays and
 *     pointers, NaN, inf, 1e308, huge steps, wrong counts), in each phase of the state machine;
 *  2. feeds the FMU's deserializer mutated states: bit flips, truncations, and the phase, a u32 or
 *     an f64 of the payload changed with the CRC recomputed (a CRC is not a signature), from
 *     states saved in Instantiated, InitializationMode and after steps (co-simulation, and model
 *     exchange where the model offers it); each accepted one is set and run: doStep (or the
 *     model-exchange getters) and every Real read.
 * Any answer is fine but a crash, a hang or (under -fsanitize=address,undefined) an invalid
 * access or undefined behaviour. The parameters keep their start values.
 *
 *   fuzz <2|3> <library.so> <token> <seed> <mutations>
 *
 * Prints "calls <n>" and "mutations <n> accepted <n>". */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"

#define MAX_STATE 65536
#define MAX_VARS 4096

static void *lib;
static void *sym(const char *name) {
    void *p = dlsym(lib, name);
    if (!p) {
        fprintf(stderr, "missing symbol %s\n", name);
        exit(2);
    }
    return p;
}
#define F(name) ((name##TYPE *)sym(#name))

static long calls;
#define CALL(expr) ((void)(expr), calls++)

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    (void)env, (void)name, (void)status, (void)category, (void)message;
}
static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env, (void)status, (void)category, (void)message;
}
static const fmi2CallbackFunctions callbacks2 = {logger2, calloc, free, NULL, NULL};

/* xorshift64*: the same mutations for the same seed */
static uint64_t rng_state;
static uint64_t next_random(void) {
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return rng_state * 2685821657736338717ull;
}
static size_t below(size_t n) { return n ? (size_t)(next_random() % n) : 0; }

static const double EXTREMES[] = {NAN, INFINITY, -INFINITY, 1e308, -1e308, 1e300, -1.0, 0.0, -0.0, 0.5, 1e-300,
                                  2147483648.0, 9007199254740993.0, 9.3e18, 4294967296.0, 3e8};
#define N_EXTREMES (sizeof EXTREMES / sizeof EXTREMES[0])
static const uint32_t EXTREME_WORDS[] = {0u, 1u, 2u, 4u, 8u, 16u, 32u, 64u, 127u, 0x7FFFFFFFu, 0x80000000u,
                                         0xFFFFFFFFu, 4096u, 65536u};
#define N_WORDS (sizeof EXTREME_WORDS / sizeof EXTREME_WORDS[0])

/* ---------------------------------------------------------------- the envelope (fmu_core.c) */

static uint32_t crc32(const uint8_t *bytes, size_t size) {
    uint32_t crc = 0xFFFFFFFFu;
    for (size_t i = 0; i < size; i++) {
        crc ^= bytes[i];
        for (int k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return crc ^ 0xFFFFFFFFu;
}

static uint32_t get_u32(const uint8_t *p) { return p[0] | p[1] << 8 | p[2] << 16 | (uint32_t)p[3] << 24; }
static void put_u32(uint8_t *p, uint32_t v) {
    for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}

/* Offset and length of the payload of a well-formed state (magic, version, token, model, payload, CRC). */
static void payload_of(const uint8_t *s, size_t n, size_t *at, size_t *length) {
    size_t pos = 12;
    for (int i = 0; i < 2; i++) pos += 4 + get_u32(s + pos);
    *length = get_u32(s + pos);
    *at = pos + 4;
    if (*at + *length + 4 != n) {
        fprintf(stderr, "not a USVCOSIM envelope\n");
        exit(2);
    }
}

static void fix_crc(uint8_t *s, size_t n) { put_u32(s + n - 4, crc32(s, n - 4)); }

/* One mutation of the base state `s` (n bytes) into out; returns its length. */
static size_t mutate(const uint8_t *s, size_t n, uint8_t *out) {
    size_t at, length;
    payload_of(s, n, &at, &length);
    memcpy(out, s, n);
    switch (below(7)) {
    case 0: /* bit flips, CRC left as it was (the CRC check must catch them) */
    case 1: /* bit flips, CRC recomputed */
        for (size_t k = 1 + below(8); k > 0; k--) out[below(n)] ^= (uint8_t)(1u << below(8));
        if (out[0] == 'U' && below(2)) fix_crc(out, n);
        return n;
    case 2: /* truncated, with and without a CRC over the rest */
        n = below(n);
        if (n >= 4 && below(2)) fix_crc(out, n);
        return n;
    case 3: /* the phase field (payload + 4) */
        put_u32(out + at + 4, below(3) ? EXTREME_WORDS[below(N_WORDS)] : (uint32_t)next_random());
        break;
    case 4: /* any u32 of the payload: counts, lengths, flags, tags */
        put_u32(out + at + below(length - 3), EXTREME_WORDS[below(N_WORDS)]);
        break;
    default: { /* any f64 of the payload: values, counts, the model's state */
        double v = EXTREMES[below(N_EXTREMES)];
        memcpy(out + at + below(length - 7), &v, 8);
        break;
    }
    }
    fix_crc(out, n);
    return n;
}

/* ---------------------------------------------------------------- FMI 2.0 */

static fmi2Component new2(fmi2Type type, const char *token) {
    return F(fmi2Instantiate)("fuzz", type, token, "", &callbacks2, fmi2False, fmi2False);
}

/* The instance in `phase` (0 Instantiated, 1 InitializationMode, 2 stepped or in continuous-time mode). */
static fmi2Component start2(fmi2Type type, const char *token, int phase) {
    fmi2Component c = new2(type, token);
    if (!c || phase == 0) return c;
    F(fmi2SetupExperiment)(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    F(fmi2EnterInitializationMode)(c);
    if (phase == 1) return c;
    F(fmi2ExitInitializationMode)(c);
    if (type == fmi2CoSimulation) {
        for (int k = 0; k < 3; k++) F(fmi2DoStep)(c, 0.1 * k, 0.1, fmi2True);
    } else {
        fmi2EventInfo info;
        F(fmi2NewDiscreteStates)(c, &info);
        F(fmi2EnterContinuousTimeMode)(c);
    }
    return c;
}

/* Every FMI 2.0 call with NULL and extreme arguments on c (any phase; NULL c too). */
static void null_calls2(fmi2Component c, size_t n_vars) {
    fmi2ValueReference vr[3] = {0, 1, 0xFFFFFFFFu};
    double reals[8] = {NAN, INFINITY, 1e308, -1e308, 0.0, 1.0, -1.0, 1e300};
    fmi2Integer ints[3] = {-1, 0x7FFFFFFF, (fmi2Integer)0x80000000u};
    fmi2String strings[3] = {NULL, "", "x"};
    const char *categories[2] = {NULL, "logAll"};
    fmi2FMUstate state = NULL;
    size_t size = 0;
    CALL(F(fmi2SetDebugLogging)(c, fmi2True, 2, NULL));
    CALL(F(fmi2SetDebugLogging)(c, fmi2True, 2, categories));
    CALL(F(fmi2SetupExperiment)(c, fmi2True, NAN, NAN, fmi2True, -INFINITY));
    for (size_t v = 0; v < n_vars; v++) { /* every value reference with every extreme value */
        fmi2ValueReference one = (fmi2ValueReference)v;
        for (size_t e = 0; e < N_EXTREMES; e++) CALL(F(fmi2SetReal)(c, &one, 1, &EXTREMES[e]));
        CALL(F(fmi2SetInteger)(c, &one, 1, &ints[below(3)]));
        CALL(F(fmi2SetString)(c, &one, 1, &strings[below(3)]));
    }
    CALL(F(fmi2GetReal)(c, NULL, 3, reals));
    CALL(F(fmi2GetReal)(c, vr, 3, NULL));
    CALL(F(fmi2GetReal)(c, vr, 3, reals));
    CALL(F(fmi2GetInteger)(c, vr, 3, NULL));
    CALL(F(fmi2GetBoolean)(c, NULL, 2, NULL));
    CALL(F(fmi2GetString)(c, vr, 3, NULL));
    CALL(F(fmi2SetReal)(c, NULL, 3, reals));
    CALL(F(fmi2SetReal)(c, vr, 3, NULL));
    CALL(F(fmi2SetString)(c, vr, 3, NULL));
    CALL(F(fmi2SetString)(c, vr, 3, strings));
    CALL(F(fmi2SetBoolean)(c, vr, 3, NULL));
    CALL(F(fmi2SetTime)(c, NAN));
    CALL(F(fmi2SetTime)(c, 1e308));
    CALL(F(fmi2SetContinuousStates)(c, NULL, 6));
    CALL(F(fmi2SetContinuousStates)(c, reals, 5));
    CALL(F(fmi2SetContinuousStates)(c, reals + 2, 6));
    CALL(F(fmi2GetContinuousStates)(c, NULL, 6));
    CALL(F(fmi2GetDerivatives)(c, NULL, 6));
    CALL(F(fmi2GetDerivatives)(c, reals, 6));
    CALL(F(fmi2GetNominalsOfContinuousStates)(c, NULL, 6));
    CALL(F(fmi2GetNominalsOfContinuousStates)(c, NULL, 0));
    CALL(F(fmi2GetEventIndicators)(c, NULL, 3));
    CALL(F(fmi2NewDiscreteStates)(c, NULL));
    CALL(F(fmi2CompletedIntegratorStep)(c, fmi2True, NULL, NULL));
    CALL(F(fmi2EnterEventMode)(c));
    CALL(F(fmi2EnterContinuousTimeMode)(c));
    CALL(F(fmi2GetDirectionalDerivative)(c, NULL, 3, NULL, 3, NULL, NULL));
    CALL(F(fmi2SetRealInputDerivatives)(c, NULL, 3, NULL, NULL));
    CALL(F(fmi2GetRealOutputDerivatives)(c, NULL, 3, NULL, NULL));
    const double steps[][2] = {{NAN, 0.1}, {0.0, -1.0}, {0.0, INFINITY}, {0.0, 3e8}, {1e308, 1e308}, {0.3, 0.1}};
    for (size_t k = 0; k < sizeof steps / sizeof steps[0]; k++)
        CALL(F(fmi2DoStep)(c, steps[k][0], steps[k][1], fmi2True));
    CALL(F(fmi2CancelStep)(c));
    CALL(F(fmi2GetStatus)(c, fmi2DoStepStatus, NULL));
    CALL(F(fmi2GetRealStatus)(c, fmi2LastSuccessfulTime, NULL));
    CALL(F(fmi2GetIntegerStatus)(c, fmi2DoStepStatus, NULL));
    CALL(F(fmi2GetBooleanStatus)(c, fmi2Terminated, NULL));
    CALL(F(fmi2GetStringStatus)(c, fmi2PendingStatus, NULL));
    CALL(F(fmi2GetFMUstate)(c, NULL));
    CALL(F(fmi2SetFMUstate)(c, NULL));
    CALL(F(fmi2SetFMUstate)(c, (fmi2FMUstate)reals));  /* not a state object */
    CALL(F(fmi2FreeFMUstate)(c, NULL));
    CALL(F(fmi2SerializedFMUstateSize)(c, NULL, &size));
    CALL(F(fmi2DeSerializeFMUstate)(c, NULL, 10, &state));
    CALL(F(fmi2DeSerializeFMUstate)(c, (const fmi2Byte *)reals, 0, &state));
    CALL(F(fmi2DeSerializeFMUstate)(c, (const fmi2Byte *)reals, sizeof reals, NULL));
    if (c && F(fmi2GetFMUstate)(c, &state) == fmi2OK) {
        CALL(F(fmi2SerializedFMUstateSize)(c, state, NULL));
        CALL(F(fmi2SerializeFMUstate)(c, state, NULL, 1000));
        CALL(F(fmi2SerializeFMUstate)(c, state, (fmi2Byte *)reals, 1));
        CALL(F(fmi2FreeFMUstate)(c, &state));
        CALL(F(fmi2FreeFMUstate)(c, &state));  /* twice: NULL now */
    }
    CALL(F(fmi2Terminate)(c));
    CALL(F(fmi2Reset)(c));
}

static void instantiate_badly2(const char *token) {
    fmi2CallbackFunctions half = {logger2, calloc, NULL, NULL, NULL}, silent = {NULL, calloc, free, NULL, NULL};
    fmi2Component bad[] = {
        F(fmi2Instantiate)(NULL, fmi2CoSimulation, token, NULL, &callbacks2, fmi2False, fmi2True),
        F(fmi2Instantiate)("", fmi2CoSimulation, token, NULL, &callbacks2, fmi2False, fmi2True),
        F(fmi2Instantiate)("x", fmi2CoSimulation, NULL, NULL, &callbacks2, fmi2False, fmi2True),
        F(fmi2Instantiate)("x", fmi2CoSimulation, "{no-such-guid}", NULL, &silent, fmi2False, fmi2True),
        F(fmi2Instantiate)("x", fmi2CoSimulation, token, NULL, NULL, fmi2False, fmi2True),
        F(fmi2Instantiate)("x", fmi2CoSimulation, token, NULL, &half, fmi2False, fmi2True),
        F(fmi2Instantiate)("x", (fmi2Type)7, token, NULL, &callbacks2, fmi2False, fmi2True),
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        calls++;
        if (bad[i]) F(fmi2FreeInstance)(bad[i]);
    }
    CALL(F(fmi2FreeInstance)(NULL));
    null_calls2(NULL, 0);
}

static size_t variables_of(const uint8_t *s, size_t n) {
    size_t at, length;
    payload_of(s, n, &at, &length);
    return get_u32(s + at + 16);
}

static double time_of(const uint8_t *s, size_t n) {
    double t = 0.0;
    if (n >= 64) { /* the payload's time, where a well-formed envelope has it (else any) */
        size_t pos = 12, k;
        for (k = 0; k < 2 && pos + 4 <= n; k++) pos += 4 + get_u32(s + pos);
        if (k == 2 && pos + 20 <= n) memcpy(&t, s + pos + 12, 8);
    }
    return t;
}

/* Set the state `bytes` if the FMU takes it and, with `run`, run the instance from it and read every
 * Real of the n_vars. 1 if it was taken. */
static int try_state2(fmi2Component c, fmi2Type type, const uint8_t *bytes, size_t n, size_t n_vars, int run) {
    fmi2FMUstate state = NULL;
    int taken = F(fmi2DeSerializeFMUstate)(c, (const fmi2Byte *)bytes, n, &state) == fmi2OK
                && F(fmi2SetFMUstate)(c, state) == fmi2OK;
    calls += 2;
    if (taken && run) {
        double t = time_of(bytes, n), x[64], value;
        if (type == fmi2CoSimulation) {
            for (int k = 0; k < 2; k++) CALL(F(fmi2DoStep)(c, t + 0.1 * k, 0.1, fmi2True));
        } else {
            CALL(F(fmi2SetTime)(c, t + 0.1));
            CALL(F(fmi2GetContinuousStates)(c, x, 6));
            CALL(F(fmi2GetDerivatives)(c, x, 6));
            CALL(F(fmi2GetNominalsOfContinuousStates)(c, x, 6));
        }
        for (size_t v = 0; v < n_vars; v++) {
            fmi2ValueReference one = (fmi2ValueReference)v;
            CALL(F(fmi2GetReal)(c, &one, 1, &value));
        }
    }
    CALL(F(fmi2FreeFMUstate)(c, &state));
    return taken;
}

static void run2(const char *token, long mutations, long *accepted) {
    instantiate_badly2(token);
    static uint8_t base[6][MAX_STATE], out[MAX_STATE];
    size_t size[6] = {0}, n_base = 0;
    fmi2Type types[6];
    for (int interface = 0; interface < 2; interface++) {
        fmi2Type type = interface ? fmi2ModelExchange : fmi2CoSimulation;
        for (int phase = 0; phase < 3; phase++) {
            fmi2Component c = start2(type, token, phase);
            if (!c) break;  /* the model offers no model exchange */
            fmi2FMUstate state = NULL;
            if (F(fmi2GetFMUstate)(c, &state) == fmi2OK && F(fmi2SerializedFMUstateSize)(c, state, &size[n_base]) == fmi2OK
                && size[n_base] <= MAX_STATE
                && F(fmi2SerializeFMUstate)(c, state, (fmi2Byte *)base[n_base], size[n_base]) == fmi2OK)
                types[n_base++] = type;
            F(fmi2FreeFMUstate)(c, &state);
            null_calls2(c, n_base ? variables_of(base[n_base - 1], size[n_base - 1]) : 0);
            F(fmi2FreeInstance)(c);
        }
    }
    fmi2Component targets[2] = {start2(fmi2CoSimulation, token, 2), start2(fmi2ModelExchange, token, 2)};
    for (long m = 0; m < mutations; m++) {
        size_t b = below(n_base);
        fmi2Component c = targets[types[b] == fmi2ModelExchange];
        size_t n = mutate(base[b], size[b], out);
        *accepted += try_state2(c, types[b], out, n, variables_of(base[b], size[b]), 1);
        if (!try_state2(c, types[b], base[b], size[b], 0, 0)) F(fmi2Reset)(c);  /* back to a good state */
    }
    for (int i = 0; i < 2; i++)
        if (targets[i]) F(fmi2FreeInstance)(targets[i]);
}

/* ---------------------------------------------------------------- FMI 3.0 */

static fmi3Instance new3(int model_exchange, const char *name, const char *token) {
    if (model_exchange) return F(fmi3InstantiateModelExchange)(name, token, NULL, fmi3False, fmi3False, NULL, logger3);
    return F(fmi3InstantiateCoSimulation)(name, token, NULL, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL,
                                          logger3, NULL);
}

static fmi3Instance start3(int model_exchange, const char *token, int phase) {
    fmi3Instance c = new3(model_exchange, "fuzz", token);
    if (!c || phase == 0) return c;
    F(fmi3EnterInitializationMode)(c, fmi3False, 0.0, 0.0, fmi3False, 0.0);
    if (phase == 1) return c;
    F(fmi3ExitInitializationMode)(c);
    if (!model_exchange) {
        for (int k = 0; k < 3; k++) F(fmi3DoStep)(c, 0.1 * k, 0.1, fmi3True, NULL, NULL, NULL, NULL);
    } else {
        F(fmi3UpdateDiscreteStates)(c, NULL, NULL, NULL, NULL, NULL, NULL);
        F(fmi3EnterContinuousTimeMode)(c);
    }
    return c;
}

static void null_calls3(fmi3Instance c, size_t n_vars) {
    fmi3ValueReference vr[3] = {0, 1, 0xFFFFFFFFu};
    double reals[8] = {NAN, INFINITY, 1e308, -1e308, 0.0, 1.0, -1.0, 1e300};
    fmi3String strings[3] = {NULL, "", "x"};
    fmi3FMUState state = NULL;
    size_t size = 0;
    CALL(F(fmi3SetDebugLogging)(c, fmi3True, 2, NULL));
    CALL(F(fmi3EnterInitializationMode)(c, fmi3True, NAN, NAN, fmi3True, -INFINITY));
    for (size_t v = 0; v <= n_vars; v++) { /* and `time`, one past the model's variables */
        fmi3ValueReference one = (fmi3ValueReference)v;
        for (size_t e = 0; e < N_EXTREMES; e++) CALL(F(fmi3SetFloat64)(c, &one, 1, &EXTREMES[e], 1));
        CALL(F(fmi3SetString)(c, &one, 1, &strings[below(3)], 1));
    }
    CALL(F(fmi3GetFloat64)(c, NULL, 3, reals, 3));
    CALL(F(fmi3GetFloat64)(c, vr, 3, NULL, 3));
    CALL(F(fmi3GetFloat64)(c, vr, 3, reals, 3));
    CALL(F(fmi3GetFloat32)(c, vr, 3, NULL, 3));
    CALL(F(fmi3GetInt32)(c, vr, 3, NULL, 3));
    CALL(F(fmi3GetString)(c, vr, 3, NULL, 3));
    CALL(F(fmi3SetFloat64)(c, vr, 3, NULL, 3));
    CALL(F(fmi3SetString)(c, vr, 3, NULL, 3));
    CALL(F(fmi3SetString)(c, vr, 3, strings, 3));
    CALL(F(fmi3SetTime)(c, NAN));
    CALL(F(fmi3SetContinuousStates)(c, NULL, 6));
    CALL(F(fmi3SetContinuousStates)(c, reals + 2, 6));
    CALL(F(fmi3GetContinuousStates)(c, NULL, 6));
    CALL(F(fmi3GetContinuousStateDerivatives)(c, NULL, 6));
    CALL(F(fmi3GetContinuousStateDerivatives)(c, reals, 6));
    CALL(F(fmi3GetNominalsOfContinuousStates)(c, NULL, 6));
    CALL(F(fmi3GetEventIndicators)(c, NULL, 3));
    CALL(F(fmi3GetNumberOfContinuousStates)(c, NULL));
    CALL(F(fmi3GetNumberOfEventIndicators)(c, NULL));
    CALL(F(fmi3UpdateDiscreteStates)(c, NULL, NULL, NULL, NULL, NULL, NULL));
    CALL(F(fmi3CompletedIntegratorStep)(c, fmi3True, NULL, NULL));
    CALL(F(fmi3EnterEventMode)(c));
    CALL(F(fmi3EnterContinuousTimeMode)(c));
    const double steps[][2] = {{NAN, 0.1}, {0.0, -1.0}, {0.0, INFINITY}, {0.0, 3e8}, {1e308, 1e308}, {0.3, 0.1}};
    for (size_t k = 0; k < sizeof steps / sizeof steps[0]; k++)
        CALL(F(fmi3DoStep)(c, steps[k][0], steps[k][1], fmi3True, NULL, NULL, NULL, NULL));
    CALL(F(fmi3GetFMUState)(c, NULL));
    CALL(F(fmi3SetFMUState)(c, NULL));
    CALL(F(fmi3SetFMUState)(c, (fmi3FMUState)reals));
    CALL(F(fmi3FreeFMUState)(c, NULL));
    CALL(F(fmi3SerializedFMUStateSize)(c, NULL, &size));
    CALL(F(fmi3DeserializeFMUState)(c, NULL, 10, &state));
    CALL(F(fmi3DeserializeFMUState)(c, (const fmi3Byte *)reals, sizeof reals, NULL));
    if (c && F(fmi3GetFMUState)(c, &state) == fmi3OK) {
        CALL(F(fmi3SerializedFMUStateSize)(c, state, NULL));
        CALL(F(fmi3SerializeFMUState)(c, state, NULL, 1000));
        CALL(F(fmi3FreeFMUState)(c, &state));
    }
    CALL(F(fmi3Terminate)(c));
    CALL(F(fmi3Reset)(c));
}

static int try_state3(fmi3Instance c, int model_exchange, const uint8_t *bytes, size_t n, size_t n_vars, int run) {
    fmi3FMUState state = NULL;
    int taken = F(fmi3DeserializeFMUState)(c, (const fmi3Byte *)bytes, n, &state) == fmi3OK
                && F(fmi3SetFMUState)(c, state) == fmi3OK;
    calls += 2;
    if (taken && run) {
        double t = time_of(bytes, n), x[64], value;
        if (!model_exchange) {
            for (int k = 0; k < 2; k++) CALL(F(fmi3DoStep)(c, t + 0.1 * k, 0.1, fmi3True, NULL, NULL, NULL, NULL));
        } else {
            CALL(F(fmi3SetTime)(c, t + 0.1));
            CALL(F(fmi3GetContinuousStateDerivatives)(c, x, 6));
            CALL(F(fmi3GetNominalsOfContinuousStates)(c, x, 6));
        }
        for (size_t v = 0; v < n_vars; v++) {
            fmi3ValueReference one = (fmi3ValueReference)v;
            CALL(F(fmi3GetFloat64)(c, &one, 1, &value, 1));
        }
    }
    CALL(F(fmi3FreeFMUState)(c, &state));
    return taken;
}

static void run3(const char *token, long mutations, long *accepted) {
    fmi3Instance bad[] = {new3(0, NULL, token), new3(0, "x", NULL), new3(1, "", token), new3(1, "x", "{no-such-token}")};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        calls++;
        if (bad[i]) F(fmi3FreeInstance)(bad[i]);
    }
    CALL(F(fmi3FreeInstance)(NULL));
    null_calls3(NULL, 0);
    static uint8_t base[6][MAX_STATE], out[MAX_STATE];
    size_t size[6] = {0}, n_base = 0;
    int me[6];
    for (int interface = 0; interface < 2; interface++) {
        for (int phase = 0; phase < 3; phase++) {
            fmi3Instance c = start3(interface, token, phase);
            if (!c) break;
            fmi3FMUState state = NULL;
            if (F(fmi3GetFMUState)(c, &state) == fmi3OK && F(fmi3SerializedFMUStateSize)(c, state, &size[n_base]) == fmi3OK
                && size[n_base] <= MAX_STATE
                && F(fmi3SerializeFMUState)(c, state, (fmi3Byte *)base[n_base], size[n_base]) == fmi3OK)
                me[n_base++] = interface;
            F(fmi3FreeFMUState)(c, &state);
            null_calls3(c, n_base ? variables_of(base[n_base - 1], size[n_base - 1]) : 0);
            F(fmi3FreeInstance)(c);
        }
    }
    fmi3Instance targets[2] = {start3(0, token, 2), start3(1, token, 2)};
    for (long m = 0; m < mutations; m++) {
        size_t b = below(n_base);
        fmi3Instance c = targets[me[b]];
        size_t n = mutate(base[b], size[b], out);
        *accepted += try_state3(c, me[b], out, n, variables_of(base[b], size[b]), 1);
        if (!try_state3(c, me[b], base[b], size[b], 0, 0)) F(fmi3Reset)(c);  /* back to a good state */
    }
    for (int i = 0; i < 2; i++)
        if (targets[i]) F(fmi3FreeInstance)(targets[i]);
}

int main(int argc, char **argv) {
    if (argc != 6) {
        fprintf(stderr, "usage: fuzz <2|3> <library.so> <token> <seed> <mutations>\n");
        return 2;
    }
    lib = dlopen(argv[2], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 2;
    }
    rng_state = strtoull(argv[4], NULL, 10) * 0x9E3779B97F4A7C15ull + 1;
    long mutations = strtol(argv[5], NULL, 10), accepted = 0;
    if (atoi(argv[1]) == 2) run2(argv[3], mutations, &accepted);
    else run3(argv[3], mutations, &accepted);
    printf("calls %ld\nmutations %ld accepted %ld\n", calls, mutations, accepted);
    dlclose(lib);
    return 0;
}
