/* The DCP slave description of a hosted FMU (slave_description.h). */
#include "slave_description.h"

#include <ctype.h>
#include <stdio.h>
#include <string.h>

#include "dcp_pdu.h"

uint8_t dcp_type_of(const fmu_var *v) {
    switch (v->type) {
    case VT_REAL: return DT_FLOAT64;
    case VT_INTEGER: return DT_INT32;
    case VT_BOOLEAN: return DT_UINT8; /* DCP has no Boolean: 0 or 1 */
    default: return DT_STRING;
    }
}

static const char *element_of(const fmu_var *v) {
    switch (v->type) {
    case VT_REAL: return "Float64";
    case VT_INTEGER: return "Int32";
    case VT_BOOLEAN: return "Uint8";
    default: return "String";
    }
}

static int hex_value(int c) {
    return isdigit(c) ? c - '0' : (c >= 'a' && c <= 'f') ? c - 'a' + 10 : (c >= 'A' && c <= 'F') ? c - 'A' + 10 : -1;
}

void slave_uuid(const fmu_model *m, char text[37], uint8_t bytes[16]) {
    /* the token's 32 hex digits, in order, if it has them (a GUID "{8-4-4-4-12}") */
    int n = 0;
    for (const char *p = m->token; *p && n < 33; p++) {
        if (hex_value((unsigned char)*p) >= 0) n++;
        else if (*p != '-' && *p != '{' && *p != '}') { n = -1; break; }
    }
    if (n == 32) {
        int k = 0;
        for (const char *p = m->token; *p; p++) {
            int h = hex_value((unsigned char)*p);
            if (h < 0) continue;
            if (k % 2 == 0) bytes[k / 2] = (uint8_t)(h << 4);
            else bytes[k / 2] |= (uint8_t)h;
            k++;
        }
    } else {
        /* not a UUID: FNV-1a over the token, twice with different seeds, as a version-4 layout */
        uint64_t a = 1469598103934665603ull, b = 1099511628211ull * 31;
        for (const char *p = m->token; *p; p++) {
            a = (a ^ (unsigned char)*p) * 1099511628211ull;
            b = (b ^ (unsigned char)*p) * 1099511628211ull;
        }
        for (int i = 0; i < 8; i++) { bytes[i] = (uint8_t)(a >> (8 * i)); bytes[8 + i] = (uint8_t)(b >> (8 * i)); }
        bytes[6] = (uint8_t)((bytes[6] & 0x0F) | 0x40);
        bytes[8] = (uint8_t)((bytes[8] & 0x3F) | 0x80);
    }
    int k = 0;
    for (int i = 0; i < 16; i++) {
        if (i == 4 || i == 6 || i == 8 || i == 10) text[k++] = '-';
        k += sprintf(text + k, "%02x", bytes[i]);
    }
    text[k] = '\0';
}

static void escaped(FILE *f, const char *s) {
    for (; *s; s++) {
        switch (*s) {
        case '<': fputs("&lt;", f); break;
        case '>': fputs("&gt;", f); break;
        case '&': fputs("&amp;", f); break;
        case '"': fputs("&quot;", f); break;
        case '\n': fputs("&#10;", f); break;
        default: fputc(*s, f);
        }
    }
}

/* the FMU's units as DCP writes them: each <Unit name> with its <BaseUnit> (the same attributes in
 * FMI 2.0, 3.0 and DCP), without the display units (FMI 3.0 gives them attributes DCP lacks) */
static void unit_definitions(FILE *f, const char *fmi) {
    fputs("  <UnitDefinitions>\n", f);
    for (const char *u = fmi; (u = strstr(u, "<Unit ")) != NULL;) {
        const char *open_end = strchr(u, '>');
        if (!open_end) break;
        int empty = open_end[-1] == '/';
        const char *close = empty ? open_end : strstr(open_end, "</Unit>");
        if (!close) break;
        fprintf(f, "    %.*s>\n", (int)(open_end - u - empty), u);
        const char *base = strstr(open_end, "<BaseUnit");
        if (base && base < close) {
            const char *base_end = strchr(base, '>');
            if (base_end) fprintf(f, "      %.*s\n", (int)(base_end - base + 1), base);
        }
        fputs("    </Unit>\n", f);
        u = close + 1;
    }
    fputs("  </UnitDefinitions>\n", f);
}

