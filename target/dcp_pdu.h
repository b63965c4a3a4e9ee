/* The PDUs of DCP 1.0 (Modelica Association, Distributed Co-Simulation Protocol) that a slave
 * receives and sends over UDP/IPv4: their type ids, the slave states, error codes and data types
 * of the standard, a decoder that checks a datagram's length against its type, and encoders
 * for the slave's responses, notifications and data PDUs. All fields are little endian. */
#ifndef USV_TARGET_DCP_PDU_H
#define USV_TARGET_DCP_PDU_H

#include <stddef.h>
#include <stdint.h>

enum dcp_type {
    STC_REGISTER = 0x01, STC_DEREGISTER = 0x02, STC_PREPARE = 0x03, STC_CONFIGURE = 0x04,
    STC_INITIALIZE = 0x05, STC_RUN = 0x06, STC_DO_STEP = 0x07, STC_SEND_OUTPUTS = 0x08,
    STC_STOP = 0x09, STC_RESET = 0x0A,
    CFG_TIME_RES = 0x20, CFG_STEPS = 0x21, CFG_INPUT = 0x22, CFG_OUTPUT = 0x23, CFG_CLEAR = 0x24,
    CFG_TARGET_NETWORK_INFORMATION = 0x25, CFG_SOURCE_NETWORK_INFORMATION = 0x26,
    CFG_PARAMETER = 0x27, CFG_TUNABLE_PARAMETER = 0x28, CFG_PARAM_NETWORK_INFORMATION = 0x29,
    CFG_LOGGING = 0x2A, CFG_SCOPE = 0x2B,
    INF_STATE = 0x80, INF_ERROR = 0x81, INF_LOG = 0x82,
    RSP_ACK = 0xB0, RSP_NACK = 0xB1, RSP_STATE_ACK = 0xB2, RSP_ERROR_ACK = 0xB3, RSP_LOG_ACK = 0xB4,
    NTF_STATE_CHANGED = 0xE0, NTF_LOG = 0xE1,
    DAT_INPUT_OUTPUT = 0xF0, DAT_PARAMETER = 0xF1
};

enum dcp_state {
    ALIVE = 0x00, CONFIGURATION = 0x01, PREPARING = 0x02, PREPARED = 0x03, CONFIGURING = 0x04,
    CONFIGURED = 0x05, INITIALIZING = 0x06, INITIALIZED = 0x07, SENDING_I = 0x08,
    SYNCHRONIZING = 0x09, SYNCHRONIZED = 0x0A, RUNNING = 0x0B, COMPUTING = 0x0C, COMPUTED = 0x0D,
    SENDING_D = 0x0E, STOPPING = 0x0F, STOPPED = 0x10, ERROR_HANDLING = 0x11, ERROR_RESOLVED = 0x12
};

enum dcp_op_mode { OP_HRT = 0, OP_SRT = 1, OP_NRT = 2 };

enum dcp_scope { SCOPE_INIT_RUN_NRT = 0, SCOPE_INIT = 1, SCOPE_RUN_NRT = 2 };

/* the data types of DCP payloads (Table "data types" of the standard) */
enum dcp_data_type {
    DT_UINT8 = 0, DT_UINT16 = 1, DT_UINT32 = 2, DT_UINT64 = 3, DT_INT8 = 4, DT_INT16 = 5,
    DT_INT32 = 6, DT_INT64 = 7, DT_FLOAT32 = 8, DT_FLOAT64 = 9, DT_STRING = 10, DT_BINARY = 11
};

