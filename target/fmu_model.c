/* Reading an FMU's modelDescription.xml (fmu_model.h). A model description is machine-written
 * XML of a known shape, so a scanner over its elements and attributes does the job without an
 * XML library on the target (none is on a bare aarch64 board); it decodes the predefined
 * entities and character references and rejects what it does not understand. */
#include "fmu_model.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* Copy the value of attribute `name` of the element whose open tag spans [tag, end) into out,
 * entities decoded. 1 if found, 0 if absent, -1 if too long for out. */
static int attribute(const char *tag, const char *end, const char *name, char *out, size_t size) {
    size_t n = strlen(name);
    for (const char *p = tag + 1; p + n + 2 < end; p++) { /* tag is the '<': p[-1] is inside the tag */
        if ((p[-1] != ' ' && p[-1] != '\t' && p[-1] != '\n' && p[-1] != '\r') || strncmp(p, name, n) != 0) continue;
        const char *q = p + n;
        while (q < end && (*q == ' ' || *q == '\t' || *q == '\n' || *q == '\r')) q++;
        if (q >= end || *q != '=') continue;
        q++;
        while (q < end && (*q == ' ' || *q == '\t' || *q == '\n' || *q == '\r')) q++;
        if (q >= end || (*q != '"' && *q != '\'')) return -1;
        char quote = *q++;
        size_t k = 0;
        for (; q < end && *q != quote; q++) {
            char c = *q;
            if (c == '&') {
                const char *semi = memchr(q, ';', (size_t)(end - q));
                if (!semi) return -1;
                if (!strncmp(q, "&lt;", 4)) c = '<';
                else if (!strncmp(q, "&gt;", 4)) c = '>';
                else if (!strncmp(q, "&amp;", 5)) c = '&';
                else if (!strncmp(q, "&quot;", 6)) c = '"';
                else if (!strncmp(q, "&apos;", 6)) c = '\'';
                else if (q[1] == '#') {
                    long code = q[2] == 'x' ? strtol(q + 3, NULL, 16) : strtol(q + 2, NULL, 10);
                    c = code > 0 && code < 128 ? (char)code : '?'; /* non-ASCII: only in descriptions */
                } else return -1;
                q = semi;
            }
            if (k + 1 >= size) return -1;
            out[k++] = c;
        }
        if (q >= end) return -1;
        out[k] = '\0';
        return 1;
    }
    return 0;
}

/* the end of the open tag starting at p ('>' of it), or NULL */
static const char *tag_end(const char *p) {
    char quote = 0;
    for (; *p; p++) {
        if (quote) { if (*p == quote) quote = 0; }
        else if (*p == '"' || *p == '\'') quote = *p;
        else if (*p == '>') return p;
    }
    return NULL;
}

/* the first element <name ...> (name followed by a space, '>' or '/') from p before limit */
static const char *find_element(const char *p, const char *limit, const char *name) {
    size_t n = strlen(name);
    for (const char *q = p; (q = strstr(q, "<")) != NULL && q < limit; q++) {
        if (!strncmp(q + 1, name, n) && strchr(" \t\r\n>/", q[1 + n])) return q;
    }
    return NULL;
}

static int set_error(char *err, size_t size, const char *what, const char *detail) {
    snprintf(err, size, "%s%s%s", what, detail ? ": " : "", detail ? detail : "");
    return -1;
}

const char *fmu_type_name(uint8_t type, int fmi_version) {
    static const char *const fmi2[] = {"Real", "Integer", "Boolean", "String"};
    static const char *const fmi3[] = {"Float64", "Int32", "Boolean", "String"};
    return type <= VT_STRING ? (fmi_version == 2 ? fmi2 : fmi3)[type] : "?";
}

int fmu_parse_value(const fmu_var *v, const char *text, fmu_scalar *value) {
    char *end = NULL;
    errno = 0;
    switch (v->type) {
    case VT_REAL:
        value->real = strtod(text, &end);
        return end != text && *end == '\0' && errno == 0 ? 0 : -1;
    case VT_INTEGER: {
        long x = strtol(text, &end, 10);
        if (end == text || *end != '\0' || errno || x < INT32_MIN || x > INT32_MAX) return -1;
        value->integer = (int32_t)x;
        return 0;
    }
    case VT_BOOLEAN:
        if (!strcmp(text, "true") || !strcmp(text, "1")) value->boolean = 1;
        else if (!strcmp(text, "false") || !strcmp(text, "0")) value->boolean = 0;
        else return -1;
        return 0;
    default:
        return strlen(text) < FMU_STRING_LEN ? 0 : -1;
    }
}

fmu_var *fmu_model_find(fmu_model *m, const char *name) {
    for (size_t i = 0; i < m->n_vars; i++) {
        if (!strcmp(m->vars[i].name, name)) return &m->vars[i];
    }
    return NULL;
}

/* Fill v from a variable's open tag [tag, end) (name, vr, causality, ...) and its type's tag
 * [type_tag, type_end) (start, unit: the same tag in FMI 3.0). 1 if served, 0 if skipped, -1 on error. */
