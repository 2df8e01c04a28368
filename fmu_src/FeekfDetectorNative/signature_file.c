/* Signature file I/O in C (see signature_file.h): a small strict JSON reader and an atomic
 * writer, checked against feekf_fmu.signature by the tests (each build reads the other's files). */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#ifndef _WIN32
#include <fcntl.h>
#include <unistd.h>
#endif

#include "feekf_params.h"
#include "signature_file.h"

#define REL_TOL 1e-9 /* SignatureSet.load's tolerance on the learned-with parameters */
#define MAX_DEPTH 64

static const char *const SIGNALS[N_SIGNALS] = FEEKF_SIGNAL_NAMES;
#define N_COLUMNS 5
static const char *const COLUMNS[N_COLUMNS] = {"W", "V2", "mean", "S", "within"};

static void set_error(char *error, size_t size, const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    vsnprintf(error, size, fmt, args);
    va_end(args);
}

/* ------------------------------------------------------------------------------- reader */

typedef struct {
    const char *p, *end, *start;
    char message[160];
} Json;

static void ws(Json *j) {
    while (j->p < j->end && (*j->p == ' ' || *j->p == '\t' || *j->p == '\n' || *j->p == '\r'))
        j->p++;
}

static int fail(Json *j, const char *what) {
    if (!j->message[0])
        snprintf(j->message, sizeof j->message, "%s at byte %ld", what, (long)(j->p - j->start));
    return 0;
}

/* A string; copied (escapes decoded, \u as '?') into out when out is not NULL. */
static int string(Json *j, char *out, size_t size) {
    size_t n = 0;
    if (j->p >= j->end || *j->p != '"') return fail(j, "expected a string");
    j->p++;
    while (j->p < j->end && *j->p != '"') {
        char ch = *j->p++;
        if ((unsigned char)ch < 0x20) return fail(j, "control character in a string");
        if (ch == '\\') {
            if (j->p >= j->end) break;
            char e = *j->p++;
            switch (e) {
            case '"': case '\\': case '/': break;
            case 'b': e = '\b'; break;
            case 'f': e = '\f'; break;
            case 'n': e = '\n'; break;
            case 'r': e = '\r'; break;
            case 't': e = '\t'; break;
            case 'u':
                for (int i = 0; i < 4; i++, j->p++)
                    if (j->p >= j->end || !strchr("0123456789abcdefABCDEF", *j->p) || !*j->p)
                        return fail(j, "bad \\u escape");
                e = '?';
                break;
            default: return fail(j, "bad escape in a string");
            }
            ch = e;
        }
        if (out && n + 1 < size) out[n++] = ch;
    }
    if (j->p >= j->end) return fail(j, "unterminated string");
    j->p++;
    if (out && size) out[n] = '\0';
    return 1;
}

static int number(Json *j, double *value) {
    const char *q = j->p;
    if (q < j->end && *q == '-') q++;
    if (q >= j->end || !(*q >= '0' && *q <= '9')) return fail(j, "expected a value");
    if (*q == '0') q++;
    else while (q < j->end && *q >= '0' && *q <= '9') q++;
    if (q < j->end && *q == '.') {
        q++;
        if (q >= j->end || !(*q >= '0' && *q <= '9')) return fail(j, "bad number");
        while (q < j->end && *q >= '0' && *q <= '9') q++;
    }
    if (q < j->end && (*q == 'e' || *q == 'E')) {
        q++;
        if (q < j->end && (*q == '+' || *q == '-')) q++;
        if (q >= j->end || !(*q >= '0' && *q <= '9')) return fail(j, "bad number");
        while (q < j->end && *q >= '0' && *q <= '9') q++;
    }
    char buf[64];
    size_t n = (size_t)(q - j->p);
    if (n >= sizeof buf) return fail(j, "number too long");
    memcpy(buf, j->p, n);
    buf[n] = '\0';
    if (value) *value = strtod(buf, NULL);
    j->p = q;
    return 1;
}

static int literal(Json *j, const char *word) {
    size_t n = strlen(word);
    if ((size_t)(j->end - j->p) < n || memcmp(j->p, word, n) != 0) return fail(j, "expected a value");
    j->p += n;
    return 1;
}

static int skip_value(Json *j, int depth) {
    if (depth > MAX_DEPTH) return fail(j, "nested too deeply");
    ws(j);
    if (j->p >= j->end) return fail(j, "unexpected end of file");
    char ch = *j->p;
    if (ch == '{' || ch == '[') {
        char close = ch == '{' ? '}' : ']';
        j->p++;
        ws(j);
        if (j->p < j->end && *j->p == close) {
            j->p++;
            return 1;
        }
        for (;;) {
            if (ch == '{') {
                ws(j);
                if (!string(j, NULL, 0)) return 0;
                ws(j);
                if (j->p >= j->end || *j->p != ':') return fail(j, "expected ':'");
                j->p++;
            }
            if (!skip_value(j, depth + 1)) return 0;
            ws(j);
            if (j->p < j->end && *j->p == ',') {
                j->p++;
                continue;
            }
            if (j->p < j->end && *j->p == close) {
                j->p++;
                return 1;
            }
            return fail(j, ch == '{' ? "expected ',' or '}'" : "expected ',' or ']'");
        }
    }
    if (ch == '"') return string(j, NULL, 0);
    if (ch == 't') return literal(j, "true");
    if (ch == 'f') return literal(j, "false");
    if (ch == 'n') return literal(j, "null");
    if (ch == 'N') return literal(j, "NaN");         /* Python's json writes and reads these */
    if (ch == 'I') return literal(j, "Infinity");
    if (ch == '-' && j->end - j->p > 1 && j->p[1] == 'I') return literal(j, "-Infinity");
    return number(j, NULL);
}