enum dcp_error {
    ERR_NONE = 0x0000,
    ERR_PROTOCOL_ERROR_GENERIC = 0x1001,
    ERR_PDU_NOT_ALLOWED_IN_THIS_STATE = 0x1003,
    ERR_INVALID_LENGTH = 0x2001,
    ERR_INVALID_MAJOR_VERSION = 0x2005, ERR_INVALID_MINOR_VERSION = 0x2006,
    ERR_INVALID_NETWORK_INFORMATION = 0x2007, ERR_INVALID_OP_MODE = 0x2008,
    ERR_INVALID_PAYLOAD = 0x2009, ERR_INVALID_SCOPE = 0x200A, ERR_INVALID_SOURCE_DATA_TYPE = 0x200B,
    ERR_INVALID_START_TIME = 0x200C, ERR_INVALID_STATE_ID = 0x200D, ERR_INVALID_STEPS = 0x200E,
    ERR_INVALID_TIME_RESOLUTION = 0x200F, ERR_INVALID_TRANSPORT_PROTOCOL = 0x2010,
    ERR_INVALID_UUID = 0x2011, ERR_INVALID_VALUE_REFERENCE = 0x2012, ERR_INVALID_SEQUENCE_ID = 0x2013,
    ERR_INCOMPLETE_CONFIG_GAP_INPUT_POS = 0x3001, ERR_INCOMPLETE_CONFIG_GAP_OUTPUT_POS = 0x3002,
    ERR_INCOMPLETE_CONFIG_NW_INFO_OUTPUT = 0x3005, ERR_INCOMPLETE_CONFIG_STEPS = 0x3008,
    ERR_NOT_SUPPORTED_PDU = 0x4005
};

#define DCP_TRANSPORT_UDP_IPV4 0
#define DCP_MAX_PDU 65507 /* the largest UDP/IPv4 payload */

/* A decoded PDU sent by a master: only the fields of its type are set. */
typedef struct {
    uint8_t type;
    uint16_t seq;         /* pdu_seq_id */
    uint8_t receiver;     /* control PDUs */
    uint8_t state_id;     /* STC_* */
    uint8_t uuid[16];     /* STC_register */
    uint8_t op_mode, major, minor;
    int64_t start_time;   /* STC_run: seconds since the epoch (UTC), 0 = now */
    uint32_t steps;       /* STC_do_step, CFG_steps */
    uint32_t numerator, denominator; /* CFG_time_res */
    uint16_t data_id;     /* CFG_input/output/steps/scope/network, DAT_input_output */
    uint16_t pos;         /* CFG_input/output */
    uint64_t vr;          /* CFG_input (target), CFG_output (source), CFG_parameter */
    uint8_t data_type;    /* CFG_input, CFG_parameter: source data type */
    uint8_t scope;        /* CFG_scope */
    uint8_t transport;    /* CFG_*_network_information */
    uint16_t port;
    uint32_t ip;          /* host order */
    const uint8_t *payload; /* DAT_*, CFG_parameter: the value bytes */
    size_t payload_size;
} dcp_pdu;

/* why a datagram was not decoded */
enum dcp_decode {
    DECODE_OK = 0, DECODE_SHORT, DECODE_UNKNOWN_TYPE, DECODE_BAD_LENGTH
};

/* Decode one datagram; DECODE_OK with *pdu filled, or why not. */
enum dcp_decode dcp_decode(const uint8_t *datagram, size_t size, dcp_pdu *pdu);

/* Encoders: each writes one PDU into out (at least 8 bytes) and returns its length. */
size_t dcp_rsp_ack(uint8_t *out, uint16_t resp_seq, uint8_t sender);
size_t dcp_rsp_nack(uint8_t *out, uint16_t resp_seq, uint8_t sender, uint16_t exp_seq, uint16_t error);
size_t dcp_rsp_state_ack(uint8_t *out, uint16_t resp_seq, uint8_t sender, uint8_t state);
size_t dcp_rsp_error_ack(uint8_t *out, uint16_t resp_seq, uint8_t sender, uint16_t error);
size_t dcp_ntf_state_changed(uint8_t *out, uint8_t sender, uint8_t state);
/* the header of a DAT_input_output PDU (5 bytes); the payload follows */
size_t dcp_dat_header(uint8_t *out, uint16_t seq, uint16_t data_id);

/* little-endian fields */
void dcp_put_u16(uint8_t *p, uint16_t v);
void dcp_put_u32(uint8_t *p, uint32_t v);
void dcp_put_u64(uint8_t *p, uint64_t v);
uint16_t dcp_get_u16(const uint8_t *p);
uint32_t dcp_get_u32(const uint8_t *p);
uint64_t dcp_get_u64(const uint8_t *p);

/* the size in bytes of a fixed-size data type, 0 for string and binary, -1 if unknown */
int dcp_type_size(uint8_t data_type);

const char *dcp_state_name(uint8_t state);
const char *dcp_type_name(uint8_t type);

#endif
