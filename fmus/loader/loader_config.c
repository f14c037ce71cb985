/* Reading resources/ginscal_python.json, and deriving the same facts from a
 * Python executable named by $GINSCAL_PYTHON. See loader_config.h. */
#define _GNU_SOURCE
#include "loader_config.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

/* ---- a reader for a flat JSON object of strings and arrays of strings ---- */

typedef struct {
    const char *p;
    const char *end;
} cursor;

static void skip_space(cursor *c)
{
    while (c->p < c->end && (*c->p == ' ' || *c->p == '\t' || *c->p == '\n' || *c->p == '\r')) c->p++;
}

static int expect(cursor *c, char ch)
{
    skip_space(c);
    if (c->p < c->end && *c->p == ch) {
        c->p++;
        return 0;
    }
    return -1;
}

static size_t put_utf8(char *out, unsigned long cp)
{
    if (cp < 0x80) { out[0] = (char)cp; return 1; }
    if (cp < 0x800) { out[0] = (char)(0xC0 | (cp >> 6)); out[1] = (char)(0x80 | (cp & 0x3F)); return 2; }
    out[0] = (char)(0xE0 | (cp >> 12));
    out[1] = (char)(0x80 | ((cp >> 6) & 0x3F));
    out[2] = (char)(0x80 | (cp & 0x3F));
    return 3;
}

/* A JSON string into OUT (at most SIZE bytes with the terminator). */
static int read_string(cursor *c, char *out, size_t size)
{
    size_t n = 0;
    if (expect(c, '"') != 0) return -1;
    while (c->p < c->end && *c->p != '"') {
        char buf[4];
        size_t len = 1;
        if (*c->p == '\\') {
            if (++c->p >= c->end) return -1;
            switch (*c->p) {
            case 'n': buf[0] = '\n'; break;
            case 't': buf[0] = '\t'; break;
            case 'r': buf[0] = '\r'; break;
            case 'b': buf[0] = '\b'; break;
            case 'f': buf[0] = '\f'; break;
            case 'u': {
                char hex[5] = {0};
                if (c->end - c->p < 5) return -1;
                memcpy(hex, c->p + 1, 4);
                len = put_utf8(buf, strtoul(hex, NULL, 16));
                c->p += 4;
                break;
            }
            default: buf[0] = *c->p; /* \" \\ \/ */
            }
        } else {
            buf[0] = *c->p;
        }
        if (n + len >= size) return -1;
        memcpy(out + n, buf, len);
        n += len;
        c->p++;
    }
    if (c->p >= c->end) return -1;
    c->p++;
    out[n] = '\0';
    return 0;
}

/* An array of strings into the rows of OUT (each ROW_SIZE bytes). */
static int read_string_array(cursor *c, char *out, size_t row_size, int max_rows, int *n_rows)
{
    *n_rows = 0;
    if (expect(c, '[') != 0) return -1;
    skip_space(c);
    if (c->p < c->end && *c->p == ']') { c->p++; return 0; }
    for (;;) {
        if (*n_rows >= max_rows) return -1;
        if (read_string(c, out + (size_t)(*n_rows) * row_size, row_size) != 0) return -1;
        (*n_rows)++;
        skip_space(c);
        if (c->p < c->end && *c->p == ',') { c->p++; continue; }
        return expect(c, ']');
    }
}

static int read_value(cursor *c, const char *key, ginscal_config *cfg)
{
    char ignored[PATH_MAX];
    if (strcmp(key, "site_packages") == 0)
        return read_string_array(c, &cfg->site_packages[0][0], PATH_MAX, GINSCAL_MAX_LIST,
                                 &cfg->n_site_packages);
    if (strcmp(key, "required_modules") == 0)
        return read_string_array(c, &cfg->required_modules[0][0], GINSCAL_MAX_MODULE,
                                 GINSCAL_MAX_LIST, &cfg->n_required_modules);
    if (strcmp(key, "bundled_modules") == 0)
        return read_string_array(c, &cfg->bundled_modules[0][0], GINSCAL_MAX_MODULE,
                                 GINSCAL_MAX_LIST, &cfg->n_bundled_modules);
    if (strcmp(key, "libpython") == 0) return read_string(c, cfg->libpython, PATH_MAX);
    if (strcmp(key, "python") == 0) return read_string(c, cfg->python, PATH_MAX);
    if (strcmp(key, "home") == 0) return read_string(c, cfg->home, PATH_MAX);
    if (strcmp(key, "stdlib") == 0) return read_string(c, cfg->stdlib, PATH_MAX);
    return read_string(c, ignored, sizeof ignored); /* informative keys (version, ...) */
}

