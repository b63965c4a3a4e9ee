/* The generic FMI layer shared by fmi2.c and fmi3.c: instance life cycle, state machine,
 * variable access, continuous states, FMU states and logging, free of FMI 2.0/3.0 types.
 *
 * Every entry point takes the name of the FMI call it serves (for messages) and checks the
 * state machine first: a call in a state where the standard does not allow it returns
 * FMU_ERROR with a log naming the call and the state, and changes nothing. A rejected value
 * (wrong type, not settable now, NaN or inf, too long) also changes nothing. A failed
 * computation (doStep, evaluate) puts the instance in the error state, from which only
 * getters, FMU state restore, reset and free lead on.
 */
#ifndef USV_COSIM_FMU_CORE_H
#define USV_COSIM_FMU_CORE_H

#include "fmu_table.h"
#include "model.h"

/* States of the FMI state machines of both versions and both interfaces (bit masks). */
enum {
    FMU_STATE_INSTANTIATED = 1u << 0,
    FMU_STATE_INITIALIZATION = 1u << 1,
    FMU_STATE_EVENT = 1u << 2,       /* ME */
    FMU_STATE_CONTINUOUS = 1u << 3,  /* ME */
    FMU_STATE_STEP = 1u << 4,        /* CS: stepComplete (2.0), Step Mode (3.0) */
    FMU_STATE_TERMINATED = 1u << 5,
    FMU_STATE_ERROR = 1u << 6,
};
#define FMU_STATES_ANY 0x7Fu
#define FMU_STATES_INITIALIZED (FMU_STATE_EVENT | FMU_STATE_CONTINUOUS | FMU_STATE_STEP)
#define FMU_STATES_READABLE (FMU_STATE_INITIALIZATION | FMU_STATES_INITIALIZED | FMU_STATE_TERMINATED | FMU_STATE_ERROR)
#define FMU_STATES_WRITABLE (FMU_STATE_INSTANTIATED | FMU_STATE_INITIALIZATION | FMU_STATES_INITIALIZED)

/* Where log messages go: the version's adapter (fmi2.c, fmi3.c) calls the host's logger (of
 * the version's type, stored as a generic function pointer) with the host's environment. */
typedef void (*FmuHostLogger)(void);
typedef void (*FmuSink)(FmuHostLogger logger, void *env, const char *instance_name, FmuStatus status,
                        const char *category, const char *message);

typedef struct {
    const char *name;          /* instance name */
    FmuInterface interface;
    const char *token;         /* GUID / instantiationToken the host passed */
    bool logging_on;
    FmuSink sink;
    FmuHostLogger logger;      /* NULL: no logging */
    void *env;
    void *(*calloc_fn)(size_t, size_t);  /* NULL: calloc */
    void (*free_fn)(void *);             /* NULL: free */
    bool time_variable;        /* FMI 3.0: value reference MODEL_N_VARIABLES is `time` */
    const char *resources;     /* the resources folder as a path (FMI 3.0 resourcePath) or NULL */
    const char *resource_uri;  /* or as a URI (FMI 2.0 fmuResourceLocation); only file: URIs are read */
} FmuSetup;

/* Values handed in or out by the host: an array of `type`; FMI 2.0 booleans are ints. FMI 2.0
 * passes Enumerations as FMU_INTEGER (int), FMI 3.0 as FMU_ENUMERATION (int64_t). */
typedef struct {
    FmuType type;
    bool int_booleans;
    void *values;
} FmuValues;

FmuInstance *fmu_instantiate(const FmuSetup *setup);
void fmu_free_instance(FmuInstance *inst);

/* True if `call` may be made now; logs an Error naming the call and the state if not. */
bool fmu_allowed(FmuInstance *inst, const char *call, unsigned states);
unsigned fmu_state(const FmuInstance *inst);
void fmu_set_state(FmuInstance *inst, unsigned state);
const char *fmu_state_name(unsigned state);

FmuStatus fmu_set_debug_logging(FmuInstance *inst, bool on, size_t n, const char *const categories[]);
FmuStatus fmu_set_start_time(FmuInstance *inst, const char *call, double start_time);
FmuStatus fmu_enter_initialization(FmuInstance *inst, const char *call);
FmuStatus fmu_exit_initialization(FmuInstance *inst, const char *call);
FmuStatus fmu_terminate(FmuInstance *inst, const char *call);
FmuStatus fmu_reset(FmuInstance *inst, const char *call);

FmuStatus fmu_get(FmuInstance *inst, const char *call, const uint32_t vrs[], size_t n, FmuValues out);
FmuStatus fmu_set(FmuInstance *inst, const char *call, const uint32_t vrs[], size_t n, FmuValues in);

/* CS */
FmuStatus fmu_do_step(FmuInstance *inst, const char *call, double t, double h);

/* ME */
FmuStatus fmu_set_time(FmuInstance *inst, const char *call, double t);
FmuStatus fmu_set_continuous_states(FmuInstance *inst, const char *call, const double x[], size_t n);
FmuStatus fmu_get_continuous_states(FmuInstance *inst, const char *call, double x[], size_t n);
FmuStatus fmu_get_derivatives(FmuInstance *inst, const char *call, double dx[], size_t n);
FmuStatus fmu_get_nominals(FmuInstance *inst, const char *call, double nominals[], size_t n);
FmuStatus fmu_get_event_indicators(FmuInstance *inst, const char *call, size_t n);
/* Moves between event and continuous-time mode after the state check. */
FmuStatus fmu_change_mode(FmuInstance *inst, const char *call, unsigned from, unsigned to);

/* FMU states: an opaque object holding a serialized state (the USVCOSIM envelope). */
FmuStatus fmu_get_fmu_state(FmuInstance *inst, const char *call, void **state);
FmuStatus fmu_set_fmu_state(FmuInstance *inst, const char *call, const void *state);
FmuStatus fmu_free_fmu_state(FmuInstance *inst, const char *call, void **state);
FmuStatus fmu_serialized_size(FmuInstance *inst, const char *call, const void *state, size_t *size);
FmuStatus fmu_serialize(FmuInstance *inst, const char *call, const void *state, uint8_t *out, size_t size);
FmuStatus fmu_deserialize(FmuInstance *inst, const char *call, const uint8_t *bytes, size_t size, void **state);

/* Error for value references of a type the model has no variables of (FMI 3.0 Float32, ...);
 * OK for none. */
FmuStatus fmu_no_variables_of_type(FmuInstance *inst, const char *call, const uint32_t vrs[], size_t n,
                                   const char *type);

/* Error for a feature the model does not offer, with the reason. */
FmuStatus fmu_unsupported(FmuInstance *inst, const char *call, const char *why);

/* CRC-32 (IEEE 802.3, reflected, as zlib.crc32) of `size` bytes. */
uint32_t fmu_crc32(const uint8_t *bytes, size_t size);

#endif
