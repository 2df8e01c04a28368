/* pyshim: the binary of a pythonfmu-built FMU, so that it loads in any FMI 2.0 host (POSIX).
 *
 * pythonfmu's own binary leaves the Python C API symbols (_Py_NoneStruct, ...) to the process
 * that loads it, so a plain C host cannot even dlopen it, and it turns every Python exception
 * into fmi2Fatal and has no state machine. This shim is binaries/<platform>/<id>.so instead:
 *
 * 1. Python. At the first fmi2Instantiate it reads resources/pyshim.txt (written by
 *    system/build/shim.py at build time) and makes the Python C API available, in this order:
 *      a. the process already has it (a Python host such as fmpy): used as is;
 *      b. $FEEKF_LIBPYTHON, a path to libpythonX.Y.so (an override for a target machine:
 *         when set, the only candidate);
 *      c. the libpython recorded in resources/pyshim.txt (found at build time by sysconfig;
 *         the line can be edited for another machine);
 *      d. the loader's default search for libpythonX.Y.so.1.0, then libpythonX.Y.so.
 *    The library is loaded RTLD_GLOBAL (the slave library needs its symbols) and must be of the
 *    minor version recorded at build time. Unless PYTHONHOME is set, the home is the folder
 *    above the library that holds lib/pythonX.Y/os.py, checked before initialising: CPython
 *    aborts the process when it cannot find its standard library. The shim initialises the
 *    interpreter without signal handlers and never finalises it (pythonfmu then neither; its
 *    finalisation at exit is where the reported crashes were).
 *    If no usable libpython is found, fmi2Instantiate logs what was searched and returns NULL.
 * 2. pythonfmu's slave library, moved to resources/ at build time, is loaded and every fmi2
 *    call is forwarded to it, behind:
 *      - the FMI 2.0 co-simulation state machine, value-reference, type, causality and NULL
 *        argument checks, from the variable table in pyshim.txt (as fmu_src/common): an illegal
 *        call logs a message and returns fmi2Error without reaching Python;
 *      - a relay of the slave's log messages: a call during which the slave logged an Error
 *        returns fmi2Error (pythonfmu has no other way to return it; the slave logs and returns
 *        instead of raising, feekf_fmu/slave.py); Errors are always passed to the host, other
 *        messages with debug logging on;
 *      - FMU states wrapped with the shim's state (and serialised with a checked header), so a
 *        bogus or foreign state is refused before pickle sees it;
 *      - pythonfmu's interpreter guard emptied after each of its fmi2Instantiate
 *        (slave_instantiate): its two destructors at exit otherwise wrote into freed memory;
 *      - a pool of freed instances: fmi2FreeInstance resets the slave's instance (a new Python
 *        object, the old one released) and keeps it; fmi2Instantiate with the same resources and
 *        GUID reuses it. Each new pythonfmu instance keeps about 1.4 kB that nothing releases
 *        (its class lookup; docs/reliability.md), a reset about 0.3 kB.
 */
#define _GNU_SOURCE /* dladdr */
#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <wchar.h>

#include "fmi2Functions.h"

#define CONFIG_NAME "pyshim.txt"
#define OVERRIDE_ENV "FEEKF_LIBPYTHON"
#define PATH_BYTES 4096
#define MESSAGE_BYTES 8192
#define NAME_BYTES 128 /* a variable's name, with its terminating NUL */
#define INSTANCE_MAGIC 0x50595348u /* "PYSH" */
#define POOLED_MAGIC 0x50595350u   /* "PYSP": freed by the host, kept for reuse */
#define POOL_MAX 16                /* freed instances kept at most */
#define STATE_MAGIC 0x50595354u    /* "PYST" */
#define BLOB_MAGIC "PYSHIMv1"

/* ------------------------------------------------------------------ process-wide state */

typedef struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *freeInstance;
    fmi2SetupExperimentTYPE *setupExperiment;
    fmi2EnterInitializationModeTYPE *enterInitializationMode;
    fmi2ExitInitializationModeTYPE *exitInitializationMode;
    fmi2TerminateTYPE *terminate;
    fmi2ResetTYPE *reset;
    fmi2GetRealTYPE *getReal;
    fmi2GetIntegerTYPE *getInteger;
    fmi2GetBooleanTYPE *getBoolean;
    fmi2GetStringTYPE *getString;
    fmi2SetRealTYPE *setReal;
    fmi2SetIntegerTYPE *setInteger;
    fmi2SetBooleanTYPE *setBoolean;
    fmi2SetStringTYPE *setString;
    fmi2GetFMUstateTYPE *getFMUstate;
    fmi2SetFMUstateTYPE *setFMUstate;
    fmi2FreeFMUstateTYPE *freeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *serializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *serializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *deSerializeFMUstate;
    fmi2DoStepTYPE *doStep;
    void (*releasePyState)(void); /* pythonfmu's finalizePythonInterpreter; NULL if absent */
} SlaveApi;