int ginscal_read_config(const char *path, ginscal_config *cfg, char *err, size_t err_size)
{
    char key[64];
    cursor c;
    char *text;
    long size;
    FILE *f = fopen(path, "rb");
    memset(cfg, 0, sizeof *cfg);
    if (!f) {
        snprintf(err, err_size, "cannot open %s: the FMU was not built with ginscal's loader "
                 "(ginscal.fmus.native.install_loader writes it)", path);
        return -1;
    }
    fseek(f, 0, SEEK_END);
    size = ftell(f);
    fseek(f, 0, SEEK_SET);
    text = malloc((size_t)size + 1);
    if (!text || fread(text, 1, (size_t)size, f) != (size_t)size) {
        fclose(f);
        free(text);
        snprintf(err, err_size, "cannot read %s", path);
        return -1;
    }
    fclose(f);
    c.p = text;
    c.end = text + size;
    if (expect(&c, '{') != 0) goto bad;
    skip_space(&c);
    if (c.p < c.end && *c.p == '}') goto done;
    for (;;) {
        if (read_string(&c, key, sizeof key) != 0 || expect(&c, ':') != 0) goto bad;
        skip_space(&c);
        if (read_value(&c, key, cfg) != 0) goto bad;
        skip_space(&c);
        if (c.p < c.end && *c.p == ',') { c.p++; continue; }
        if (expect(&c, '}') != 0) goto bad;
        break;
    }
done:
    free(text);
    return 0;
bad:
    snprintf(err, err_size, "%s is not the flat JSON object of strings the loader expects "
             "(near byte %ld)", path, (long)(c.p - text));
    free(text);
    return -1;
}

/* ---- $GINSCAL_PYTHON ---- */

static int is_file(const char *path)
{
    struct stat st;
    return stat(path, &st) == 0 && S_ISREG(st.st_mode);
}

static void dirname_in_place(char *path)
{
    char *slash = strrchr(path, '/');
    if (slash == path) path[1] = '\0';
    else if (slash) *slash = '\0';
    else strcpy(path, ".");
}

/* The value of "home = ..." in a pyvenv.cfg, or -1. */
static int pyvenv_home(const char *cfg_path, char *home, size_t size)
{
    char line[PATH_MAX + 64];
    FILE *f = fopen(cfg_path, "r");
    int found = -1;
    if (!f) return -1;
    while (found != 0 && fgets(line, sizeof line, f)) {
        char *eq = strchr(line, '=');
        char *k = line, *v, *e;
        if (!eq) continue;
        *eq = '\0';
        while (*k == ' ' || *k == '\t') k++;
        for (e = eq - 1; e >= k && (*e == ' ' || *e == '\t'); e--) *e = '\0';
        if (strcmp(k, "home") != 0) continue;
        v = eq + 1;
        while (*v == ' ' || *v == '\t') v++;
        v[strcspn(v, "\r\n")] = '\0';
        snprintf(home, size, "%s", v);
        found = 0;
    }
    fclose(f);
    return found;
}

int ginscal_config_from_python(const char *python, const char *version, ginscal_config *cfg,
                               char *err, size_t err_size)
{
    char exe_dir[PATH_MAX], cfg_path[PATH_MAX + 16], bin[PATH_MAX], real[PATH_MAX];
    if (!is_file(python)) {
        snprintf(err, err_size, "GINSCAL_PYTHON=%s is not a file; it must name a python%s "
                 "executable (the one ginscal is installed for)", python, version);
        return -1;
    }
    snprintf(cfg->python, PATH_MAX, "%s", python);
    snprintf(exe_dir, sizeof exe_dir, "%s", python);
    dirname_in_place(exe_dir);
    snprintf(cfg_path, sizeof cfg_path, "%s/pyvenv.cfg", exe_dir);
    if (pyvenv_home(cfg_path, bin, sizeof bin) != 0) {
        snprintf(cfg_path, sizeof cfg_path, "%s/../pyvenv.cfg", exe_dir);
        if (pyvenv_home(cfg_path, bin, sizeof bin) != 0) {
            /* not a venv: home is the folder above the real executable's bin/ */
            if (!realpath(python, real)) snprintf(real, sizeof real, "%s", python);
            snprintf(bin, sizeof bin, "%s", real);
            dirname_in_place(bin);
        }
    }
    snprintf(cfg->home, PATH_MAX, "%s", bin);
    dirname_in_place(cfg->home);
    snprintf(cfg->stdlib, PATH_MAX, "%.*s/lib/python%s", PATH_MAX - 32, cfg->home, version);
    cfg->n_site_packages = 0; /* Python's site module finds the venv's own */
    return 0;
}
