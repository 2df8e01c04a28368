/* fmi_host: a minimal FMI 2.0 and FMI 3.0 co-simulation host in C (POSIX: dlopen, clock_gettime).
 *
 *   fmi_host FMU_DIR INPUTS.csv [--step H] [--set NAME=VALUE]... [--outputs A,B,...]
 *            [--quiet] [--bench]
 *
 * FMU_DIR is an unzipped FMU. The host reads its modelDescription.xml (FMI version, GUID or
 * instantiation token, model identifier, variables), dlopens binaries/linux64/<identifier>.so
 * (FMI 2) or binaries/<arch>-linux/<identifier>.so (FMI 3), sets the parameters given with --set,
 * initialises, then for every row of INPUTS.csv (header: time and input names; values may be
 * nan or inf) sets the inputs and calls fmi2DoStep / fmi3DoStep(time, H). H is --step, else the difference of
 * the first two times, else 1e-3 s. It prints CSV to stdout: a header "time,<outputs>", the
 * outputs after initialisation at the first time, then after each step at time + H (Booleans
 * as 0/1, Reals with 17 significant digits). FMU messages go to stderr. --bench prints the
 * time spent in doStep and in the whole loop per step to stderr. Exit status: 0, or 1 with a
 * message on the first failed call (named fmi2... or fmi3... as the FMU's version).
 *
 * The two versions differ only in the calls (struct Fmu below: one wrapper per operation);
 * variables are named with their FMI 2 types inside the host (Float64 is Real, Int32 Integer).
 *
 * Build: cc -std=c99 -O2 -I fmu_src/include -o fmi_host tools/fmi_host.c -ldl
 */
#define _XOPEN_SOURCE 700 /* realpath */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* The types only: the host finds the functions with dlsym. */
#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#define MAX_VARIABLES 4096
#define MAX_COLUMNS 64
#define LINE_MAX_BYTES 65536

typedef struct {
    char name[128];
    unsigned vr;
    char type[16];      /* Real, Integer, Boolean, String (FMI 3: Float64, Int32 named so) */
    char causality[16]; /* parameter, input, output, local, ... */
} Variable;

static Variable variables[MAX_VARIABLES];
static int n_variables;

static void die(const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    fprintf(stderr, "fmi_host: ");
    vfprintf(stderr, fmt, args);
    fprintf(stderr, "\n");
    va_end(args);
    exit(1);
}

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    static const char *names[] = {"OK", "Warning", "Discard", "Error", "Fatal", "Pending"};
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s] %s (%s): ", status >= 0 && status <= 5 ? names[status] : "?",
            instance ? instance : "", category ? category : "");
    vfprintf(stderr, message ? message : "", args);
    fprintf(stderr, "\n");
    va_end(args);
}

/* FMI 3 messages are plain text, and carry no instance name (the host has one instance). */
static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                    fmi3String message) {
    (void)env;
    static const char *names[] = {"OK", "Warning", "Discard", "Error", "Fatal"};
    fprintf(stderr, "[%s] host (%s): %s\n", status >= 0 && status <= 4 ? names[status] : "?",
            category ? category : "", message ? message : "");
}

/* --------------------------------------------------------------- modelDescription.xml */

static char *read_text(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) die("cannot open %s", path);
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *text = malloc((size_t)n + 1);
    if (!text || fread(text, 1, (size_t)n, f) != (size_t)n) die("cannot read %s", path);
    text[n] = '\0';
    fclose(f);
    return text;
}

/* The value of attribute `name` in the tag starting at `tag` (up to its '>'), into out. */
static int attribute(const char *tag, const char *name, char *out, size_t size) {
    const char *end = strchr(tag, '>');
    char pattern[64];
    snprintf(pattern, sizeof pattern, " %s=\"", name);
    const char *p = strstr(tag, pattern);
    if (!p || (end && p > end)) return 0;
    p += strlen(pattern);
    const char *q = strchr(p, '"');
    if (!q) return 0;
    size_t n = (size_t)(q - p) < size - 1 ? (size_t)(q - p) : size - 1;
    memcpy(out, p, n);
    out[n] = '\0';
    return 1;
}

