/* fmi2_host: a minimal FMI 2.0 co-simulation host in C (POSIX: dlopen, clock_gettime).
 *
 *   fmi2_host FMU_DIR INPUTS.csv [--step H] [--set NAME=VALUE]... [--outputs A,B,...]
 *             [--quiet] [--bench]
 *
 * FMU_DIR is an unzipped FMU. The host reads its modelDescription.xml (GUID, model identifier,
 * variables), dlopens binaries/linux64/<identifier>.so, sets the parameters given with --set,
 * initialises, then for every row of INPUTS.csv (header: time and input names; values may be
 * nan or inf) sets the inputs and calls fmi2DoStep(time, H). H is --step, else the difference of
 * the first two times, else 1e-3 s. It prints CSV to stdout: a header "time,<outputs>", the
 * outputs after initialisation at the first time, then after each step at time + H (Booleans
 * as 0/1, Reals with 17 significant digits). FMU messages go to stderr. --bench prints the
 * time spent in fmi2DoStep and in the whole loop per step to stderr. Exit status: 0, or 1 with
 * a message on the first failed call.
 *
 * Build: cc -std=c99 -O2 -I fmu_src/include -o fmi2_host tools/fmi2_host.c -ldl
 */
#define _XOPEN_SOURCE 700 /* realpath */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

#define MAX_VARIABLES 4096
#define MAX_COLUMNS 64
#define LINE_MAX_BYTES 65536

typedef struct {
    char name[128];
    unsigned vr;
    char type[16];      /* Real, Integer, Boolean, String */
    char causality[16]; /* parameter, input, output, local, ... */
} Variable;

static Variable variables[MAX_VARIABLES];
static int n_variables;

static void die(const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    fprintf(stderr, "fmi2_host: ");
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

static void read_model_description(const char *dir, char *guid, char *identifier) {
    char path[4096];
    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    char *xml = read_text(path);
    const char *root = strstr(xml, "<fmiModelDescription");
    const char *cs = strstr(xml, "<CoSimulation");
    if (!root || !cs || !attribute(root, "guid", guid, 128) ||
        !attribute(cs, "modelIdentifier", identifier, 256))
        die("%s: no fmiModelDescription guid or CoSimulation modelIdentifier", path);
    for (const char *p = strstr(xml, "<ScalarVariable"); p; p = strstr(p + 1, "<ScalarVariable")) {
        if (n_variables == MAX_VARIABLES) die("more than %d variables", MAX_VARIABLES);
        Variable *v = &variables[n_variables];
        char vr[32];
        if (!attribute(p, "name", v->name, sizeof v->name) ||
            !attribute(p, "valueReference", vr, sizeof vr))
            die("%s: ScalarVariable without name or valueReference", path);
        v->vr = (unsigned)strtoul(vr, NULL, 10);
        if (!attribute(p, "causality", v->causality, sizeof v->causality))
            strcpy(v->causality, "local");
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
        n_variables++;
    }
    free(xml);
}

static Variable *variable(const char *name) {
    for (int i = 0; i < n_variables; i++)
        if (!strcmp(variables[i].name, name)) return &variables[i];
    die("the FMU has no variable %s", name);
    return NULL;
}

/* ------------------------------------------------------------------------- FMI calls */

typedef struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *freeInstance;
    fmi2SetupExperimentTYPE *setupExperiment;
    fmi2EnterInitializationModeTYPE *enterInitializationMode;
    fmi2ExitInitializationModeTYPE *exitInitializationMode;
    fmi2TerminateTYPE *terminate;
    fmi2SetRealTYPE *setReal;
    fmi2SetIntegerTYPE *setInteger;
    fmi2SetBooleanTYPE *setBoolean;
    fmi2SetStringTYPE *setString;
    fmi2GetRealTYPE *getReal;
    fmi2GetIntegerTYPE *getInteger;
    fmi2GetBooleanTYPE *getBoolean;
    fmi2DoStepTYPE *doStep;
} Api;

static void *symbol(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) die("the FMU binary has no %s", name);
    return f;
}

#define CHECK(call, what)                                      \
    do {                                                       \
        fmi2Status status_ = (call);                           \
        if (status_ > fmi2Warning) die("%s failed (status %d)", what, (int)status_); \
    } while (0)

static void set_value(const Api *api, fmi2Component c, const Variable *v, const char *text) {
    if (!strcmp(v->type, "Real")) {
        fmi2Real x = strtod(text, NULL);
        CHECK(api->setReal(c, &v->vr, 1, &x), v->name);
    } else if (!strcmp(v->type, "Integer")) {
        fmi2Integer x = (fmi2Integer)strtol(text, NULL, 10);
        CHECK(api->setInteger(c, &v->vr, 1, &x), v->name);
    } else if (!strcmp(v->type, "Boolean")) {
        fmi2Boolean x = !strcmp(text, "true") || !strcmp(text, "1") || !strcmp(text, "True");
        CHECK(api->setBoolean(c, &v->vr, 1, &x), v->name);
    } else {
        CHECK(api->setString(c, &v->vr, 1, &text), v->name);
    }
}

