/* The controller's FMU state as tables of fields (docs/fmu_state.md): each component names the
 * members that are its state, in the order of the serialized state, in one static const table
 * at the end of its .c file; one routine sizes, saves, checks and restores a component by its
 * table, a component's table holding its parts' tables. A new state field is one line. */
#ifndef USVC_STATE_TABLE_H
#define USVC_STATE_TABLE_H

#include <stddef.h>

/* The C type of a field's member (a double by default). */
typedef enum { USVC_STATE_DOUBLE, USVC_STATE_INT, USVC_STATE_LONG } usvc_state_type;

/* What every loaded value of a field must be. */
typedef enum {
    USVC_STATE_FINITE,       /* finite */
    USVC_STATE_ANY,          /* not infinite: NaN stands for "none yet" */
    USVC_STATE_NONNEGATIVE,  /* finite, >= 0 */
    USVC_STATE_POSITIVE,     /* finite, > 0 */
    USVC_STATE_FLAG,         /* 0 or 1 */
    USVC_STATE_COUNT,        /* a whole number >= 0 that the member's type holds: at most INT_MAX for an int,
                                and for a long or a double the largest a double carries exactly (2^53) */
    USVC_STATE_BOUNDED,      /* in [lo, hi] */
    USVC_STATE_BOUNDED_BY    /* between the component's double members at lo_at and hi_at (parameters) */
} usvc_state_check;

typedef struct usvc_state_table usvc_state_table;

/* One line of a table; what is not given is zero: a double, count values in the member itself. */
typedef struct {
    const char *name;        /* of the member, as a refused state's message names it (after its component's) */
    size_t offset;           /* offsetof the member in the component's struct */
    size_t count;            /* values (an array's length), unless `length` gives them */
    usvc_state_check check;
    usvc_state_type type;
    int indirect;            /* the member is a double * to the values */
    size_t (*length)(const void *component);  /* the values, where the component's size sets them */
    double lo, hi;                            /* USVC_STATE_BOUNDED */
    size_t lo_at, hi_at;                      /* USVC_STATE_BOUNDED_BY: offsetof the bounds */
    const usvc_state_table *table;            /* the member is a part with this table (name and offset used) */
    int (*present)(const void *component);    /* the field is in the state only where this is nonzero */
    double (*get)(const void *component);     /* a value (count 1) not held in the member as it is: */
    void (*set)(void *component, double value);  /* saved by get, restored by set (either: else the member) */
} usvc_state_field;

struct usvc_state_table {
    const usvc_state_field *fields;
    size_t n;
};

#define USVC_STATE_TABLE(fields) {(fields), sizeof(fields) / sizeof((fields)[0])}

/* The start of a line: member `member` of struct `type`, named as it is. */
#define USVC_STATE_FIELD(type, member, n, kind) .name = #member, .offset = offsetof(type, member), .count = (n), \
                                                .check = (kind)
#define USVC_STATE_PART(type, member, part_table) .name = #member, .offset = offsetof(type, member), \
                                                  .table = (part_table)

/* The number of doubles of the state of `component` (its table `table`). */
size_t usvc_state_table_size(const usvc_state_table *table, const void *component);

/* Write the state into state (usvc_state_table_size values). */
void usvc_state_table_save(const usvc_state_table *table, const void *component, double *state);

/* 0 if every value of state (usvc_state_table_size of them) is admissible for its field, else -1 with
 * the first inadmissible one's name ("<part> ... <field>", cut to size bytes) in name; empty if 0.
 * Changes nothing. */
int usvc_state_table_check(const usvc_state_table *table, const void *component, const double *state, char *name,
                           size_t size);

/* Copy a checked state into component. */
void usvc_state_table_restore(const usvc_state_table *table, void *component, const double *state);

#endif
