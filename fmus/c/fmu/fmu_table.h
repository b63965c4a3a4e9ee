/* The variable table that fmus/build/native.py generates for a model (model_variables.c),
 * read by the generic FMI layer. Value reference = position in fmu_variables. */
#ifndef USV_COSIM_FMU_TABLE_H
#define USV_COSIM_FMU_TABLE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "model_variables.h"

/* FMU_ENUMERATION: an int32_t, accessed as an Integer in FMI 2.0 and as an Int64 in FMI 3.0. */
typedef enum { FMU_REAL, FMU_INTEGER, FMU_BOOLEAN, FMU_STRING, FMU_ENUMERATION } FmuType;
typedef enum { FMU_PARAMETER, FMU_CALCULATED_PARAMETER, FMU_INPUT, FMU_OUTPUT, FMU_LOCAL } FmuCausality;
typedef enum { FMU_CONSTANT, FMU_FIXED, FMU_TUNABLE, FMU_DISCRETE, FMU_CONTINUOUS } FmuVariability;

typedef struct {
    const char *name;
    FmuType type;
    FmuCausality causality;
    FmuVariability variability;
    size_t offset;       /* of its field in ModelVariables */
    size_t max_length;   /* String: longest value in bytes (the field holds max_length + 1) */
    double start_real;
    int32_t start_integer;
    bool start_boolean;
    const char *start_string;
    const int32_t *items;    /* Enumeration: the values of its items */
    size_t n_items;
    const char *items_text;  /* Enumeration: its type and items, "Method: 1 (proposed), ..." */
} FmuVariable;

extern const FmuVariable fmu_variables[MODEL_N_VARIABLES];
#if MODEL_N_STATES > 0
extern const uint32_t fmu_state_vrs[MODEL_N_STATES];      /* continuous states, in order */
extern const uint32_t fmu_derivative_vrs[MODEL_N_STATES]; /* their derivatives */
#endif

#endif