typedef struct {
    unsigned vr;
    char type;      /* R, I, B, S */
    char causality; /* p parameter, i input, o output, l local/other */
    char tunable;   /* 1: a parameter that may be set after initialisation */
    char name[NAME_BYTES]; /* the model description's; "value reference <vr>" if not given */
} Var;

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static pthread_mutex_t instantiate_lock = PTHREAD_MUTEX_INITIALIZER; /* slave_instantiate() */
static int loaded;         /* Python and the slave library are ready */
static struct Shim *pool;  /* freed instances for reuse (load_lock) */
static int pooled;
static SlaveApi slave;
static Var *table;
static size_t n_table;
static char model_guid[256]; /* the modelDescription's, from pyshim.txt; pythonfmu checks none */

/* ------------------------------------------------------------------------ instances */

enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INITIALIZATION = 1 << 1,
    ST_STEP_COMPLETE = 1 << 2,
    ST_TERMINATED = 1 << 3,
    ST_ERROR = 1 << 4,
    ST_FATAL = 1 << 5,
};
#define ANY_STATE (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP_COMPLETE | ST_TERMINATED | ST_ERROR)
#define CAN_GET (ST_INITIALIZATION | ST_STEP_COMPLETE | ST_TERMINATED | ST_ERROR)
#define BEFORE_INIT_DONE (ST_INSTANTIATED | ST_INITIALIZATION)

typedef struct Shim {
    unsigned magic;
    struct Shim *next; /* in the pool */
    fmi2Component inner;
    fmi2Type type;
    char guid[256];
    char resources[PATH_BYTES]; /* the fmuResourceLocation it was made with */
    fmi2CallbackFunctions host; /* the host's callbacks */
    fmi2CallbackFunctions mine; /* given to the slave: its messages come through relay() */
    char name[256];
    int state;
    int logging_on;
    fmi2Status worst; /* worst status the slave logged during the current call */
} Shim;

typedef struct {
    unsigned magic;
    int state;
    fmi2FMUstate inner;
} ShimState;

/* A message to the host: formatted here, '%' doubled because hosts treat it as a format. */
static void deliver(const fmi2CallbackFunctions *host, const char *name, fmi2Status status,
                    const char *category, const char *text) {
    if (!host || !host->logger) return;
    char escaped[2 * MESSAGE_BYTES];
    size_t j = 0;
    for (const char *p = text; *p && j + 2 < sizeof escaped; p++) {
        if (*p == '%') escaped[j++] = '%';
        escaped[j++] = *p;
    }
    escaped[j] = '\0';
    host->logger(host->componentEnvironment, name, status, category, escaped);
}

