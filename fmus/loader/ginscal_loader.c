/* ginscal FMU loader: binaries/linux64/<id>.so of a pythonfmu FMU that also
 * runs in hosts without a Python interpreter of their own.
 *
 * pythonfmu's binary leaves the Python C API unresolved: it loads only in a
 * process that already has libpython. This library takes its place in the
 * FMU; the original is kept next to it as <id>.pythonfmu.so. At the first
 * fmi2Instantiate it makes sure Python runs in the process (python_runtime.c:
 * nothing to do in a Python host; otherwise libpython is loaded globally and
 * started with the home and site-packages recorded at build time), then loads
 * the original and forwards every FMI 2.0 function to it. Every
 * fmi2Instantiate first checks that the interpreter can import numpy and the
 * FMU's bundled package (in a Python host it is the host's own interpreter).
 * When Python, numpy or the package cannot be found, fmi2Instantiate logs
 * what is missing through the host's logger and returns NULL; every other
 * function returns fmi2Error on a NULL instance, and fmi2Fatal without
 * calling the original once that instance has returned fmi2Fatal, instead of
 * crashing. The original gets the loader's own logger (forward_log), which
 * never passes the host a NULL category or message.
 *
 * Build (ginscal.fmus.native.compile_loader does this):
 *   gcc -std=c11 -O2 -fPIC -shared -fvisibility=hidden -I<fmpy>/c-code \
 *       ginscal_loader.c python_runtime.c loader_config.c -o <id>.so \
 *       -ldl -lpthread -Wl,-z,nodelete
 */
#define _GNU_SOURCE
#include "fmi2Functions.h"
#include "python_runtime.h"

#include <dlfcn.h>
#include <limits.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* Every FMI 2.0 function, as X(name). */
#define FMI2_FUNCTIONS(X)                                                                    \
    X(fmi2GetTypesPlatform) X(fmi2GetVersion) X(fmi2SetDebugLogging) X(fmi2Instantiate)      \
    X(fmi2FreeInstance) X(fmi2SetupExperiment) X(fmi2EnterInitializationMode)                 \
    X(fmi2ExitInitializationMode) X(fmi2Terminate) X(fmi2Reset) X(fmi2GetReal)               \
    X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString) X(fmi2SetReal) X(fmi2SetInteger)    \
    X(fmi2SetBoolean) X(fmi2SetString) X(fmi2GetFMUstate) X(fmi2SetFMUstate)                 \
    X(fmi2FreeFMUstate) X(fmi2SerializedFMUstateSize) X(fmi2SerializeFMUstate)               \
    X(fmi2DeSerializeFMUstate) X(fmi2GetDirectionalDerivative) X(fmi2EnterEventMode)         \
    X(fmi2NewDiscreteStates) X(fmi2EnterContinuousTimeMode) X(fmi2CompletedIntegratorStep)   \
    X(fmi2SetTime) X(fmi2SetContinuousStates) X(fmi2GetDerivatives) X(fmi2GetEventIndicators) \
    X(fmi2GetContinuousStates) X(fmi2GetNominalsOfContinuousStates)                           \
    X(fmi2SetRealInputDerivatives) X(fmi2GetRealOutputDerivatives) X(fmi2DoStep)             \
    X(fmi2CancelStep) X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus)          \
    X(fmi2GetBooleanStatus) X(fmi2GetStringStatus)

/* The original binary's functions (NULL where it has none). */
static struct {
#define FIELD(name) name##TYPE *name;
    FMI2_FUNCTIONS(FIELD)
#undef FIELD
} target;

static void (*release_pythonfmu_state)(void);

static pthread_mutex_t target_lock = PTHREAD_MUTEX_INITIALIZER;
static int target_decided, target_ok;
static char target_error[4096];

/* What the loader hands the host: the original's instance and the host's
 * callbacks, so that errors found here reach the host's logger too. */
/* A slave's contiguous block of Real variables, value references
 * first … first + count − 1, held in a double array of the slave (fast I/O). */
typedef struct {
    double *data;
    fmi2ValueReference first;
    size_t count;
} real_block;

typedef struct {
    fmi2Component inner;
    const fmi2CallbackFunctions *callbacks; /* the host's */
    fmi2CallbackFunctions to_inner; /* what the original gets: forward_log, and this instance as environment */
    char *name;
    int fatal;   /* the original returned fmi2Fatal: never call it again */
    real_block inputs, outputs; /* attached by the slave (ginscal_loader_attach); data NULL: none */
    int stepped; /* fmi2DoStep was called since the slave attached: inputs may be set here */
} instance;