/* Iterates over the members of the object at j->p (already validated): calls back with the
 * key and j->p on the value; the callback must leave j->p after the value (or not move it). */
typedef int (*MemberFn)(Json *j, const char *key, void *ctx);

static int members(Json *j, MemberFn fn, void *ctx) {
    ws(j);
    j->p++; /* '{' */
    ws(j);
    if (*j->p == '}') {
        j->p++;
        return 1;
    }
    for (;;) {
        char key[64];
        ws(j);
        string(j, key, sizeof key);
        ws(j);
        j->p++; /* ':' */
        ws(j);
        const char *value = j->p;
        if (!fn(j, key, ctx)) return 0;
        if (j->p == value) skip_value(j, 0);
        ws(j);
        if (*j->p++ == '}') return 1;
    }
}

typedef enum { V_NONE, V_NUMBER, V_BOOL, V_STRING, V_ARRAY, V_OBJECT, V_OTHER } Kind;

static Kind kind_at(const Json *j) {
    char ch = *j->p;
    if (ch == '{') return V_OBJECT;
    if (ch == '[') return V_ARRAY;
    if (ch == '"') return V_STRING;
    if (ch == 't' || ch == 'f') return V_BOOL;
    if (ch == '-' || (ch >= '0' && ch <= '9')) return V_NUMBER;
    if (ch == 'N' || ch == 'I') return V_NUMBER; /* NaN, Infinity */
    return V_OTHER;
}

static double number_at(Json *j) {
    if (*j->p == 'N') return j->p += 3, NAN;
    if (*j->p == 'I') return j->p += 8, INFINITY;
    if (j->p[0] == '-' && j->p[1] == 'I') return j->p += 9, -INFINITY;
    double v = 0.0;
    number(j, &v);
    return v;
}

/* Zeroes indices [from, to) of every signal's statistics: entries at or past sig_len stay zero,
 * for the plumbing's reset clears these arrays only below it (buffers.c). */
static void clear_statistics(ModelData *m, long from, long to) {
    if (to <= from) return;
    const size_t bytes = sizeof(double) * (size_t)(to - from);
    for (int s = 0; s < N_SIGNALS; s++) {
        memset(m->sig_W[s] + from, 0, bytes);
        memset(m->sig_V2[s] + from, 0, bytes);
        memset(m->sig_mean[s] + from, 0, bytes);
        memset(m->sig_S[s] + from, 0, bytes);
        memset(m->sig_within[s] + from, 0, bytes);
        memset(m->com_W[s] + from, 0, bytes);
        memset(m->com_V2[s] + from, 0, bytes);
        memset(m->com_mean[s] + from, 0, bytes);
        memset(m->com_S[s] + from, 0, bytes);
        memset(m->com_within[s] + from, 0, bytes);
    }
}

/* An array of numbers into out[max]; returns the count, -1 if an element is not a number,
 * -2 if there are more than max. */
static long number_array(Json *j, double *out, long max) {
    long n = 0;
    j->p++; /* '[' */
    ws(j);
    if (*j->p == ']') return j->p++, 0;
    for (;;) {
        ws(j);
        if (kind_at(j) != V_NUMBER) return -1;
        double v = number_at(j);
        if (n >= max) return -2;
        if (out) out[n] = v;
        n++;
        ws(j);
        if (*j->p++ == ']') return n;
    }
}

/* The top-level members we read, as positions in the text. */
typedef struct {
    const char *format, *format_version, *parameters, *n_closings, *signals, *commissioned;
} Top;

static int top_member(Json *j, const char *key, void *ctx) {
    Top *t = ctx;
    if (!strcmp(key, "format")) t->format = j->p;
    else if (!strcmp(key, "format_version")) t->format_version = j->p;
    else if (!strcmp(key, "parameters")) t->parameters = j->p;
    else if (!strcmp(key, "n_closings")) t->n_closings = j->p;
    else if (!strcmp(key, "signals")) t->signals = j->p;
    else if (!strcmp(key, "commissioned")) t->commissioned = j->p;
    return 1;
}

/* Points `j` at a top-level member's value `at` (NULL: the file has none) and says whether it is
 * there and of `kind`. */
static int top_is(Json *j, const char *at, Kind kind) {
    j->p = at;
    return at && kind_at(j) == kind;
}

/* A parameter value of the file: a number, a Boolean, or a list of numbers. */
typedef struct {
    Kind kind;
    double value;
    int boolean;
    double list[8];
    long n;
} Param;

typedef struct {
    Param K_t, tau, J, Ts, Q, R, use_accelerometer, Q_F, signature_resolution, start_duration,
        dwell_duration, v_still;
} Params;

static void param_at(Json *j, Param *p) {
    p->kind = kind_at(j);
    if (p->kind == V_NUMBER) p->value = number_at(j);
    else if (p->kind == V_BOOL) p->boolean = *j->p == 't', skip_value(j, 0);
    else if (p->kind == V_ARRAY) {
        const char *start = j->p;
        p->n = number_array(j, p->list, 8);
        if (p->n < 0) p->kind = V_OTHER;
        j->p = start;
        skip_value(j, 0);
    }
}

