/* Finding and starting the Python interpreter that a pythonfmu binary needs.
 *
 * Part of the ginscal FMU loader (see ginscal_loader.c). Compiled together
 * with it by ginscal.fmus.native.compile_loader.
 */
#ifndef GINSCAL_PYTHON_RUNTIME_H
#define GINSCAL_PYTHON_RUNTIME_H

#include <stddef.h>

/* Make sure a Python interpreter that can import the FMU's modules runs in
 * this process.
 *
 * When the process already has an initialised interpreter (fmpy, ecospy,
 * libcosimpy, any Python host) nothing is started. Otherwise the libpython
 * recorded in RESOURCES/ginscal_python.json (or named by $GINSCAL_LIBPYTHON)
 * is loaded with RTLD_GLOBAL, its home and search path set from the same
 * file (or from the interpreter named by $GINSCAL_PYTHON), the interpreter
 * started, and the required modules (numpy) imported once as a check.
 *
 * Returns 0 when the interpreter is ready, -1 with a one-paragraph message
 * saying what is missing in ERR otherwise. The first call decides; later
 * calls return the same result. Thread-safe within one loader.
 */
int ginscal_python_ready(const char *resources_dir, char *err, size_t err_size);

/* Once ginscal_python_ready has succeeded, at every fmi2Instantiate: check,
 * with the GIL, that the interpreter running in the process can import the
 * required modules (numpy) and the FMU's bundled package (bundled_modules of
 * RESOURCES/ginscal_python.json, imported with RESOURCES first on sys.path,
 * which is restored afterwards) before pythonfmu tries to.
 *
 * This matters in a Python host (fmpy, ecospy, any ctypes code), where the
 * FMU's code runs in the host's own interpreter, whose environment may lack
 * numpy. Returns 0 when everything imports (or when the check cannot run),
 * -1 with one message in ERR naming what is missing and in which Python.
 */
int ginscal_python_check(const char *resources_dir, char *err, size_t err_size);

#endif