static const char *category_of(fmi2Status status) {
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

static void shim_log(Shim *s, fmi2Status status, const char *fmt, ...) {
    char text[MESSAGE_BYTES];
    va_list args;
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    if (status >= fmi2Error || s->logging_on)
        deliver(&s->host, s->name, status, category_of(status), text);
}

/* The slave's logger: record the worst status, pass the message on. */
static void relay(fmi2ComponentEnvironment env, fmi2String instance_name, fmi2Status status,
                  fmi2String category, fmi2String message, ...) {
    Shim *s = env;
    (void)instance_name; /* the slave's copy: stale for a pooled instance */
    char text[MESSAGE_BYTES];
    va_list args;
    va_start(args, message);
    vsnprintf(text, sizeof text, message ? message : "", args);
    va_end(args);
    if (!s || s->magic != INSTANCE_MAGIC) return;
    if (status > s->worst && status <= fmi2Fatal) s->worst = status;
    if (status >= fmi2Error || s->logging_on)
        deliver(&s->host, s->name, status, category ? category : "", text); /* the name of now */
}

/* ------------------------------------------------------------------------- loading */

typedef struct {
    char version[16];       /* X.Y */
    char libpython[PATH_BYTES];
    char slave[PATH_BYTES]; /* relative to resources/ */
} Config;

static int file_exists(const char *path) {
    struct stat st;
    return stat(path, &st) == 0;
}

/* resources URI (file:///a%20b/resources or file:/...) -> path */
static int uri_to_path(const char *uri, char *out, size_t size) {
    if (!uri) return 0;
    const char *p = uri;
    if (!strncmp(p, "file://localhost/", 17)) p += 16;
    else if (!strncmp(p, "file:///", 8)) p += 7;
    else if (!strncmp(p, "file:/", 6)) p += 5;
    size_t j = 0;
    for (; *p && j + 1 < size; p++) {
        if (*p == '%' && p[1] && p[2]) {
            char hex[3] = {p[1], p[2], 0};
            out[j++] = (char)strtol(hex, NULL, 16);
            p += 2;
        } else {
            out[j++] = *p;
        }
    }
    out[j] = '\0';
    while (j > 1 && out[j - 1] == '/') out[--j] = '\0';
    return j > 0;
}

static int read_config(const char *resources, Config *cfg, char *why, size_t why_size) {
    char path[PATH_BYTES + 32];
    snprintf(path, sizeof path, "%s/%s", resources, CONFIG_NAME);
    FILE *f = fopen(path, "r");
    if (!f) {
        snprintf(why, why_size, "cannot open %s", path);
        return 0;
    }
    memset(cfg, 0, sizeof *cfg);
    size_t cap = 64;
    Var *vars = malloc(cap * sizeof *vars);
    size_t n = 0;
    char line[PATH_BYTES + 64];
    while (vars && fgets(line, sizeof line, f)) {
        line[strcspn(line, "\r\n")] = '\0';
        char *eq = strchr(line, '=');
        if (line[0] == '#' || !eq) continue;
        *eq = '\0';
        const char *key = line, *value = eq + 1;
        if (!strcmp(key, "python_version")) snprintf(cfg->version, sizeof cfg->version, "%s", value);
        else if (!strcmp(key, "libpython")) snprintf(cfg->libpython, sizeof cfg->libpython, "%s", value);
        else if (!strcmp(key, "slave_library")) snprintf(cfg->slave, sizeof cfg->slave, "%s", value);
        else if (!strcmp(key, "guid")) snprintf(model_guid, sizeof model_guid, "%s", value);
        else if (!strcmp(key, "variable")) {
            /* variable=<vr> <Real|Integer|Boolean|String> <causality> <variability> <name> */
            char type[16], causality[32], variability[32], name[NAME_BYTES];
            unsigned vr;
            int fields = sscanf(value, "%u %15s %31s %31s %127s", &vr, type, causality, variability,
                                name);
            if (fields < 4) continue;
            if (fields < 5) snprintf(name, sizeof name, "value reference %u", vr); /* older file */
            if (n == cap) {
                Var *bigger = realloc(vars, 2 * cap * sizeof *vars);
                if (!bigger) break;
                vars = bigger, cap *= 2;
            }
            vars[n].vr = vr;
            vars[n].type = type[0];
            vars[n].causality = !strcmp(causality, "parameter") ? 'p'
                                : !strcmp(causality, "input")   ? 'i'
                                : !strcmp(causality, "output")  ? 'o' : 'l';
            vars[n].tunable = !strcmp(variability, "tunable");
            snprintf(vars[n].name, sizeof vars[n].name, "%s", name);
            n++;
        }
    }
    fclose(f);
    if (!vars || !cfg->version[0] || !cfg->slave[0]) {
        free(vars);
        snprintf(why, why_size, "%s lacks python_version or slave_library", path);
        return 0;
    }
    free(table);
    table = vars, n_table = n;
    return 1;
}

typedef const char *GetVersionFn(void);
typedef int IsInitializedFn(void);
typedef void InitializeExFn(int);
typedef void *SaveThreadFn(void);
typedef wchar_t *DecodeLocaleFn(const char *, size_t *);
typedef void SetPythonHomeFn(const wchar_t *);

static int right_version(GetVersionFn *get_version, const char *want) {
    const char *v = get_version ? get_version() : "";
    size_t n = strlen(want);
    return !strncmp(v, want, n) && v[n] == '.';
}

/* The Python home for the library at `lib`: the nearest folder above it holding
 * lib/pythonX.Y/os.py (pyenv and installers: <prefix>/lib/libpython; Debian:
 * /usr/lib/<triplet>/libpython). */
static int find_home(const char *lib, const char *version, char *home, size_t size) {
    char dir[PATH_BYTES];
    snprintf(dir, sizeof dir, "%s", lib);
    for (int up = 0; up < 4; up++) {
        char *slash = strrchr(dir, '/');
        if (!slash || slash == dir) return 0;
        *slash = '\0';
        char landmark[PATH_BYTES + 64];
        snprintf(landmark, sizeof landmark, "%s/lib/python%s/os.py", dir, version);
        if (file_exists(landmark)) {
            snprintf(home, size, "%s", dir);
            return 1;
        }
    }
    return 0;
}

/* Makes the Python C API of cfg->version available and initialised; 0 with `why` if not. */
static int load_python(const Config *cfg, char *why, size_t why_size) {
    IsInitializedFn *in_process = (IsInitializedFn *)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    void *lib = NULL;
    char searched[3 * PATH_BYTES] = "", used[PATH_BYTES] = "";
    if (in_process) {
        GetVersionFn *v = (GetVersionFn *)dlsym(RTLD_DEFAULT, "Py_GetVersion");
        if (!right_version(v, cfg->version)) {
            snprintf(why, why_size, "this process already runs Python %.20s, but the FMU was "
                     "built for Python %s", v ? v() : "?", cfg->version);
            return 0;
        }
        if (in_process()) return 1; /* a Python host: nothing to do */
    } else {
        char soname[64], devname[64];
        snprintf(soname, sizeof soname, "libpython%s.so.1.0", cfg->version);
        snprintf(devname, sizeof devname, "libpython%s.so", cfg->version);
        /* An override is the only candidate: a user who names a library means that one. */
        const char *override = getenv(OVERRIDE_ENV);
        int given = override && *override;
        const char *candidates[4] = {given ? override : NULL,
                                     !given && cfg->libpython[0] ? cfg->libpython : NULL,
                                     given ? NULL : soname, given ? NULL : devname};
        const char *labels[4] = {"$" OVERRIDE_ENV, "resources/" CONFIG_NAME, "loader default",
                                 "loader default"};
        for (int i = 0; i < 4 && !lib; i++) {
            if (!candidates[i]) continue;
            void *h = dlopen(candidates[i], RTLD_NOW | RTLD_GLOBAL);
            size_t len = strlen(searched);
            if (!h) {
                snprintf(searched + len, sizeof searched - len, "%s%s (%s): %s", len ? "; " : "",
                         candidates[i], labels[i], dlerror());
                continue;
            }
            GetVersionFn *v = (GetVersionFn *)dlsym(h, "Py_GetVersion");
            if (!right_version(v, cfg->version)) {
                snprintf(searched + len, sizeof searched - len, "%s%s (%s): Python %.20s, not %s",
                         len ? "; " : "", candidates[i], labels[i], v ? v() : "?", cfg->version);
                continue; /* left loaded: unloading a libpython is not safe */
            }
            lib = h;
            snprintf(used, sizeof used, "%s", candidates[i]);
        }
        if (!lib) {
            snprintf(why, why_size, "no libpython%s found; searched: %s", cfg->version, searched);
            return 0;
        }
        in_process = (IsInitializedFn *)dlsym(lib, "Py_IsInitialized");
    }
    if (!lib) lib = RTLD_DEFAULT;
    InitializeExFn *initialize = (InitializeExFn *)dlsym(lib, "Py_InitializeEx");
    SaveThreadFn *save_thread = (SaveThreadFn *)dlsym(lib, "PyEval_SaveThread");
    if (!in_process || !initialize || !save_thread) {
        snprintf(why, why_size, "libpython lacks Py_InitializeEx or PyEval_SaveThread");
        return 0;
    }
    if (in_process()) return 1;
    const char *env_home = getenv("PYTHONHOME");
    if (!env_home || !*env_home) {
        /* The library's real path: a loader-default hit has no path of ours. */
        Dl_info info;
        char real[PATH_BYTES] = "";
        if (dladdr((void *)initialize, &info) && info.dli_fname) {
            if (!realpath(info.dli_fname, real)) snprintf(real, sizeof real, "%s", info.dli_fname);
        } else {
            snprintf(real, sizeof real, "%s", used);
        }
        static char home[PATH_BYTES];
        static wchar_t *whome; /* Py_SetPythonHome keeps the pointer: static storage */
        if (!find_home(real, cfg->version, home, sizeof home)) {
            snprintf(why, why_size, "%s: no lib/python%s/os.py in the folders above it (the "
                     "standard library); set PYTHONHOME", real, cfg->version);
            return 0;
        }
        DecodeLocaleFn *decode = (DecodeLocaleFn *)dlsym(lib, "Py_DecodeLocale");
        SetPythonHomeFn *set_home = (SetPythonHomeFn *)dlsym(lib, "Py_SetPythonHome");
        if (decode && set_home && (whome = decode(home, NULL))) set_home(whome);
    } else {
        char landmark[PATH_BYTES + 64];
        snprintf(landmark, sizeof landmark, "%s/lib/python%s/os.py", env_home, cfg->version);
        if (!file_exists(landmark)) {
            snprintf(why, why_size, "PYTHONHOME=%s has no lib/python%s/os.py", env_home,
                     cfg->version);
            return 0;
        }
    }
    /* No signal handlers: the host owns SIGINT. The GIL is released at once so that the
     * slave's PyGILState_Ensure works from whichever thread the host calls from. */
    initialize(0);
    if (!in_process()) {
        snprintf(why, why_size, "Py_InitializeEx failed");
        return 0;
    }
    save_thread();
    return 1;
}

static int load_slave(const char *resources, const Config *cfg, char *why, size_t why_size) {
    char path[2 * PATH_BYTES + 2];
    snprintf(path, sizeof path, "%s/%s", resources, cfg->slave);
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        snprintf(why, why_size, "cannot load the slave library %s: %s", path, dlerror());
        return 0;
    }
#define SYM(field, name)                                                                   \
    if (!(*(void **)&slave.field = dlsym(h, name))) {                                      \
        snprintf(why, why_size, "the slave library %s has no %s", path, name);             \
        return 0;                                                                          \
    }
    SYM(instantiate, "fmi2Instantiate") SYM(freeInstance, "fmi2FreeInstance")
    SYM(setupExperiment, "fmi2SetupExperiment")
    SYM(enterInitializationMode, "fmi2EnterInitializationMode")
    SYM(exitInitializationMode, "fmi2ExitInitializationMode") SYM(terminate, "fmi2Terminate")
    SYM(reset, "fmi2Reset") SYM(getReal, "fmi2GetReal") SYM(getInteger, "fmi2GetInteger")
    SYM(getBoolean, "fmi2GetBoolean") SYM(getString, "fmi2GetString")
    SYM(setReal, "fmi2SetReal") SYM(setInteger, "fmi2SetInteger")
    SYM(setBoolean, "fmi2SetBoolean") SYM(setString, "fmi2SetString")
    SYM(getFMUstate, "fmi2GetFMUstate") SYM(setFMUstate, "fmi2SetFMUstate")
    SYM(freeFMUstate, "fmi2FreeFMUstate")
    SYM(serializedFMUstateSize, "fmi2SerializedFMUstateSize")
    SYM(serializeFMUstate, "fmi2SerializeFMUstate")
    SYM(deSerializeFMUstate, "fmi2DeSerializeFMUstate") SYM(doStep, "fmi2DoStep")
#undef SYM
    *(void **)&slave.releasePyState = dlsym(h, "finalizePythonInterpreter");
    /* never dlclosed: its threads and Python objects outlive any one instance */
    return 1;
}

