/* Sizing, saving, checking and restoring a component's state by its table (state_table.h). */
#include "state_table.h"

#include <limits.h>
#include <math.h>
#include <stdio.h>

#define DOUBLE_COUNT_MAX 9007199254740992.0  /* 2^53 */
#if LONG_MAX > 9007199254740992
#define LONG_COUNT_MAX DOUBLE_COUNT_MAX
#else
#define LONG_COUNT_MAX ((double)LONG_MAX)
#endif

typedef enum { SIZE, SAVE, CHECK, RESTORE } operation;

typedef struct {
    operation op;
    double *out;           /* SAVE */
    const double *in;      /* CHECK, RESTORE */
    size_t at;             /* values passed */
    char *name;            /* CHECK: the field's name, from its outermost part's */
    size_t size;
} cursor;

/* The largest count the member's type holds that a double carries exactly (a larger value, 1e300
 * say, would be undefined behaviour when cast). */
static double count_max(usvc_state_type type) {
    return type == USVC_STATE_INT ? (double)INT_MAX : type == USVC_STATE_LONG ? LONG_COUNT_MAX : DOUBLE_COUNT_MAX;
}

static double member_real(const void *component, size_t offset) {
    return *(const double *)((const char *)component + offset);
}

static int admissible(const usvc_state_field *f, const void *component, double v) {
    switch (f->check) {
    case USVC_STATE_FINITE: return isfinite(v);
    case USVC_STATE_ANY: return !isinf(v);
    case USVC_STATE_NONNEGATIVE: return isfinite(v) && v >= 0.0;
    case USVC_STATE_POSITIVE: return isfinite(v) && v > 0.0;
    case USVC_STATE_FLAG: return v == 0.0 || v == 1.0;
    case USVC_STATE_COUNT: return v >= 0.0 && v <= count_max(f->type) && v == floor(v);
    case USVC_STATE_BOUNDED: return isfinite(v) && v >= f->lo && v <= f->hi;
    case USVC_STATE_BOUNDED_BY:
        return isfinite(v) && v >= member_real(component, f->lo_at) && v <= member_real(component, f->hi_at);
    }
    return 0;
}

/* Value i of field f. */
static double value(const usvc_state_field *f, const void *component, size_t i) {
    if (f->get) return f->get(component);
    const char *at = (const char *)component + f->offset;
    switch (f->type) {
    case USVC_STATE_INT: return (double)((const int *)at)[i];
    case USVC_STATE_LONG: return (double)((const long *)at)[i];
    case USVC_STATE_DOUBLE: break;
    }
    return (f->indirect ? *(const double *const *)at : (const double *)at)[i];
}

/* Set value i of field f; component is the restore's own (not const) object. */
static void store(const usvc_state_field *f, const void *component, size_t i, double v) {
    if (f->set) {
        f->set((void *)component, v);
        return;
    }
    char *at = (char *)component + f->offset;
    switch (f->type) {
    case USVC_STATE_INT: ((int *)at)[i] = (int)v; return;
    case USVC_STATE_LONG: ((long *)at)[i] = (long)v; return;
    case USVC_STATE_DOUBLE: break;
    }
    (f->indirect ? *(double **)at : (double *)at)[i] = v;
}

/* Traverse table t of component, its name so far `length` characters of w->name; 0, or -1 at the
 * first inadmissible value (CHECK), its field's name in w->name. */
static int traverse(const usvc_state_table *t, const void *component, cursor *w, size_t length) {
    for (size_t k = 0; k < t->n; k++) {
        const usvc_state_field *f = &t->fields[k];
        if (f->present && !f->present(component)) continue;
        size_t named = length;
        if (w->op == CHECK && length + 1 < w->size) {
            int n = snprintf(w->name + length, w->size - length, "%s%s", length ? " " : "", f->name);
            named = n < 0 ? length : length + (size_t)n;
            if (named >= w->size) named = w->size - 1;  /* truncated */
        }
        if (f->table) {
            if (traverse(f->table, (const char *)component + f->offset, w, named) != 0) return -1;
            continue;
        }
        size_t n = f->length ? f->length(component) : f->count;
        for (size_t i = 0; i < n; i++, w->at++) {
            switch (w->op) {
            case SIZE: break;
            case SAVE: w->out[w->at] = value(f, component, i); break;
            case CHECK:
                if (!admissible(f, component, w->in[w->at])) return -1;
                break;
            case RESTORE: store(f, component, i, w->in[w->at]); break;
            }
        }
    }
    return 0;
}

size_t usvc_state_table_size(const usvc_state_table *table, const void *component) {
    cursor w = {.op = SIZE};
    traverse(table, component, &w, 0);
    return w.at;
}

void usvc_state_table_save(const usvc_state_table *table, const void *component, double *state) {
    cursor w = {.op = SAVE, .out = state};
    traverse(table, component, &w, 0);
}

int usvc_state_table_check(const usvc_state_table *table, const void *component, const double *state, char *name,
                           size_t size) {
    cursor w = {.op = CHECK, .in = state, .name = name, .size = size};
    if (size) name[0] = '\0';
    if (traverse(table, component, &w, 0) != 0) return -1;
    if (size) name[0] = '\0';
    return 0;
}

void usvc_state_table_restore(const usvc_state_table *table, void *component, const double *state) {
    cursor w = {.op = RESTORE, .in = state};
    traverse(table, component, &w, 0);
}
