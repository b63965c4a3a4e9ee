/* DCP 1.0 PDUs: decoding what a master sends, encoding what a slave answers (dcp_pdu.h). */
#include "dcp_pdu.h"

#include <string.h>

void dcp_put_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
void dcp_put_u32(uint8_t *p, uint32_t v) { for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i)); }
void dcp_put_u64(uint8_t *p, uint64_t v) { for (int i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i)); }
uint16_t dcp_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
uint32_t dcp_get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
uint64_t dcp_get_u64(const uint8_t *p) { return (uint64_t)dcp_get_u32(p) | ((uint64_t)dcp_get_u32(p + 4) << 32); }

int dcp_type_size(uint8_t data_type) {
    switch (data_type) {
    case DT_UINT8: case DT_INT8: return 1;
    case DT_UINT16: case DT_INT16: return 2;
    case DT_UINT32: case DT_INT32: case DT_FLOAT32: return 4;
    case DT_UINT64: case DT_INT64: case DT_FLOAT64: return 8;
    case DT_STRING: case DT_BINARY: return 0;
    default: return -1;
    }
}

/* the exact length of a fixed-size PDU type, the least length of a variable one (negated), 0 if
 * the type is not one a master sends */
static long expected_length(uint8_t type) {
    switch (type) {
    case STC_REGISTER: return 24;
    case STC_DEREGISTER: case STC_PREPARE: case STC_CONFIGURE: case STC_INITIALIZE:
    case STC_SEND_OUTPUTS: case STC_STOP: case STC_RESET: return 5;
    case STC_RUN: return 13;
    case STC_DO_STEP: return 9;
    case CFG_TIME_RES: return 12;
    case CFG_STEPS: return 10;
    case CFG_INPUT: return 17;
    case CFG_OUTPUT: return 16;
    case CFG_CLEAR: case INF_STATE: case INF_ERROR: return 4;
    case CFG_TARGET_NETWORK_INFORMATION: return 13;
    case CFG_SOURCE_NETWORK_INFORMATION: return -9; /* 9, or 13 with the address (DCPLib sends it) */
    case CFG_PARAMETER: return -13;
    case CFG_TUNABLE_PARAMETER: return 17;
    case CFG_PARAM_NETWORK_INFORMATION: return 13;
    case CFG_LOGGING: return 7;
    case CFG_SCOPE: return 7;
    case INF_LOG: return 6;
    case DAT_INPUT_OUTPUT: case DAT_PARAMETER: return -5;
    default: return 0;
    }
}

enum dcp_decode dcp_decode(const uint8_t *d, size_t size, dcp_pdu *pdu) {
    if (size < 3) return DECODE_SHORT;
    long want = expected_length(d[0]);
    if (want == 0) return DECODE_UNKNOWN_TYPE;
    if ((want > 0 && size != (size_t)want) || (want < 0 && size < (size_t)-want)) {
        return size < (size_t)(want > 0 ? want : -want) ? DECODE_SHORT : DECODE_BAD_LENGTH;
    }
    memset(pdu, 0, sizeof *pdu);
    pdu->type = d[0];
    pdu->seq = dcp_get_u16(d + 1);
    if (pdu->type == DAT_INPUT_OUTPUT || pdu->type == DAT_PARAMETER) {
        pdu->data_id = dcp_get_u16(d + 3);
        pdu->payload = d + 5;
        pdu->payload_size = size - 5;
        return DECODE_OK;
    }
    pdu->receiver = d[3];
    switch (pdu->type) {
    case STC_REGISTER:
        pdu->state_id = d[4];
        memcpy(pdu->uuid, d + 5, 16);
        pdu->op_mode = d[21];
        pdu->major = d[22];
        pdu->minor = d[23];
        break;
    case STC_RUN:
        pdu->state_id = d[4];
        pdu->start_time = (int64_t)dcp_get_u64(d + 5);
        break;
    case STC_DO_STEP:
        pdu->state_id = d[4];
        pdu->steps = dcp_get_u32(d + 5);
        break;
    case STC_DEREGISTER: case STC_PREPARE: case STC_CONFIGURE: case STC_INITIALIZE:
    case STC_SEND_OUTPUTS: case STC_STOP: case STC_RESET:
        pdu->state_id = d[4];
        break;
    case CFG_TIME_RES:
        pdu->numerator = dcp_get_u32(d + 4);
        pdu->denominator = dcp_get_u32(d + 8);
        break;
    case CFG_STEPS:
        pdu->steps = dcp_get_u32(d + 4);
        pdu->data_id = dcp_get_u16(d + 8);
        break;
    case CFG_INPUT:
        pdu->data_id = dcp_get_u16(d + 4);
        pdu->pos = dcp_get_u16(d + 6);
        pdu->vr = dcp_get_u64(d + 8);
        pdu->data_type = d[16];
        break;
    case CFG_OUTPUT:
        pdu->data_id = dcp_get_u16(d + 4);
        pdu->pos = dcp_get_u16(d + 6);
        pdu->vr = dcp_get_u64(d + 8);
        break;
    case CFG_TARGET_NETWORK_INFORMATION:
    case CFG_SOURCE_NETWORK_INFORMATION:
        pdu->data_id = dcp_get_u16(d + 4);
        pdu->transport = d[6];
        pdu->port = dcp_get_u16(d + 7);
        if (size >= 13) pdu->ip = dcp_get_u32(d + 9);
        if (pdu->type == CFG_SOURCE_NETWORK_INFORMATION && size != 9 && size != 13) return DECODE_BAD_LENGTH;
        break;
    case CFG_PARAMETER:
        pdu->vr = dcp_get_u64(d + 4);
        pdu->data_type = d[12];
        pdu->payload = d + 13;
        pdu->payload_size = size - 13;
        break;
    case CFG_SCOPE:
        pdu->data_id = dcp_get_u16(d + 4);
        pdu->scope = d[6];
        break;
    default: /* CFG_clear, INF_*, and the PDUs this slave does not support: header only */
        break;
    }
    return DECODE_OK;
}

