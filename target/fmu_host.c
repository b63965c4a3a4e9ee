/* Hosting a co-simulation FMU (fmu_host.h): `unzip` unpacks it (the one tool the target needs
 * besides libc), dlopen loads binaries/<platform>/<modelIdentifier>.so, and the FMI 2.0 or 3.0
 * functions are called through the pointers looked up here. */
#define _GNU_SOURCE
#include "fmu_host.h"

#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"

#if defined(__x86_64__)
#define PLATFORM2 "linux64"
#define PLATFORM3 "x86_64-linux"
#elif defined(__aarch64__)
#define PLATFORM2 "aarch64-linux"
#define PLATFORM3 "aarch64-linux"
#else
#error "usv-target is built for x86_64 and aarch64 Linux"
#endif

struct fmu_host {
    fmu_model *model;
    void *library;
    char resources[4200];   /* FMI 2.0: a file:// URI; FMI 3.0: a path ending in '/' */
    void *instance;
    fmi2CallbackFunctions callbacks2; /* FMI 2.0 keeps a pointer to it for the instance's life */
    struct {
        fmi2InstantiateTYPE *instantiate; fmi2FreeInstanceTYPE *free_instance;
        fmi2SetupExperimentTYPE *setup; fmi2EnterInitializationModeTYPE *enter_init;
        fmi2ExitInitializationModeTYPE *exit_init; fmi2DoStepTYPE *do_step; fmi2TerminateTYPE *terminate;
        fmi2SetRealTYPE *set_real; fmi2SetIntegerTYPE *set_integer; fmi2SetBooleanTYPE *set_boolean;
        fmi2SetStringTYPE *set_string; fmi2GetRealTYPE *get_real; fmi2GetIntegerTYPE *get_integer;
        fmi2GetBooleanTYPE *get_boolean; fmi2GetStringTYPE *get_string;
    } f2;
    struct {
        fmi3InstantiateCoSimulationTYPE *instantiate; fmi3FreeInstanceTYPE *free_instance;
        fmi3EnterInitializationModeTYPE *enter_init; fmi3ExitInitializationModeTYPE *exit_init;
        fmi3DoStepTYPE *do_step; fmi3TerminateTYPE *terminate;
        fmi3SetFloat64TYPE *set_float64; fmi3SetInt32TYPE *set_int32; fmi3SetBooleanTYPE *set_boolean;
        fmi3SetStringTYPE *set_string; fmi3GetFloat64TYPE *get_float64; fmi3GetInt32TYPE *get_int32;
        fmi3GetBooleanTYPE *get_boolean; fmi3GetStringTYPE *get_string;
    } f3;
};

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...) {
    (void)env;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "fmu %s [%s, status %d]: ", name ? name : "", category ? category : "", (int)status);
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    fprintf(stderr, "fmu [%s, status %d]: %s\n", category ? category : "", (int)status, message ? message : "");
}

static int unzip(const char *fmu_path, const char *directory, char *err, size_t err_size) {
    pid_t pid = fork();
    if (pid < 0) { snprintf(err, err_size, "cannot fork to unzip the FMU"); return -1; }
    if (pid == 0) {
        execlp("unzip", "unzip", "-q", "-o", fmu_path, "-d", directory, (char *)NULL);
        _exit(127);
    }
    int status = 0;
    if (waitpid(pid, &status, 0) < 0 || !WIFEXITED(status) || WEXITSTATUS(status) != 0) {
        snprintf(err, err_size, "cannot unpack %s (unzip exit status %d%s)", fmu_path, WEXITSTATUS(status),
                 WEXITSTATUS(status) == 127 ? ": install unzip, e.g. apt-get install unzip" : "; is it an FMU?");
        return -1;
    }
    return 0;
}

static void *symbol(fmu_host *h, const char *name, int *missing, char *err, size_t err_size) {
    void *p = dlsym(h->library, name);
    if (!p && !*missing) {
        snprintf(err, err_size, "the FMU's binary lacks %s", name);
        *missing = 1;
    }
    return p;
}
#define LOAD(field, name) h->field = (void *)symbol(h, name, &missing, err, err_size)

