/* The waypoint spline (spline.h), written out rather than linked: the native controller links
 * only libc and libm. Same construction as scipy 1.17's make_interp_spline and BSpline:
 * not-a-knot knots (k + 1 copies of each end, the interior data sites t_3 .. t_{n-4}),
 * the collocation system solved by a banded LU with partial pivoting (LAPACK gbsv's
 * algorithm), derivatives by differencing the coefficients (scipy's splder) and the
 * Cox-de Boor recursion for the basis. Tested against scipy to 1e-9 (tests/test_native_controller.py). */
#define _POSIX_C_SOURCE 200809L  /* open, fstat, fdopen, O_CLOEXEC */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "spline.h"
#include "usvc_parameters.h"

#if !defined(S_ISREG) && defined(S_IFMT) && defined(S_IFREG)
#define S_ISREG(mode) (((mode) & S_IFMT) == S_IFREG)
#endif

#define K USVC_SPLINE_DEGREE      /* controller/trajectory.py SPLINE_DEGREE (usvc_parameters.h) */
#define KL K                     /* lower bandwidth of the collocation matrix */
#define KU K                     /* upper bandwidth */
#define BAND (2 * KL + KU + 1)   /* columns kept per row: the band plus the fill of pivoting */

/* The interval l with knots[l] <= x < knots[l + 1], k <= l < n (x at the right end: n - 1);
 * scipy's find_interval: the first l from k on with x < knots[l + 1], found by bisection (the
 * knots do not decrease), so that a fit is O(n log n) and an evaluation O(log n). */
static int find_interval(const double *knots, int k, int n, double x) {
    int lo = k, hi = n - 1;
    while (lo < hi) {
        int mid = lo + (hi - lo) / 2;
        if (x >= knots[mid + 1]) lo = mid + 1;
        else hi = mid;
    }
    return lo;
}

/* The k + 1 B-splines of degree k that are non-zero on interval l, at x (scipy's _deBoor_D, m = 0). */
static void basis(const double *knots, double x, int k, int l, double h[K + 1]) {
    double hh[K + 1];
    h[0] = 1.0;
    for (int j = 1; j <= k; j++) {
        memcpy(hh, h, (size_t)j * sizeof *h);
        h[0] = 0.0;
        for (int m = 1; m <= j; m++) {
            double xb = knots[l + m], xa = knots[l + m - j];
            if (xb == xa) {
                h[m] = 0.0;
                continue;
            }
            double w = hh[m - 1] / (xb - xa);
            h[m - 1] += w * (xb - x);
            h[m] = w * (x - xa);
        }
    }
}

/* Value of the spline (knots, coef, degree k, n coefficients) of (x, y) at x: out (2). */
static void value(const double *knots, const double *coef, int k, int n, double x, double out[2]) {
    double h[K + 1];
    int l = find_interval(knots, k, n, x);
    basis(knots, x, k, l, h);
    out[0] = out[1] = 0.0;
    for (int a = 0; a <= k; a++) {
        out[0] = out[0] + coef[2 * (l + a - k)] * h[a];
        out[1] = out[1] + coef[2 * (l + a - k) + 1] * h[a];
    }
}

/* Solve the banded system (row i holds columns i - KL .. i - KL + BAND - 1) for two
 * right-hand sides rhs (n x 2) in place; Gaussian elimination with partial pivoting.
 * Returns -1 if a pivot is exactly zero (singular). */
static int banded_solve(double *band, double *rhs, int n) {
#define AT(i, j) band[(size_t)(i) * BAND + (size_t)((j) - (i) + KL)]
    for (int j = 0; j < n; j++) {
        int last = j + KL < n - 1 ? j + KL : n - 1;
        int right = j + KL + KU < n - 1 ? j + KL + KU : n - 1;
        int p = j;
        for (int i = j + 1; i <= last; i++)
            if (fabs(AT(i, j)) > fabs(AT(p, j))) p = i;
        if (AT(p, j) == 0.0) return -1;
        if (p != j) {
            for (int c = j; c <= right; c++) {
                double tmp = AT(j, c);
                AT(j, c) = AT(p, c);
                AT(p, c) = tmp;
            }
            for (int c = 0; c < 2; c++) {
                double tmp = rhs[2 * j + c];
                rhs[2 * j + c] = rhs[2 * p + c];
                rhs[2 * p + c] = tmp;
            }
        }
        for (int i = j + 1; i <= last; i++) {
            double f = AT(i, j) / AT(j, j);
            if (f == 0.0) continue;
            for (int c = j + 1; c <= right; c++) AT(i, c) -= f * AT(j, c);
            rhs[2 * i] -= f * rhs[2 * j];
            rhs[2 * i + 1] -= f * rhs[2 * j + 1];
        }
    }
    for (int i = n - 1; i >= 0; i--) {
        int right = i + KL + KU < n - 1 ? i + KL + KU : n - 1;
        for (int c = 0; c < 2; c++) {
            double s = rhs[2 * i + c];
            for (int j = i + 1; j <= right; j++) s -= AT(i, j) * rhs[2 * j + c];
            rhs[2 * i + c] = s / AT(i, i);
        }
    }
    return 0;
#undef AT
}