static Variable *new_variable(const char *path, const char *tag) {
    if (n_variables == MAX_VARIABLES) die("more than %d variables", MAX_VARIABLES);
    Variable *v = &variables[n_variables++];
    char vr[32];
    if (!attribute(tag, "name", v->name, sizeof v->name) ||
        !attribute(tag, "valueReference", vr, sizeof vr))
        die("%s: variable without name or valueReference", path);
    v->vr = (unsigned)strtoul(vr, NULL, 10);
    if (!attribute(tag, "causality", v->causality, sizeof v->causality))
        strcpy(v->causality, "local");
    return v;
}

/* FMI 2: <ScalarVariable ...><Real .../></ScalarVariable>. */
static void read_variables_fmi2(const char *path, const char *xml) {
    for (const char *p = strstr(xml, "<ScalarVariable"); p; p = strstr(p + 1, "<ScalarVariable")) {
        Variable *v = new_variable(path, p);
        const char *types[] = {"Real", "Integer", "Boolean", "String", "Enumeration"};
        const char *first = NULL;
        for (int i = 0; i < 5; i++) {
            char open[24];
            snprintf(open, sizeof open, "<%s", types[i]);
            const char *t = strstr(p, open);
            if (t && (!first || t < first)) first = t, strcpy(v->type, types[i]);
        }
        if (!first) die("%s: variable %s has no type", path, v->name);
        if (!strcmp(v->type, "Enumeration")) strcpy(v->type, "Integer");
    }
}

/* FMI 3: the type is the element, <Float64 name=... valueReference=... />, in ModelVariables. */
static void read_variables_fmi3(const char *path, const char *xml) {
    const char *p = strstr(xml, "<ModelVariables");
    const char *end = p ? strstr(p, "</ModelVariables") : NULL;
    if (!p || !end) die("%s: no ModelVariables", path);
    static const char *types[][2] = {{"Float64", "Real"}, {"Int32", "Integer"},
                                     {"Boolean", "Boolean"}, {"String", "String"}};
    for (p = strchr(p + 1, '<'); p && p < end; p = strchr(p + 1, '<')) {
        const char *name = p + 1;
        size_t n = strcspn(name, " \t\r\n/>");
        if (*name == '/' || !strncmp(name, "Start", n) || !strncmp(name, "Dimension", n) ||
            !strncmp(name, "Alias", n) || !strncmp(name, "Annotations", n) || *name == '!')
            continue;
        int found = -1;
        for (int i = 0; i < 4; i++)
            if (strlen(types[i][0]) == n && !strncmp(name, types[i][0], n)) found = i;
        if (found < 0) die("%s: variable type <%.*s> is not supported by this host", path, (int)n,
                           name);
        Variable *v = new_variable(path, p);
        strcpy(v->type, types[found][1]);
    }
}

/* Returns the FMI major version (2 or 3); fills the GUID / instantiation token and identifier. */
static int read_model_description(const char *dir, char *guid, char *identifier) {
    char path[4096];
    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    char *xml = read_text(path);
    const char *root = strstr(xml, "<fmiModelDescription");
    const char *cs = strstr(xml, "<CoSimulation");
    char version[16];
    if (!root || !attribute(root, "fmiVersion", version, sizeof version))
        die("%s: no fmiModelDescription fmiVersion", path);
    int major = version[0] == '3' ? 3 : 2;
    if (!cs || !attribute(root, major == 3 ? "instantiationToken" : "guid", guid, 128) ||
        !attribute(cs, "modelIdentifier", identifier, 256))
        die("%s: no %s or CoSimulation modelIdentifier", path,
            major == 3 ? "instantiationToken" : "guid");
    if (major == 3) read_variables_fmi3(path, xml);
    else read_variables_fmi2(path, xml);
    free(xml);
    return major;
}