/* The instance whose slave is being constructed on this thread (inside the
 * forwarded fmi2Instantiate or fmi2Reset), for ginscal_loader_attach. */
static __thread instance *attaching;

static void log_to_host(const fmi2CallbackFunctions *cb, fmi2String name, fmi2Status status,
                        const char *category, const char *message)
{
    if (cb && cb->logger) cb->logger(cb->componentEnvironment, name ? name : "", status, category, "%s", message);
    else fprintf(stderr, "[%s] %s\n", name ? name : "ginscal loader", message);
}

/* The status's log category, as the model description declares them
 * (pythonfmu writes these LogCategories). */
static const char *status_category(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* The logger the original binary gets: forwards to the host's, with the
 * host's componentEnvironment. pythonfmu 0.7.0 passes a NULL category for
 * every message without one (its import errors among them), which some hosts
 * (OMSimulator) abort on: the status's category takes its place, and "" that
 * of a NULL message. pythonfmu passes its text as the format, with no
 * arguments (Python's text may hold a '%'): it is forwarded as text, each '%'
 * doubled, so that a host formatting it prints it unchanged. */
static void forward_log(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    const instance *inst = env;
    const fmi2CallbackFunctions *cb = inst ? inst->callbacks : NULL;
    const char *text = message ? message : "";
    char *escaped = NULL;
    if (!category) category = status_category(status);
    if (!name) name = inst && inst->name ? inst->name : "";
    if (!cb || !cb->logger) {
        fprintf(stderr, "[%s] %s\n", name, text);
        return;
    }
    if (strchr(text, '%') && (escaped = malloc(2 * strlen(text) + 1))) {
        char *out = escaped;
        for (const char *p = text; *p; p++) {
            if (*p == '%') *out++ = '%';
            *out++ = *p;
        }
        *out = '\0';
        cb->logger(cb->componentEnvironment, name, status, category, escaped);
        free(escaped);
    } else if (strchr(text, '%')) {
        cb->logger(cb->componentEnvironment, name, status, category, "%s", text);
    } else {
        cb->logger(cb->componentEnvironment, name, status, category, text);
    }
}

static void forward_step_finished(fmi2ComponentEnvironment env, fmi2Status status)
{
    const instance *inst = env;
    if (inst && inst->callbacks && inst->callbacks->stepFinished)
        inst->callbacks->stepFinished(inst->callbacks->componentEnvironment, status);
}

/* This library's own file name, as the dynamic loader knows it. */
static int own_path(char *path, size_t size)
{
    Dl_info info;
    if (!dladdr((void *)&target, &info) || !info.dli_fname) return -1;
    snprintf(path, size, "%s", info.dli_fname);
    return 0;
}

/* The resources folder from the URI the host passes; else ../../resources. */
static void resources_dir(fmi2String uri, const char *self, char *out, size_t size)
{
    const char *p = uri;
    size_t n = 0;
    if (p && strncmp(p, "file:", 5) == 0) {
        p += 5;
        if (strncmp(p, "//localhost/", 12) == 0) p += 11;
        else if (strncmp(p, "///", 3) == 0) p += 2;
        while (*p && n + 1 < size) {
            unsigned int byte;
            if (*p == '%' && sscanf(p + 1, "%2x", &byte) == 1) { out[n++] = (char)byte; p += 3; }
            else out[n++] = *p++;
        }
        while (n > 1 && out[n - 1] == '/') n--;
        out[n] = '\0';
        return;
    }
    snprintf(out, size, "%s", self);
    if (strrchr(out, '/')) *strrchr(out, '/') = '\0';
    else snprintf(out, size, ".");
    strncat(out, "/../../resources", size - strlen(out) - 1);
}

/* pythonfmu 0.7.0 keeps its interpreter guard in a static shared_ptr that the
 * exit handlers destroy, and then its library destructor assigns to it again:
 * a write into freed memory that corrupts the heap and can abort the host at
 * exit. Releasing the guard first, from an exit handler registered after the
 * library was loaded (so it runs before the library's own), leaves the later
 * assignments nothing to free. */
static void release_pythonfmu_state_at_exit(void)
{
    if (release_pythonfmu_state) release_pythonfmu_state();
}

/* Start Python when needed and load <id>.pythonfmu.so; once per process. */
static int load_target(fmi2String resource_uri)
{
    char self[PATH_MAX], resources[PATH_MAX], original[PATH_MAX + 16], err[4096];
    void *lib;
    pthread_mutex_lock(&target_lock);
    if (target_decided) goto done;
    target_decided = 1;
    if (own_path(self, sizeof self) != 0) {
        snprintf(target_error, sizeof target_error, "ginscal loader: cannot find its own file (dladdr)");
        goto done;
    }
    resources_dir(resource_uri, self, resources, sizeof resources);
    if (ginscal_python_ready(resources, err, sizeof err) != 0) {
        snprintf(target_error, sizeof target_error, "ginscal loader: %s", err);
        goto done;
    }
    snprintf(original, sizeof original, "%.*s.pythonfmu.so", (int)(strlen(self) - 3), self);
    lib = dlopen(original, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
    if (!lib) {
        snprintf(target_error, sizeof target_error,
                 "ginscal loader: cannot load the pythonfmu binary %s: %s", original, dlerror());
        goto done;
    }
#define RESOLVE(name) *(void **)(&target.name) = dlsym(lib, #name);
    FMI2_FUNCTIONS(RESOLVE)
#undef RESOLVE
    if (!target.fmi2Instantiate || !target.fmi2FreeInstance) {
        snprintf(target_error, sizeof target_error,
                 "ginscal loader: %s exports no fmi2Instantiate/fmi2FreeInstance", original);
        goto done;
    }
    *(void **)(&release_pythonfmu_state) = dlsym(lib, "finalizePythonInterpreter");
    if (release_pythonfmu_state) atexit(release_pythonfmu_state_at_exit);
    target_ok = 1;
done:
    pthread_mutex_unlock(&target_lock);
    return target_ok ? 0 : -1;
}

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn)
{
    instance *inst;
    fmi2Component inner;
    char self[PATH_MAX], resources[PATH_MAX], why[4096];
    if (load_target(fmuResourceLocation) != 0) {
        log_to_host(functions, instanceName, fmi2Error, "logStatusError", target_error);
        return NULL;
    }
    /* numpy and the bundled package, before pythonfmu fails on them (it would log with a NULL
     * category, and some hosts go on calling the NULL instance) */
    if (own_path(self, sizeof self) == 0) {
        resources_dir(fmuResourceLocation, self, resources, sizeof resources);
        if (ginscal_python_check(resources, why, sizeof why) != 0) {
            log_to_host(functions, instanceName, fmi2Error, "logStatusError", why);
            return NULL;
        }
    }
    inst = calloc(1, sizeof *inst);
    if (!inst || !(inst->name = strdup(instanceName ? instanceName : ""))) {
        free(inst);
        log_to_host(functions, instanceName, fmi2Error, "logStatusError", "ginscal loader: out of memory");
        return NULL;
    }
    inst->callbacks = functions;
    {
        const fmi2CallbackFunctions to_inner = {
            forward_log, functions ? functions->allocateMemory : NULL,
            functions ? functions->freeMemory : NULL,
            functions && functions->stepFinished ? forward_step_finished : NULL, inst};
        memcpy(&inst->to_inner, &to_inner, sizeof to_inner); /* its members are const */
    }
    attaching = inst;
    inner = target.fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation,
                                   &inst->to_inner, visible, loggingOn);
    attaching = NULL;
    if (!inner) { /* pythonfmu has logged why */
        free(inst->name);
        free(inst);
        return NULL;
    }
    inst->inner = inner;
    return inst;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c)
{
    instance *inst = c;
    if (!inst) return;
    if (inst->fatal) return; /* leaked, with what the original points to: freeing can crash */
    target.fmi2FreeInstance(inst->inner);
    free(inst->name);
    free(inst);
}

/* Called by the slave (Python, ctypes) at the end of its construction: its
 * Real inputs and outputs live in the arrays given, so that fmi2GetReal of
 * outputs and, after the first fmi2DoStep, fmi2SetReal of inputs copy
 * straight between them and the host's arrays, without a call into Python
 * (docs/hosts.md). The arrays live as long as the slave, which lives until
 * fmi2Reset or fmi2FreeInstance, where they are detached first. Returns 1 if
 * attached, 0 when no instance of this library is being constructed on this
 * thread (the binary was loaded another way): the slave then serves every
 * call itself. */
FMI2_Export int ginscal_loader_attach(double *inputs, fmi2ValueReference first_input, size_t n_inputs,
                                      double *outputs, fmi2ValueReference first_output, size_t n_outputs)
{
    instance *inst = attaching;
    if (!inst) return 0;
    inst->inputs = (real_block){n_inputs ? inputs : NULL, first_input, n_inputs};
    inst->outputs = (real_block){n_outputs ? outputs : NULL, first_output, n_outputs};
    inst->stepped = 0;
    return 1;
}

static void detach(instance *inst)
{
    inst->inputs.data = inst->outputs.data = NULL;
    inst->stepped = 0;
}

/* Every value reference of vr[0 … n−1] lies in the block. */
static int within(const real_block *block, const fmi2ValueReference vr[], size_t n)
{
    size_t i;
    if (!block->data || !vr) return 0;
    for (i = 0; i < n; i++)
        if (vr[i] < block->first || vr[i] - block->first >= block->count) return 0;
    return 1;
}

static fmi2Status not_provided(fmi2Component c, const char *function)
{
    instance *inst = c;
    char message[256];
    snprintf(message, sizeof message, "%s is not provided by this FMU (pythonfmu, co-simulation)", function);
    log_to_host(inst->callbacks, inst->name, fmi2Error, "logStatusError", message);
    return fmi2Error;
}

static fmi2Status after_fatal(fmi2Component c, const char *function)
{
    instance *inst = c;
    char message[256];
    snprintf(message, sizeof message, "%s refused: this instance returned fmi2Fatal before "
             "(pythonfmu can crash when called again); only fmi2FreeInstance is allowed", function);
    log_to_host(inst->callbacks, inst->name, fmi2Fatal, "logStatusFatal", message);
    return fmi2Fatal;
}

static fmi2Status remember(fmi2Component c, fmi2Status status)
{
    if (status == fmi2Fatal) ((instance *)c)->fatal = 1;
    return status;
}

/* A forwarding function: fmi2Error on a NULL instance, fmi2Fatal without a
 * call once the instance has returned fmi2Fatal, the original's result
 * otherwise. ARGS names the instance argument `c`, unwrapped as INNER. */
#define INNER (((instance *)c)->inner)
#define FORWARD(name, params, args)                                  \
    FMI2_Export fmi2Status name params                               \
    {                                                                \
        if (!c) return fmi2Error;                                    \
        if (((instance *)c)->fatal) return after_fatal(c, #name);    \
        if (!target.name) return not_provided(c, #name);             \
        return remember(c, target.name args);                        \
    }

typedef const fmi2ValueReference vrs_t[];

FORWARD(fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]),
        (INNER, on, n, cats))
FORWARD(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start,
                              fmi2Boolean stopDef, fmi2Real stop),
        (INNER, tolDef, tol, start, stopDef, stop))