static int param_member(Json *j, const char *key, void *ctx) {
    Params *ps = ctx;
    Param *p = !strcmp(key, "K_t") ? &ps->K_t : !strcmp(key, "tau") ? &ps->tau
             : !strcmp(key, "J") ? &ps->J : !strcmp(key, "Ts") ? &ps->Ts
             : !strcmp(key, "Q") ? &ps->Q : !strcmp(key, "R") ? &ps->R
             : !strcmp(key, "use_accelerometer") ? &ps->use_accelerometer
             : !strcmp(key, "Q_F") ? &ps->Q_F
             : !strcmp(key, "signature_resolution") ? &ps->signature_resolution
             : !strcmp(key, "start_duration") ? &ps->start_duration
             : !strcmp(key, "dwell_duration") ? &ps->dwell_duration
             : !strcmp(key, "v_still") ? &ps->v_still : NULL;
    if (p) param_at(j, p);
    return 1;
}

static int close_enough(double a, double b) {
    return isfinite(a) && fabs(a - b) <= REL_TOL * fmax(fabs(a), fabs(b));
}

/* Appends "name=value (expected ...)" for a mismatched parameter; 1 if it matched. */
static int check_number(const char *name, const Param *p, double want, char *out, size_t size) {
    size_t len = strlen(out);
    const char *sep = len ? "; " : "";
    if (p->kind == V_NONE)
        snprintf(out + len, size - len, "%s%s missing (expected %.17g)", sep, name, want);
    else if (p->kind != V_NUMBER)
        snprintf(out + len, size - len, "%s%s is not a number (expected %.17g)", sep, name, want);
    else if (!close_enough(p->value, want))
        snprintf(out + len, size - len, "%s%s=%.17g (expected %.17g)", sep, name, p->value, want);
    else
        return 1;
    return 0;
}

static int check_list(const char *name, const Param *p, const double *want, long n, char *out,
                      size_t size) {
    int ok = p->kind == V_ARRAY && p->n == n;
    for (long i = 0; ok && i < n; i++) ok = close_enough(p->list[i], want[i]);
    if (ok) return 1;
    size_t len = strlen(out);
    char expected[160] = "";
    for (long i = 0; i < n; i++) {
        size_t l = strlen(expected);
        snprintf(expected + l, sizeof expected - l, "%s%.17g", i ? ", " : "", want[i]);
    }
    if (p->kind == V_NONE)
        snprintf(out + len, size - len, "%s%s missing (expected [%s])", len ? "; " : "", name,
                 expected);
    else
        snprintf(out + len, size - len, "%s%s differs (expected [%s])", len ? "; " : "", name,
                 expected);
    return 0;
}

typedef struct {
    ModelData *m;
    int commissioned;     /* reading the commissioned record's signals into com_* */
    const char *where;    /* "" or "commissioned ", as the messages name the record */
    const char *path;
    char *error;
    size_t error_size;
    long length[N_SIGNALS][N_COLUMNS];
    int found[N_SIGNALS];
    int ok;
} SignalsCtx;

typedef struct {
    SignalsCtx *sc;
    int s;
    int found[N_COLUMNS];
} ColumnsCtx;

static int column_member(Json *j, const char *key, void *ctx) {
    ColumnsCtx *cc = ctx;
    SignalsCtx *sc = cc->sc;
    ModelData *m = sc->m;
    double *targets[N_COLUMNS] = {m->sig_W[cc->s], m->sig_V2[cc->s], m->sig_mean[cc->s],
                                  m->sig_S[cc->s], m->sig_within[cc->s]};
    if (sc->commissioned)
        targets[0] = m->com_W[cc->s], targets[1] = m->com_V2[cc->s],
        targets[2] = m->com_mean[cc->s], targets[3] = m->com_S[cc->s],
        targets[4] = m->com_within[cc->s];
    for (int c = 0; c < N_COLUMNS; c++) {
        if (strcmp(key, COLUMNS[c])) continue;
        if (kind_at(j) != V_ARRAY) {
            set_error(sc->error, sc->error_size, "signature file '%s' is corrupt: %s%s.%s is not a list",
                      sc->path, sc->where, SIGNALS[cc->s], key);
            return sc->ok = 0;
        }
        long n = number_array(j, targets[c], FEEKF_MAX_SAMPLES);
        if (n == -1) {
            set_error(sc->error, sc->error_size,
                      "signature file '%s' is corrupt: %s%s.%s holds a value that is not a number",
                      sc->path, sc->where, SIGNALS[cc->s], key);
            return sc->ok = 0;
        }
        if (n == -2) {
            set_error(sc->error, sc->error_size,
                      "signature file '%s' is longer than the %d samples the native build holds",
                      sc->path, FEEKF_MAX_SAMPLES);
            return sc->ok = 0;
        }
        sc->length[cc->s][c] = n;
        cc->found[c] = 1;
    }
    return 1;
}

static int signal_member(Json *j, const char *key, void *ctx) {
    SignalsCtx *sc = ctx;
    for (int s = 0; s < N_SIGNALS; s++) {
        if (strcmp(key, SIGNALS[s])) continue;
        if (kind_at(j) != V_OBJECT) {
            set_error(sc->error, sc->error_size, "signature file '%s' is corrupt: %ssignal %s is not an object",
                      sc->path, sc->where, key);
            return sc->ok = 0;
        }
        ColumnsCtx cc = {sc, s, {0}};
        if (!members(j, column_member, &cc)) return 0;
        for (int c = 0; c < N_COLUMNS; c++)
            if (!cc.found[c]) {
                set_error(sc->error, sc->error_size, "signature file '%s' is corrupt: %ssignal %s has no %s",
                          sc->path, sc->where, key, COLUMNS[c]);
                return sc->ok = 0;
            }
        sc->found[s] = 1;
    }
    return 1;
}