static void print_row(const Api *api, fmi2Component c, double t, Variable **out, int n_out) {
    printf("%.17g", t);
    for (int i = 0; i < n_out; i++) {
        const Variable *v = out[i];
        if (!strcmp(v->type, "Real")) {
            fmi2Real x;
            CHECK(api->getReal(c, &v->vr, 1, &x), v->name);
            printf(",%.17g", x);
        } else if (!strcmp(v->type, "Integer")) {
            fmi2Integer x;
            CHECK(api->getInteger(c, &v->vr, 1, &x), v->name);
            printf(",%d", x);
        } else {
            fmi2Boolean x;
            CHECK(api->getBoolean(c, &v->vr, 1, &x), v->name);
            printf(",%d", x ? 1 : 0);
        }
    }
    printf("\n");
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
    read_model_description(dir, guid, identifier);
    char library[4096];
    snprintf(library, sizeof library, "%s/binaries/linux64/%s.so", dir, identifier);
    void *lib = dlopen(library, RTLD_NOW | RTLD_LOCAL);
    if (!lib) die("dlopen %s: %s", library, dlerror());
    Api api = {
        symbol(lib, "fmi2Instantiate"), symbol(lib, "fmi2FreeInstance"),
        symbol(lib, "fmi2SetupExperiment"), symbol(lib, "fmi2EnterInitializationMode"),
        symbol(lib, "fmi2ExitInitializationMode"), symbol(lib, "fmi2Terminate"),
        symbol(lib, "fmi2SetReal"), symbol(lib, "fmi2SetInteger"), symbol(lib, "fmi2SetBoolean"),
        symbol(lib, "fmi2SetString"), symbol(lib, "fmi2GetReal"), symbol(lib, "fmi2GetInteger"),
        symbol(lib, "fmi2GetBoolean"), symbol(lib, "fmi2DoStep")};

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
    snprintf(resources, sizeof resources, "file://%s/resources", absolute);
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = api.instantiate("host", fmi2CoSimulation, guid, resources, &callbacks,
                                      fmi2False, fmi2False);
    if (!c) die("fmi2Instantiate failed");
    for (int i = 0; i < n_sets; i++) {
        char buf[4096];
        snprintf(buf, sizeof buf, "%s", sets[i]);
        char *eq = strchr(buf, '=');
        if (!eq) die("--set %s: expected NAME=VALUE", sets[i]);
        *eq = '\0';
        set_value(&api, c, variable(buf), eq + 1);
    }
    CHECK(api.setupExperiment(c, fmi2False, 0.0, rows[0], fmi2False, 0.0), "fmi2SetupExperiment");
    CHECK(api.enterInitializationMode(c), "fmi2EnterInitializationMode");
    CHECK(api.exitInitializationMode(c), "fmi2ExitInitializationMode");

    if (!quiet) {
        printf("time");
        for (int i = 0; i < n_out; i++) printf(",%s", out[i]->name);
        printf("\n");
        print_row(&api, c, rows[0], out, n_out);
    }
    /* inputs by type, in buffers made once */
    fmi2ValueReference real_vr[MAX_COLUMNS];
    fmi2Real real_value[MAX_COLUMNS];
    int real_col[MAX_COLUMNS], n_real = 0;
    for (int j = 0; j < n_in; j++)
        if (!strcmp(in[j]->type, "Real")) real_vr[n_real] = in[j]->vr, real_col[n_real++] = j + 1;
    double t_step = 0.0, t0 = now_ns();
    for (size_t k = 0; k < n_rows; k++) {
        const double *row = rows + k * (size_t)(n_in + 1);
        for (int r = 0; r < n_real; r++) real_value[r] = row[real_col[r]];
        if (n_real) CHECK(api.setReal(c, real_vr, (size_t)n_real, real_value), "fmi2SetReal");
        for (int j = 0; j < n_in; j++) {
            if (!strcmp(in[j]->type, "Real")) continue;
            char text[64];
            snprintf(text, sizeof text, "%d", (int)row[j + 1]);
            set_value(&api, c, in[j], text);
        }
        double s0 = bench ? now_ns() : 0.0;
        fmi2Status status = api.doStep(c, row[0], h, fmi2True);
        if (bench) t_step += now_ns() - s0;
        if (status > fmi2Warning) die("fmi2DoStep at t=%.17g failed (status %d)", row[0], (int)status);
        if (!quiet) print_row(&api, c, row[0] + h, out, n_out);
    }
    double t_loop = now_ns() - t0;
    if (bench)
        fprintf(stderr, "bench: steps=%zu dostep_ns_per_step=%.1f loop_ns_per_step=%.1f\n", n_rows,
                t_step / n_rows, t_loop / n_rows);
    fflush(stdout);
    CHECK(api.terminate(c), "fmi2Terminate");
    api.freeInstance(c);
    free(rows);
    dlclose(lib);
    return 0;
}