int usvc_spline_fit(usvc_spline *s, const double *t, const double *x, const double *y, int n,
                    char *message, size_t size) {
    memset(s, 0, sizeof *s);
    if (n < K + 1) {
        snprintf(message, size, "waypoints: %d rows given, a quintic spline needs at least %d; add waypoints",
                 n, K + 1);
        return -1;
    }
    for (int i = 0; i < n; i++) {
        if (!(isfinite(t[i]) && isfinite(x[i]) && isfinite(y[i]))) {
            snprintf(message, size, "waypoints row %d: (t, x, y) = (%.17g, %.17g, %.17g) is not finite",
                     i, t[i], x[i], y[i]);
            return -1;
        }
        if (i > 0 && !(t[i] > t[i - 1])) {
            snprintf(message, size, "waypoints row %d: t = %.17g is not after row %d (t = %.17g); "
                     "times must be strictly increasing", i, t[i], i - 1, t[i - 1]);
            return -1;
        }
    }
    s->knots = malloc((size_t)(n + K + 1) * sizeof *s->knots);
    for (int d = 0; d < 4; d++) s->coef[d] = malloc((size_t)(2 * (n - d)) * sizeof *s->coef[d]);
    double *band = calloc((size_t)n * BAND, sizeof *band);
    int ok = s->knots && s->coef[0] && s->coef[1] && s->coef[2] && s->coef[3] && band;
    if (!ok) {
        free(band);
        usvc_spline_free(s);
        snprintf(message, size, "waypoints: out of memory for %d rows", n);
        return -1;
    }
    s->n = n;
    for (int i = 0; i <= K; i++) {
        s->knots[i] = t[0];
        s->knots[n + i] = t[n - 1];
    }
    for (int i = (K + 1) / 2; i < n - (K + 1) / 2; i++) s->knots[i + K + 1 - (K + 1) / 2] = t[i];
    for (int i = 0; i < n; i++) {  /* collocation: row i = the basis at t_i */
        double h[K + 1];
        int l = find_interval(s->knots, K, n, t[i]);
        basis(s->knots, t[i], K, l, h);
        for (int a = 0; a <= K; a++) band[(size_t)i * BAND + (size_t)(l - K + a - i + KL)] = h[a];
        s->coef[0][2 * i] = x[i];
        s->coef[0][2 * i + 1] = y[i];
    }
    int status = banded_solve(band, s->coef[0], n);
    free(band);
    if (status != 0) {
        usvc_spline_free(s);
        snprintf(message, size, "waypoints: the collocation matrix is singular; space the waypoint times apart");
        return -1;
    }
    for (int d = 1; d < 4; d++) {  /* scipy's splder: c'_i = (c_{i+1} - c_i) k / (t_{i+k+1} - t_{i+1}) */
        const double *kn = s->knots + (d - 1);
        int k = K - (d - 1);
        for (int i = 0; i < n - d; i++)
            for (int c = 0; c < 2; c++)
                s->coef[d][2 * i + c] = (s->coef[d - 1][2 * (i + 1) + c] - s->coef[d - 1][2 * i + c]) * k
                                        / (kn[i + k + 1] - kn[i + 1]);
    }
    s->t_start = t[0];
    s->t_end = t[n - 1];
    return 0;
}

void usvc_spline_evaluate(const usvc_spline *s, double t, double derivs[8]) {
    if (t <= s->t_start || t >= s->t_end) {
        memset(derivs, 0, 8 * sizeof *derivs);
        value(s->knots, s->coef[0], K, s->n, t <= s->t_start ? s->t_start : s->t_end, derivs);
        return;
    }
    for (int d = 0; d < 4; d++) value(s->knots + d, s->coef[d], K - d, s->n - d, t, derivs + 2 * d);
}

