/* The DCP 1.0 slave state machine (dcp_slave.h). Checks in the order of the standard: a
 * datagram must decode (type, length), and a control PDU come from the registered master and be
 * addressed to this slave's dcp id: else it is dropped (counted, logged). Then it must carry the
 * next sequence id and, for STC_*, the slave's state, be allowed in that state and have valid
 * content: else the master gets RSP_nack with the error code. */
#include "dcp_slave.h"

#include <stddef.h>
#include <stdio.h>
#include <string.h>

#include "slave_description.h"

#define LOG_FIRST 10    /* drops of one kind logged one by one, then one line in LOG_EVERY */
#define LOG_EVERY 1000

static void dropped(unsigned long *counter, const char *what, dcp_endpoint from) {
    ++*counter;
    if (*counter <= LOG_FIRST || *counter % LOG_EVERY == 0)
        fprintf(stderr, "usv-target: dropped a datagram from %u.%u.%u.%u:%u: %s (%lu so far)\n", from.ip >> 24,
                (from.ip >> 16) & 255, (from.ip >> 8) & 255, from.ip & 255, (unsigned)from.port, what, *counter);
}

static void send_to_master(dcp_slave *s, const uint8_t *pdu, size_t size) { s->send(s->context, s->master, pdu, size); }

static void set_state(dcp_slave *s, uint8_t state) {
    s->state = state;
    printf("state %s\n", dcp_state_name(state));
    fflush(stdout);
    uint8_t pdu[3];
    send_to_master(s, pdu, dcp_ntf_state_changed(pdu, s->dcp_id, state));
}

static void ack(dcp_slave *s, const dcp_pdu *p) {
    uint8_t pdu[8];
    send_to_master(s, pdu, dcp_rsp_ack(pdu, p->seq, s->dcp_id));
}

static void nack(dcp_slave *s, const dcp_pdu *p, uint16_t error) {
    uint8_t pdu[8];
    s->count.nacks++;
    if (s->count.nacks <= LOG_FIRST || s->count.nacks % LOG_EVERY == 0)
        fprintf(stderr, "usv-target: RSP_nack to %s (seq %u) in %s: error 0x%04x\n", dcp_type_name(p->type),
                (unsigned)p->seq, dcp_state_name(s->state), (unsigned)error);
    send_to_master(s, pdu, dcp_rsp_nack(pdu, p->seq, s->dcp_id, (uint16_t)(s->last_seq + 1), error));
}

/* --------------------------------------------------------------- configuration */

static void clear_configuration(dcp_slave *s) {
    memset(s->inputs, 0, sizeof s->inputs);
    memset(s->outputs, 0, sizeof s->outputs);
    memset(s->steps, 0, sizeof s->steps);
    memset(s->scope_set, 0, sizeof s->scope_set);
    memset(s->cfg_set, 0, sizeof s->cfg_set);
    s->numerator = TARGET_TIME_RES_NUMERATOR;
    s->denominator = TARGET_TIME_RES_DENOMINATOR;
}

void dcp_slave_init(dcp_slave *s, fmu_model *model, fmu_host *fmu, uint16_t control_port, dcp_send_fn send,
                    void *context) {
    memset(s, 0, sizeof *s);
    s->model = model;
    s->fmu = fmu;
    s->control_port = control_port;
    s->send = send;
    s->context = context;
    char text[37];
    slave_uuid(model, text, s->uuid);
    clear_configuration(s);
    s->state = ALIVE;
}

int dcp_slave_set(dcp_slave *s, const char *name, const char *value, char *err, size_t err_size) {
    fmu_var *v = fmu_model_find(s->model, name);
    if (!v || v->causality != C_PARAMETER) {
        snprintf(err, err_size, "--set %s: the FMU has no parameter %s (see its slave description)", name, name);
        return -1;
    }
    size_t i = (size_t)(v - s->model->vars);
    if (fmu_parse_value(v, value, &s->cli_value[i]) || strlen(value) >= sizeof s->cli_text[i]) {
        snprintf(err, err_size, "--set %s=%s: not a valid %s value", name, value,
                 fmu_type_name(v->type, s->model->fmi_version));
        return -1;
    }
    strcpy(s->cli_text[i], value);
    s->cli_set[i] = 1;
    return 0;
}