fmu_host *fmu_host_open(const char *fmu_path, const char *directory, fmu_model *model, char *err, size_t err_size) {
    char path[4096];
    if (access(fmu_path, R_OK) != 0) {
        snprintf(err, err_size, "cannot read the FMU %s", fmu_path);
        return NULL;
    }
    if (unzip(fmu_path, directory, err, err_size)) return NULL;
    snprintf(path, sizeof path, "%s/modelDescription.xml", directory);
    if (fmu_model_read(path, model, err, err_size)) return NULL;
    fmu_host *h = calloc(1, sizeof *h);
    if (!h) { snprintf(err, err_size, "out of memory"); return NULL; }
    h->model = model;
    const char *platform = model->fmi_version == 2 ? PLATFORM2 : PLATFORM3;
    snprintf(path, sizeof path, "%s/binaries/%s/%s.so", directory, platform, model->identifier);
    h->library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h->library) {
        const char *why = dlerror();
        snprintf(err, err_size, "cannot load the FMU's binary for %s (%s): %s%s", platform, path, why,
                 strstr(why, "undefined symbol: _Py") || strstr(why, "undefined symbol: Py")
                     ? " (a Python FMU: preload its Python, LD_PRELOAD=libpython3.X.so, with PYTHONPATH to its packages)"
                     : "");
        free(h);
        return NULL;
    }
    char *absolute = realpath(directory, NULL);
    if (!absolute) {
        snprintf(err, err_size, "cannot resolve the folder %s", directory);
        dlclose(h->library);
        free(h);
        return NULL;
    }
    if (model->fmi_version == 2) snprintf(h->resources, sizeof h->resources, "file://%s/resources", absolute);
    else snprintf(h->resources, sizeof h->resources, "%s/resources/", absolute);
    free(absolute);
    int missing = 0;
    if (model->fmi_version == 2) {
        LOAD(f2.instantiate, "fmi2Instantiate"); LOAD(f2.free_instance, "fmi2FreeInstance");
        LOAD(f2.setup, "fmi2SetupExperiment"); LOAD(f2.enter_init, "fmi2EnterInitializationMode");
        LOAD(f2.exit_init, "fmi2ExitInitializationMode"); LOAD(f2.do_step, "fmi2DoStep");
        LOAD(f2.terminate, "fmi2Terminate");
        LOAD(f2.set_real, "fmi2SetReal"); LOAD(f2.set_integer, "fmi2SetInteger");
        LOAD(f2.set_boolean, "fmi2SetBoolean"); LOAD(f2.set_string, "fmi2SetString");
        LOAD(f2.get_real, "fmi2GetReal"); LOAD(f2.get_integer, "fmi2GetInteger");
        LOAD(f2.get_boolean, "fmi2GetBoolean"); LOAD(f2.get_string, "fmi2GetString");
    } else {
        LOAD(f3.instantiate, "fmi3InstantiateCoSimulation"); LOAD(f3.free_instance, "fmi3FreeInstance");
        LOAD(f3.enter_init, "fmi3EnterInitializationMode"); LOAD(f3.exit_init, "fmi3ExitInitializationMode");
        LOAD(f3.do_step, "fmi3DoStep"); LOAD(f3.terminate, "fmi3Terminate");
        LOAD(f3.set_float64, "fmi3SetFloat64"); LOAD(f3.set_int32, "fmi3SetInt32");
        LOAD(f3.set_boolean, "fmi3SetBoolean"); LOAD(f3.set_string, "fmi3SetString");
        LOAD(f3.get_float64, "fmi3GetFloat64"); LOAD(f3.get_int32, "fmi3GetInt32");
        LOAD(f3.get_boolean, "fmi3GetBoolean"); LOAD(f3.get_string, "fmi3GetString");
    }
    if (missing) {
        fmu_host_close(h);
        return NULL;
    }
    return h;
}

void fmu_host_close(fmu_host *h) {
    if (!h) return;
    fmu_free_instance(h);
    if (h->library) dlclose(h->library);
    free(h);
}

static int check(int status, const char *what) {
    if (status <= 1) return 0; /* OK, warning */
    fprintf(stderr, "usv-target: %s returned status %d\n", what, status);
    return -1;
}

int fmu_instantiated(const fmu_host *h) { return h->instance != NULL; }

int fmu_instantiate(fmu_host *h, const char *instance_name) {
    const fmu_model *m = h->model;
    if (m->fmi_version == 2) {
        h->callbacks2 = (fmi2CallbackFunctions){logger2, calloc, free, NULL, NULL};
        h->instance = h->f2.instantiate(instance_name, fmi2CoSimulation, m->token, h->resources, &h->callbacks2,
                                        fmi2False, fmi2False);
        if (!h->instance) return check(3, "fmi2Instantiate");
        if (check(h->f2.setup(h->instance, fmi2False, 0.0, m->start_time, fmi2False, 0.0), "fmi2SetupExperiment"))
            return -1;
        return check(h->f2.enter_init(h->instance), "fmi2EnterInitializationMode");
    }
    h->instance = h->f3.instantiate(instance_name, m->token, h->resources, fmi3False, fmi3False, fmi3False, fmi3False,
                                    NULL, 0, NULL, logger3, NULL);
    if (!h->instance) return check(3, "fmi3InstantiateCoSimulation");
    return check(h->f3.enter_init(h->instance, fmi3False, 0.0, m->start_time, fmi3False, 0.0),
                 "fmi3EnterInitializationMode");
}