static Variable *variable(const char *name) {
    for (int i = 0; i < n_variables; i++)
        if (!strcmp(variables[i].name, name)) return &variables[i];
    die("the FMU has no variable %s", name);
    return NULL;
}

/* ------------------------------------------------------------------------- FMI calls */

/* The FMI functions the host calls, per version: X(name) for each, the name of the function and
 * of its field in Fmu (its type is name##TYPE in the standard headers). */
#define FMI2_FUNCTIONS(X)                                                                          \
    X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetupExperiment) X(fmi2EnterInitializationMode)  \
    X(fmi2ExitInitializationMode) X(fmi2Terminate) X(fmi2SetReal) X(fmi2SetInteger)               \
    X(fmi2SetBoolean) X(fmi2SetString) X(fmi2GetReal) X(fmi2GetInteger) X(fmi2GetBoolean)         \
    X(fmi2DoStep)
#define FMI3_FUNCTIONS(X)                                                                          \
    X(fmi3InstantiateCoSimulation) X(fmi3FreeInstance) X(fmi3EnterInitializationMode)             \
    X(fmi3ExitInitializationMode) X(fmi3Terminate) X(fmi3SetFloat64) X(fmi3SetInt32)              \
    X(fmi3SetBoolean) X(fmi3SetString) X(fmi3GetFloat64) X(fmi3GetInt32) X(fmi3GetBoolean)        \
    X(fmi3DoStep)

/* One FMU instance of either version: the functions of its version are loaded, and each
 * operation of the host below calls the one of that version. */
typedef struct {
    int version; /* 2 or 3 */
    const char *prefix; /* "fmi2" or "fmi3", to name a failed call */
    void *c;
#define FIELD(name) name##TYPE *name;
    FMI2_FUNCTIONS(FIELD)
    FMI3_FUNCTIONS(FIELD)
#undef FIELD
} Fmu;

static void *symbol(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) die("the FMU binary has no %s", name);
    return f;
}

/* The FMI functions of the FMU's version (object pointers to function pointers: POSIX dlsym). */
static void load(Fmu *f, void *lib) {
#define LOAD(name) *(void **)(&f->name) = symbol(lib, #name);
    if (f->version == 2) {
        FMI2_FUNCTIONS(LOAD)
    } else {
        FMI3_FUNCTIONS(LOAD)
    }
#undef LOAD
}

/* Statuses compare as integers: OK, Warning, Discard, Error, Fatal are 0..4 in both versions. */
static void check(int status, const char *prefix, const char *what) {
    if (status > fmi2Warning) die("%s%s failed (status %d)", prefix, what, status);
}

/* As check, for a call on one variable: names the call, then the variable. */
static void check_on(int status, const char *prefix, const char *call, const char *name) {
    if (status > fmi2Warning) die("%s%s %s failed (status %d)", prefix, call, name, status);
}

static int set_reals(Fmu *f, const unsigned vr[], size_t n, const double x[]) {
    return f->version == 2 ? (int)f->fmi2SetReal(f->c, vr, n, x)
                           : (int)f->fmi3SetFloat64(f->c, vr, n, x, n);
}

