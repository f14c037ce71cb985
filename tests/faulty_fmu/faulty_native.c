/* FaultyNative: an FMI 2.0 co-simulation FMU in C that fails on purpose (tests/test_failures.py).
 *
 * pythonfmu cannot return fmi2Error (a Python exception is fmi2Fatal, do_step returning False is
 * fmi2Discard), so this one does it in C. Parameters: `status` (Integer, vr 0), the fmi2Status
 * fmi2DoStep returns from `fail_at` on (0 = never fails, 1 = warning, 2 = discard, 3 = error,
 * 4 = fatal); `fail_at` (Real, vr 1) [s]. Input `u` (vr 2); outputs `y` = u (vr 3) and `clock`
 * (vr 4) [s].
 *
 * It also catches a host that breaks FMI 2.0 after a failure (section 2.1.3): after fmi2Fatal any
 * call, after fmi2Discard or fmi2Error any call but fmi2Reset, fmi2FreeInstance and the getters,
 * prints what was called to stderr and aborts the process.
 *
 * Built by tests/faulty_fmu/__init__.py: gcc -shared -fPIC -I <fmpy>/c-code faulty_native.c
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct {
    fmi2CallbackFunctions cb;
    char name[200];
    fmi2Integer status;
    fmi2Real fail_at, u, y, clock, t;
    fmi2Status failed; /* fmi2OK, or the status it returned last failing */
} Instance;

static void say(Instance *c, fmi2Status status, const char *text, double t) {
    char message[300];
    snprintf(message, sizeof message, text, t);
    if (c->cb.logger) c->cb.logger(c->cb.componentEnvironment, c->name, status, "FaultyNative", "%s", message);
}

/* Abort when `function` may not be called in the instance's state (`after_error`: allowed after an error). */
static Instance *checked(fmi2Component component, const char *function, int after_error) {
    Instance *c = (Instance *)component;
    if (c->failed == fmi2Fatal || (c->failed >= fmi2Discard && !after_error)) {
        fprintf(stderr, "FaultyNative %s: %s called after the instance returned status %d\n",
                c->name, function, (int)c->failed);
        fflush(stderr);
        abort();
    }
    return c;
}

static void defaults(Instance *c) {
    c->status = 0;
    c->fail_at = 0.0;
    c->u = c->y = c->clock = c->t = 0.0;
    c->failed = fmi2OK;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[]) {
    checked(c, "fmi2SetDebugLogging", 1);
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging) {
    if (type != fmi2CoSimulation) return NULL;
    Instance *c = calloc(1, sizeof(Instance));
    if (!c) return NULL;
    c->cb = *functions;
    snprintf(c->name, sizeof c->name, "%s", name ? name : "");
    defaults(c);
    return c;
}

void fmi2FreeInstance(fmi2Component c) { free(checked(c, "fmi2FreeInstance", 1)); }

fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean tolerance_defined, fmi2Real tolerance,
                               fmi2Real start, fmi2Boolean stop_defined, fmi2Real stop) {
    Instance *c = checked(component, "fmi2SetupExperiment", 0);
    c->t = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    checked(c, "fmi2EnterInitializationMode", 0);
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component) {
    Instance *c = checked(component, "fmi2ExitInitializationMode", 0);
    c->clock = c->t;
    c->y = c->u;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    checked(c, "fmi2Terminate", 0);
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component component) {
    defaults(checked(component, "fmi2Reset", 1));
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    Instance *c = checked(component, "fmi2GetReal", 1);
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
            case 1: value[i] = c->fail_at; break;
            case 2: value[i] = c->u; break;
            case 3: value[i] = c->y; break;
            case 4: value[i] = c->clock; break;
            default: return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
    Instance *c = checked(component, "fmi2SetReal", 0);
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == 1) c->fail_at = value[i];
        else if (vr[i] == 2) c->u = value[i];
        else return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t n, fmi2Integer value[]) {
    Instance *c = checked(component, "fmi2GetInteger", 1);
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 0) return fmi2Error;
        value[i] = c->status;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer value[]) {
    Instance *c = checked(component, "fmi2SetInteger", 0);
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 0) return fmi2Error;
        c->status = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component component, fmi2Real t, fmi2Real h, fmi2Boolean no_set_state_prior) {
    Instance *c = checked(component, "fmi2DoStep", 0);
    if (c->status != fmi2OK && t >= c->fail_at) {
        if (c->status >= fmi2Discard) {
            say(c, (fmi2Status)c->status, "FaultyNative returns its status from the step at t = %g s", t);
            c->failed = (fmi2Status)c->status;
            return (fmi2Status)c->status;
        }
        say(c, fmi2Warning, "FaultyNative warns at t = %g s", t);
    }
    c->t = t + h;
    c->clock = c->t;
    c->y = c->u;
    return c->status == fmi2Warning && t >= c->fail_at ? fmi2Warning : fmi2OK;
}

/* What this FMU does not do: refused (after the same state check as everything else). */
#define REFUSE(function, after_error, ...) \
    fmi2Status function(fmi2Component c, __VA_ARGS__) { checked(c, #function, after_error); return fmi2Error; }

REFUSE(fmi2GetBoolean, 1, const fmi2ValueReference vr[], size_t n, fmi2Boolean value[])
REFUSE(fmi2GetString, 1, const fmi2ValueReference vr[], size_t n, fmi2String value[])
REFUSE(fmi2SetBoolean, 0, const fmi2ValueReference vr[], size_t n, const fmi2Boolean value[])
REFUSE(fmi2SetString, 0, const fmi2ValueReference vr[], size_t n, const fmi2String value[])
REFUSE(fmi2GetFMUstate, 1, fmi2FMUstate *state)
REFUSE(fmi2SetFMUstate, 1, fmi2FMUstate state)
REFUSE(fmi2FreeFMUstate, 1, fmi2FMUstate *state)
REFUSE(fmi2SerializedFMUstateSize, 1, fmi2FMUstate state, size_t *size)
REFUSE(fmi2SerializeFMUstate, 1, fmi2FMUstate state, fmi2Byte bytes[], size_t size)
REFUSE(fmi2DeSerializeFMUstate, 1, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state)
REFUSE(fmi2GetDirectionalDerivative, 1, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[],
       size_t nz, const fmi2Real dz[], fmi2Real du[])
REFUSE(fmi2SetRealInputDerivatives, 0, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],
       const fmi2Real value[])
REFUSE(fmi2GetRealOutputDerivatives, 1, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],
       fmi2Real value[])
REFUSE(fmi2GetStatus, 1, const fmi2StatusKind s, fmi2Status *value)
REFUSE(fmi2GetRealStatus, 1, const fmi2StatusKind s, fmi2Real *value)
REFUSE(fmi2GetIntegerStatus, 1, const fmi2StatusKind s, fmi2Integer *value)
REFUSE(fmi2GetBooleanStatus, 1, const fmi2StatusKind s, fmi2Boolean *value)
REFUSE(fmi2GetStringStatus, 1, const fmi2StatusKind s, fmi2String *value)

fmi2Status fmi2CancelStep(fmi2Component c) {
    checked(c, "fmi2CancelStep", 0);
    return fmi2Error;
}