int fmu_exit_initialization(fmu_host *h) {
    if (h->model->fmi_version == 2) return check(h->f2.exit_init(h->instance), "fmi2ExitInitializationMode");
    return check(h->f3.exit_init(h->instance), "fmi3ExitInitializationMode");
}

int fmu_do_step(fmu_host *h, double t, double step) {
    if (h->model->fmi_version == 2) return check(h->f2.do_step(h->instance, t, step, fmi2True), "fmi2DoStep");
    fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
    fmi3Float64 last = t;
    if (check(h->f3.do_step(h->instance, t, step, fmi3True, &event, &terminate, &early, &last), "fmi3DoStep")) return -1;
    if (terminate) {
        fprintf(stderr, "usv-target: the FMU asks to terminate at t = %g\n", last);
        return -1;
    }
    return 0;
}

int fmu_terminate(fmu_host *h) {
    if (h->model->fmi_version == 2) return check(h->f2.terminate(h->instance), "fmi2Terminate");
    return check(h->f3.terminate(h->instance), "fmi3Terminate");
}

void fmu_free_instance(fmu_host *h) {
    if (!h->instance) return;
    if (h->model->fmi_version == 2) h->f2.free_instance(h->instance);
    else h->f3.free_instance(h->instance);
    h->instance = NULL;
}

int fmu_set(fmu_host *h, const fmu_var *v, const fmu_scalar *value) {
    const unsigned vr = v->vr;
    if (h->model->fmi_version == 2) {
        const fmi2ValueReference r = vr;
        switch (v->type) {
        case VT_REAL: return check(h->f2.set_real(h->instance, &r, 1, &value->real), "fmi2SetReal");
        case VT_INTEGER: { fmi2Integer x = value->integer; return check(h->f2.set_integer(h->instance, &r, 1, &x), "fmi2SetInteger"); }
        case VT_BOOLEAN: { fmi2Boolean x = value->boolean != 0; return check(h->f2.set_boolean(h->instance, &r, 1, &x), "fmi2SetBoolean"); }
        default: return -1;
        }
    }
    const fmi3ValueReference r = vr;
    switch (v->type) {
    case VT_REAL: return check(h->f3.set_float64(h->instance, &r, 1, &value->real, 1), "fmi3SetFloat64");
    case VT_INTEGER: return check(h->f3.set_int32(h->instance, &r, 1, &value->integer, 1), "fmi3SetInt32");
    case VT_BOOLEAN: { fmi3Boolean x = value->boolean != 0; return check(h->f3.set_boolean(h->instance, &r, 1, &x, 1), "fmi3SetBoolean"); }
    default: return -1;
    }
}

int fmu_set_string(fmu_host *h, const fmu_var *v, const char *value) {
    if (h->model->fmi_version == 2) {
        const fmi2ValueReference r = v->vr;
        return check(h->f2.set_string(h->instance, &r, 1, &value), "fmi2SetString");
    }
    const fmi3ValueReference r = v->vr;
    return check(h->f3.set_string(h->instance, &r, 1, &value, 1), "fmi3SetString");
}

int fmu_get(fmu_host *h, const fmu_var *v, fmu_scalar *value) {
    if (h->model->fmi_version == 2) {
        const fmi2ValueReference r = v->vr;
        switch (v->type) {
        case VT_REAL: return check(h->f2.get_real(h->instance, &r, 1, &value->real), "fmi2GetReal");
        case VT_INTEGER: { fmi2Integer x = 0; int s = check(h->f2.get_integer(h->instance, &r, 1, &x), "fmi2GetInteger"); value->integer = x; return s; }
        case VT_BOOLEAN: { fmi2Boolean x = 0; int s = check(h->f2.get_boolean(h->instance, &r, 1, &x), "fmi2GetBoolean"); value->boolean = x != 0; return s; }
        default: return -1;
        }
    }
    const fmi3ValueReference r = v->vr;
    switch (v->type) {
    case VT_REAL: return check(h->f3.get_float64(h->instance, &r, 1, &value->real, 1), "fmi3GetFloat64");
    case VT_INTEGER: return check(h->f3.get_int32(h->instance, &r, 1, &value->integer, 1), "fmi3GetInt32");
    case VT_BOOLEAN: { fmi3Boolean x = 0; int s = check(h->f3.get_boolean(h->instance, &r, 1, &x, 1), "fmi3GetBoolean"); value->boolean = x != 0; return s; }
    default: return -1;
    }
}

int fmu_get_string(fmu_host *h, const fmu_var *v, const char **value) {
    *value = "";
    if (h->model->fmi_version == 2) {
        const fmi2ValueReference r = v->vr;
        return check(h->f2.get_string(h->instance, &r, 1, value), "fmi2GetString");
    }
    const fmi3ValueReference r = v->vr;
    return check(h->f3.get_string(h->instance, &r, 1, value, 1), "fmi3GetString");
}