/* ------------------------------------------------------------------------- checks */

static Shim *shim_of(fmi2Component c) {
    Shim *s = c;
    return s && s->magic == INSTANCE_MAGIC ? s : NULL;
}

static int allowed(Shim *s, const char *function, int states) {
    if (s->state & states) return 1;
    static const char *names[] = {"instantiated", "initialization mode", "step complete",
                                  "terminated", "error", "fatal"};
    const char *name = "?";
    for (int i = 0; i < 6; i++)
        if (s->state == 1 << i) name = names[i];
    shim_log(s, fmi2Error, "%s must not be called in state %s", function, name);
    return 0;
}

/* The variable of reference `vr` and type `type`; none: logged, naming the variable of that
 * reference if it has another type (the messages name variables as fmu_src/common's do). */
static const Var *lookup(Shim *s, const char *function, fmi2ValueReference vr, char type) {
    const Var *other = NULL;
    for (size_t i = 0; i < n_table; i++) {
        if (table[i].vr != vr) continue;
        if (table[i].type == type) return &table[i];
        other = &table[i];
    }
    if (other)
        shim_log(s, fmi2Error, "%s: unknown value reference %u for this type (%s has another "
                 "type)", function, vr, other->name);
    else
        shim_log(s, fmi2Error, "%s: unknown value reference %u for this type", function, vr);
    return NULL;
}