FORWARD(fmi2EnterInitializationMode, (fmi2Component c), (INNER))
FORWARD(fmi2ExitInitializationMode, (fmi2Component c), (INNER))
FORWARD(fmi2Terminate, (fmi2Component c), (INNER))
FORWARD(fmi2GetInteger, (fmi2Component c, vrs_t vr, size_t n, fmi2Integer v[]), (INNER, vr, n, v))
FORWARD(fmi2GetBoolean, (fmi2Component c, vrs_t vr, size_t n, fmi2Boolean v[]), (INNER, vr, n, v))
FORWARD(fmi2GetString, (fmi2Component c, vrs_t vr, size_t n, fmi2String v[]), (INNER, vr, n, v))
FORWARD(fmi2SetInteger, (fmi2Component c, vrs_t vr, size_t n, const fmi2Integer v[]), (INNER, vr, n, v))
FORWARD(fmi2SetBoolean, (fmi2Component c, vrs_t vr, size_t n, const fmi2Boolean v[]), (INNER, vr, n, v))
FORWARD(fmi2SetString, (fmi2Component c, vrs_t vr, size_t n, const fmi2String v[]), (INNER, vr, n, v))
FORWARD(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (INNER, s))
FORWARD(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (INNER, s))
FORWARD(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (INNER, s))
FORWARD(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size), (INNER, s, size))
FORWARD(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size),
        (INNER, s, b, size))