/* the slot of data id `id` in table (created if `create`), or NULL */
static dcp_data *slot(dcp_data *table, uint16_t id, int create) {
    dcp_data *free_slot = NULL;
    for (int i = 0; i < DCP_MAX_DATA_IDS; i++) {
        if (table[i].used && table[i].data_id == id) return &table[i];
        if (!table[i].used && !free_slot) free_slot = &table[i];
    }
    if (!create || !free_slot) return NULL;
    memset(free_slot, 0, sizeof *free_slot);
    free_slot->used = 1;
    free_slot->data_id = id;
    for (int k = 0; k < DCP_MAX_POSITIONS; k++) free_slot->var[k] = -1;
    return free_slot;
}

static uint32_t steps_of(const dcp_slave *s, uint16_t id) {
    for (int i = 0; i < DCP_MAX_DATA_IDS; i++)
        if (s->steps[i] && s->steps_id[i] == id) return s->steps[i];
    return 0;
}

static uint8_t scope_of(const dcp_slave *s, uint16_t id) {
    for (int i = 0; i < DCP_MAX_DATA_IDS; i++)
        if (s->scope_set[i] && s->scope_id[i] == id) return (uint8_t)s->scope_value[i];
    return SCOPE_INIT_RUN_NRT;
}

static fmu_var *by_dcp_vr(dcp_slave *s, uint64_t vr, int *index) {
    for (size_t i = 0; i < s->model->n_vars; i++) {
        if (s->model->vars[i].dcp_vr == vr) { *index = (int)i; return &s->model->vars[i]; }
    }
    return NULL;
}

static int numeric_type(uint8_t t) { return t <= DT_FLOAT64; }
static int integer_type(uint8_t t) { return t <= DT_INT64; }

/* whether values of DCP type `t` can be written into variable v */
static int compatible(const fmu_var *v, uint8_t t) {
    switch (v->type) {
    case VT_REAL: return numeric_type(t);
    case VT_INTEGER: case VT_BOOLEAN: return integer_type(t);
    default: return t == DT_STRING;
    }
}

/* Read one value of DCP type t at p (at most `left` bytes) into *value as v's type; the bytes
 * used, or -1 if short or out of v's range. */
static long read_value(const fmu_var *v, uint8_t t, const uint8_t *p, size_t left, fmu_scalar *value) {
    int size = dcp_type_size(t);
    if (size <= 0 || (size_t)size > left) return -1;
    int64_t i = 0;
    double x = 0;
    switch (t) {
    case DT_UINT8: i = p[0]; break;
    case DT_UINT16: i = dcp_get_u16(p); break;
    case DT_UINT32: i = dcp_get_u32(p); break;
    case DT_UINT64: { uint64_t u = dcp_get_u64(p); if (u > INT64_MAX) return -1; i = (int64_t)u; break; }
    case DT_INT8: i = (int8_t)p[0]; break;
    case DT_INT16: i = (int16_t)dcp_get_u16(p); break;
    case DT_INT32: i = (int32_t)dcp_get_u32(p); break;
    case DT_INT64: i = (int64_t)dcp_get_u64(p); break;
    case DT_FLOAT32: { uint32_t u = dcp_get_u32(p); float f; memcpy(&f, &u, 4); x = f; break; }
    default: { uint64_t u = dcp_get_u64(p); memcpy(&x, &u, 8); break; }
    }
    if (t != DT_FLOAT32 && t != DT_FLOAT64) x = (double)i;
    switch (v->type) {
    case VT_REAL: value->real = x; break;
    case VT_INTEGER: if (i < INT32_MIN || i > INT32_MAX) return -1; value->integer = (int32_t)i; break;
    default: value->boolean = i != 0; break;
    }
    return size;
}

/* CFG_input / CFG_output: the variable p->vr (of `causality`) at position p->pos of data id
 * p->data_id in `table`; the data set it went into, or NULL after the NACK. */
