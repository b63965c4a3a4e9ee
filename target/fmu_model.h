/* What the target needs of an FMU's modelDescription.xml (FMI 2.0 or 3.0, co-simulation): its
 * identifier and token, the default experiment, the unit definitions, and the scalar inputs,
 * outputs and parameters of the types Real/Float64, Integer/Int32, Boolean and String. */
#ifndef USV_TARGET_FMU_MODEL_H
#define USV_TARGET_FMU_MODEL_H

#include <stddef.h>
#include <stdint.h>

#define FMU_MAX_VARS 512
#define FMU_NAME_LEN 128
#define FMU_UNIT_LEN 32
#define FMU_STRING_LEN 1024

enum fmu_type { VT_REAL, VT_INTEGER, VT_BOOLEAN, VT_STRING };
enum fmu_causality { C_INPUT, C_OUTPUT, C_PARAMETER };

typedef union {
    double real;
    int32_t integer;
    int boolean;
} fmu_scalar;

typedef struct {
    char name[FMU_NAME_LEN];
    char unit[FMU_UNIT_LEN];
    char description[256];
    char variability[16];
    uint32_t vr;            /* the FMU's value reference */
    uint64_t dcp_vr;        /* the slave description's (the FMU's, unless they clash across types) */
    uint8_t type, causality;
    int has_start;
    fmu_scalar start;       /* numeric start value */
    char start_text[FMU_STRING_LEN]; /* String start value */
} fmu_var;

typedef struct {
    int fmi_version;        /* 2 or 3 */
    char model_name[FMU_NAME_LEN];
    char identifier[FMU_NAME_LEN];
    char token[FMU_NAME_LEN]; /* guid (FMI 2.0) or instantiationToken (FMI 3.0) */
    char description[512];
    double start_time, step_size; /* the default experiment (step_size 0 if none) */
    char *unit_definitions;  /* the <UnitDefinitions> element as written, or NULL */
    size_t n_vars;
    size_t skipped;          /* variables of other types or with dimensions, not served */
    fmu_var vars[FMU_MAX_VARS];
} fmu_model;

/* Read modelDescription.xml of an unpacked FMU into *m (whose memory the caller owns; free
 * m->unit_definitions). 0 on success, else -1 with the reason in err. */
int fmu_model_read(const char *xml_path, fmu_model *m, char *err, size_t err_size);

/* the variable named `name`, or NULL */
fmu_var *fmu_model_find(fmu_model *m, const char *name);

/* Parse `text` as a value of v's type into *value (strings: only checked for length). */
int fmu_parse_value(const fmu_var *v, const char *text, fmu_scalar *value);

const char *fmu_type_name(uint8_t type, int fmi_version);

#endif
