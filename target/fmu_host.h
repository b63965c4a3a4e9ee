/* Hosting one co-simulation FMU (FMI 2.0 or 3.0) in the target: unpack it, load its binary for
 * this platform with dlopen, and the calls of its life: instantiate, initialise, step, read and
 * write scalars, terminate. Every call returns 0 (OK or warning) or -1 (the FMU's error, logged). */
#ifndef USV_TARGET_FMU_HOST_H
#define USV_TARGET_FMU_HOST_H

#include "fmu_model.h"

typedef struct fmu_host fmu_host;

/* Unpack `fmu_path` into `directory` (which must exist), read its model description into *model
 * and load its binary. NULL with the reason in err. */
fmu_host *fmu_host_open(const char *fmu_path, const char *directory, fmu_model *model, char *err, size_t err_size);
void fmu_host_close(fmu_host *h);

/* instantiate and enter initialisation mode at the model's start time */
int fmu_instantiate(fmu_host *h, const char *instance_name);
int fmu_exit_initialization(fmu_host *h);
int fmu_do_step(fmu_host *h, double t, double step);
int fmu_terminate(fmu_host *h);
void fmu_free_instance(fmu_host *h);
int fmu_instantiated(const fmu_host *h);

int fmu_set(fmu_host *h, const fmu_var *v, const fmu_scalar *value);
int fmu_set_string(fmu_host *h, const fmu_var *v, const char *value);
int fmu_get(fmu_host *h, const fmu_var *v, fmu_scalar *value);
/* the FMU's string, valid until the next call into the FMU */
int fmu_get_string(fmu_host *h, const fmu_var *v, const char **value);

#endif