static dcp_data *cfg_position(dcp_slave *s, const dcp_pdu *p, dcp_data *table, int causality) {
    int index = -1;
    fmu_var *v = by_dcp_vr(s, p->vr, &index);
    if (!v || v->causality != causality) { nack(s, p, ERR_INVALID_VALUE_REFERENCE); return NULL; }
    if (causality == C_INPUT && (v->type == VT_STRING || !compatible(v, p->data_type))) {
        nack(s, p, ERR_INVALID_SOURCE_DATA_TYPE);
        return NULL;
    }
    dcp_data *d = p->pos < DCP_MAX_POSITIONS ? slot(table, p->data_id, 1) : NULL;
    if (!d) { nack(s, p, ERR_INVALID_PAYLOAD); return NULL; } /* more positions or data ids than the target holds */
    d->var[p->pos] = (int16_t)index;
    if (p->pos >= d->n) d->n = (size_t)p->pos + 1;
    return d;
}

static void cfg_input(dcp_slave *s, const dcp_pdu *p) {
    dcp_data *d = cfg_position(s, p, s->inputs, C_INPUT);
    if (!d) return;
    d->source_type[p->pos] = p->data_type;
    ack(s, p);
}

static void cfg_output(dcp_slave *s, const dcp_pdu *p) {
    if (cfg_position(s, p, s->outputs, C_OUTPUT)) ack(s, p);
}

static void cfg_parameter(dcp_slave *s, const dcp_pdu *p) {
    int index = -1;
    fmu_var *v = by_dcp_vr(s, p->vr, &index);
    if (!v || v->causality != C_PARAMETER) { nack(s, p, ERR_INVALID_VALUE_REFERENCE); return; }
    if (!compatible(v, p->data_type)) { nack(s, p, ERR_INVALID_SOURCE_DATA_TYPE); return; }
    if (v->type == VT_STRING) {
        uint32_t n = p->payload_size >= 4 ? dcp_get_u32(p->payload) : UINT32_MAX;
        if (n == UINT32_MAX || p->payload_size != 4 + (size_t)n || n >= sizeof s->cfg_text[index] ||
            memchr(p->payload + 4, '\0', n)) {
            nack(s, p, ERR_INVALID_PAYLOAD);
            return;
        }
        memcpy(s->cfg_text[index], p->payload + 4, n);
        s->cfg_text[index][n] = '\0';
    } else if (read_value(v, p->data_type, p->payload, p->payload_size, &s->cfg_value[index]) !=
               (long)p->payload_size) {
        nack(s, p, ERR_INVALID_PAYLOAD);
        return;
    }
    s->cfg_set[index] = 1;
    ack(s, p);
}

static void cfg_network(dcp_slave *s, const dcp_pdu *p) {
    if (p->transport != DCP_TRANSPORT_UDP_IPV4) { nack(s, p, ERR_INVALID_TRANSPORT_PROTOCOL); return; }
    if (p->type == CFG_SOURCE_NETWORK_INFORMATION) {
        /* inputs arrive on the control port: the one port of the slave description */
        if (p->port != s->control_port) { nack(s, p, ERR_INVALID_NETWORK_INFORMATION); return; }
        if (!slot(s->inputs, p->data_id, 1)) { nack(s, p, ERR_INVALID_PAYLOAD); return; }
        ack(s, p);
        return;
    }
    dcp_data *d = slot(s->outputs, p->data_id, 1);
    if (!d) { nack(s, p, ERR_INVALID_PAYLOAD); return; }
    if (p->port == 0 || p->ip == 0) { nack(s, p, ERR_INVALID_NETWORK_INFORMATION); return; }
    d->target = (dcp_endpoint){p->ip, p->port};
    d->has_target = 1;
    ack(s, p);
}