static char *read_file(const char *path, size_t *size, char *error, size_t error_size) {
    FILE *f = fopen(path, "rb");
    if (!f) {
        if (errno == ENOENT) set_error(error, error_size, "signature file '%s' does not exist", path);
        else set_error(error, error_size, "signature file '%s' is not readable JSON: %s", path,
                       strerror(errno));
        return NULL;
    }
    size_t cap = 1 << 20, n = 0;
    char *text = malloc(cap);
    while (text) {
        n += fread(text + n, 1, cap - n, f);
        if (n < cap) break;
        char *bigger = realloc(text, cap * 2);
        if (!bigger) free(text);
        text = bigger, cap *= 2;
    }
    int bad = ferror(f);
    fclose(f);
    if (!text || bad) {
        free(text);
        set_error(error, error_size, "signature file '%s' is not readable JSON: read error", path);
        return NULL;
    }
    *size = n;
    return text;
}

/* refuse the file: the message for the host, then the common exit that frees the text */
#define REFUSE(...) do { set_error(error, error_size, __VA_ARGS__); goto fail; } while (0)

int signature_load(const char *path, const SignatureParameters *expected, ModelData *m,
                   char *error, size_t error_size) {
    size_t size = 0;
    long longest = 0; /* the longest column read: entries past sig_len are cleared */
    char *text = read_file(path, &size, error, error_size);
    if (!text) return 0;
    Json j = {text, text + size, text, ""};
    int ok = skip_value(&j, 0);
    if (ok) {
        ws(&j);
        if (j.p != j.end) ok = fail(&j, "extra data");
    }
    if (!ok) {
        set_error(error, error_size, "signature file '%s' is not readable JSON: %s", path, j.message);
        free(text);
        return 0;
    }
    j.p = text;
    ws(&j);
    Top top = {0};
    int is_object = kind_at(&j) == V_OBJECT;
    if (is_object) members(&j, top_member, &top);
    char format[64] = "";
    if (top_is(&j, top.format, V_STRING)) string(&j, format, sizeof format);
    if (!is_object || strcmp(format, FEEKF_FORMAT_NAME))
        REFUSE("signature file '%s' is not a %s file", path, FEEKF_FORMAT_NAME);
    double version = NAN;
    if (top_is(&j, top.format_version, V_NUMBER)) version = number_at(&j);
    if (!(version == FEEKF_FORMAT_VERSION)) {
        char have[32] = "None";
        if (version == version) snprintf(have, sizeof have, "%.17g", version);
        else if (top.format_version) snprintf(have, sizeof have, "(not a number)");
        REFUSE("signature file '%s' has format_version %s, expected %d",
               path, have, FEEKF_FORMAT_VERSION);
    }
    if (!top_is(&j, top.parameters, V_OBJECT))
        REFUSE("signature file '%s' has no parameters record", path);
    Params ps;
    memset(&ps, 0, sizeof ps);
    members(&j, param_member, &ps);
    char bad[600] = "";
    check_number("K_t", &ps.K_t, expected->K_t, bad, sizeof bad);
    check_number("tau", &ps.tau, expected->tau, bad, sizeof bad);
    check_number("J", &ps.J, expected->J, bad, sizeof bad);
    check_number("Ts", &ps.Ts, expected->Ts, bad, sizeof bad);
    check_list("Q", &ps.Q, expected->Q, 3, bad, sizeof bad);
    check_list("R", &ps.R, expected->R, 2, bad, sizeof bad);
    check_number("Q_F", &ps.Q_F, expected->Q_F, bad, sizeof bad);
    check_number("signature_resolution", &ps.signature_resolution,
                 expected->signature_resolution, bad, sizeof bad);
    check_number("start_duration", &ps.start_duration, expected->start_duration, bad, sizeof bad);
    check_number("dwell_duration", &ps.dwell_duration, expected->dwell_duration, bad, sizeof bad);
    check_number("v_still", &ps.v_still, expected->v_still, bad, sizeof bad);
    if (ps.use_accelerometer.kind != V_BOOL ||
        ps.use_accelerometer.boolean != (expected->use_accelerometer != 0)) {
        size_t len = strlen(bad);
        snprintf(bad + len, sizeof bad - len, "%suse_accelerometer %s (expected %s)",
                 len ? "; " : "", ps.use_accelerometer.kind == V_NONE ? "missing" : "differs",
                 expected->use_accelerometer ? "True" : "False");
    }
    if (bad[0])
        REFUSE("signature file '%s' was learned with other parameters: %s",
               path, bad);
    int n_closings[2];
    long length[2];
    const char *records[2] = {text, top.commissioned};
    for (int r = 0; r < 2; r++) { /* the learned record (the top level), then the commissioned */
        const char *where = r ? "commissioned " : "";
        if (r && !top_is(&j, top.commissioned, V_OBJECT))
            REFUSE("signature file '%s' is corrupt: commissioned record missing or not an object",
                   path);
        Top rec = top;
        if (r) {
            memset(&rec, 0, sizeof rec);
            j.p = records[r];
            members(&j, top_member, &rec);
        }
        if (!top_is(&j, rec.n_closings, V_NUMBER))
            REFUSE("signature file '%s' is corrupt: %sn_closings missing or not a number", path,
                   where);
        double count = number_at(&j);
        if (!isfinite(count) || count > 2e9)
            REFUSE("signature file '%s' is corrupt: %sn_closings is not an integer", path, where);
        n_closings[r] = (int)count; /* Python's int(): truncation */
        if (n_closings[r] < 0)
            REFUSE("signature file '%s' is corrupt: %sn_closings < 0", path, where);
        if (!top_is(&j, rec.signals, V_OBJECT))
            REFUSE("signature file '%s' is corrupt: no %ssignals object", path, where);
        SignalsCtx sc;
        memset(&sc, 0, sizeof sc);
        sc.m = m, sc.commissioned = r, sc.where = where, sc.path = path, sc.error = error;
        sc.error_size = error_size, sc.ok = 1;
        members(&j, signal_member, &sc);
        if (!sc.ok) goto fail;
        for (int s = 0; s < N_SIGNALS; s++)
            if (!sc.found[s])
                REFUSE("signature file '%s' is corrupt: no %ssignal %s", path, where, SIGNALS[s]);
        for (int s = 0; s < N_SIGNALS; s++) {
            long n = sc.length[s][0];
            for (int c = 1; c < N_COLUMNS; c++)
                if (sc.length[s][c] != n)
                    REFUSE("signature file '%s' is corrupt: arrays W, V2, mean, S, within of %s%s "
                           "have different lengths", path, where, SIGNALS[s]);
            const double *W = r ? m->com_W[s] : m->sig_W[s], *V2 = r ? m->com_V2[s] : m->sig_V2[s];
            const double *mean = r ? m->com_mean[s] : m->sig_mean[s];
            const double *S = r ? m->com_S[s] : m->sig_S[s];
            const double *U = r ? m->com_within[s] : m->sig_within[s];
            for (long k = 0; k < n; k++) {
                if (!isfinite(W[k]) || !isfinite(V2[k]) || !isfinite(mean[k]) || !isfinite(S[k]) ||
                    !isfinite(U[k]))
                    REFUSE("signature file '%s' is corrupt: non-finite value in the statistics of "
                           "%s%s", path, where, SIGNALS[s]);
                if (W[k] < 0.0 || V2[k] < 0.0 || U[k] < 0.0)
                    REFUSE("signature file '%s' is corrupt: negative weight or variance in the "
                           "statistics of %s%s", path, where, SIGNALS[s]);
            }
        }
        /* every signal as long as the first: all of them, the force method's included */
        for (int s = 1; s < N_SIGNALS; s++)
            if (sc.length[s][0] != sc.length[0][0])
                REFUSE("signature file '%s' is corrupt: %ssignals of different lengths", path,
                       where);
        length[r] = sc.length[0][0];
        for (int s = 0; s < N_SIGNALS; s++)
            for (int c = 0; c < N_COLUMNS; c++)
                longest = sc.length[s][c] > longest ? sc.length[s][c] : longest;
    }
    if (length[0] != length[1])
        REFUSE("signature file '%s' is corrupt: commissioned and learned signals of different "
               "lengths", path);
    m->sig_n_closings = n_closings[0];
    m->com_n_closings = n_closings[1];
    m->sig_len = (int32_t)length[0];
    clear_statistics(m, m->sig_len, longest);
    free(text);
    return 1;
fail:
    m->sig_n_closings = m->com_n_closings = 0;
    m->sig_len = 0;
    clear_statistics(m, 0, FEEKF_MAX_SAMPLES); /* how far a refused file was read is unknown */
    free(text);
    return 0;
}
#undef REFUSE