static int read_variable(fmu_var *v, int type, const char *tag, const char *end, const char *type_tag,
                         const char *type_end, char *err, size_t err_size) {
    char causality[32] = "local", vr[32];
    memset(v, 0, sizeof *v);
    v->type = (uint8_t)type;
    if (attribute(tag, end, "name", v->name, sizeof v->name) != 1 ||
        attribute(tag, end, "valueReference", vr, sizeof vr) != 1)
        return set_error(err, err_size, "a variable without name or valueReference (or a name too long)", NULL);
    attribute(tag, end, "causality", causality, sizeof causality);
    if (!strcmp(causality, "input")) v->causality = C_INPUT;
    else if (!strcmp(causality, "output")) v->causality = C_OUTPUT;
    else if (!strcmp(causality, "parameter")) v->causality = C_PARAMETER;
    else return 0;
    char *vr_end = NULL;
    unsigned long x = strtoul(vr, &vr_end, 10);
    if (*vr_end != '\0' || x > UINT32_MAX) return set_error(err, err_size, "bad valueReference of", v->name);
    v->vr = (uint32_t)x;
    v->dcp_vr = v->vr;
    if (attribute(tag, end, "variability", v->variability, sizeof v->variability) != 1)
        strcpy(v->variability, v->causality == C_PARAMETER ? "fixed" : "continuous");
    if (attribute(tag, end, "description", v->description, sizeof v->description) < 0) v->description[0] = '\0';
    if (attribute(type_tag, type_end, "unit", v->unit, sizeof v->unit) < 0)
        return set_error(err, err_size, "unit name too long of", v->name);
    char start[FMU_STRING_LEN];
    int has = attribute(type_tag, type_end, "start", start, sizeof start);
    if (has < 0) return set_error(err, err_size, "start value too long of", v->name);
    if (has == 1) {
        if (fmu_parse_value(v, start, &v->start)) return set_error(err, err_size, "bad start value of", v->name);
        strcpy(v->start_text, start);
        v->has_start = 1;
    }
    return 1;
}

static int type_of(const char *name, size_t n, int fmi_version) {
    static const char *const fmi2[] = {"Real", "Integer", "Boolean", "String"};
    static const char *const fmi3[] = {"Float64", "Int32", "Boolean", "String"};
    for (int t = VT_REAL; t <= VT_STRING; t++) {
        const char *want = (fmi_version == 2 ? fmi2 : fmi3)[t];
        if (strlen(want) == n && !strncmp(name, want, n)) return t;
    }
    return -1;
}

/* the variables of FMI 2.0: <ScalarVariable ...><Real .../></ScalarVariable> */
static int read_variables2(fmu_model *m, const char *p, const char *limit, char *err, size_t err_size) {
    while ((p = find_element(p, limit, "ScalarVariable")) != NULL) {
        const char *end = tag_end(p);
        const char *close = strstr(p, "</ScalarVariable>");
        if (!end || !close) return set_error(err, err_size, "malformed ScalarVariable", NULL);
        const char *child = end + 1;
        while ((child = strchr(child, '<')) != NULL && child < close && (child[1] == '!' || child[1] == '/')) child++;
        if (!child || child >= close) return set_error(err, err_size, "a ScalarVariable without a type", NULL);
        size_t n = strcspn(child + 1, " \t\r\n/>");
        int type = type_of(child + 1, n, 2);
        const char *child_end = tag_end(child);
        if (type < 0) { m->skipped++; p = close; continue; } /* Enumeration */
        if (m->n_vars == FMU_MAX_VARS) return set_error(err, err_size, "more variables than the target serves", NULL);
        fmu_var *v = &m->vars[m->n_vars];
        int served = read_variable(v, type, p, end, child, child_end, err, err_size);
        if (served < 0) return -1;
        if (served) m->n_vars++;
        p = close;
    }
    return 0;
}

/* the variables of FMI 3.0: <Float64 .../>, <String ...><Start value=""/></String>, ... */
static int read_variables3(fmu_model *m, const char *p, const char *limit, char *err, size_t err_size) {
    while ((p = strchr(p, '<')) != NULL && p < limit) {
        if (p[1] == '/' || p[1] == '!' || p[1] == '?') { p++; continue; }
        size_t n = strcspn(p + 1, " \t\r\n/>");
        const char *end = tag_end(p);
        if (!end) return set_error(err, err_size, "malformed variable", NULL);
        char name[32];
        snprintf(name, sizeof name, "%.*s", (int)(n < 31 ? n : 31), p + 1);
        const char *close = end;
        if (end[-1] != '/') {
            char closing[40];
            snprintf(closing, sizeof closing, "</%s>", name);
            close = strstr(end, closing);
            if (!close) return set_error(err, err_size, "unclosed variable element", name);
        }
        int type = type_of(p + 1, n, 3);
        int dimensions = close > end && find_element(end, close, "Dimension") != NULL;
        if (type < 0 || dimensions) { m->skipped++; p = close + 1; continue; }
        if (m->n_vars == FMU_MAX_VARS) return set_error(err, err_size, "more variables than the target serves", NULL);
        fmu_var *v = &m->vars[m->n_vars];
        const char *start_tag = p, *start_end = end;
        if (type == VT_STRING && close > end) { /* FMI 3.0 strings: <Start value="..."/> */
            const char *s = find_element(end, close, "Start");
            if (s) { start_tag = s; start_end = tag_end(s); }
        }
        int served = read_variable(v, type, p, end, p, end, err, err_size);
        if (served < 0) return -1;
        if (served) {
            if (type == VT_STRING && start_tag != p) {
                int has = attribute(start_tag, start_end, "value", v->start_text, sizeof v->start_text);
                if (has < 0) return set_error(err, err_size, "start value too long of", v->name);
                v->has_start = has == 1;
            }
            m->n_vars++;
        }
        p = close + 1;
    }
    return 0;
}