static int arrays_given(Shim *s, const char *function, size_t nvr, const void *vr,
                        const void *value) {
    if (nvr == 0 || (vr && value)) return 1;
    shim_log(s, fmi2Error, "%s: NULL value-reference or value array for %zu variables",
             function, nvr);
    return 0;
}

static int check_get(Shim *s, const char *function, const fmi2ValueReference vr[], size_t nvr,
                     const void *value, char type) {
    if (!allowed(s, function, CAN_GET) || !arrays_given(s, function, nvr, vr, value)) return 0;
    for (size_t i = 0; i < nvr; i++)
        if (!lookup(s, function, vr[i], type)) return 0;
    return 1;
}

/* All entries are checked before any is passed on: a refused call changes nothing. */
static int check_set(Shim *s, const char *function, const fmi2ValueReference vr[], size_t nvr,
                     const void *value, char type) {
    if (!allowed(s, function, BEFORE_INIT_DONE | ST_STEP_COMPLETE) ||
        !arrays_given(s, function, nvr, vr, value))
        return 0;
    for (size_t i = 0; i < nvr; i++) {
        const Var *v = lookup(s, function, vr[i], type);
        if (!v) return 0;
        if (v->causality != 'p' && v->causality != 'i') {
            shim_log(s, fmi2Error, "%s: %s is %s and cannot be set", function, v->name,
                     v->causality == 'o' ? "an output" : "not an input or a parameter");
            return 0;
        }
        if (v->causality == 'p' && !v->tunable && !(s->state & BEFORE_INIT_DONE)) {
            shim_log(s, fmi2Error, "%s: parameter %s is fixed after initialization", function,
                     v->name);
            return 0;
        }
    }
    if (type == 'S')
        for (size_t i = 0; i < nvr; i++)
            if (!((const fmi2String *)value)[i]) {
                shim_log(s, fmi2Error, "%s: NULL string for %s", function,
                         lookup(s, function, vr[i], type)->name);
                return 0;
            }
    return 1;
}

/* The status of a forwarded call: fmi2Error if the slave logged an Error (its only way to
 * report one), fmi2Fatal if an exception escaped the slave (the instance is then unusable). */
static fmi2Status finish(Shim *s, fmi2Status status) {
    if (status == fmi2Fatal) {
        s->state = ST_FATAL;
        return fmi2Fatal;
    }
    if (s->worst >= fmi2Error && status < fmi2Error) status = fmi2Error;
    if (status == fmi2Discard) status = fmi2Error; /* pythonfmu: do_step returned False */
    return status;
}

#define BEGIN(function, states)                           \
    Shim *s = shim_of(c);                                 \
    if (!s) return fmi2Error;                             \
    if (!allowed(s, function, states)) return fmi2Error;  \
    s->worst = fmi2OK

/* pythonfmu's fmi2Instantiate, then its interpreter guard released at once.
 *
 * pythonfmu 0.7 keeps a global std::shared_ptr<PyState> (a thread that would initialise and
 * finalise Python; the shim has always initialised Python before, so the thread ends at once and
 * the object does nothing). At process exit that shared_ptr is destroyed twice: first by its C++
 * static destructor (exit handlers), which deletes the 128-byte control block, then by the
 * library's __attribute__((destructor)) (_dl_fini, later), which assigns nullptr to it and so
 * decrements the use count inside the freed block. That write lands on glibc's free-list link of
 * the chunk: an abort at exit ("corrupted double-linked list") whenever glibc later unlinks it.
 * Emptied here, the pointer is null when both destructors run, and they do nothing. The next
 * pythonfmu instance makes a new one (a thread that ends at once). Serialised: pythonfmu's
 * release does not take the lock its creation does. */
static fmi2Component slave_instantiate(fmi2String instanceName, fmi2Type fmuType,
                                       fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                       const fmi2CallbackFunctions *functions,
                                       fmi2Boolean visible) {
    pthread_mutex_lock(&instantiate_lock);
    fmi2Component inner = slave.instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation,
                                            functions, visible, fmi2True);
    if (slave.releasePyState) slave.releasePyState();
    pthread_mutex_unlock(&instantiate_lock);
    return inner;
}