/* ------------------------------------------------------------------------------- writer */

/* The shortest of %.15g, %.16g, %.17g that reads back to x (Python's repr gives the same
 * value; the digits may differ only in form, e.g. 1 for 1.0). */
static void write_number(FILE *f, double x) {
    char buf[40];
    for (int precision = 15; precision <= 17; precision++) {
        snprintf(buf, sizeof buf, "%.*g", precision, x);
        if (precision == 17 || strtod(buf, NULL) == x) break;
    }
    for (char *c = buf; *c; c++)
        if (*c == ',') *c = '.'; /* a host with a decimal-comma locale */
    fputs(buf, f);
}

static void write_array(FILE *f, const double *x, int32_t n) {
    fputc('[', f);
    for (int32_t k = 0; k < n; k++) {
        if (k) fputc(',', f);
        write_number(f, x[k]);
    }
    fputc(']', f);
}

static void write_json_string(FILE *f, const char *s) {
    fputc('"', f);
    for (; *s; s++) {
        if (*s == '"' || *s == '\\') fputc('\\', f);
        if ((unsigned char)*s < 0x20) fprintf(f, "\\u%04x", (unsigned char)*s);
        else fputc(*s, f);
    }
    fputc('"', f);
}

/* The missing folders of `folder`, 0777 less the umask, as Python's os.makedirs(folder,
 * exist_ok=True) (feekf_fmu.signature.SignatureSet.save): a parent is made only if it does
 * not exist, and a name that exists but is no folder fails with the errno mkdir gives. */
static int make_folders(char *folder) {
    struct stat st;
    if (!folder[0] || (stat(folder, &st) == 0 && S_ISDIR(st.st_mode))) return 1;
    char *slash = strrchr(folder, '/');
    if (slash && slash != folder) {
        *slash = '\0';
        int ok = stat(folder, &st) == 0 || make_folders(folder);
        *slash = '/';
        if (!ok) return 0;
    }
#ifdef _WIN32
    if (mkdir(folder) == 0) return 1;
#else
    if (mkdir(folder, 0777) == 0) return 1;
#endif
    /* EEXIST: made meanwhile (another writer), or a name that is no folder (a file, a dangling
     * link): refused with errno EEXIST, as Python's os.makedirs */
    int err = errno;
    if (err == EEXIST && stat(folder, &st) == 0 && S_ISDIR(st.st_mode)) return 1;
    errno = err;
    return 0;
}