void usvc_spline_free(usvc_spline *s) {
    free(s->knots);
    for (int d = 0; d < 4; d++) free(s->coef[d]);
    memset(s, 0, sizeof *s);
}

static int is_digit(char c) { return c >= '0' && c <= '9'; }

/* Whether [begin, end) (blanks trimmed) is inf, infinity or nan, any case, after an optional sign. */
static int is_special(const char *begin, const char *end) {
    static const char *const words[3] = {"inf", "infinity", "nan"};
    if (begin < end && (*begin == '+' || *begin == '-')) begin++;
    size_t length = (size_t)(end - begin);
    for (int w = 0; w < 3; w++) {
        size_t i = 0;
        while (i < length && words[w][i] && (begin[i] | 0x20) == words[w][i]) i++;
        if (i == length && !words[w][i]) return 1;
    }
    return 0;
}

/* One CSV field as a number: the whole field, surrounding blanks allowed, in the syntax of
 * Python's float() (decimal digits, '.', an exponent, '_' between digits; inf and nan): no
 * hexadecimal (strtod's "0x3"), no NUL byte. */
static int parse_number(const char *begin, const char *end, double *out) {
    char buffer[128];
    while (begin < end && (*begin == ' ' || *begin == '\t')) begin++;
    while (end > begin && (end[-1] == ' ' || end[-1] == '\t' || end[-1] == '\r')) end--;
    if (begin == end || (size_t)(end - begin) >= sizeof buffer) return -1;
    size_t length = 0;
    if (is_special(begin, end)) {
        memcpy(buffer, begin, (size_t)(end - begin));
        length = (size_t)(end - begin);
    } else {
        for (const char *p = begin; p < end; p++) {
            if (*p == '_' && p > begin && is_digit(p[-1]) && p + 1 < end && is_digit(p[1])) continue;
            if (!is_digit(*p) && (*p == '\0' || !strchr("+-.eE", *p))) return -1;
            buffer[length++] = *p;
        }
    }
    buffer[length] = '\0';
    char *stop;
    errno = 0;
    *out = strtod(buffer, &stop);
    return *stop == '\0' && errno != ERANGE ? 0 : -1;
}

/* Split `line` [line, end) (without its newline) in place into `count` fields, [fields[c], ends[c]),
 * as Python's csv module reads a line in its default dialect: a field that starts with '"' is
 * quoted (a ',' in it is data, "" is one '"', text after its closing quote is kept), a '"' elsewhere
 * is data. A quoted field here ends with its line (csv would go on to the next one: no number spans
 * lines). -1 if the line has another number of fields. */
static int split(char *line, char *end, char **fields, char **ends, int count) {
    int found = 0;
    char *out = line, *p = line;  /* unquoting only shortens a field: out never passes p */
    for (;;) {
        if (found == count) return -1;
        fields[found] = out;
        if (p < end && *p == '"') {
            for (p++; p < end; p++) {
                if (*p == '"' && !(p + 1 < end && p[1] == '"')) {
                    p++;
                    break;
                }
                *out++ = *p;
                if (*p == '"') p++;  /* "" */
            }
        }
        while (p < end && *p != ',') *out++ = *p++;
        ends[found++] = out;
        if (p == end) return found == count ? 0 : -1;
        p++;  /* the comma */
    }
}

static void cannot_read(const char *path, char *message, size_t size) {
    snprintf(message, size, "trajectory_file = '%s' cannot be read (%s); give an existing CSV of t,x,y rows", path,
             strerror(errno));
}

/* The text of the regular file `path` (at most USVC_MAX_WAYPOINT_FILE_BYTES; malloc'd,
 * NUL-terminated after *length bytes), or NULL with a message. A FIFO, a device or a folder is
 * refused before a byte is read (reading a FIFO blocks, /dev/zero never ends), as
 * controller/trajectory.py refuses them: the file is opened without blocking and what was opened is
 * checked, so nothing put in its place between a check and the open is read. */