/* the error of an incomplete configuration at STC_prepare, or ERR_NONE; sets base_steps */
static uint16_t check_configuration(dcp_slave *s) {
    uint32_t base = 0;
    for (int i = 0; i < DCP_MAX_DATA_IDS; i++) {
        const dcp_data *in = &s->inputs[i], *out = &s->outputs[i];
        if (in->used)
            for (size_t k = 0; k < in->n; k++)
                if (in->var[k] < 0) return ERR_INCOMPLETE_CONFIG_GAP_INPUT_POS;
        if (!out->used) continue;
        if (out->n == 0) return ERR_INCOMPLETE_CONFIG_GAP_OUTPUT_POS;
        for (size_t k = 0; k < out->n; k++)
            if (out->var[k] < 0) return ERR_INCOMPLETE_CONFIG_GAP_OUTPUT_POS;
        if (!out->has_target) return ERR_INCOMPLETE_CONFIG_NW_INFO_OUTPUT;
        uint32_t steps = steps_of(s, out->data_id);
        if (s->op_mode != OP_NRT && steps == 0) return ERR_INCOMPLETE_CONFIG_STEPS;
        if (steps && (base == 0 || steps < base)) base = steps;
    }
    for (int i = 0; i < DCP_MAX_DATA_IDS; i++) /* one FMU step serves every output: multiples of the least */
        if (s->outputs[i].used && base && steps_of(s, s->outputs[i].data_id) % base) return ERR_INVALID_STEPS;
    if (base == 0) { /* no output: the FMU's default step */
        double steps = s->model->step_size * s->denominator / s->numerator;
        base = steps >= 1 ? (uint32_t)(steps + 0.5) : 1;
    }
    s->base_steps = base;
    return ERR_NONE;
}

/* ------------------------------------------------------------------ the FMU */

static void fmu_failed(dcp_slave *s, const char *what) {
    fprintf(stderr, "usv-target: the FMU failed in %s; the master may STC_reset\n", what);
    s->error = ERR_PROTOCOL_ERROR_GENERIC;
    set_state(s, ERROR_HANDLING);
    fmu_free_instance(s->fmu);
    s->in_initialization = 0;
    set_state(s, ERROR_RESOLVED);
}

static int apply_parameters(dcp_slave *s) {
    for (size_t i = 0; i < s->model->n_vars; i++) {
        const fmu_var *v = &s->model->vars[i];
        for (int pass = 0; pass < 2; pass++) {
            const uint8_t *set = pass ? s->cfg_set : s->cli_set;
            if (!set[i]) continue;
            int rc = v->type == VT_STRING ? fmu_set_string(s->fmu, v, pass ? s->cfg_text[i] : s->cli_text[i])
                                          : fmu_set(s->fmu, v, pass ? &s->cfg_value[i] : &s->cli_value[i]);
            if (rc) {
                fprintf(stderr, "usv-target: the FMU rejected parameter %s\n", v->name);
                return -1;
            }
        }
    }
    return 0;
}

static int apply_inputs(dcp_slave *s) {
    for (int i = 0; i < DCP_MAX_DATA_IDS; i++) {
        const dcp_data *d = &s->inputs[i];
        if (!d->used) continue;
        for (size_t k = 0; k < d->n; k++)
            if (fmu_set(s->fmu, &s->model->vars[d->var[k]], &s->input[d->var[k]])) return -1;
    }
    return 0;
}

/* encode and send the outputs of data ids whose scope includes `initialization` (1) or the run
 * (0), and, in SRT, whose steps divide the step just done */
