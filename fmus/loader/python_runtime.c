/* Finding and starting the Python interpreter a pythonfmu binary needs, in a
 * process that may have none. See python_runtime.h.
 *
 * Only functions of CPython's stable C API are used, through dlsym, so the
 * loader compiles without Python's headers and works with any libpython 3.
 */
#define _GNU_SOURCE
#include "python_runtime.h"
#include "loader_config.h"

#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <wchar.h>

typedef void *PyObj;

typedef struct {
    int (*IsInitialized)(void);
    const char *(*GetVersion)(void);
    void (*SetProgramName)(const wchar_t *);
    void (*SetPythonHome)(const wchar_t *);
    void (*InitializeEx)(int);
    void *(*SaveThread)(void);
    int (*GILEnsure)(void);
    void (*GILRelease)(int);
    PyObj (*ImportModule)(const char *);
    PyObj (*CallMethod)(PyObj, const char *, const char *, ...);
    PyObj (*GetAttrString)(PyObj, const char *);
    PyObj (*SysGetObject)(const char *);
    void (*ErrFetch)(PyObj *, PyObj *, PyObj *);
    PyObj (*Str)(PyObj);
    const char *(*AsUTF8)(PyObj);
    void (*DecRef)(PyObj);
} python_api;

static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static int decided;           /* 1 once the first call has finished */
static int ready;             /* its result */
static char first_error[4096];
static int in_python_host;    /* the interpreter ran before the loader (not started by it) */
static python_api check_api;  /* what ginscal_python_check calls; valid when have_check_api */
static int have_check_api;

static int file_exists(const char *path)
{
    struct stat st;
    return stat(path, &st) == 0;
}

/* A UTF-8 string as a newly allocated wide string; never freed, as the
 * legacy configuration functions require static storage. */
static wchar_t *widen(const char *s)
{
    size_t n = strlen(s), i = 0;
    wchar_t *w = calloc(n + 1, sizeof(wchar_t));
    const unsigned char *p = (const unsigned char *)s;
    if (!w) return NULL;
    while (*p) {
        unsigned long cp = *p++;
        int extra = cp >= 0xF0 ? 3 : cp >= 0xE0 ? 2 : cp >= 0xC0 ? 1 : 0;
        if (extra) cp &= 0x3F >> extra;
        while (extra-- > 0 && (*p & 0xC0) == 0x80) cp = (cp << 6) | (*p++ & 0x3F);
        w[i++] = (wchar_t)cp;
    }
    return w;
}

/* The functions ginscal_python_check calls, from LIB; NULL when LIB has them all, else the first missing name. */
static const char *resolve_check_api(void *lib, python_api *api)
{
#define SYM(field, name) \
    if (!(*(void **)(&api->field) = dlsym(lib, name))) return name;
    SYM(GetVersion, "Py_GetVersion");
    SYM(GILEnsure, "PyGILState_Ensure");
    SYM(GILRelease, "PyGILState_Release");
    SYM(ImportModule, "PyImport_ImportModule");
    SYM(CallMethod, "PyObject_CallMethod");
    SYM(GetAttrString, "PyObject_GetAttrString");
    SYM(SysGetObject, "PySys_GetObject");
    SYM(ErrFetch, "PyErr_Fetch");
    SYM(Str, "PyObject_Str");
    SYM(AsUTF8, "PyUnicode_AsUTF8");
    SYM(DecRef, "Py_DecRef");
#undef SYM
    return NULL;
}

/* Everything a host without Python needs from LIB: the start-up functions, then those of the check. */
static int resolve_api(void *lib, python_api *api, char *err, size_t err_size)
{
    const char *missing = NULL;
#define SYM(field, name) \
    if (!missing && !(*(void **)(&api->field) = dlsym(lib, name))) missing = name;
    SYM(IsInitialized, "Py_IsInitialized");
    SYM(SetProgramName, "Py_SetProgramName");
    SYM(SetPythonHome, "Py_SetPythonHome");
    SYM(InitializeEx, "Py_InitializeEx");
    SYM(SaveThread, "PyEval_SaveThread");
#undef SYM
    if (!missing) missing = resolve_check_api(lib, api);
    if (missing) {
        snprintf(err, err_size, "the loaded libpython has no %s: not a CPython 3 library, set GINSCAL_LIBPYTHON",
                 missing);
        return -1;
    }
    return 0;
}

/* str(o) into OUT; "?" when that fails. */
static void str_of(const python_api *api, PyObj o, char *out, size_t size)
{
    PyObj s = o ? api->Str(o) : NULL;
    const char *u = s ? api->AsUTF8(s) : NULL;
    snprintf(out, size, "%s", u ? u : "?");
    if (s) api->DecRef(s);
}