static char *read_file(const char *path, size_t *length, char *message, size_t size) {
    int fd = open(path, O_RDONLY | O_NONBLOCK | O_CLOEXEC);  /* a FIFO opens at once, a device too */
    if (fd < 0) {
        cannot_read(path, message, size);
        return NULL;
    }
    struct stat info;
    if (fstat(fd, &info) != 0 || !S_ISREG(info.st_mode)) {
        snprintf(message, size, "trajectory_file = '%s' is not a file (a folder?); give a CSV of t,x,y rows", path);
        close(fd);
        return NULL;
    }
    const size_t limit = USVC_MAX_WAYPOINT_FILE_BYTES;
    if ((unsigned long long)info.st_size > limit) {  /* controller/trajectory.py's message */
        snprintf(message, size, "%s: the file has %lld bytes, beyond the limit of %zu bytes (%zu MiB); thin the "
                 "waypoints", path, (long long)info.st_size, limit, limit >> 20);
        close(fd);
        return NULL;
    }
    FILE *file = fdopen(fd, "rb");
    if (!file) {
        cannot_read(path, message, size);
        close(fd);
        return NULL;
    }
    size_t expected = (size_t)info.st_size;
    char *text = malloc(expected + 2);
    *length = text ? fread(text, 1, expected + 1, file) : 0;  /* one byte more shows a file that grew */
    int failed = !text || ferror(file) || *length > expected;
    fclose(file);
    if (failed) {
        snprintf(message, size, "%s: could not be read%s", path, *length > expected ? " (it grew while read)" : "");
        free(text);
        return NULL;
    }
    text[*length] = '\0';
    return text;
}

int usvc_spline_from_csv(usvc_spline *s, const char *path, char *message, size_t size) {
    memset(s, 0, sizeof *s);
    size_t length;
    char *text = read_file(path, &length, message, size);
    if (!text) return -1;
    size_t rows_capacity = 1;
    for (size_t i = 0; i < length; i++) rows_capacity += text[i] == '\n';
    double *values = malloc(3 * rows_capacity * sizeof *values);
    if (!values) {
        free(text);
        snprintf(message, size, "%s: out of memory", path);
        return -1;
    }
    int rows = 0, header = 0, status = 0;
    char *start = text;
    if (length >= 3 && memcmp(text, "\xEF\xBB\xBF", 3) == 0) start += 3;  /* a UTF-8 byte-order mark (Excel's "CSV UTF-8") */
    for (char *line = start; line < text + length && status == 0;) {  /* by length: a NUL byte is data */
        char *end = memchr(line, '\n', (size_t)(text + length - line));
        char *next = end ? end + 1 : text + length;
        if (!end) end = text + length;
        char *stop = end;
        while (stop > line && stop[-1] == '\r') stop--;
        if (stop > line) {  /* blank lines are skipped, as Python's csv module does */
            char *fields[3], *ends[3];
            if (!header) {
                static const char *const names[3] = {"t", "x", "y"};
                int good = split(line, stop, fields, ends, 3) == 0;
                for (int c = 0; good && c < 3; c++) {
                    const char *b = fields[c], *e = ends[c];
                    while (b < e && (*b == ' ' || *b == '\t')) b++;
                    while (e > b && (e[-1] == ' ' || e[-1] == '\t')) e--;
                    good = (size_t)(e - b) == 1 && *b == names[c][0];
                }
                if (!good) {
                    /* the line is not echoed: the file may be any file (controller/trajectory.py) */
                    snprintf(message, size, "%s: the first line is not the header: expected exactly t,x,y", path);
                    status = -1;
                }
                header = 1;
            } else {
                int good = split(line, stop, fields, ends, 3) == 0;
                for (int c = 0; good && c < 3; c++)
                    good = parse_number(fields[c], ends[c], &values[3 * rows + c]) == 0;
                if (!good) {
                    snprintf(message, size, "%s: data row %d does not hold three numbers t,x,y", path, rows);
                    status = -1;
                }
                rows++;
            }
        }
        line = next;
    }
    free(text);
    if (status == 0 && !header) {
        snprintf(message, size, "%s: the first line is not the header: expected exactly t,x,y", path);
        status = -1;
    }
    if (status == 0 && rows == 0) {
        snprintf(message, size, "%s: no waypoint rows after the header", path);
        status = -1;
    }
    if (status == 0) {
        double *columns = malloc(3 * (size_t)rows * sizeof *columns);
        if (!columns) {
            snprintf(message, size, "%s: out of memory", path);
            status = -1;
        } else {
            for (int i = 0; i < rows; i++)
                for (int c = 0; c < 3; c++) columns[c * rows + i] = values[3 * i + c];
            status = usvc_spline_fit(s, columns, columns + rows, columns + 2 * rows, rows, message, size);
            free(columns);
        }
    }
    free(values);
    return status;
}