static void start_attribute(FILE *f, const fmu_var *v) {
    if (!v->has_start && v->causality == C_OUTPUT) return;
    fputs(" start=\"", f);
    if (!v->has_start) fputs(v->type == VT_STRING ? "" : "0", f);
    else if (v->type == VT_REAL) fprintf(f, "%.17g", v->start.real);
    else if (v->type == VT_INTEGER) fprintf(f, "%d", (int)v->start.integer);
    else if (v->type == VT_BOOLEAN) fputs(v->start.boolean ? "1" : "0", f);
    else escaped(f, v->start_text);
    fputc('"', f);
}

int slave_description_write(const char *path, const fmu_model *m, const char *host, uint16_t port) {
    FILE *f = fopen(path, "w");
    if (!f) return -1;
    char uuid[37];
    uint8_t bytes[16];
    slave_uuid(m, uuid, bytes);
    unsigned default_steps = 100;
    if (m->step_size > 0) {
        double steps = m->step_size * TARGET_TIME_RES_DENOMINATOR / TARGET_TIME_RES_NUMERATOR;
        default_steps = steps >= 1 ? (unsigned)(steps + 0.5) : 1;
    }
    fprintf(f, "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    fprintf(f, "<dcpSlaveDescription dcpMajorVersion=\"1\" dcpMinorVersion=\"0\" dcpSlaveName=\"");
    escaped(f, m->model_name[0] ? m->model_name : m->identifier);
    fprintf(f, "\" uuid=\"%s\" description=\"", uuid);
    escaped(f, m->description);
    fprintf(f, " (FMI %d.0 co-simulation FMU served by usv-target)\">\n", m->fmi_version);
    fprintf(f, "  <OpMode>\n    <SoftRealTime/>\n    <NonRealTime defaultSteps=\"%u\" fixedSteps=\"false\" minSteps=\"1\"/>\n"
               "  </OpMode>\n", default_steps);
    if (m->unit_definitions && strstr(m->unit_definitions, "<Unit ")) unit_definitions(f, m->unit_definitions);
    fprintf(f, "  <TimeRes>\n    <Resolution numerator=\"%d\" denominator=\"%d\" fixed=\"false\" recommended=\"true\"/>\n"
               "  </TimeRes>\n", TARGET_TIME_RES_NUMERATOR, TARGET_TIME_RES_DENOMINATOR);
    fprintf(f, "  <TransportProtocols>\n    <UDP_IPv4 maxPduSize=\"%d\">\n", DCP_MAX_PDU);
    fprintf(f, "      <Control host=\"%s\" port=\"%u\"/>\n", host, (unsigned)port);
    fprintf(f, "      <DAT_input_output host=\"%s\">\n        <AvailablePort port=\"%u\"/>\n      </DAT_input_output>\n",
            host, (unsigned)port);
    fprintf(f, "    </UDP_IPv4>\n  </TransportProtocols>\n");
    fprintf(f, "  <CapabilityFlags canAcceptConfigPdus=\"true\" canHandleReset=\"true\" canHandleVariableSteps=\"true\""
               " canMonitorHeartbeat=\"false\" canProvideLogOnRequest=\"false\" canProvideLogOnNotification=\"false\"/>\n");
    fprintf(f, "  <Variables>\n");
    static const char *const roles[] = {"Input", "Output", "Parameter"};
    for (size_t i = 0; i < m->n_vars; i++) {
        const fmu_var *v = &m->vars[i];
        const char *variability = v->variability;
        if (!strcmp(variability, "constant")) variability = "fixed";
        fprintf(f, "    <Variable name=\"");
        escaped(f, v->name);
        fprintf(f, "\" valueReference=\"%llu\"", (unsigned long long)v->dcp_vr);
        if (v->description[0]) { fputs(" description=\"", f); escaped(f, v->description); fputc('"', f); }
        fprintf(f, " variability=\"%s\">\n      <%s", variability, roles[v->causality]);
        /* an output sent every CFG_steps ticks, whatever the master configures (DCP's default is 1) */
        if (v->causality == C_OUTPUT) fprintf(f, " fixedSteps=\"false\" minSteps=\"1\" maxSteps=\"%u\"", UINT32_MAX);
        fprintf(f, ">\n        <%s", element_of(v));
        start_attribute(f, v);
        if (v->type == VT_BOOLEAN) fputs(" min=\"0\" max=\"1\"", f);
        if (v->unit[0] && v->type == VT_REAL) { fputs(" unit=\"", f); escaped(f, v->unit); fputc('"', f); }
        fprintf(f, "/>\n      </%s>\n    </Variable>\n", roles[v->causality]);
    }
    fprintf(f, "  </Variables>\n</dcpSlaveDescription>\n");
    return fclose(f) == 0 ? 0 : -1;
}