/* The pending exception as "Type: message"; clears it. */
static void fetch_error(const python_api *api, char *out, size_t size)
{
    PyObj type = NULL, value = NULL, tb = NULL, name;
    char tname[128], msg[1024];
    api->ErrFetch(&type, &value, &tb);
    name = type ? api->GetAttrString(type, "__name__") : NULL;
    str_of(api, name, tname, sizeof tname);
    str_of(api, value, msg, sizeof msg);
    snprintf(out, size, "%s: %s", tname, msg);
    if (name) api->DecRef(name);
    if (type) api->DecRef(type);
    if (value) api->DecRef(value);
    if (tb) api->DecRef(tb);
}

/* With the GIL: add the site directories, import the required modules. */
static int check_modules(const python_api *api, const ginscal_config *cfg, char *err, size_t err_size)
{
    char what[1200], path[2048];
    int i, ok = 0;
    int gil = api->GILEnsure();
    PyObj site = api->ImportModule("site");
    for (i = 0; site && i < cfg->n_site_packages; i++) {
        PyObj r = file_exists(cfg->site_packages[i])
                      ? api->CallMethod(site, "addsitedir", "s", cfg->site_packages[i]) : NULL;
        if (r) api->DecRef(r);
        else if (file_exists(cfg->site_packages[i])) fetch_error(api, what, sizeof what);
    }
    if (site) api->DecRef(site);
    else fetch_error(api, what, sizeof what);
    for (i = 0; i < cfg->n_required_modules; i++) {
        PyObj m = api->ImportModule(cfg->required_modules[i]);
        if (m) { api->DecRef(m); continue; }
        fetch_error(api, what, sizeof what);
        str_of(api, api->SysGetObject("path"), path, sizeof path);
        snprintf(err, err_size, "the Python started from %s (home %s) cannot import %s (%s); "
                 "sys.path = %s. Set GINSCAL_PYTHON to the python of the environment ginscal "
                 "is installed in, or rebuild the FMUs there", cfg->python, cfg->home,
                 cfg->required_modules[i], what, path);
        ok = -1;
        break;
    }
    api->GILRelease(gil);
    return ok;
}

/* Load libpython and start it unless it runs already. */
static int start_python(const char *resources_dir, char *err, size_t err_size)
{
    static ginscal_config cfg; /* large: keep it off the host's stack */
    char cfg_path[PATH_MAX + 32], landmark[PATH_MAX + 16], version[16];
    python_api api;
    void *lib;
    const char *base;
    const char *env_lib = getenv("GINSCAL_LIBPYTHON");
    const char *env_python = getenv("GINSCAL_PYTHON");
    int (*host_initialized)(void);

    *(void **)(&host_initialized) = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (host_initialized && host_initialized()) { /* a Python host: check, then forward */
        in_python_host = 1;
        have_check_api = resolve_check_api(RTLD_DEFAULT, &check_api) == NULL;
        return 0;
    }

    snprintf(cfg_path, sizeof cfg_path, "%s/ginscal_python.json", resources_dir);
    if (ginscal_read_config(cfg_path, &cfg, err, err_size) != 0) return -1;
    if (env_lib && *env_lib) snprintf(cfg.libpython, PATH_MAX, "%s", env_lib);
    if (host_initialized) {
        lib = RTLD_DEFAULT; /* the host links a libpython it has not started: use that one */
    } else if (!(lib = dlopen(cfg.libpython, RTLD_NOW | RTLD_GLOBAL))) {
        snprintf(err, err_size, "cannot load libpython %s (%s%s): this host has no Python of "
                 "its own, so the FMU needs the shared library of the Python it was built "
                 "with; set GINSCAL_LIBPYTHON to it (`ginscal host-env` prints the path)",
                 cfg.libpython, env_lib && *env_lib ? "from GINSCAL_LIBPYTHON; " : "",
                 dlerror());
        return -1;
    }
    if (resolve_api(lib, &api, err, err_size) != 0) return -1;
    check_api = api;
    have_check_api = 1;
    if (api.IsInitialized()) { /* a host that had loaded it privately */
        in_python_host = 1;
        return 0;
    }

    snprintf(version, sizeof version, "%s", api.GetVersion());
    version[strspn(version, "0123456789.")] = '\0';
    if (strchr(version, '.') && strchr(strchr(version, '.') + 1, '.'))
        *strchr(strchr(version, '.') + 1, '.') = '\0'; /* "3.11.7" -> "3.11" */
    if (env_python && *env_python
        && ginscal_config_from_python(env_python, version, &cfg, err, err_size) != 0)
        return -1;
    base = strrchr(cfg.stdlib, '/');
    snprintf(landmark, sizeof landmark, "python%s", version);
    if (!base || strcmp(base + 1, landmark) != 0) {
        snprintf(err, err_size, "the libpython is Python %s but the standard library %s is not a "
                 "python%s one: set GINSCAL_LIBPYTHON and GINSCAL_PYTHON to the same Python version",
                 version, cfg.stdlib, version);
        return -1;
    }
    snprintf(landmark, sizeof landmark, "%s/os.py", cfg.stdlib);
    if (!file_exists(landmark)) {
        snprintf(err, err_size, "Python %s standard library not found: %s does not exist "
                 "(home %s, %s); set GINSCAL_PYTHON to a python%s executable",
                 version, landmark, cfg.home,
                 env_python && *env_python ? "from GINSCAL_PYTHON" : "recorded at FMU build time",
                 version);
        return -1;
    }
    api.SetProgramName(widen(cfg.python));
    api.SetPythonHome(widen(cfg.home));
    api.InitializeEx(0); /* 0: leave the host's signal handlers alone */
    api.SaveThread();    /* release the GIL: pythonfmu takes it per call, from any thread */
    return check_modules(&api, &cfg, err, err_size);
}