int signature_save(const char *path, const SignatureParameters *p, const ModelData *m,
                   char *error, size_t error_size) {
    for (int s = 0; s < N_SIGNALS; s++)
        for (int32_t k = 0; k < m->sig_len; k++)
            if (!isfinite(m->sig_W[s][k] + m->sig_V2[s][k] + m->sig_mean[s][k] + m->sig_S[s][k] +
                          m->sig_within[s][k] + m->com_W[s][k] + m->com_V2[s][k] +
                          m->com_mean[s][k] + m->com_S[s][k] + m->com_within[s][k])) {
                set_error(error, error_size,
                          "cannot write signature file '%s': non-finite statistics of %s at sample %ld",
                          path, SIGNALS[s], (long)k);
                return 0;
            }
    char folder[FEEKF_PATH_MAX], tmp[FEEKF_PATH_MAX + 32];
    snprintf(folder, sizeof folder, "%s", path);
    char *slash = strrchr(folder, '/');
    if (slash) *slash = '\0';
    else snprintf(folder, sizeof folder, ".");
    if (!make_folders(folder)) {
        set_error(error, error_size, "cannot write signature file '%s': cannot create folder '%s': %s",
                  path, folder, strerror(errno));
        return 0;
    }
    FILE *f = NULL;
#ifndef _WIN32
    /* O_EXCL as mkstemp, but mode 0666 & ~umask (applied by the kernel), not 0600 */
    static unsigned counter;
    int fd = -1;
    for (int attempt = 0; fd < 0 && attempt < 100; attempt++) {
        snprintf(tmp, sizeof tmp, "%s/.sig_%ld_%u", folder, (long)getpid(), counter++);
        fd = open(tmp, O_WRONLY | O_CREAT | O_EXCL, 0666);
        if (fd < 0 && errno != EEXIST) break;
    }
    if (fd >= 0) f = fdopen(fd, "w");
#else
    snprintf(tmp, sizeof tmp, "%s.tmp", path);
    f = fopen(tmp, "w");
#endif
    if (!f) {
        set_error(error, error_size, "cannot write signature file '%s': %s", path, strerror(errno));
        return 0;
    }
    fprintf(f, "{\"format\":");
    write_json_string(f, FEEKF_FORMAT_NAME);
    fprintf(f, ",\"format_version\":%d,\"created_by\":", FEEKF_FORMAT_VERSION);
    write_json_string(f, FEEKF_CREATED_BY);
    /* the parameters in feekf_fmu.detector.learned_with's order */
    const struct { const char *key; const double *values; int n; } numbers[] = {
        {"K_t", &p->K_t, 1}, {"tau", &p->tau, 1}, {"J", &p->J, 1}, {"Ts", &p->Ts, 1},
        {"Q", p->Q, -3}, {"R", p->R, -2}, {"use_accelerometer", NULL, 0}, {"Q_F", &p->Q_F, 1},
        {"signature_resolution", &p->signature_resolution, 1},
        {"start_duration", &p->start_duration, 1}, {"dwell_duration", &p->dwell_duration, 1},
        {"v_still", &p->v_still, 1}};
    fprintf(f, ",\"parameters\":{");
    for (size_t i = 0; i < sizeof numbers / sizeof numbers[0]; i++) {
        fprintf(f, "%s\"%s\":", i ? "," : "", numbers[i].key);
        if (!numbers[i].values) /* the one Boolean */
            fprintf(f, "%s", p->use_accelerometer ? "true" : "false");
        else if (numbers[i].n < 0) /* a list */
            write_array(f, numbers[i].values, -numbers[i].n);
        else
            write_number(f, *numbers[i].values);
    }
    fprintf(f, "},\"forgetting\":");
    write_number(f, m->forgetting);
    /* the learned record at the top level, then the commissioned one in its own object */
    for (int r = 0; r < 2; r++) {
        fprintf(f, r ? ",\"commissioned\":{\"n_closings\":%d,\"signals\":{"
                     : ",\"n_closings\":%d,\"signals\":{",
                r ? m->com_n_closings : m->sig_n_closings);
        for (int s = 0; s < N_SIGNALS; s++) {
            fprintf(f, "%s\"%s\":{", s ? "," : "", SIGNALS[s]);
            const double *columns[N_COLUMNS] = {m->sig_W[s], m->sig_V2[s], m->sig_mean[s],
                                                m->sig_S[s], m->sig_within[s]};
            if (r)
                columns[0] = m->com_W[s], columns[1] = m->com_V2[s], columns[2] = m->com_mean[s],
                columns[3] = m->com_S[s], columns[4] = m->com_within[s];
            for (int c = 0; c < N_COLUMNS; c++) {
                fprintf(f, "%s\"%s\":", c ? "," : "", COLUMNS[c]);
                write_array(f, columns[c], m->sig_len);
            }
            fputc('}', f);
        }
        fputc('}', f);
    }
    fprintf(f, "}}");
    int bad = fflush(f) != 0 || ferror(f);
#ifndef _WIN32
    bad = bad || fsync(fileno(f)) != 0;
#endif
    bad = (fclose(f) != 0) || bad;
#ifdef _WIN32
    if (!bad) remove(path);
#endif
    if (bad || rename(tmp, path) != 0) {
        set_error(error, error_size, "cannot write signature file '%s': %s", path, strerror(errno));
        remove(tmp);
        return 0;
    }
    return 1;
}

/* ------------------------------------------------------------------- the signature cache */

/* A file as stat sees it; exists 0 for a missing file. */
typedef struct {
    int exists;
    unsigned long long dev, ino, size;
    long long mtime_ns;
} FileId;