static int send_outputs(dcp_slave *s, int initialization) {
    for (int i = 0; i < DCP_MAX_DATA_IDS; i++) {
        dcp_data *d = &s->outputs[i];
        if (!d->used) continue;
        uint8_t scope = scope_of(s, d->data_id);
        if (scope == (initialization ? SCOPE_RUN_NRT : SCOPE_INIT)) continue;
        if (!initialization && s->op_mode != OP_NRT) {
            uint32_t every = steps_of(s, d->data_id) / s->base_steps;
            if (every > 1 && s->k % every) continue;
        }
        size_t n = dcp_dat_header(s->out, (uint16_t)(d->seq + 1), d->data_id);
        for (size_t k = 0; k < d->n; k++) {
            const fmu_var *v = &s->model->vars[d->var[k]];
            fmu_scalar x;
            if (v->type == VT_STRING) {
                const char *text = "";
                if (fmu_get_string(s->fmu, v, &text)) return -1;
                size_t len = strlen(text);
                if (n + 4 + len > sizeof s->out) return -1;
                dcp_put_u32(s->out + n, (uint32_t)len);
                memcpy(s->out + n + 4, text, len);
                n += 4 + len;
                continue;
            }
            if (fmu_get(s->fmu, v, &x) || n + 8 > sizeof s->out) return -1;
            if (v->type == VT_REAL) {
                uint64_t bits;
                memcpy(&bits, &x.real, 8);
                dcp_put_u64(s->out + n, bits);
                n += 8;
            } else if (v->type == VT_INTEGER) {
                dcp_put_u32(s->out + n, (uint32_t)x.integer);
                n += 4;
            } else {
                s->out[n++] = x.boolean ? 1 : 0;
            }
        }
        d->seq++;
        s->send(s->context, d->target, s->out, n);
    }
    return 0;
}

static int step(dcp_slave *s, uint32_t steps) {
    double h = (double)steps * s->numerator / s->denominator;
    if (apply_inputs(s) || fmu_do_step(s->fmu, s->time, h)) return -1;
    s->count.steps++;
    s->units += steps; /* the time from whole resolution units, not a sum of rounded steps */
    s->time = s->model->start_time + (double)s->units * s->numerator / s->denominator;
    return 0;
}

/* --------------------------------------------------------------- state changes */

static void stc(dcp_slave *s, const dcp_pdu *p, int64_t now_ns, int64_t epoch_ns) {
    switch (p->type) {
    case STC_DEREGISTER:
        ack(s, p);
        fmu_free_instance(s->fmu);
        clear_configuration(s);
        set_state(s, ALIVE);
        s->dcp_id = 0;
        s->master = (dcp_endpoint){0, 0};
        return;
    case STC_PREPARE: {
        uint16_t error = check_configuration(s);
        if (error) { nack(s, p, error); return; }
        ack(s, p);
        set_state(s, PREPARING);
        set_state(s, PREPARED);
        return;
    }
    case STC_CONFIGURE:
        ack(s, p);
        set_state(s, CONFIGURING);
        for (size_t i = 0; i < s->model->n_vars; i++) s->input[i] = s->model->vars[i].start;
        for (int i = 0; i < DCP_MAX_DATA_IDS; i++) { s->inputs[i].seq_seen = 0; s->outputs[i].seq = 0; }
        memset(&s->count.steps, 0, sizeof s->count - offsetof(dcp_counters, steps));
        s->time = s->model->start_time;
        s->units = 0;
        if (fmu_instantiate(s->fmu, s->model->identifier) || apply_parameters(s)) { fmu_failed(s, "STC_configure"); return; }
        s->in_initialization = 1;
        set_state(s, CONFIGURED);
        return;
    case STC_INITIALIZE:
        ack(s, p);
        set_state(s, INITIALIZING);
        if (apply_inputs(s)) { fmu_failed(s, "STC_initialize"); return; }
        set_state(s, INITIALIZED);
        return;
    case STC_SEND_OUTPUTS:
        ack(s, p);
        if (s->state == INITIALIZED) {
            set_state(s, SENDING_I);
            if (send_outputs(s, 1)) { fmu_failed(s, "STC_send_outputs"); return; }
            set_state(s, CONFIGURED);
        } else {
            set_state(s, SENDING_D);
            if (send_outputs(s, 0)) { fmu_failed(s, "STC_send_outputs"); return; }
            set_state(s, s->before_computing);
        }
        return;
    case STC_RUN:
        if (s->state == CONFIGURED) {
            ack(s, p);
            set_state(s, SYNCHRONIZING);
            if (s->in_initialization && fmu_exit_initialization(s->fmu)) { fmu_failed(s, "STC_run"); return; }
            s->in_initialization = 0;
            set_state(s, SYNCHRONIZED); /* one FMU: nothing to synchronise with */
            return;
        }
        if (s->op_mode != OP_NRT) {
            /* the first step at start_time (seconds since the epoch; 0 or past: now) */
            int64_t delay = p->start_time ? p->start_time * 1000000000LL - epoch_ns : 0;
            if (delay > 3600LL * 1000000000LL) { nack(s, p, ERR_INVALID_START_TIME); return; }
            s->start_ns = now_ns + (delay > 0 ? delay : 0);
            s->k = 0;
        }
        ack(s, p);
        set_state(s, RUNNING);
        return;
    case STC_DO_STEP:
        if (s->op_mode != OP_NRT) { nack(s, p, ERR_NOT_SUPPORTED_PDU); return; }
        if (p->steps == 0) { nack(s, p, ERR_INVALID_STEPS); return; }
        ack(s, p);
        s->before_computing = s->state;
        set_state(s, COMPUTING);
        if (step(s, p->steps)) { fmu_failed(s, "STC_do_step"); return; }
        set_state(s, COMPUTED);
        return;
    case STC_STOP:
        ack(s, p);
        set_state(s, STOPPING);
        if (fmu_instantiated(s->fmu)) {
            if (s->in_initialization) fmu_exit_initialization(s->fmu);
            fmu_terminate(s->fmu);
        }
        s->in_initialization = 0;
        dcp_slave_report(s);
        set_state(s, STOPPED);
        return;
    case STC_RESET:
        ack(s, p);
        fmu_free_instance(s->fmu);
        clear_configuration(s);
        s->last_seq = s->register_seq; /* the sequence restarts after the register, as after CFG_clear */
        s->error = 0;
        set_state(s, CONFIGURATION);
        return;
    default:
        return;
    }
}

