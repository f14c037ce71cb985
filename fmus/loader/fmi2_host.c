/* A minimal FMI 2.0 co-simulation host in C: a process with no Python.
 *
 * Loads an FMU's binary with dlopen, instantiates it with a logger callback,
 * sets parameters, initialises, steps and prints the outputs as CSV. Used by
 * tests/test_native_host.py to show that ginscal's FMUs run in native hosts,
 * and as an example for docs/hosts.md.
 *
 *   fmi2_host BINARY GUID RESOURCE_URI STEPS STEP_SIZE [-r VR=VALUE]... \
 *             [-i VR=VALUE]... -o VR[,VR...] [-F]
 *
 * -r / -i set a Real / Integer before fmi2EnterInitializationMode; -o lists
 * the Real outputs printed, one row per communication point from t = 0:
 * "t,v1,v2,..." with 17 significant digits. Log messages go to stderr as
 * "LOG <status> <category>: <message>". -F calls the binary's
 * finalizePythonInterpreter() after fmi2FreeInstance: what a host must do
 * before exiting with a plain pythonfmu 0.7.0 binary, whose own exit-time
 * clean-up writes into freed memory (ginscal's loader does it itself).
 *
 * Exit status: 0 done; 1 usage or dlopen error; 2 fmi2Instantiate returned
 * NULL; 3 another FMI call failed.
 *
 *   gcc -std=c11 -I<fmpy>/c-code fmi2_host.c -o fmi2_host -ldl
 */
#define _GNU_SOURCE
#include "fmi2FunctionTypes.h"

#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_VARS 256

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    char text[8192];
    va_list args;
    (void)env;
    va_start(args, message);
    vsnprintf(text, sizeof text, message, args);
    va_end(args);
    fprintf(stderr, "LOG %d %s: [%s] %s\n", (int)status, category ? category : "", name ? name : "", text);
}

static void *symbol(void *lib, const char *name)
{
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "the FMU binary exports no %s\n", name);
        exit(1);
    }
    return f;
}

#define CHECK(call)                                                          \
    do {                                                                     \
        fmi2Status s_ = (call);                                              \
        if (s_ > fmi2Warning) {                                              \
            fprintf(stderr, "%s returned status %d\n", #call, (int)s_);      \
            return 3;                                                        \
        }                                                                    \
    } while (0)

int main(int argc, char **argv)
{
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2ValueReference real_vr[MAX_VARS], int_vr[MAX_VARS], out_vr[MAX_VARS];
    fmi2Real real_val[MAX_VARS], out_val[MAX_VARS];
    fmi2Integer int_val[MAX_VARS];
    size_t n_real = 0, n_int = 0, n_out = 0, i;
    long steps, k;
    double h, t = 0.0;
    void *lib;
    fmi2Component c;
    int a, release = 0;

    if (argc < 6) {
        fprintf(stderr, "usage: %s BINARY GUID RESOURCE_URI STEPS STEP_SIZE [-r VR=V]... [-i VR=V]... -o VR,...\n", argv[0]);
        return 1;
    }
    steps = strtol(argv[4], NULL, 10);
    h = strtod(argv[5], NULL);
    for (a = 6; a < argc; a += 2) {
        char *v = a + 1 < argc ? argv[a + 1] : "", *eq = strchr(v, '=');
        if (strcmp(argv[a], "-F") == 0) {
            release = 1;
            a--;
        } else if (strcmp(argv[a], "-o") == 0) {
            for (char *tok = strtok(v, ","); tok && n_out < MAX_VARS; tok = strtok(NULL, ","))
                out_vr[n_out++] = (fmi2ValueReference)strtoul(tok, NULL, 10);
        } else if (eq && strcmp(argv[a], "-r") == 0 && n_real < MAX_VARS) {
            real_vr[n_real] = (fmi2ValueReference)strtoul(v, NULL, 10);
            real_val[n_real++] = strtod(eq + 1, NULL);
        } else if (eq && strcmp(argv[a], "-i") == 0 && n_int < MAX_VARS) {
            int_vr[n_int] = (fmi2ValueReference)strtoul(v, NULL, 10);
            int_val[n_int++] = (fmi2Integer)strtol(eq + 1, NULL, 10);
        } else {
            fprintf(stderr, "bad argument %s %s\n", argv[a], v);
            return 1;
        }
    }

    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        return 1;
    }
    fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *)symbol(lib, "fmi2Instantiate");
    fmi2SetupExperimentTYPE *setup = (fmi2SetupExperimentTYPE *)symbol(lib, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter = (fmi2EnterInitializationModeTYPE *)symbol(lib, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *exit_init = (fmi2ExitInitializationModeTYPE *)symbol(lib, "fmi2ExitInitializationMode");
    fmi2SetRealTYPE *set_real = (fmi2SetRealTYPE *)symbol(lib, "fmi2SetReal");
    fmi2SetIntegerTYPE *set_int = (fmi2SetIntegerTYPE *)symbol(lib, "fmi2SetInteger");
    fmi2GetRealTYPE *get_real = (fmi2GetRealTYPE *)symbol(lib, "fmi2GetReal");
    fmi2DoStepTYPE *do_step = (fmi2DoStepTYPE *)symbol(lib, "fmi2DoStep");
    fmi2TerminateTYPE *terminate = (fmi2TerminateTYPE *)symbol(lib, "fmi2Terminate");
    fmi2FreeInstanceTYPE *free_instance = (fmi2FreeInstanceTYPE *)symbol(lib, "fmi2FreeInstance");

    c = instantiate("host", fmi2CoSimulation, argv[2], argv[3], &callbacks, fmi2False, fmi2True);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate returned NULL\n");
        return 2;
    }
    CHECK(setup(c, fmi2False, 0.0, 0.0, fmi2True, steps * h));
    if (n_real) CHECK(set_real(c, real_vr, n_real, real_val));
    if (n_int) CHECK(set_int(c, int_vr, n_int, int_val));
    CHECK(enter(c));
    CHECK(exit_init(c));
    for (k = 0; k <= steps; k++) {
        t = k * h;
        CHECK(get_real(c, out_vr, n_out, out_val));
        printf("%.17g", t);
        for (i = 0; i < n_out; i++) printf(",%.17g", out_val[i]);
        printf("\n");
        if (k < steps) CHECK(do_step(c, t, h, fmi2True));
    }
    CHECK(terminate(c));
    free_instance(c);
    if (release) {
        void (*finalize)(void) = (void (*)(void))dlsym(lib, "finalizePythonInterpreter");
        if (finalize) finalize();
    }
    return 0;
}