static FileId file_id(const char *path) {
    FileId id = {0, 0, 0, 0, 0};
    struct stat st;
    if (stat(path, &st) == 0) {
        id.exists = 1;
        id.dev = (unsigned long long)st.st_dev, id.ino = (unsigned long long)st.st_ino;
        id.size = (unsigned long long)st.st_size;
#if defined(__APPLE__)
        id.mtime_ns = (long long)st.st_mtimespec.tv_sec * 1000000000LL + st.st_mtimespec.tv_nsec;
#elif defined(_WIN32)
        id.mtime_ns = (long long)st.st_mtime * 1000000000LL;
#else
        id.mtime_ns = (long long)st.st_mtim.tv_sec * 1000000000LL + st.st_mtim.tv_nsec;
#endif
    }
    return id;
}

static int same_file(const FileId *a, const FileId *b) {
    return a->exists == b->exists && a->dev == b->dev && a->ino == b->ino && a->size == b->size &&
           a->mtime_ns == b->mtime_ns;
}

static int same_parameters(const SignatureParameters *a, const SignatureParameters *b) {
    return a->K_t == b->K_t && a->tau == b->tau && a->J == b->J && a->Ts == b->Ts &&
           a->Q[0] == b->Q[0] && a->Q[1] == b->Q[1] && a->Q[2] == b->Q[2] &&
           a->R[0] == b->R[0] && a->R[1] == b->R[1] &&
           (a->use_accelerometer != 0) == (b->use_accelerometer != 0) && a->Q_F == b->Q_F &&
           a->signature_resolution == b->signature_resolution &&
           a->start_duration == b->start_duration && a->dwell_duration == b->dwell_duration &&
           a->v_still == b->v_still;
}

/* The parameters a closing's threshold curves depend on, as bytes of ModelData: all of them
 * (K_t to signature_write_every), so that a parameter added to the curves needs no key. */
#define CURVE_KEY_FROM offsetof(ModelData, K_t)
#define CURVE_KEY_SIZE (offsetof(ModelData, c_hat) - CURVE_KEY_FROM)

/* One entry: a closing chain runs on one file. The statistics live in a ModelData so that
 * signature_save writes them as it writes an instance's (only sig_* and forgetting used). */
static struct {
    int used;
    char path[FEEKF_PATH_MAX];
    FileId id;
    SignatureParameters parameters;
    int pending;
    int64_t generation;        /* of the signature in data: a new one for every change */
    int64_t curves_generation; /* of the signature data.thr was derived from, 0: none */
    unsigned char curves_key[CURVE_KEY_SIZE];
    ModelData data;            /* sig_*, forgetting; thr and thr_len: the curves kept */
} cache;
static int64_t generations; /* signatures the cache has held */

#ifndef _WIN32
#include <pthread.h>
static pthread_mutex_t cache_lock = PTHREAD_MUTEX_INITIALIZER;
#define LOCK() pthread_mutex_lock(&cache_lock)
#define UNLOCK() pthread_mutex_unlock(&cache_lock)
#else
#define LOCK() ((void)0)
#define UNLOCK() ((void)0)
#endif

static void copy_signature(ModelData *to, const ModelData *from) {
    to->sig_n_closings = from->sig_n_closings;
    to->com_n_closings = from->com_n_closings;
    to->sig_len = from->sig_len;
    size_t bytes = sizeof(double) * (size_t)from->sig_len;
    for (int s = 0; s < N_SIGNALS; s++) {
        memcpy(to->sig_W[s], from->sig_W[s], bytes);
        memcpy(to->sig_V2[s], from->sig_V2[s], bytes);
        memcpy(to->sig_mean[s], from->sig_mean[s], bytes);
        memcpy(to->sig_S[s], from->sig_S[s], bytes);
        memcpy(to->sig_within[s], from->sig_within[s], bytes);
        memcpy(to->com_W[s], from->com_W[s], bytes);
        memcpy(to->com_V2[s], from->com_V2[s], bytes);
        memcpy(to->com_mean[s], from->com_mean[s], bytes);
        memcpy(to->com_S[s], from->com_S[s], bytes);
        memcpy(to->com_within[s], from->com_within[s], bytes);
    }
}

/* Writes the cache's pending closings to its file (lock held). */
static int write_cache(char *error, size_t error_size) {
    if (!signature_save(cache.path, &cache.parameters, &cache.data, error, error_size)) return 0;
    cache.id = file_id(cache.path);
    cache.pending = 0;
    return 1;
}

int signature_read(const char *path, int must_exist, const SignatureParameters *expected,
                   ModelData *m, int *found, char *error, size_t error_size) {
    LOCK();
    FileId now = file_id(path);
    int ok = 1;
    *found = 0;
    int same_path = cache.used && !strcmp(cache.path, path);
    m->sig_generation = 0;
    if (same_path && same_file(&cache.id, &now) && same_parameters(&cache.parameters, expected)) {
        copy_signature(m, &cache.data);
        m->sig_generation = cache.generation;
        *found = 1;
        UNLOCK();
        return 1;
    }
    if (cache.used && cache.pending && !(same_path && !same_file(&cache.id, &now)))
        ok = write_cache(error, error_size), now = file_id(path);
    cache.used = 0; /* the file wins over pending closings it no longer matches */
    if (ok && (now.exists || must_exist)) {
        ok = signature_load(path, expected, m, error, error_size);
        if (ok) {
            *found = 1;
            FileId after = file_id(path);
            if (same_file(&now, &after)) { /* not rewritten while it was read */
                snprintf(cache.path, sizeof cache.path, "%s", path);
                cache.id = now;
                cache.parameters = *expected;
                cache.pending = 0;
                cache.data.forgetting = m->forgetting;
                copy_signature(&cache.data, m);
                cache.used = 1;
                m->sig_generation = cache.generation = ++generations;
            }
        }
    }
    UNLOCK();
    return ok;
}