/* whether a control PDU of `type` is allowed in `state` */
static int allowed(uint8_t type, uint8_t state) {
    switch (type) {
    case STC_REGISTER: return state == ALIVE;
    case STC_DEREGISTER: return state == CONFIGURATION || state == STOPPED || state == ERROR_RESOLVED;
    case STC_PREPARE: return state == CONFIGURATION;
    case STC_CONFIGURE: return state == PREPARED;
    case STC_INITIALIZE: return state == CONFIGURED;
    case STC_SEND_OUTPUTS: return state == INITIALIZED || state == COMPUTED;
    case STC_RUN: return state == CONFIGURED || state == SYNCHRONIZED;
    case STC_DO_STEP: return state == SYNCHRONIZED || state == RUNNING;
    case STC_STOP: return state >= CONFIGURED && state <= SENDING_D;
    case STC_RESET: return state == STOPPED || state == ERROR_RESOLVED;
    case INF_STATE: case INF_ERROR: return 1;
    default: return state == CONFIGURATION; /* CFG_* */
    }
}

static void control(dcp_slave *s, const dcp_pdu *p, dcp_endpoint from, int64_t now_ns, int64_t epoch_ns) {
    uint8_t pdu[8];
    if (s->state == ALIVE) {
        if (p->type == INF_STATE) { s->send(s->context, from, pdu, dcp_rsp_state_ack(pdu, p->seq, p->receiver, ALIVE)); return; }
        if (p->type == INF_ERROR) { s->send(s->context, from, pdu, dcp_rsp_error_ack(pdu, p->seq, p->receiver, s->error)); return; }
        if (p->type != STC_REGISTER) { dropped(&s->count.not_allowed, "not STC_register while ALIVE", from); return; }
        uint16_t error = p->state_id != ALIVE ? ERR_INVALID_STATE_ID
                         : memcmp(p->uuid, s->uuid, 16) ? ERR_INVALID_UUID
                         : p->op_mode != OP_SRT && p->op_mode != OP_NRT ? ERR_INVALID_OP_MODE
                         : p->major != 1 ? ERR_INVALID_MAJOR_VERSION
                         : p->minor != 0 ? ERR_INVALID_MINOR_VERSION : ERR_NONE;
        if (error) {
            s->count.nacks++;
            fprintf(stderr, "usv-target: STC_register refused: error 0x%04x\n", (unsigned)error);
            s->send(s->context, from, pdu, dcp_rsp_nack(pdu, p->seq, p->receiver, (uint16_t)(p->seq + 1), error));
            return;
        }
        s->master = from;
        s->dcp_id = p->receiver;
        s->op_mode = p->op_mode;
        s->register_seq = s->last_seq = p->seq;
        ack(s, p);
        printf("master %u.%u.%u.%u:%u, dcp id %u, %s\n", from.ip >> 24, (from.ip >> 16) & 255, (from.ip >> 8) & 255,
               from.ip & 255, (unsigned)from.port, (unsigned)s->dcp_id, p->op_mode == OP_NRT ? "NRT" : "SRT");
        set_state(s, CONFIGURATION);
        return;
    }
    if (from.ip != s->master.ip || from.port != s->master.port) {
        dropped(&s->count.foreign_sender, "a control PDU not from the master", from);
        return;
    }
    if (p->receiver != s->dcp_id) { dropped(&s->count.wrong_receiver, "addressed to another dcp id", from); return; }
    if (p->seq != (uint16_t)(s->last_seq + 1)) {
        s->count.wrong_sequence++;
        nack(s, p, ERR_INVALID_SEQUENCE_ID);
        return;
    }
    s->last_seq = p->seq;
    int is_stc = p->type >= STC_REGISTER && p->type <= STC_RESET;
    if (is_stc && p->state_id != s->state) { nack(s, p, ERR_INVALID_STATE_ID); return; }
    if (!allowed(p->type, s->state)) {
        s->count.not_allowed++;
        nack(s, p, ERR_PDU_NOT_ALLOWED_IN_THIS_STATE);
        return;
    }
    if (is_stc) { stc(s, p, now_ns, epoch_ns); return; }
    switch (p->type) {
    case INF_STATE: send_to_master(s, pdu, dcp_rsp_state_ack(pdu, p->seq, s->dcp_id, s->state)); return;
    case INF_ERROR: send_to_master(s, pdu, dcp_rsp_error_ack(pdu, p->seq, s->dcp_id, s->error)); return;
    case CFG_TIME_RES:
        if (p->numerator == 0 || p->denominator == 0) { nack(s, p, ERR_INVALID_TIME_RESOLUTION); return; }
        s->numerator = p->numerator;
        s->denominator = p->denominator;
        ack(s, p);
        return;
    case CFG_STEPS:
        if (p->steps == 0) { nack(s, p, ERR_INVALID_STEPS); return; }
        for (int i = 0; i < DCP_MAX_DATA_IDS; i++) {
            if (s->steps[i] == 0 || s->steps_id[i] == p->data_id) {
                s->steps_id[i] = p->data_id;
                s->steps[i] = p->steps;
                ack(s, p);
                return;
            }
        }
        nack(s, p, ERR_INVALID_STEPS);
        return;
    case CFG_SCOPE:
        if (p->scope > SCOPE_RUN_NRT) { nack(s, p, ERR_INVALID_SCOPE); return; }
        for (int i = 0; i < DCP_MAX_DATA_IDS; i++) {
            if (!s->scope_set[i] || s->scope_id[i] == p->data_id) {
                s->scope_set[i] = 1;
                s->scope_id[i] = p->data_id;
                s->scope_value[i] = p->scope;
                ack(s, p);
                return;
            }
        }
        nack(s, p, ERR_INVALID_SCOPE);
        return;
    case CFG_INPUT: cfg_input(s, p); return;
    case CFG_OUTPUT: cfg_output(s, p); return;
    case CFG_PARAMETER: cfg_parameter(s, p); return;
    case CFG_TARGET_NETWORK_INFORMATION: case CFG_SOURCE_NETWORK_INFORMATION: cfg_network(s, p); return;
    case CFG_CLEAR:
        clear_configuration(s);
        ack(s, p);
        s->last_seq = s->register_seq;
        return;
    default: /* CFG_logging, CFG_tunable_parameter, CFG_param_network_information, INF_log */
        s->count.unsupported++;
        nack(s, p, ERR_NOT_SUPPORTED_PDU);
        return;
    }
}

