/* The Python installation an FMU was built with: resources/ginscal_python.json.
 *
 * Written by ginscal.fmus.native.write_python_config at FMU build time; read
 * here by the loader. The file is one JSON object whose values are strings or
 * arrays of strings:
 *
 *   libpython        path of libpython3.X.so.1.0 of the build-time Python
 *   python           that Python's executable (sys.executable; may be a venv's)
 *   home             PYTHONHOME for it (sys.base_prefix[:sys.base_exec_prefix])
 *   stdlib           its standard-library folder (contains os.py)
 *   site_packages    folders to add as site directories (PYTHONPATH equivalent)
 *   required_modules modules imported once as a check before instantiating
 *   bundled_modules  modules of the FMU's own package in resources/ (optional),
 *                    imported as a check at every fmi2Instantiate
 */
#ifndef GINSCAL_LOADER_CONFIG_H
#define GINSCAL_LOADER_CONFIG_H

#include <limits.h>
#include <stddef.h>

#define GINSCAL_MAX_LIST 16
#define GINSCAL_MAX_MODULE 128

typedef struct {
    char libpython[PATH_MAX];
    char python[PATH_MAX];
    char home[PATH_MAX];
    char stdlib[PATH_MAX];
    char site_packages[GINSCAL_MAX_LIST][PATH_MAX];
    int n_site_packages;
    char required_modules[GINSCAL_MAX_LIST][GINSCAL_MAX_MODULE];
    int n_required_modules;
    char bundled_modules[GINSCAL_MAX_LIST][GINSCAL_MAX_MODULE];
    int n_bundled_modules;
} ginscal_config;

/* Read PATH into CONFIG. Returns 0, or -1 with a message in ERR. */
int ginscal_read_config(const char *path, ginscal_config *config, char *err, size_t err_size);

/* Replace the interpreter part of CONFIG by the Python executable PYTHON
 * ($GINSCAL_PYTHON): its home comes from the pyvenv.cfg next to it, or from
 * the folder above its bin/; its standard library is home/lib/pythonVERSION;
 * site directories are left to Python's own site module. Returns 0, or -1
 * with a message in ERR. */
int ginscal_config_from_python(const char *python, const char *version, ginscal_config *config,
                               char *err, size_t err_size);

#endif