int signature_store(const char *path, const SignatureParameters *p, const ModelData *m,
                    int write_every, int *written, char *error, size_t error_size) {
    LOCK();
    int ok = 1;
    *written = 0;
    if (cache.used && cache.pending &&
        (strcmp(cache.path, path) || !same_parameters(&cache.parameters, p)))
        ok = write_cache(error, error_size);
    if (ok) {
        int pending = cache.used && !strcmp(cache.path, path) ? cache.pending : 0;
        if (!cache.used || strcmp(cache.path, path)) cache.id = file_id(path);
        snprintf(cache.path, sizeof cache.path, "%s", path);
        cache.parameters = *p;
        cache.data.forgetting = m->forgetting;
        copy_signature(&cache.data, m);
        cache.generation = ++generations;
        cache.pending = pending + 1;
        cache.used = 1;
        if (cache.pending >= write_every) {
            ok = write_cache(error, error_size);
            *written = ok;
            if (!ok) cache.used = 0;
        }
    }
    UNLOCK();
    return ok;
}

int signature_flush(const char *path, int write_every, int *written, char *error,
                    size_t error_size) {
    LOCK();
    int ok = 1;
    *written = 0;
    if (cache.used && cache.pending && !strcmp(cache.path, path) && cache.pending >= write_every) {
        ok = write_cache(error, error_size);
        *written = ok;
    }
    UNLOCK();
    return ok;
}

/* Copies the curves of `from` into `to` (thr_len and the rows below it). */
static void copy_curves(ModelData *to, const ModelData *from) {
    to->thr_len = from->thr_len;
    to->service = from->service;
    const size_t bytes = sizeof(double) * (size_t)from->thr_len;
    for (int s = 0; s < N_SIGNALS; s++) {
        memcpy(to->thr[s], from->thr[s], bytes);
        memcpy(to->band_com[s], from->band_com[s], bytes);
        memcpy(to->pinned[s], from->pinned[s], (size_t)from->thr_len);
        memcpy(to->mean_use[s], from->mean_use[s], sizeof(double) * (size_t)from->sig_len);
    }
}

static int holds_signature_of(const ModelData *m) {
    return cache.used && m->sig_generation && m->sig_generation == cache.generation;
}

int signature_thresholds(ModelData *m) {
    LOCK();
    const int hit = holds_signature_of(m) && cache.curves_generation == cache.generation &&
                    !memcmp(cache.curves_key, (const char *)m + CURVE_KEY_FROM, CURVE_KEY_SIZE);
    if (hit) copy_curves(m, &cache.data);
    UNLOCK();
    return hit;
}

void signature_keep_thresholds(const ModelData *m) {
    LOCK();
    if (holds_signature_of(m)) {
        copy_curves(&cache.data, m);
        memcpy(cache.curves_key, (const char *)m + CURVE_KEY_FROM, CURVE_KEY_SIZE);
        cache.curves_generation = cache.generation;
    }
    UNLOCK();
}

#if defined(__GNUC__) && !defined(_WIN32)
/* Unloading the library (fmi2FreeInstance in most hosts, or the end of the process) writes
 * what is pending; it cannot report a failure, which leaves the file of the last write. */
__attribute__((destructor)) static void flush_at_unload(void) {
    char error[1024];
    LOCK();
    if (cache.used && cache.pending) write_cache(error, sizeof error);
    UNLOCK();
}
#endif

/* The folder of signature_temporary_path, $TMPDIR/feekf-<uid>: the same path in every process
 * and instance of a user (an FMU's state, which holds the path, serialises to the same bytes in
 * two instances), made private (0700) and refused unless it is a folder of this user that no one
 * else may enter, so that no other user can plant the file or a link to another. */
static int make_temporary_folder(const char *base, char *folder, size_t size) {
#ifdef _WIN32
    int n = snprintf(folder, size, "%s\\feekf", base);
    if (n < 0 || n >= (int)size) {
        errno = ENAMETOOLONG;
        return 0;
    }
    return mkdir(folder) == 0 || errno == EEXIST;
#else
    int n = snprintf(folder, size, "%s/feekf-%ld", base, (long)getuid());
    if (n < 0 || n >= (int)size) {
        errno = ENAMETOOLONG;
        return 0;
    }
    if (mkdir(folder, 0700) != 0 && errno != EEXIST) return 0;
    struct stat st;
    if (lstat(folder, &st) != 0) return 0;
    if (!S_ISDIR(st.st_mode) || st.st_uid != getuid() || (st.st_mode & 077)) {
        errno = EPERM; /* a link, another user's folder, or one others may write to */
        return 0;
    }
    return 1;
#endif
}

int signature_temporary_path(char *out, size_t size) {
    const char *base = getenv("TMPDIR");
#ifdef _WIN32
    if (!base || !base[0]) base = getenv("TEMP");
    if (!base || !base[0]) base = ".";
#else
    if (!base || !base[0]) base = "/tmp";
#endif
    char folder[FEEKF_PATH_MAX];
    if (!make_temporary_folder(base, folder, sizeof folder)) return 0;
    int n = snprintf(out, size, "%s/%s", folder, FEEKF_SIGNATURE_NAME);
    if (n < 0 || n >= (int)size) {
        errno = ENAMETOOLONG;
        return 0;
    }
    return 1;
}