static void data(dcp_slave *s, const dcp_pdu *p, dcp_endpoint from) {
    if (p->type == DAT_PARAMETER) { dropped(&s->count.unsupported, "DAT_parameter (no tunable parameters)", from); return; }
    if (s->state < CONFIGURED || s->state > SENDING_D) { dropped(&s->count.not_allowed, "DAT_input_output in this state", from); return; }
    dcp_data *d = slot(s->inputs, p->data_id, 0);
    if (!d || d->n == 0) { dropped(&s->count.unknown_data_id, "DAT_input_output of an unconfigured data id", from); return; }
    if (d->seq_seen) {
        int16_t ahead = (int16_t)(uint16_t)(p->seq - d->seq);
        if (ahead <= 0) { dropped(&s->count.stale_data, "DAT_input_output older than the last (sequence id)", from); return; }
        s->count.lost_data += (unsigned long)(ahead - 1);
    }
    size_t at = 0;
    for (size_t k = 0; k < d->n; k++) {
        long used = read_value(&s->model->vars[d->var[k]], d->source_type[k], p->payload + at, p->payload_size - at,
                               &s->scratch[k]);
        if (used < 0) { dropped(&s->count.bad_payload, "DAT_input_output payload short or out of range", from); return; }
        at += (size_t)used;
    }
    if (at != p->payload_size) { dropped(&s->count.bad_payload, "DAT_input_output payload too long", from); return; }
    for (size_t k = 0; k < d->n; k++) s->input[d->var[k]] = s->scratch[k];
    d->seq = p->seq;
    d->seq_seen = 1;
}