/* ------------------------------------------------------------------ the FMI functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    if (!functions || !functions->logger) return NULL;
    const char *name = instanceName ? instanceName : "";
    char why[3 * PATH_BYTES + 512] = "", resources[PATH_BYTES];
    if (!uri_to_path(fmuResourceLocation, resources, sizeof resources)) {
        deliver(functions, name, fmi2Error, "logStatusError",
                "fmi2Instantiate: no fmuResourceLocation: the FMU needs its resources folder");
        return NULL;
    }
    pthread_mutex_lock(&load_lock);
    Config cfg;
    int ok = loaded || (read_config(resources, &cfg, why, sizeof why) &&
                        load_python(&cfg, why, sizeof why) &&
                        load_slave(resources, &cfg, why, sizeof why));
    loaded = ok;
    if (ok && model_guid[0] && (!fmuGUID || strcmp(fmuGUID, model_guid))) {
        snprintf(why, sizeof why, "GUID %s does not match this FMU's %s",
                 fmuGUID ? fmuGUID : "(NULL)", model_guid);
        pthread_mutex_unlock(&load_lock);
        char text[sizeof why + 64];
        snprintf(text, sizeof text, "fmi2Instantiate: %s", why);
        deliver(functions, name, fmi2Error, "logStatusError", text);
        return NULL;
    }
    Shim *reused = NULL;
    for (Shim **p = &pool; ok && *p; p = &(*p)->next) {
        if ((*p)->type == fmuType && !strcmp((*p)->resources, fmuResourceLocation) &&
            !strcmp((*p)->guid, fmuGUID ? fmuGUID : "")) {
            reused = *p;
            *p = reused->next;
            pooled--;
            break;
        }
    }
    pthread_mutex_unlock(&load_lock);
    if (reused) {
        reused->magic = INSTANCE_MAGIC;
        reused->next = NULL;
        snprintf(reused->name, sizeof reused->name, "%s", name);
        reused->host = *functions;
        reused->logging_on = loggingOn != fmi2False;
        reused->state = ST_INSTANTIATED;
        return reused;
    }
    if (!ok) {
        char text[sizeof why + 64];
        snprintf(text, sizeof text, "fmi2Instantiate: %s", why);
        deliver(functions, name, fmi2Error, "logStatusError", text);
        return NULL;
    }
    Shim *s = calloc(1, sizeof *s);
    if (!s) {
        deliver(functions, name, fmi2Error, "logStatusError", "fmi2Instantiate: out of memory");
        return NULL;
    }
    s->magic = INSTANCE_MAGIC;
    snprintf(s->name, sizeof s->name, "%s", name);
    snprintf(s->guid, sizeof s->guid, "%s", fmuGUID ? fmuGUID : "");
    snprintf(s->resources, sizeof s->resources, "%s", fmuResourceLocation);
    s->type = fmuType;
    s->host = *functions;
    s->mine = *functions;
    s->mine.logger = relay;
    s->mine.componentEnvironment = s;
    /* The slave keeps these for its whole life, which a pooled instance spends beyond the
     * host instance that made it: the C library's, not a host's that may be gone by then. */
    s->mine.allocateMemory = calloc;
    s->mine.freeMemory = free;
    s->logging_on = loggingOn != fmi2False;
    /* the slave always logs: the shim filters, so that Errors reach the host in any case */
    s->inner = slave_instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &s->mine,
                                 visible);
    if (!s->inner) {
        s->magic = 0;
        free(s);
        return NULL;
    }
    s->state = ST_INSTANTIATED;
    return s;
}