static void set_value(Fmu *f, const Variable *v, const char *text) {
    int status;
    const char *call;
    if (!strcmp(v->type, "Real")) {
        double x = strtod(text, NULL);
        status = set_reals(f, &v->vr, 1, &x);
        call = f->version == 2 ? "SetReal" : "SetFloat64";
    } else if (!strcmp(v->type, "Integer")) {
        call = f->version == 2 ? "SetInteger" : "SetInt32";
        int x = (int)strtol(text, NULL, 10);
        if (f->version == 2) status = f->fmi2SetInteger(f->c, &v->vr, 1, &x);
        else {
            fmi3Int32 y = x;
            status = f->fmi3SetInt32(f->c, &v->vr, 1, &y, 1);
        }
    } else if (!strcmp(v->type, "Boolean")) {
        call = "SetBoolean";
        int x = !strcmp(text, "true") || !strcmp(text, "1") || !strcmp(text, "True");
        if (f->version == 2) status = f->fmi2SetBoolean(f->c, &v->vr, 1, &x);
        else {
            fmi3Boolean y = x != 0;
            status = f->fmi3SetBoolean(f->c, &v->vr, 1, &y, 1);
        }
    } else {
        call = "SetString";
        status = f->version == 2 ? (int)f->fmi2SetString(f->c, &v->vr, 1, &text)
                                 : (int)f->fmi3SetString(f->c, &v->vr, 1, &text, 1);
    }
    check_on(status, f->prefix, call, v->name);
}

/* One row of outputs at time t: every value is got first, then the row is printed whole, so a
 * failed get leaves no partial row on stdout (the message names the call and the variable). */
static void print_row(Fmu *f, double t, Variable **out, int n_out) {
    static char line[LINE_MAX_BYTES];
    size_t used = (size_t)snprintf(line, sizeof line, "%.17g", t);
    const char *P = f->prefix;
    for (int i = 0; i < n_out && used < sizeof line; i++) {
        const Variable *v = out[i];
        char *at = line + used;
        const size_t room = sizeof line - used;
        if (!strcmp(v->type, "Real")) {
            double x;
            check_on(f->version == 2 ? (int)f->fmi2GetReal(f->c, &v->vr, 1, &x)
                                     : (int)f->fmi3GetFloat64(f->c, &v->vr, 1, &x, 1), P,
                     f->version == 2 ? "GetReal" : "GetFloat64", v->name);
            used += (size_t)snprintf(at, room, ",%.17g", x);
        } else if (!strcmp(v->type, "Integer")) {
            int x;
            if (f->version == 2) check_on(f->fmi2GetInteger(f->c, &v->vr, 1, &x), P, "GetInteger", v->name);
            else {
                fmi3Int32 y;
                check_on(f->fmi3GetInt32(f->c, &v->vr, 1, &y, 1), P, "GetInt32", v->name);
                x = y;
            }
            used += (size_t)snprintf(at, room, ",%d", x);
        } else {
            int x;
            if (f->version == 2) check_on(f->fmi2GetBoolean(f->c, &v->vr, 1, &x), P, "GetBoolean", v->name);
            else {
                fmi3Boolean y;
                check_on(f->fmi3GetBoolean(f->c, &v->vr, 1, &y, 1), P, "GetBoolean", v->name);
                x = y;
            }
            used += (size_t)snprintf(at, room, ",%d", x ? 1 : 0);
        }
    }
    if (used >= sizeof line) die("a row of outputs is longer than %d bytes", LINE_MAX_BYTES);
    printf("%s\n", line);
}

static int do_step(Fmu *f, double t, double h) {
    if (f->version == 2) return f->fmi2DoStep(f->c, t, h, fmi2True);
    fmi3Boolean event, terminate, early;
    fmi3Float64 last;
    return f->fmi3DoStep(f->c, t, h, fmi3True, &event, &terminate, &early, &last);
}

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e9 + ts.tv_nsec;
}

/* ------------------------------------------------------------------------------ main */