size_t dcp_rsp_ack(uint8_t *out, uint16_t resp_seq, uint8_t sender) {
    out[0] = RSP_ACK;
    dcp_put_u16(out + 1, resp_seq);
    out[3] = sender;
    return 4;
}

size_t dcp_rsp_nack(uint8_t *out, uint16_t resp_seq, uint8_t sender, uint16_t exp_seq, uint16_t error) {
    out[0] = RSP_NACK;
    dcp_put_u16(out + 1, resp_seq);
    out[3] = sender;
    dcp_put_u16(out + 4, exp_seq);
    dcp_put_u16(out + 6, error);
    return 8;
}

size_t dcp_rsp_state_ack(uint8_t *out, uint16_t resp_seq, uint8_t sender, uint8_t state) {
    out[0] = RSP_STATE_ACK;
    dcp_put_u16(out + 1, resp_seq);
    out[3] = sender;
    out[4] = state;
    return 5;
}

size_t dcp_rsp_error_ack(uint8_t *out, uint16_t resp_seq, uint8_t sender, uint16_t error) {
    out[0] = RSP_ERROR_ACK;
    dcp_put_u16(out + 1, resp_seq);
    out[3] = sender;
    dcp_put_u16(out + 4, error);
    return 6;
}

size_t dcp_ntf_state_changed(uint8_t *out, uint8_t sender, uint8_t state) {
    out[0] = NTF_STATE_CHANGED;
    out[1] = sender;
    out[2] = state;
    return 3;
}

size_t dcp_dat_header(uint8_t *out, uint16_t seq, uint16_t data_id) {
    out[0] = DAT_INPUT_OUTPUT;
    dcp_put_u16(out + 1, seq);
    dcp_put_u16(out + 3, data_id);
    return 5;
}

const char *dcp_state_name(uint8_t state) {
    static const char *const names[] = {
        "ALIVE", "CONFIGURATION", "PREPARING", "PREPARED", "CONFIGURING", "CONFIGURED", "INITIALIZING",
        "INITIALIZED", "SENDING_I", "SYNCHRONIZING", "SYNCHRONIZED", "RUNNING", "COMPUTING", "COMPUTED",
        "SENDING_D", "STOPPING", "STOPPED", "ERROR_HANDLING", "ERROR_RESOLVED"};
    return state < sizeof names / sizeof *names ? names[state] : "UNKNOWN";
}

const char *dcp_type_name(uint8_t type) {
    switch (type) {
    case STC_REGISTER: return "STC_register";
    case STC_DEREGISTER: return "STC_deregister";
    case STC_PREPARE: return "STC_prepare";
    case STC_CONFIGURE: return "STC_configure";
    case STC_INITIALIZE: return "STC_initialize";
    case STC_RUN: return "STC_run";
    case STC_DO_STEP: return "STC_do_step";
    case STC_SEND_OUTPUTS: return "STC_send_outputs";
    case STC_STOP: return "STC_stop";
    case STC_RESET: return "STC_reset";
    case CFG_TIME_RES: return "CFG_time_res";
    case CFG_STEPS: return "CFG_steps";
    case CFG_INPUT: return "CFG_input";
    case CFG_OUTPUT: return "CFG_output";
    case CFG_CLEAR: return "CFG_clear";
    case CFG_TARGET_NETWORK_INFORMATION: return "CFG_target_network_information";
    case CFG_SOURCE_NETWORK_INFORMATION: return "CFG_source_network_information";
    case CFG_PARAMETER: return "CFG_parameter";
    case CFG_TUNABLE_PARAMETER: return "CFG_tunable_parameter";
    case CFG_PARAM_NETWORK_INFORMATION: return "CFG_param_network_information";
    case CFG_LOGGING: return "CFG_logging";
    case CFG_SCOPE: return "CFG_scope";
    case INF_STATE: return "INF_state";
    case INF_ERROR: return "INF_error";
    case INF_LOG: return "INF_log";
    case DAT_INPUT_OUTPUT: return "DAT_input_output";
    case DAT_PARAMETER: return "DAT_parameter";
    default: return "unknown";
    }
}