FORWARD(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s),
        (INNER, b, size, s))
FORWARD(fmi2GetDirectionalDerivative, (fmi2Component c, vrs_t unknown, size_t nu, vrs_t known,
                                       size_t nk, const fmi2Real dv_known[], fmi2Real dv_unknown[]),
        (INNER, unknown, nu, known, nk, dv_known, dv_unknown))
FORWARD(fmi2EnterEventMode, (fmi2Component c), (INNER))
FORWARD(fmi2NewDiscreteStates, (fmi2Component c, fmi2EventInfo *info), (INNER, info))
FORWARD(fmi2EnterContinuousTimeMode, (fmi2Component c), (INNER))
FORWARD(fmi2CompletedIntegratorStep, (fmi2Component c, fmi2Boolean noSet, fmi2Boolean *enter,
                                      fmi2Boolean *terminate),
        (INNER, noSet, enter, terminate))
FORWARD(fmi2SetTime, (fmi2Component c, fmi2Real time), (INNER, time))
FORWARD(fmi2SetContinuousStates, (fmi2Component c, const fmi2Real x[], size_t n), (INNER, x, n))
FORWARD(fmi2GetDerivatives, (fmi2Component c, fmi2Real dx[], size_t n), (INNER, dx, n))
FORWARD(fmi2GetEventIndicators, (fmi2Component c, fmi2Real z[], size_t n), (INNER, z, n))
FORWARD(fmi2GetContinuousStates, (fmi2Component c, fmi2Real x[], size_t n), (INNER, x, n))
FORWARD(fmi2GetNominalsOfContinuousStates, (fmi2Component c, fmi2Real x[], size_t n), (INNER, x, n))
FORWARD(fmi2SetRealInputDerivatives, (fmi2Component c, vrs_t vr, size_t n, const fmi2Integer order[],
                                      const fmi2Real v[]),
        (INNER, vr, n, order, v))