int main(int argc, char **argv) {
    if (argc < 3) {
        fprintf(stderr, "usage: %s FMU_DIR INPUTS.csv [--step H] [--set NAME=VALUE]... "
                        "[--outputs A,B,...] [--quiet] [--bench]\n", argv[0]);
        return 2;
    }
    const char *dir = argv[1], *csv = argv[2];
    double h = 0.0;
    int quiet = 0, bench = 0;
    const char *sets[256];
    int n_sets = 0;
    char *outputs_arg = NULL;
    for (int i = 3; i < argc; i++) {
        if (!strcmp(argv[i], "--step") && i + 1 < argc) h = strtod(argv[++i], NULL);
        else if (!strcmp(argv[i], "--set") && i + 1 < argc && n_sets < 256) sets[n_sets++] = argv[++i];
        else if (!strcmp(argv[i], "--outputs") && i + 1 < argc) outputs_arg = argv[++i];
        else if (!strcmp(argv[i], "--quiet")) quiet = 1;
        else if (!strcmp(argv[i], "--bench")) bench = 1;
        else die("unknown argument %s", argv[i]);
    }

    char guid[128], identifier[256];
    Fmu fmu = {0};
    fmu.version = read_model_description(dir, guid, identifier);
    fmu.prefix = fmu.version == 2 ? "fmi2" : "fmi3";
    char library[4096];
#if defined(__aarch64__)
    const char *fmi3_platform = "aarch64-linux";
#else
    const char *fmi3_platform = "x86_64-linux";
#endif
    snprintf(library, sizeof library, "%s/binaries/%s/%s.so", dir,
             fmu.version == 2 ? "linux64" : fmi3_platform, identifier);
    void *lib = dlopen(library, RTLD_NOW | RTLD_LOCAL);
    if (!lib) die("dlopen %s: %s", library, dlerror());
    load(&fmu, lib);
    const char *P = fmu.prefix;

    /* outputs: the named ones, else every output */
    Variable *out[MAX_VARIABLES];
    int n_out = 0;
    if (outputs_arg) {
        for (char *name = strtok(outputs_arg, ","); name; name = strtok(NULL, ","))
            out[n_out++] = variable(name);
    } else {
        for (int i = 0; i < n_variables; i++)
            if (!strcmp(variables[i].causality, "output")) out[n_out++] = &variables[i];
    }
    for (int i = 0; i < n_out; i++)
        if (!strcmp(out[i]->type, "String")) die("String output %s is not printed", out[i]->name);

    /* inputs */
    FILE *f = fopen(csv, "r");
    if (!f) die("cannot open %s", csv);
    static char line[LINE_MAX_BYTES];
    if (!fgets(line, sizeof line, f)) die("%s is empty", csv);
    line[strcspn(line, "\r\n")] = '\0';
    Variable *in[MAX_COLUMNS];
    int n_in = 0;
    char *name = strtok(line, ",");
    if (!name || strcmp(name, "time")) die("%s: the first column must be time", csv);
    while ((name = strtok(NULL, ",")) && n_in < MAX_COLUMNS) in[n_in++] = variable(name);
    size_t cap = 1024, n_rows = 0;
    double *rows = malloc(cap * (size_t)(n_in + 1) * sizeof(double));
    while (rows && fgets(line, sizeof line, f)) {
        if (line[0] == '\n' || line[0] == '\0') continue;
        if (n_rows == cap) {
            cap *= 2;
            double *bigger = realloc(rows, cap * (size_t)(n_in + 1) * sizeof(double));
            if (!bigger) die("out of memory");
            rows = bigger;
        }
        char *p = line;
        for (int j = 0; j <= n_in; j++) {
            char *end;
            rows[n_rows * (size_t)(n_in + 1) + (size_t)j] = strtod(p, &end);
            if (end == p) die("%s: row %zu, column %d is not a number", csv, n_rows + 2, j + 1);
            p = *end == ',' ? end + 1 : end;
        }
        n_rows++;
    }
    fclose(f);
    if (!rows || n_rows == 0) die("%s has no rows", csv);
    if (h <= 0.0) h = n_rows > 1 ? rows[(size_t)(n_in + 1)] - rows[0] : 1e-3;

    char absolute[4096], resources[4200];
    if (!realpath(dir, absolute)) die("cannot resolve %s", dir);
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    if (fmu.version == 2) {
        snprintf(resources, sizeof resources, "file://%s/resources", absolute);
        fmu.c = fmu.fmi2Instantiate("host", fmi2CoSimulation, guid, resources, &callbacks, fmi2False,
                                 fmi2False);
    } else {
        /* FMI 3 takes a path, not a URI; no event mode, no early return. */
        snprintf(resources, sizeof resources, "%s/resources/", absolute);
        fmu.c = fmu.fmi3InstantiateCoSimulation("host", guid, resources, fmi3False, fmi3False, fmi3False,
                                 fmi3False, NULL, 0, NULL, logger3, NULL);
    }
    if (!fmu.c) die("%s failed", fmu.version == 2 ? "fmi2Instantiate" : "fmi3InstantiateCoSimulation");
    for (int i = 0; i < n_sets; i++) {
        char buf[4096];
        snprintf(buf, sizeof buf, "%s", sets[i]);
        char *eq = strchr(buf, '=');
        if (!eq) die("--set %s: expected NAME=VALUE", sets[i]);
        *eq = '\0';
        set_value(&fmu, variable(buf), eq + 1);
    }
    if (fmu.version == 2) {
        check(fmu.fmi2SetupExperiment(fmu.c, fmi2False, 0.0, rows[0], fmi2False, 0.0), P,
              "SetupExperiment");
        check(fmu.fmi2EnterInitializationMode(fmu.c), P, "EnterInitializationMode");
        check(fmu.fmi2ExitInitializationMode(fmu.c), P, "ExitInitializationMode");
    } else {
        check(fmu.fmi3EnterInitializationMode(fmu.c, fmi3False, 0.0, rows[0], fmi3False, 0.0), P,
              "EnterInitializationMode");
        check(fmu.fmi3ExitInitializationMode(fmu.c), P, "ExitInitializationMode");
    }

    if (!quiet) {
        printf("time");
        for (int i = 0; i < n_out; i++) printf(",%s", out[i]->name);
        printf("\n");
        print_row(&fmu, rows[0], out, n_out);
    }
    /* inputs by type, in buffers made once */
    unsigned real_vr[MAX_COLUMNS];
    double real_value[MAX_COLUMNS];
    int real_col[MAX_COLUMNS], n_real = 0;
    for (int j = 0; j < n_in; j++)
        if (!strcmp(in[j]->type, "Real")) real_vr[n_real] = in[j]->vr, real_col[n_real++] = j + 1;
    double t_step = 0.0, t0 = now_ns();
    for (size_t k = 0; k < n_rows; k++) {
        const double *row = rows + k * (size_t)(n_in + 1);
        for (int r = 0; r < n_real; r++) real_value[r] = row[real_col[r]];
        if (n_real) check(set_reals(&fmu, real_vr, (size_t)n_real, real_value), P,
                          fmu.version == 2 ? "SetReal" : "SetFloat64");
        for (int j = 0; j < n_in; j++) {
            if (!strcmp(in[j]->type, "Real")) continue;
            char text[64];
            snprintf(text, sizeof text, "%d", (int)row[j + 1]);
            set_value(&fmu, in[j], text);
        }
        double s0 = bench ? now_ns() : 0.0;
        int status = do_step(&fmu, row[0], h);
        if (bench) t_step += now_ns() - s0;
        if (status > fmi2Warning) die("%sDoStep at t=%.17g failed (status %d)", P, row[0], status);
        if (!quiet) print_row(&fmu, row[0] + h, out, n_out);
    }
    double t_loop = now_ns() - t0;
    if (bench)
        fprintf(stderr, "bench: steps=%zu dostep_ns_per_step=%.1f loop_ns_per_step=%.1f\n", n_rows,
                t_step / n_rows, t_loop / n_rows);
    fflush(stdout);
    check(fmu.version == 2 ? (int)fmu.fmi2Terminate(fmu.c) : (int)fmu.fmi3Terminate(fmu.c), P,
          "Terminate");
    if (fmu.version == 2) fmu.fmi2FreeInstance(fmu.c);
    else fmu.fmi3FreeInstance(fmu.c);
    free(rows);
    dlclose(lib);
    return 0;
}