void fmi2FreeInstance(fmi2Component c) {
    Shim *s = shim_of(c);
    if (!s) return;
    /* After fmi2Fatal pythonfmu has already released the instance's Python objects and would
     * release them again here: the instance is left to the process instead (no crash). */
    if (s->state == ST_FATAL) {
        s->magic = 0;
        return;
    }
    /* Kept for reuse after a reset (see the pool above); the reset's messages still reach
     * this host, whose callbacks are valid until this call returns. */
    s->worst = fmi2OK;
    int keep = finish(s, slave.reset(s->inner)) <= fmi2Warning;
    s->magic = POOLED_MAGIC;
    pthread_mutex_lock(&load_lock);
    if (keep && pooled < POOL_MAX) {
        s->next = pool;
        pool = s;
        pooled++;
        s = NULL;
    }
    pthread_mutex_unlock(&load_lock);
    if (s) {
        if (s->state != ST_FATAL) slave.freeInstance(s->inner);
        s->magic = 0;
        free(s);
    }
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories, (void)categories;
    BEGIN("fmi2SetDebugLogging", ANY_STATE);
    s->logging_on = loggingOn != fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime) {
    BEGIN("fmi2SetupExperiment", ST_INSTANTIATED);
    if (!isfinite(startTime)) {
        shim_log(s, fmi2Error, "fmi2SetupExperiment: startTime is not finite");
        return fmi2Error;
    }
    return finish(s, slave.setupExperiment(s->inner, toleranceDefined, tolerance, startTime,
                                           stopTimeDefined, stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    BEGIN("fmi2EnterInitializationMode", ST_INSTANTIATED);
    fmi2Status status = finish(s, slave.enterInitializationMode(s->inner));
    if (status <= fmi2Warning) s->state = ST_INITIALIZATION;
    return status;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    BEGIN("fmi2ExitInitializationMode", ST_INITIALIZATION);
    fmi2Status status = finish(s, slave.exitInitializationMode(s->inner));
    if (status <= fmi2Warning) s->state = ST_STEP_COMPLETE;
    else if (status == fmi2Error) s->state = ST_ERROR; /* as fmu_src/common: nothing to step */
    return status;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    BEGIN("fmi2Terminate", ST_STEP_COMPLETE);
    fmi2Status status = finish(s, slave.terminate(s->inner));
    if (status <= fmi2Error) s->state = status == fmi2Error ? ST_ERROR : ST_TERMINATED;
    return status;
}

fmi2Status fmi2Reset(fmi2Component c) {
    BEGIN("fmi2Reset", ANY_STATE);
    fmi2Status status = finish(s, slave.reset(s->inner));
    if (status <= fmi2Warning) s->state = ST_INSTANTIATED;
    return status;
}

/* The getters and setters of each type, generated as in fmu_src/common/fmi2_cosim.c: each call
 * checked here (state, arrays, value references, causality), then forwarded to pythonfmu's. */
#define ACCESSORS(Type, kind)                                                                  \
    fmi2Status fmi2Get##Type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,       \
                             fmi2##Type value[]) {                                             \
        BEGIN("fmi2Get" #Type, CAN_GET);                                                       \
        if (!check_get(s, "fmi2Get" #Type, vr, nvr, value, kind)) return fmi2Error;            \
        return nvr ? finish(s, slave.get##Type(s->inner, vr, nvr, value)) : fmi2OK;            \
    }                                                                                          \
    fmi2Status fmi2Set##Type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,       \
                             const fmi2##Type value[]) {                                       \
        BEGIN("fmi2Set" #Type, ANY_STATE);                                                     \
        if (!check_set(s, "fmi2Set" #Type, vr, nvr, value, kind)) return fmi2Error;            \
        return nvr ? finish(s, slave.set##Type(s->inner, vr, nvr, value)) : fmi2OK;            \
    }
ACCESSORS(Real, 'R')
ACCESSORS(Integer, 'I')
ACCESSORS(Boolean, 'B')
ACCESSORS(String, 'S')

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    BEGIN("fmi2DoStep", ST_STEP_COMPLETE);
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize) ||
        !isfinite(currentCommunicationPoint)) {
        shim_log(s, fmi2Error, "fmi2DoStep: step size %g from t = %g must be positive and "
                 "finite", communicationStepSize, currentCommunicationPoint);
        return fmi2Error;
    }
    /* A refused step (off the sample grid, the communication point not the FMU's time) leaves
     * the instance as it was: the host may step again correctly. */
    return finish(s, slave.doStep(s->inner, currentCommunicationPoint, communicationStepSize,
                                  noSetFMUStatePriorToCurrentPoint));
}

/* ----------------------------------------------------------------------- FMU states */

static ShimState *state_of(Shim *s, const char *function, fmi2FMUstate state) {
    ShimState *st = state;
    if (st && st->magic == STATE_MAGIC) return st;
    shim_log(s, fmi2Error, "%s: not a state of this FMU (NULL or foreign)", function);
    return NULL;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN("fmi2GetFMUstate", ANY_STATE);
    if (!FMUstate) {
        shim_log(s, fmi2Error, "fmi2GetFMUstate: FMUstate is NULL");
        return fmi2Error;
    }
    ShimState *st = *FMUstate;
    if (st && st->magic != STATE_MAGIC) {
        shim_log(s, fmi2Error, "fmi2GetFMUstate: *FMUstate is not a state of this FMU");
        return fmi2Error;
    }
    fmi2FMUstate inner = NULL;
    fmi2Status status = finish(s, slave.getFMUstate(s->inner, &inner));
    if (status > fmi2Warning) {
        if (inner && status != fmi2Fatal) slave.freeFMUstate(s->inner, &inner);
        return status;
    }
    if (!st && !(st = calloc(1, sizeof *st))) {
        slave.freeFMUstate(s->inner, &inner);
        shim_log(s, fmi2Error, "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    /* pythonfmu makes a new state on every call: the one being reused is released */
    if (st->inner) slave.freeFMUstate(s->inner, &st->inner);
    st->magic = STATE_MAGIC;
    st->state = s->state;
    st->inner = inner;
    *FMUstate = st;
    return status;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    BEGIN("fmi2SetFMUstate", ANY_STATE);
    ShimState *st = state_of(s, "fmi2SetFMUstate", FMUstate);
    if (!st) return fmi2Error;
    fmi2Status status = finish(s, slave.setFMUstate(s->inner, st->inner));
    if (status <= fmi2Warning) s->state = st->state;
    return status;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN("fmi2FreeFMUstate", ANY_STATE);
    if (!FMUstate || !*FMUstate) return fmi2OK; /* nothing to free */
    ShimState *st = state_of(s, "fmi2FreeFMUstate", *FMUstate);
    if (!st) return fmi2Error;
    if (st->inner) slave.freeFMUstate(s->inner, &st->inner);
    st->magic = 0;
    free(st);
    *FMUstate = NULL;
    return fmi2OK;
}

/* Serialised: BLOB_MAGIC, the shim's state (int32), the slave's length (uint64), its bytes. */
#define HEADER_BYTES (sizeof BLOB_MAGIC - 1 + 4 + 8)

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    BEGIN("fmi2SerializedFMUstateSize", ANY_STATE);
    ShimState *st = state_of(s, "fmi2SerializedFMUstateSize", FMUstate);
    if (!st) return fmi2Error;
    if (!size) {
        shim_log(s, fmi2Error, "fmi2SerializedFMUstateSize: size is NULL");
        return fmi2Error;
    }
    size_t inner = 0;
    fmi2Status status = finish(s, slave.serializedFMUstateSize(s->inner, st->inner, &inner));
    if (status <= fmi2Warning) *size = HEADER_BYTES + inner;
    return status;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte bytes[],
                                 size_t size) {
    BEGIN("fmi2SerializeFMUstate", ANY_STATE);
    ShimState *st = state_of(s, "fmi2SerializeFMUstate", FMUstate);
    if (!st) return fmi2Error;
    size_t inner = 0;
    fmi2Status status = finish(s, slave.serializedFMUstateSize(s->inner, st->inner, &inner));
    if (status > fmi2Warning) return status;
    if (!bytes || size != HEADER_BYTES + inner) {
        shim_log(s, fmi2Error, "fmi2SerializeFMUstate: a buffer of %zu bytes is needed, got %zu",
                 HEADER_BYTES + inner, bytes ? size : 0);
        return fmi2Error;
    }
    int32_t state = st->state;
    uint64_t length = inner;
    memcpy(bytes, BLOB_MAGIC, sizeof BLOB_MAGIC - 1);
    memcpy(bytes + sizeof BLOB_MAGIC - 1, &state, 4);
    memcpy(bytes + sizeof BLOB_MAGIC - 1 + 4, &length, 8);
    return finish(s, slave.serializeFMUstate(s->inner, st->inner, bytes + HEADER_BYTES, inner));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    BEGIN("fmi2DeSerializeFMUstate", ANY_STATE);
    if (!FMUstate || (!serializedState && size)) {
        shim_log(s, fmi2Error, "fmi2DeSerializeFMUstate: NULL argument");
        return fmi2Error;
    }
    int32_t state = 0;
    uint64_t length = 0;
    if (size >= HEADER_BYTES) {
        memcpy(&state, serializedState + sizeof BLOB_MAGIC - 1, 4);
        memcpy(&length, serializedState + sizeof BLOB_MAGIC - 1 + 4, 8);
    }
    if (size < HEADER_BYTES || memcmp(serializedState, BLOB_MAGIC, sizeof BLOB_MAGIC - 1) ||
        length != size - HEADER_BYTES || !(state & ANY_STATE) || (state & (state - 1))) {
        shim_log(s, fmi2Error, "fmi2DeSerializeFMUstate: %zu bytes that are not a serialised "
                 "state of this FMU", size);
        return fmi2Error;
    }
    fmi2FMUstate inner = NULL;
    fmi2Status status = finish(s, slave.deSerializeFMUstate(s->inner, serializedState + HEADER_BYTES,
                                                            (size_t)length, &inner));
    if (status > fmi2Warning) {
        if (inner && status != fmi2Fatal) slave.freeFMUstate(s->inner, &inner);
        return status;
    }
    ShimState *st = calloc(1, sizeof *st);
    if (!st) {
        slave.freeFMUstate(s->inner, &inner);
        shim_log(s, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    st->magic = STATE_MAGIC;
    st->state = state;
    st->inner = inner;
    *FMUstate = st;
    return fmi2OK;
}

/* --------------------------------------------------------------- not supported */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference k[], size_t nk,
                                        const fmi2Real dk[], fmi2Real du[]) {
    (void)u, (void)nu, (void)k, (void)nk, (void)dk, (void)du;
    BEGIN("fmi2GetDirectionalDerivative", ANY_STATE);
    shim_log(s, fmi2Error, "fmi2GetDirectionalDerivative is not supported");
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    BEGIN("fmi2SetRealInputDerivatives", ANY_STATE);
    shim_log(s, fmi2Error, "fmi2SetRealInputDerivatives is not supported");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    BEGIN("fmi2GetRealOutputDerivatives", ANY_STATE);
    shim_log(s, fmi2Error, "fmi2GetRealOutputDerivatives is not supported");
    return fmi2Error;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    BEGIN("fmi2CancelStep", ANY_STATE);
    shim_log(s, fmi2Error, "fmi2CancelStep: doStep never runs asynchronously");
    return fmi2Error;
}

static fmi2Status no_status(fmi2Component c, const char *function) {
    BEGIN(function, ANY_STATE);
    shim_log(s, fmi2Discard, "%s: no asynchronous step status is available", function);
    return fmi2Discard;
}

/* fmi2GetStatus and the per-type fmi2Get<Type>Status (Type empty for the first). */
#define STATUS_GETTER(Type, CType)                                                             \
    fmi2Status fmi2Get##Type##Status(fmi2Component c, const fmi2StatusKind k, CType *v) {      \
        (void)k, (void)v;                                                                      \
        return no_status(c, "fmi2Get" #Type "Status");                                         \
    }
STATUS_GETTER(, fmi2Status)
STATUS_GETTER(Real, fmi2Real)
STATUS_GETTER(Integer, fmi2Integer)
STATUS_GETTER(Boolean, fmi2Boolean)
STATUS_GETTER(String, fmi2String)