FORWARD(fmi2GetRealOutputDerivatives, (fmi2Component c, vrs_t vr, size_t n, const fmi2Integer order[],
                                       fmi2Real v[]),
        (INNER, vr, n, order, v))
FORWARD(fmi2CancelStep, (fmi2Component c), (INNER))
FORWARD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *v), (INNER, s, v))
FORWARD(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *v), (INNER, s, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *v), (INNER, s, v))
FORWARD(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v), (INNER, s, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *v), (INNER, s, v))

/* The forwarding functions with fast I/O (ginscal_loader_attach). */
#define REFUSE(name)                                                 \
    if (!c) return fmi2Error;                                        \
    if (((instance *)c)->fatal) return after_fatal(c, #name);        \
    if (!target.name) return not_provided(c, #name);

FMI2_Export fmi2Status fmi2GetReal(fmi2Component c, vrs_t vr, size_t n, fmi2Real v[])
{
    instance *inst = c;
    size_t i;
    REFUSE(fmi2GetReal)
    if (!within(&inst->outputs, vr, n)) return remember(c, target.fmi2GetReal(INNER, vr, n, v));
    for (i = 0; i < n; i++) v[i] = inst->outputs.data[vr[i] - inst->outputs.first];
    return fmi2OK;
}

/* Before the first fmi2DoStep the slave sees every fmi2SetReal itself: it
 * keeps track of the required inputs a host has set. */
FMI2_Export fmi2Status fmi2SetReal(fmi2Component c, vrs_t vr, size_t n, const fmi2Real v[])
{
    instance *inst = c;
    size_t i;
    REFUSE(fmi2SetReal)
    if (!inst->stepped || !within(&inst->inputs, vr, n)) return remember(c, target.fmi2SetReal(INNER, vr, n, v));
    for (i = 0; i < n; i++) inst->inputs.data[vr[i] - inst->inputs.first] = v[i];
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    instance *inst = c;
    fmi2Status status;
    REFUSE(fmi2DoStep)
    status = remember(c, target.fmi2DoStep(INNER, t, h, noSetPrior));
    inst->stepped = 1;
    return status;
}

/* pythonfmu's fmi2Reset replaces the slave by a new one, which attaches anew. */
FMI2_Export fmi2Status fmi2Reset(fmi2Component c)
{
    instance *inst = c;
    fmi2Status status;
    REFUSE(fmi2Reset)
    detach(inst);
    attaching = inst;
    status = remember(c, target.fmi2Reset(INNER));
    attaching = NULL;
    return status;
}
