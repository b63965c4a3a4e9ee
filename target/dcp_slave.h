/* The DCP 1.0 slave state machine around one hosted FMU: registration, configuration by the
 * master's CFG PDUs, initialisation, the soft real-time (SRT) and non-real-time (NRT) operating
 * modes, stop and reset, and the counters of what it dropped. No transport: datagrams come in
 * through dcp_slave_receive and go out through the `send` callback; the clock is the caller's
 * (CLOCK_MONOTONIC nanoseconds, and CLOCK_REALTIME for the master's start times). Nothing is
 * allocated here: the slave is one struct the caller allocates once. */
#ifndef USV_TARGET_DCP_SLAVE_H
#define USV_TARGET_DCP_SLAVE_H

#include <stdint.h>

#include "dcp_pdu.h"
#include "fmu_host.h"

#define DCP_MAX_DATA_IDS 16
#define DCP_MAX_POSITIONS 64

typedef struct {
    uint32_t ip;   /* host order */
    uint16_t port;
} dcp_endpoint;

typedef int (*dcp_send_fn)(void *context, dcp_endpoint to, const uint8_t *pdu, size_t size);

/* one data id's configuration: its positions (input: with the source type) and network */
typedef struct {
    int used;
    uint16_t data_id;
    size_t n;                 /* positions configured (highest + 1) */
    int16_t var[DCP_MAX_POSITIONS];   /* variable index, -1 = gap */
    uint8_t source_type[DCP_MAX_POSITIONS];
    uint8_t scope;
    dcp_endpoint target;      /* outputs: where they go */
    int has_target;
    uint16_t seq;             /* outputs: the last sent; inputs: the last accepted */
    int seq_seen;
} dcp_data;

/* what was dropped or went wrong, by kind */
typedef struct {
    unsigned long short_pdu, unknown_type, bad_length, foreign_sender, wrong_receiver, wrong_sequence,
        not_allowed, nacks, unknown_data_id, stale_data, lost_data, bad_payload, unsupported;
    unsigned long steps, deadline_misses;
    int64_t max_lateness_ns;
} dcp_counters;

typedef struct {
    fmu_model *model;
    fmu_host *fmu;
    dcp_send_fn send;
    void *context;
    uint8_t uuid[16];
    uint16_t control_port;
    /* the session */
    uint8_t state, dcp_id, op_mode, before_computing;
    uint16_t register_seq, last_seq;
    uint16_t error;
    dcp_endpoint master;
    uint32_t numerator, denominator;
    dcp_data inputs[DCP_MAX_DATA_IDS], outputs[DCP_MAX_DATA_IDS];
    uint32_t steps[DCP_MAX_DATA_IDS];    /* CFG_steps, by the data id in steps_id */
    uint16_t steps_id[DCP_MAX_DATA_IDS];
    uint8_t scope_set[DCP_MAX_DATA_IDS]; /* CFG_scope, by the data id in scope_id */
    uint16_t scope_id[DCP_MAX_DATA_IDS];
    uint8_t scope_value[DCP_MAX_DATA_IDS];
    /* parameter values: from the command line (kept) and from CFG_parameter (cleared) */
    uint8_t cli_set[FMU_MAX_VARS], cfg_set[FMU_MAX_VARS];
    fmu_scalar cli_value[FMU_MAX_VARS], cfg_value[FMU_MAX_VARS];
    char cli_text[FMU_MAX_VARS][FMU_STRING_LEN], cfg_text[FMU_MAX_VARS][FMU_STRING_LEN];
    /* the inputs as last received, by variable index */
    fmu_scalar input[FMU_MAX_VARS];
    fmu_scalar scratch[DCP_MAX_POSITIONS];
    /* stepping */
    double time;              /* the FMU's time */
    uint64_t units;           /* time-resolution units stepped since the start */
    uint32_t base_steps;      /* SRT: time-resolution units per FMU step */
    int64_t start_ns;         /* SRT: CLOCK_MONOTONIC of step 0 */
    uint64_t k;               /* SRT: steps done since start */
    int in_initialization;
    dcp_counters count;
    uint8_t out[DCP_MAX_PDU];
} dcp_slave;

void dcp_slave_init(dcp_slave *s, fmu_model *model, fmu_host *fmu, uint16_t control_port, dcp_send_fn send,
                    void *context);

/* a parameter value given on the command line, applied at every STC_configure; 0, or -1 with
 * the reason in err */
int dcp_slave_set(dcp_slave *s, const char *name, const char *value, char *err, size_t err_size);

/* one datagram from `from`; now_ns: CLOCK_MONOTONIC, epoch_ns: CLOCK_REALTIME */
void dcp_slave_receive(dcp_slave *s, const uint8_t *datagram, size_t size, dcp_endpoint from, int64_t now_ns,
                       int64_t epoch_ns);

/* SRT: the CLOCK_MONOTONIC time of the next step, or -1 if none is due */
int64_t dcp_slave_next_step_ns(const dcp_slave *s);

/* SRT: run the steps due at now_ns */
void dcp_slave_tick(dcp_slave *s, int64_t now_ns);

/* print the counters to stderr */
void dcp_slave_report(const dcp_slave *s);

#endif