void dcp_slave_receive(dcp_slave *s, const uint8_t *datagram, size_t size, dcp_endpoint from, int64_t now_ns,
                       int64_t epoch_ns) {
    dcp_pdu p;
    switch (dcp_decode(datagram, size, &p)) {
    case DECODE_SHORT: dropped(&s->count.short_pdu, "shorter than its PDU type", from); return;
    case DECODE_UNKNOWN_TYPE: dropped(&s->count.unknown_type, "not a PDU type a master sends", from); return;
    case DECODE_BAD_LENGTH: dropped(&s->count.bad_length, "longer than its PDU type", from); return;
    default: break;
    }
    if (p.type == DAT_INPUT_OUTPUT || p.type == DAT_PARAMETER) data(s, &p, from);
    else control(s, &p, from, now_ns, epoch_ns);
}

int64_t dcp_slave_next_step_ns(const dcp_slave *s) {
    if (s->state != RUNNING || s->op_mode == OP_NRT) return -1;
    double period = (double)s->base_steps * s->numerator / s->denominator * 1e9;
    return s->start_ns + (int64_t)((double)s->k * period);
}

void dcp_slave_tick(dcp_slave *s, int64_t now_ns) {
    int64_t due;
    double period = (double)s->base_steps * s->numerator / s->denominator * 1e9;
    while ((due = dcp_slave_next_step_ns(s)) >= 0 && due <= now_ns) {
        int64_t late = now_ns - due;
        if (late > s->count.max_lateness_ns) s->count.max_lateness_ns = late;
        if ((double)late > period) s->count.deadline_misses++;
        if (step(s, s->base_steps)) { fmu_failed(s, "a real-time step"); return; }
        if (send_outputs(s, 0)) { fmu_failed(s, "sending outputs"); return; }
        s->k++;
    }
}

void dcp_slave_report(const dcp_slave *s) {
    const dcp_counters *c = &s->count;
    fprintf(stderr,
            "usv-target: steps %lu, deadline misses %lu, max lateness %.3f ms; dropped: short %lu, unknown type %lu, "
            "bad length %lu, foreign sender %lu, wrong receiver %lu, wrong sequence %lu, not allowed %lu, unknown "
            "data id %lu, stale data %lu, bad payload %lu, unsupported %lu; lost inputs %lu; nacks %lu\n",
            c->steps, c->deadline_misses, (double)c->max_lateness_ns / 1e6, c->short_pdu, c->unknown_type,
            c->bad_length, c->foreign_sender, c->wrong_receiver, c->wrong_sequence, c->not_allowed,
            c->unknown_data_id, c->stale_data, c->bad_payload, c->unsupported, c->lost_data, c->nacks);
}