/* DCP value references are unique across types; FMI 2.0's are per type. Keep the FMU's where
 * they do not clash, else number the variables in their order. */
static void assign_dcp_vrs(fmu_model *m) {
    for (size_t i = 0; i < m->n_vars; i++) {
        for (size_t j = 0; j < i; j++) {
            if (m->vars[i].vr == m->vars[j].vr) {
                for (size_t k = 0; k < m->n_vars; k++) m->vars[k].dcp_vr = k;
                return;
            }
        }
    }
}

int fmu_model_read(const char *xml_path, fmu_model *m, char *err, size_t err_size) {
    FILE *f = fopen(xml_path, "rb");
    if (!f) return set_error(err, err_size, "cannot open", xml_path);
    fseek(f, 0, SEEK_END);
    long size = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *xml = size > 0 ? malloc((size_t)size + 1) : NULL;
    if (!xml || fread(xml, 1, (size_t)size, f) != (size_t)size) {
        fclose(f);
        free(xml);
        return set_error(err, err_size, "cannot read", xml_path);
    }
    fclose(f);
    xml[size] = '\0';
    int rc = -1;
    memset(m, 0, sizeof *m);
    const char *root = find_element(xml, xml + size, "fmiModelDescription");
    const char *root_end = root ? tag_end(root) : NULL;
    char version[16] = "";
    if (!root_end || attribute(root, root_end, "fmiVersion", version, sizeof version) != 1) {
        set_error(err, err_size, "not an FMI model description", xml_path);
        goto done;
    }
    m->fmi_version = !strncmp(version, "2.", 2) ? 2 : !strncmp(version, "3.", 2) ? 3 : 0;
    if (!m->fmi_version) { set_error(err, err_size, "unsupported fmiVersion (2.0 and 3.0 are)", version); goto done; }
    attribute(root, root_end, "modelName", m->model_name, sizeof m->model_name);
    if (attribute(root, root_end, "description", m->description, sizeof m->description) < 0) m->description[0] = '\0';
    if (attribute(root, root_end, m->fmi_version == 2 ? "guid" : "instantiationToken", m->token, sizeof m->token) != 1) {
        set_error(err, err_size, "model description without guid/instantiationToken", NULL);
        goto done;
    }
    const char *cs = find_element(root_end, xml + size, "CoSimulation");
    if (!cs || attribute(cs, tag_end(cs), "modelIdentifier", m->identifier, sizeof m->identifier) != 1) {
        set_error(err, err_size, "the FMU does not support co-simulation (no <CoSimulation modelIdentifier>)",
                  "usv-target hosts co-simulation FMUs only");
        goto done;
    }
    const char *de = find_element(root_end, xml + size, "DefaultExperiment");
    if (de) {
        char text[64];
        if (attribute(de, tag_end(de), "startTime", text, sizeof text) == 1) m->start_time = strtod(text, NULL);
        if (attribute(de, tag_end(de), "stepSize", text, sizeof text) == 1) m->step_size = strtod(text, NULL);
    }
    const char *units = find_element(root_end, xml + size, "UnitDefinitions");
    const char *units_end = units ? strstr(units, "</UnitDefinitions>") : NULL;
    if (units_end) {
        size_t n = (size_t)(units_end - units) + strlen("</UnitDefinitions>");
        m->unit_definitions = malloc(n + 1);
        if (!m->unit_definitions) { set_error(err, err_size, "out of memory", NULL); goto done; }
        memcpy(m->unit_definitions, units, n);
        m->unit_definitions[n] = '\0';
    }
    const char *vars = find_element(root_end, xml + size, "ModelVariables");
    const char *vars_end = vars ? strstr(vars, "</ModelVariables>") : NULL;
    if (!vars_end) { set_error(err, err_size, "model description without ModelVariables", NULL); goto done; }
    const char *first = tag_end(vars) + 1;
    if ((m->fmi_version == 2 ? read_variables2 : read_variables3)(m, first, vars_end, err, err_size)) goto done;
    assign_dcp_vrs(m);
    rc = 0;
done:
    free(xml);
    return rc;
}
