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

#endif