int ginscal_python_ready(const char *resources_dir, char *err, size_t err_size)
{
    pthread_mutex_lock(&lock);
    if (!decided) {
        ready = start_python(resources_dir, first_error, sizeof first_error) == 0;
        decided = 1;
    }
    pthread_mutex_unlock(&lock);
    if (!ready) snprintf(err, err_size, "%s", first_error);
    return ready ? 0 : -1;
}

/* The interpreter's executable and version, as "PATH, Python X.Y.Z". */
static void describe_python(const python_api *api, char *out, size_t size)
{
    char executable[PATH_MAX];
    const char *version = api->GetVersion();
    str_of(api, api->SysGetObject("executable"), executable, sizeof executable);
    snprintf(out, size, "%s, Python %.*s", executable, (int)strcspn(version, " "), version);
}

int ginscal_python_check(const char *resources_dir, char *err, size_t err_size)
{
    char cfg_path[PATH_MAX + 32], what[1200], python[PATH_MAX + 64], path[2048];
    ginscal_config *cfg;
    PyObj sys_path, r;
    int gil, i, ok = 0;
    if (!have_check_api) return 0; /* nothing to call: leave it to pythonfmu */
    cfg = malloc(sizeof *cfg);     /* large: keep it off the host's stack */
    if (!cfg) return 0;
    snprintf(cfg_path, sizeof cfg_path, "%s/ginscal_python.json", resources_dir);
    if (ginscal_read_config(cfg_path, cfg, what, sizeof what) != 0) { /* check numpy at least */
        memset(cfg, 0, sizeof *cfg);
        snprintf(cfg->required_modules[0], GINSCAL_MAX_MODULE, "numpy");
        cfg->n_required_modules = 1;
    }

    gil = check_api.GILEnsure(); /* the host's interpreter may run other threads */
    describe_python(&check_api, python, sizeof python);
    for (i = 0; ok == 0 && i < cfg->n_required_modules; i++) {
        PyObj m = check_api.ImportModule(cfg->required_modules[i]);
        if (m) { check_api.DecRef(m); continue; }
        fetch_error(&check_api, what, sizeof what);
        str_of(&check_api, check_api.SysGetObject("path"), path, sizeof path);
        if (in_python_host)
            snprintf(err, err_size, "ginscal FMU: %s cannot be imported in this Python (%s): %s; "
                     "the FMU's code runs in the host's own interpreter, so install %s in that "
                     "Python's environment (ginscal's FMUs need numpy >= 2), or run the host from "
                     "the environment the FMU was built with (%s). sys.path = %s",
                     cfg->required_modules[i], python, what,
                     cfg->required_modules[i], *cfg->python ? cfg->python : "?", path);
        else
            snprintf(err, err_size, "ginscal FMU: %s cannot be imported in the Python the loader "
                     "started (%s): %s; set GINSCAL_PYTHON to the python of the environment ginscal "
                     "is installed in. sys.path = %s", cfg->required_modules[i], python, what, path);
        ok = -1;
    }
    /* The bundled package, from resources/ as pythonfmu will import it: put first on sys.path
     * for the check (pythonfmu inserts it there itself next), then removed again. */
    sys_path = ok == 0 && cfg->n_bundled_modules ? check_api.SysGetObject("path") : NULL;
    r = sys_path ? check_api.CallMethod(sys_path, "insert", "is", 0, resources_dir) : NULL;
    if (r) {
        check_api.DecRef(r);
        for (i = 0; ok == 0 && i < cfg->n_bundled_modules; i++) {
            PyObj m = check_api.ImportModule(cfg->bundled_modules[i]);
            if (m) { check_api.DecRef(m); continue; }
            fetch_error(&check_api, what, sizeof what);
            snprintf(err, err_size, "ginscal FMU: its bundled package %s (in %s) cannot be imported "
                     "in %s Python (%s): %s; the FMU was built with %s and needs the same Python "
                     "version with numpy >= 2", cfg->bundled_modules[i], resources_dir,
                     in_python_host ? "this" : "the loader's", python, what,
                     *cfg->python ? cfg->python : "?");
            ok = -1;
        }
        r = check_api.CallMethod(sys_path, "remove", "s", resources_dir);
        if (r) check_api.DecRef(r);
        else fetch_error(&check_api, what, sizeof what); /* clears it */
    } else if (sys_path) {
        fetch_error(&check_api, what, sizeof what); /* no check: leave it to pythonfmu */
    }
    check_api.GILRelease(gil);
    free(cfg);
    return ok;
}
