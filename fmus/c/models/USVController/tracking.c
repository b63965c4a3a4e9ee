/* The tracking controller of Fig. 2 / eq. 29 (controller/tracking.py; its module docstring
 * gives the steps), its parameter checks (ControllerConfig.__post_init__ and the FMU's) and its
 * state. */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "clock.h"
#include "monitor.h"
#include "mpc.h"
#include "observer.h"
#include "predictor.h"
#include "reference.h"
#include "repr.h"
#include "state_table.h"
#include "terminal.h"
#include "trajectory.h"
#include "transition.h"
#include "usvc.h"
#include "vessel.h"
#include "wave_observer.h"

#define STATE_MAGIC 0x55535643  /* "USVC" */
#define STATE_VERSION 7  /* 3: the wave observer's state (disturbance_model = "wave"); 4: its start_samples;
                           5: the references of actuation_delay; 6: the estimate's trend; 7: the
                           consistency monitors */
#define PI 3.14159265358979323846
#define PI_2 1.57079632679489661923

struct usvc_controller {
    usvc_parameters p;  /* resolved: the method's preset applied; strings are not kept */
    usvc_vessel vessel;
    double h;
    int delay;          /* d + a: the samples predicted over (controller/tracking.py) */
    int actuation;      /* a = round(actuation_delay / sample_time) */
    int sway_model;     /* reference_model == "sway_consistent" */
    int wave_model;     /* disturbance_model == "wave" */
    int forecasting;    /* the wave model's forecast is used (wave_model and use_observer) */
    double compensation_sign;
    uint64_t fingerprint;  /* of the resolved parameters, checked when a state is loaded */
    usvc_trajectory trajectory;
    usvc_differentiator td;
    int latched;
    usvc_observer observer;        /* disturbance_model = "constant", and the wave monitor's paper observer */
    usvc_wave_observer wave;       /* disturbance_model = "wave" */
    double *forecast;   /* the wave model's forecast, or the disturbance over the delay ((d + Np) x 3) */
    double *offsets;    /* the MPC's input offset per control step (Nc x 2) */
    double *drift;      /* the MPC's known drift per prediction step (Np x 6) */
    usvc_terminal terminal;
    usvc_mpc mpc;
    usvc_sway sway;
    usvc_monitor sway_monitor;     /* reference_model = "sway_consistent" */
    usvc_monitor wave_monitor;     /* forecasting */
    double paper_estimate[3];      /* the paper observer's estimate at the last sample (forecasting) */
    double heading;     /* last reference heading (rad, continuous) */
    double tau_err[2];  /* tau_err(k-1) of eq. 18 */
    double *applied;    /* commands of the last d + a samples ((d + a) x 2), oldest first */
    double *references; /* the references of the next a sample times (a x 6), oldest first */
    usvc_trend trend;   /* of the estimate, over the d + a samples (extrapolate) */
    double samples, t_last;
};

static int fail(char *message, size_t size, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vsnprintf(message, size, format, args);
    va_end(args);
    return -1;
}

static double *real_at(usvc_parameters *p, size_t offset) {
    return (double *)((char *)p + offset);
}

static int *int_at(usvc_parameters *p, size_t offset) {
    return (int *)((char *)p + offset);
}

static const char *const *string_at(const usvc_parameters *p, size_t offset) {
    return (const char *const *)((const char *)p + offset);
}

int usvc_resolve_choices(usvc_parameters *p, char *message, size_t size) {
    for (int c = 0; c < USVC_N_CHOICES; c++) {
        const usvc_choice *choice = &usvc_choices[c];
        int *value = int_at(p, choice->value_offset);
        const char *text = *string_at(p, choice->name_offset);
        if (*value < 1 || *value > choice->n_items)
            return fail(message, size, "%s = %d is not an item of %s; use one of %s", choice->name, *value,
                        choice->type_name, choice->items_text);
        if (!text || !*text) continue;
        int named = 0;
        for (int i = 0; i < choice->n_items; i++)
            if (strcmp(text, choice->items[i]) == 0) named = i + 1;
        if (!named)
            return fail(message, size, "%s_name = '%s' is not an item of %s; use one of %s (or '' to leave the "
                        "choice to %s)", choice->name, text, choice->type_name, choice->names_text, choice->name);
        if (*value != choice->start && *value != named)
            return fail(message, size, "%s = %d (%s) and %s_name = '%s' disagree: give one of them, or both the "
                        "same item", choice->name, *value, choice->items[*value - 1], choice->name, text);
        *value = named;
    }
    return 0;
}

/* The preset of `method` (fmus/runtime/controller_fmu.py _make_config: a parameter left at its start value
 * takes the preset's value). -1 if the method is unknown. */
/* The preset of p->method (an item: usvc_resolve_choices has checked it). */
static void apply_preset(usvc_parameters *p) {
    for (size_t e = 0; e < usvc_n_preset_entries; e++) {
        const usvc_preset_entry *entry = &usvc_preset_entries[e];
        const usvc_variable *v = &usvc_variables[entry->variable];
        if (entry->method != p->method) continue;
        if (v->type == USVC_REAL) {
            double *value = real_at(p, v->offset);
            if (*value == v->start) *value = entry->value;
        } else {
            int *value = int_at(p, v->offset);
            if (*value == (int)v->start) *value = (int)entry->value;
        }
    }
}

static int all_finite(const double *v, int n) {
    for (int i = 0; i < n; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

static const char *list(const double *v, int n, char *out, size_t size) {
    char number[32];
    size_t used = (size_t)snprintf(out, size, "(");
    for (int i = 0; i < n && used < size; i++)
        used += (size_t)snprintf(out + used, size - used, "%s%s", usvc_repr(v[i], number), i + 1 < n ? ", " : ")");
    return out;
}

/* ControllerConfig._check_wave_model: the wave model's frequency window. */
static int validate_wave_model(const usvc_parameters *p, char *message, size_t size) {
    char a[32], b[32], text[32];
    double w_min = p->wave_frequency_min, w_max = p->wave_frequency_max, nyquist = PI / (2.0 * p->sample_time);
    if (!(w_min < w_max && w_max < nyquist))
        return fail(message, size, "wave_frequency_min = %s, wave_frequency_max = %s: need 0 < min < max < pi / "
                    "(2 sample_time) = %.4g rad/s", usvc_repr(w_min, a), usvc_repr(w_max, b), nyquist);
    if (!(w_min <= p->wave_frequency && p->wave_frequency <= w_max))
        return fail(message, size, "wave_frequency = %s: must lie in [wave_frequency_min, wave_frequency_max] = "
                    "[%s, %s] rad/s", usvc_repr(p->wave_frequency, text), usvc_repr(w_min, a), usvc_repr(w_max, b));
    return 0;
}

/* The smallest and largest entries of Q and R (all > 0). */
static void weight_range(const usvc_parameters *p, double *lo, double *hi) {
    *lo = *hi = p->R[0];
    for (int i = 0; i < 6; i++) {
        *lo = fmin(*lo, p->Q[i]);
        *hi = fmax(*hi, p->Q[i]);
    }
    *lo = fmin(*lo, p->R[1]);
    *hi = fmax(*hi, p->R[1]);
}

/* tracking.py _reference_speed: -1 with its message if |(x_R', y_R')| of derivs (8) at t is beyond the limit. */
static int check_reference_speed(const double d[8], double t, char *message, size_t size) {
    double speed = hypot(d[2], d[3]);
    if (speed <= USVC_MAX_REFERENCE_SPEED) return 0;
    return fail(message, size, "the reference speed %.6g m/s at t = %.6g s is beyond the limit of %g m/s (no surface "
                "vessel is that fast); lower the trajectory's speed", speed, t, USVC_MAX_REFERENCE_SPEED);
}

/* ControllerConfig._check_delays: each delay and their sum within USVC_MAX_DELAY_SAMPLES samples. */
static int check_delays(const usvc_parameters *p, char *message, size_t size) {
    double longest = USVC_MAX_DELAY_SAMPLES * p->sample_time;
    const struct { const char *name; double value; } delays[] = {
        {"measurement_delay", p->measurement_delay}, {"actuation_delay", p->actuation_delay},
    };
    for (size_t t = 0; t < sizeof delays / sizeof *delays; t++)
        if (delays[t].value > longest)
            return fail(message, size, "%s = %g s is beyond the limit of %d samples (%g s at sample_time = %g s): the "
                        "predictor integrates every delayed sample at every sample; give a delay <= %g s",
                        delays[t].name, delays[t].value, USVC_MAX_DELAY_SAMPLES, longest, p->sample_time, longest);
    if (p->measurement_delay + p->actuation_delay > longest)
        return fail(message, size, "measurement_delay + actuation_delay = %g + %g s is beyond the limit of %d samples "
                    "(%g s at sample_time = %g s): the predictor integrates every delayed sample at every sample; "
                    "give delays summing to <= %g s", p->measurement_delay, p->actuation_delay,
                    USVC_MAX_DELAY_SAMPLES, longest, p->sample_time, longest);
    return 0;
}

/* ControllerConfig.__post_init__ and the FMU's checks on the resolved parameters: the single-field
 * limits (generated, usvc_check_ranges: the FMU-level ones first), then the relational checks. */
static int validate(const usvc_parameters *p, char *message, size_t size) {
    if (usvc_check_ranges(p, message, size) != 0) return -1;
    if (p->Nc > p->Np)
        return fail(message, size, "Nc = %d > Np = %d: the control horizon must not exceed the prediction horizon",
                    p->Nc, p->Np);
    if (check_delays(p, message, size) != 0) return -1;
    double lo, hi;
    weight_range(p, &lo, &hi);
    if (hi > USVC_MAX_WEIGHT_RATIO * lo) {  /* as ControllerConfig compares: the same edge */
        char q[160], r[64];
        return fail(message, size, "Q = %s, R = %s: the weights span %.3g, beyond the limit of %g (the smaller ones "
                    "vanish against the larger in eq. 21's Riccati equation); bring them within a factor 1e12 of one "
                    "another", list(p->Q, 6, q, sizeof q), list(p->R, 2, r, sizeof r), hi / lo,
                    USVC_MAX_WEIGHT_RATIO);
    }
    return validate_wave_model(p, message, size);
}

static uint64_t fnv1a(uint64_t hash, const void *data, size_t size) {
    const unsigned char *bytes = data;
    for (size_t i = 0; i < size; i++) hash = (hash ^ bytes[i]) * 0x100000001b3ull;
    return hash;
}

/* A fingerprint of everything the state's meaning depends on: every numeric parameter, the
 * strings' values and the waypoints. */
static uint64_t fingerprint(const usvc_controller *c, const usvc_parameters *given) {
    uint64_t hash = 0xcbf29ce484222325ull;
    for (int i = 0; i < USVC_N_VARIABLES; i++) {
        const usvc_variable *v = &usvc_variables[i];
        if (v->causality != USVC_PARAMETER) continue;
        const char *at = (const char *)&c->p + v->offset;
        if (v->type == USVC_REAL) hash = fnv1a(hash, at, sizeof(double));
        else if (v->type != USVC_STRING) hash = fnv1a(hash, at, sizeof(int));
        else {
            const char *s = *string_at(given, v->offset);
            hash = fnv1a(hash, s ? s : "", s ? strlen(s) + 1 : 1);
        }
    }
    const usvc_spline *s = &c->trajectory.spline;
    if (s->n) hash = fnv1a(hash, s->coef[0], 2 * (size_t)s->n * sizeof(double));
    return hash;
}

usvc_controller *usvc_create(const usvc_parameters *params, const double chi0[6], double t0,
                             char *message, size_t size) {
    char number[32];
    usvc_controller *c = calloc(1, sizeof *c);
    if (!c) {
        snprintf(message, size, "out of memory for the controller");
        return NULL;
    }
    c->p = *params;
    usvc_parameters *p = &c->p;
    if (usvc_resolve_choices(p, message, size) != 0) goto fail;  /* every choice an item from here on */
    apply_preset(p);
    if (validate(p, message, size) != 0) goto fail;
    usvc_trajectory *tr = &c->trajectory;
    tr->speed = p->trajectory_speed;
    tr->slope = p->trajectory_slope;
    tr->offset = p->trajectory_offset;
    tr->amplitude = p->trajectory_amplitude;
    tr->wavenumber = p->trajectory_wavenumber;
    if (p->trajectory_kind == USVC_TRAJECTORY_KIND_LINE) {
        tr->kind = USVC_LINE;
    } else if (p->trajectory_kind == USVC_TRAJECTORY_KIND_SINE) {
        tr->kind = USVC_SINE;
    } else {  /* USVC_TRAJECTORY_KIND_WAYPOINTS */
        tr->kind = USVC_WAYPOINTS;
        if (!p->trajectory_file || !*p->trajectory_file) {
            snprintf(message, size, "trajectory_kind = 'waypoints' needs trajectory_file (a CSV of t,x,y rows)");
            goto fail;
        }
        if (usvc_spline_from_csv(&tr->spline, p->trajectory_file, message, size) != 0) goto fail;
    }
    c->vessel = (usvc_vessel){p->m11, p->m22, p->m33, p->d11, p->d22, p->d33};
    c->h = p->sample_time;
    c->actuation = (int)nearbyint(p->actuation_delay / p->sample_time);  /* Python's round: half to even */
    c->delay = (int)nearbyint(p->measurement_delay / p->sample_time) + c->actuation;
    c->sway_model = p->reference_model == USVC_REFERENCE_MODEL_SWAY_CONSISTENT;
    if (c->sway_model && !(p->m22 > p->m11)) {
        char m11[32];
        snprintf(message, size, "reference_model = 'sway_consistent' needs m22 > m11 (m11 = %s, m22 = %s): the "
                 "crab-angle ODE is unstable for forward motion otherwise; use reference_model = 'paper'",
                 usvc_repr(p->m11, m11), usvc_repr(p->m22, number));
        goto fail;
    }
    c->wave_model = p->disturbance_model == USVC_DISTURBANCE_MODEL_WAVE;
    c->forecasting = c->wave_model && p->use_observer;
    c->compensation_sign = p->paper_printed_signs ? 1.0 : -1.0;
    usvc_mpc_settings mpc = usvc_mpc_settings_from(p);
    if (usvc_mpc_init(&c->mpc, &mpc, message, size) != 0) goto fail;
    c->applied = calloc((size_t)(2 * c->delay + 1), sizeof *c->applied);
    c->forecast = calloc((size_t)(3 * (c->delay + p->Np)), sizeof *c->forecast);
    c->offsets = calloc((size_t)(2 * p->Nc), sizeof *c->offsets);
    c->drift = calloc((size_t)(6 * p->Np), sizeof *c->drift);
    c->references = calloc((size_t)(6 * c->actuation + 1), sizeof *c->references);
    if (!c->applied || !c->forecast || !c->offsets || !c->drift || !c->references) {
        snprintf(message, size, "out of memory for the delay and horizon buffers");
        goto fail;
    }
    if (usvc_reset(c, chi0, t0, message, size) != 0) goto fail;
    c->fingerprint = fingerprint(c, params);
    for (int i = 0; i < USVC_N_VARIABLES; i++)  /* strings are the caller's: none is kept */
        if (usvc_variables[i].type == USVC_STRING && usvc_variables[i].causality == USVC_PARAMETER)
            *(const char **)((char *)p + usvc_variables[i].offset) = NULL;
    return c;
fail:
    usvc_free(c);
    return NULL;
}

#ifndef USVC_LOOKAHEAD  /* samples: the refresh a sample needs begun that much earlier (terminal.h); 0: none */
#define USVC_LOOKAHEAD 6
#endif

/* (u_R, r_R, psi_R) of the samples `first`..`last` after the one at t (0: the sample at t, before
 * its step) into design[0..last - first], as usvc_step will compute them there if the host steps
 * at multiples of the sample time and the transition does not latch in between (the tracking
 * differentiator stepped on a copy); `position` decides the latch at sample 0. The terminal cost's
 * look-ahead: a wrong prediction costs only the refresh in its own sample. */
static void predict_designs(const usvc_controller *c, double t, int first, int last, const double position[2],
                            double (*design)[3]) {
    usvc_differentiator td = c->td;
    int latched = c->latched;
    double heading = c->heading, n = nearbyint(t / c->h), d[8], chi_R[6] = {0}, tau_R[2];
    for (int j = first ? 1 : 0; j <= last; j++) {  /* the samples before `first` step the differentiator */
        usvc_trajectory_evaluate(&c->trajectory, (j ? (n + j) * c->h : t) + c->actuation * c->h, d);
        if (c->p.use_transition && !j)
            latched = latched || hypot(position[0] - d[0], position[1] - d[1]) <= c->p.switch_distance;
        if (c->p.use_transition && !latched) {
            double target[2] = {d[0], d[1]}, out[6];
            usvc_differentiator_step(&td, target, out);
            memcpy(d, out, sizeof out);
            d[6] = d[7] = 0.0;
        }
        usvc_flat_reference(d, &c->vessel, heading, chi_R, tau_R);
        heading = chi_R[2];
        if (j >= first) {
            design[j - first][0] = chi_R[3];
            design[j - first][1] = chi_R[5];
            design[j - first][2] = chi_R[2];
        }
    }
}

int usvc_reset(usvc_controller *c, const double chi0[6], double t0, char *message, size_t size) {
    const usvc_parameters *p = &c->p;
    if (!all_finite(chi0, 6) || !isfinite(t0)) {
        snprintf(message, size, "initial state or start time is not finite; pass a finite [x, y, psi, u, v, r]");
        return -1;
    }
    /* each component from its settings (usvc_settings.h, generated from controller/'s settings classes) */
    usvc_transition_settings transition = usvc_transition_settings_from(p);
    usvc_observer_settings observer = usvc_observer_settings_from(p);
    usvc_wave_settings wave = usvc_wave_settings_from(p);
    usvc_terminal_settings terminal = usvc_terminal_settings_from(p);
    usvc_sway_settings sway = usvc_sway_settings_from(p);
    usvc_differentiator_init(&c->td, &transition, chi0, c->h);
    c->latched = 0;
    usvc_observer_init(&c->observer, &observer, c->h, chi0 + 3);
    usvc_wave_init(&c->wave, &wave, c->h);
    usvc_terminal_init(&c->terminal, &terminal, c->h);
    usvc_sway_init(&c->sway, &sway, c->h);
    usvc_monitor_init(&c->sway_monitor, c->h, USVC_SWAY_MONITOR_FLOOR, 0.0, USVC_MONITOR_MEMORY,
                      USVC_MONITOR_OFF_RATIO);
    usvc_monitor_init(&c->wave_monitor, c->h, USVC_WAVE_MONITOR_FLOOR, USVC_MONITOR_RESIDUAL_SMOOTHING,
                      USVC_WAVE_MONITOR_WARM_UP, USVC_WAVE_MONITOR_OFF_RATIO);
    c->paper_estimate[0] = c->paper_estimate[1] = c->paper_estimate[2] = 0.0;
    usvc_mpc_reset(&c->mpc);
    c->heading = chi0[2];
    c->tau_err[0] = c->tau_err[1] = 0.0;
    memset(c->applied, 0, (size_t)(2 * c->delay) * sizeof *c->applied);
    memset(c->references, 0, (size_t)(6 * c->actuation) * sizeof *c->references);
    usvc_trend_init(&c->trend, c->h);
    c->samples = 0.0;
    c->t_last = t0;
    double d[8];
    usvc_trajectory_evaluate(&c->trajectory, t0, d);
    if (check_reference_speed(d, t0, message, size) != 0) return -1;
    if (p->use_terminal_cost) {  /* a kappa outside eq. 21's window fails here, not mid-run */
        if (usvc_terminal_check(&c->terminal, p->speed_floor, 0.0, message, size) != 0
            || usvc_terminal_check(&c->terminal, hypot(d[2], d[3]), 0.0, message, size) != 0)
            return -1;
        if (USVC_LOOKAHEAD && !c->sway_model) {  /* the refreshes of the first samples (the transition's ramp), here */
            double design[USVC_AHEAD_TABLE][3];
            predict_designs(c, t0, 0, USVC_AHEAD_TABLE - 1, chi0, design);
            usvc_terminal_prepare(&c->terminal, (const double (*)[3])design, USVC_AHEAD_TABLE);
        }
    }
    return 0;
}

void usvc_free(usvc_controller *c) {
    if (!c) return;
    usvc_mpc_free(&c->mpc);
    usvc_spline_free(&c->trajectory.spline);
    free(c->applied);
    free(c->forecast);
    free(c->offsets);
    free(c->drift);
    free(c->references);
    free(c);
}

double usvc_sample_time(const usvc_controller *c) {
    return c->h;
}

void usvc_terminal_counts(const usvc_controller *c, long counts[3]) {
    counts[0] = c->terminal.dare_count;
    counts[1] = c->terminal.lyapunov_count;
    counts[2] = c->terminal.kappa_reductions;
}

void usvc_terminal_ahead_counts(const usvc_controller *c, long counts[2]) {
    counts[0] = c->terminal.ahead_hits;
    counts[1] = c->terminal.ahead_misses;
}

/* derivs of the reference at t: the trajectory, or the transition process until latched; -1 with a
 * message if the trajectory is faster than a vessel can be. */
static int reference_derivatives(usvc_controller *c, double t, const double position[2], double d[8], char *message,
                                 size_t size) {
    usvc_trajectory_evaluate(&c->trajectory, t, d);
    if (check_reference_speed(d, t, message, size) != 0) return -1;
    if (!c->p.use_transition) return 0;
    c->latched = c->latched || hypot(position[0] - d[0], position[1] - d[1]) <= c->p.switch_distance;
    if (c->latched) return 0;
    double target[2] = {d[0], d[1]}, out[6];
    usvc_differentiator_step(&c->td, target, out);
    memcpy(d, out, sizeof out);
    d[6] = d[7] = 0.0;
    return 0;
}

/* The MPC's input offsets (Nc x 2) and drift (Np x 6) from the wave model's forecast `ahead` (>= Np
 * rows from this sample's; tracking.py _horizon_terms): at step i the compensation of eq. 29 is
 * the forecast over that step, offset_i = tau_R - [ahead_u, ahead_r]_i; the sway force no
 * actuator cancels drives the error model by what the reference does not balance,
 * drift_i = h [0, 0, 0, 0, (ahead_v,i - balanced_v) / m22, 0], times the wave model's weight. */
static void horizon_terms(usvc_controller *c, const double *ahead, const double tau_R[2], double balanced_v,
                          double weight) {
    const usvc_parameters *p = &c->p;
    for (int i = 0; i < p->Nc; i++) {
        c->offsets[2 * i] = tau_R[0] + c->compensation_sign * ahead[3 * i];
        c->offsets[2 * i + 1] = tau_R[1] + c->compensation_sign * ahead[3 * i + 2];
    }
    double scale = weight * c->h / c->vessel.m22;
    for (int i = 0; i < p->Np; i++) c->drift[6 * i + 4] = scale * (ahead[3 * i + 1] - balanced_v);
}

/* The disturbance model's observer (the wave model's or the paper's): advance to this sample with
 * nu (3), then tau_d_hat (3); and record the tau3 applied from this sample on. */
static void observer_estimate(usvc_controller *c, const double nu[3], double tau_d_hat[3]) {
    if (c->wave_model)
        usvc_wave_estimate(&c->wave, nu, tau_d_hat);
    else
        usvc_observer_estimate(&c->observer, nu, tau_d_hat);
}

static void observer_hold(usvc_controller *c, const double nu[3], const double tau3[3]) {
    if (c->wave_model) usvc_wave_hold(&c->wave, nu, tau3);
    if (!c->wave_model || c->forecasting) usvc_observer_hold(&c->observer, nu, tau3);
}

/* The wave model's estimate tau_d_hat (3) and forecast (c->forecast) blended in place with the
 * paper observer's held estimate by the wave monitor, updated once the wave model's oscillators run;
 * returns the weight (TrackingController._monitored_forecast). */
static double monitored_forecast(usvc_controller *c, const double nu[3], double tau_d_hat[3]) {
    usvc_wave_observer *o = &c->wave;
    double paper[3];
    usvc_observer_estimate(&c->observer, nu, paper);
    if (o->samples > o->start_samples && o->innovated) {
        double held[3];
        for (int i = 0; i < 3; i++) held[i] = o->sample_mean[i] - c->paper_estimate[i];
        usvc_monitor_update(&c->wave_monitor, o->innovation, held);
    }
    memcpy(c->paper_estimate, paper, sizeof paper);
    double weight = c->wave_monitor.weight;
    usvc_blend(paper, tau_d_hat, weight, 3, tau_d_hat);
    if (weight > 0.0)
        for (int i = 0; i < c->delay + c->p.Np; i++) usvc_blend(paper, c->forecast + 3 * i, weight, 3, c->forecast + 3 * i);
    return weight > 0.0 ? weight : 0.0;
}

/* The sway-consistent reference blended with the paper's (eq. 6) by the sway monitor, updated while
 * the crab-angle ODE runs; returns the weight (TrackingController._monitored_sway_reference). */
static double monitored_sway_reference(usvc_controller *c, const double d[8], double tau_dv, const double chi[6],
                                       double chi_R[6], double tau_R[2]) {
    double chi_s[6], tau_s[2], chi_p[6], tau_p[2];
    usvc_sway_reference(&c->sway, d, tau_dv, c->heading, !(!c->p.use_transition || c->latched), chi_s, tau_s);
    memcpy(chi_R, chi_s, sizeof chi_s);
    memcpy(tau_R, tau_s, sizeof tau_s);
    if (!c->sway.running) return c->sway_monitor.weight;  /* the paper's reference (start, low speed) */
    double model[3] = {chi[4] - chi_s[4], 0.0, 0.0}, paper[3] = {chi[4], 0.0, 0.0};
    usvc_monitor_update(&c->sway_monitor, model, paper);
    double weight = c->sway_monitor.weight;
    if (weight >= 1.0) return 1.0;
    usvc_flat_reference(d, &c->vessel, c->heading, chi_p, tau_p);
    if (weight > 0.0) chi_s[2] = chi_p[2] + usvc_wrap_angle(chi_s[2] - chi_p[2]);
    usvc_blend(chi_p, chi_s, weight, 6, chi_R);
    usvc_blend(tau_p, tau_s, weight, 2, tau_R);
    return weight;
}

/* The disturbance over the d samples predicted over (rows 0 .. d - 1 of c->forecast) and over the sample
 * the command acts (row d; the wave model's forecast after it shifted with it), extrapolated from the
 * estimate's trend (TrackingController._extrapolate): row d is estimate + d trend; the paper's
 * observer's point estimate, lagging a steady rate by 1/l, is taken at j + 1/2 + 1 / (l h) samples
 * over window sample j, the wave model's sample mean at j. */
static void extrapolate(usvc_controller *c, const double tau_d_hat[3], int forecast) {
    int d = c->delay;
    double *f = c->forecast, now[3], trend[3];
    memcpy(now, forecast ? f : tau_d_hat, sizeof now);
    usvc_trend_update(&c->trend, now, trend);
    for (int i = 0; i < 3; i++) {
        double acting = now[i] + d * trend[i];
        if (forecast) {
            double shift = acting - f[3 * d + i];
            for (int j = d; j < d + c->p.Np; j++) f[3 * j + i] += shift;
            for (int j = 0; j < d; j++) f[3 * j + i] = now[i] + j * trend[i];
        } else {
            double lead = 0.5 + 1.0 / (c->p.observer_gains[i] * c->h);
            for (int j = 0; j < d; j++) f[3 * j + i] = now[i] + (j + lead) * trend[i];
            f[3 * d + i] = acting;
        }
    }
}

/* The reference of this sample's time into `reported`: chi_R itself without an actuation delay, else
 * the one computed a samples earlier (the first one computed until there is one), chi_R queued
 * (TrackingController._reference_of_the_sample). */
static void reference_of_the_sample(usvc_controller *c, const double chi_R[6], double reported[6]) {
    if (!c->actuation) {
        memcpy(reported, chi_R, 6 * sizeof *reported);
        return;
    }
    if (c->samples == 0.0)
        for (int i = 0; i < c->actuation; i++) memcpy(c->references + 6 * i, chi_R, 6 * sizeof *chi_R);
    memcpy(reported, c->references, 6 * sizeof *reported);
    memmove(c->references, c->references + 6, (size_t)(6 * (c->actuation - 1)) * sizeof *c->references);
    memcpy(c->references + 6 * (c->actuation - 1), chi_R, 6 * sizeof *chi_R);
}

int usvc_step(usvc_controller *c, double t, const double measured[6], usvc_output *out, char *message, size_t size) {
    const usvc_parameters *p = &c->p;
    if (!all_finite(measured, 6)) {
        char text[256];
        snprintf(message, size, "measured_state = %s holds NaN or inf; pass a finite [x, y, psi, u, v, r]",
                 list(measured, 6, text, sizeof text));
        return -1;
    }
    if (!isfinite(t)) {
        snprintf(message, size, "t = %g is not a finite time", t);
        return -1;
    }
    double chi[6], tau_d_hat[3], nu[3] = {measured[3], measured[4], measured[5]};
    memcpy(chi, measured, sizeof chi);
    observer_estimate(c, nu, tau_d_hat);
    /* the wave model's forecast: mean disturbance over each sample from the estimate's (d samples old) on,
     * blended with the paper's held estimate by the wave monitor's weight (not used at weight 0) */
    double wave_weight = 0.0;
    int forecast = 0;
    if (c->forecasting) {
        usvc_wave_forecast(&c->wave, c->delay + p->Np, c->forecast);
        wave_weight = monitored_forecast(c, nu, tau_d_hat);
        forecast = wave_weight > 0.0;
    }
    double zero[3] = {0.0, 0.0, 0.0};
    const double *disturbance = p->use_observer ? tau_d_hat : zero;  /* over this sample (held: the paper) */
    if (forecast) disturbance = c->forecast + 3 * c->delay;
    int delayed = c->delay > 0;
    if (delayed) {  /* pair the measurement with the command acting then, predict to when this command acts */
        double tau3[3] = {c->applied[0], 0.0, c->applied[1]};
        observer_hold(c, nu, tau3);
        if (p->use_observer && c->actuation) {  /* the disturbance over each delayed sample, and the command's */
            extrapolate(c, tau_d_hat, forecast);
            disturbance = c->forecast + 3 * c->delay;
            usvc_predict(&c->vessel, chi, c->applied, c->delay, c->forecast, 3, c->h);
        } else if (forecast) {  /* the forecast over each delayed sample */
            usvc_predict(&c->vessel, chi, c->applied, c->delay, c->forecast, 3, c->h);
        } else {
            usvc_predict(&c->vessel, chi, c->applied, c->delay, disturbance, 0, c->h);
        }
    }
    double d[8], chi_R[6], tau_R[2];
    if (reference_derivatives(c, t + c->actuation * c->h, chi, d, message, size) != 0) return -1;
    if (c->wave_model && p->use_transition && !c->latched)
        usvc_wave_hold_start(&c->wave);  /* the wave model's oscillators wait for the transient's end */
    double sway_weight = 0.0;
    if (!c->sway_model)
        usvc_flat_reference(d, &c->vessel, c->heading, chi_R, tau_R);
    else
        sway_weight = monitored_sway_reference(c, d, disturbance[1], chi, chi_R, tau_R);
    c->heading = chi_R[2];
    double offset[2];  /* applied tau = offset + tau_err */
    offset[0] = tau_R[0] + c->compensation_sign * disturbance[0];
    offset[1] = tau_R[1] + c->compensation_sign * disturbance[2];
    double err[6];
    for (int i = 0; i < 6; i++) err[i] = chi[i] - chi_R[i];
    err[2] = usvc_wrap_angle(err[2]);
    double A[36], B[12], Ad[36], Bd[12], P[64];
    usvc_jacobians(&c->vessel, chi_R, A, B);
    for (int i = 0; i < 36; i++) Ad[i] = (i % 7 == 0 ? 1.0 : 0.0) + A[i] * c->h;  /* eq. 15 */
    for (int i = 0; i < 12; i++) Bd[i] = B[i] * c->h;
    if (p->use_terminal_cost && usvc_terminal_weight(&c->terminal, chi_R[3], chi_R[5], chi_R[2], P, message, size))
        return -1;
    if (USVC_LOOKAHEAD && p->use_terminal_cost && !c->sway_model) {  /* the sway reference: not predictable */
        double design[1][3];
        predict_designs(c, t, USVC_LOOKAHEAD, USVC_LOOKAHEAD, chi, design);
        usvc_terminal_ahead(&c->terminal, design[0][0], design[0][1], design[0][2], USVC_LOOKAHEAD);
    }
    double start = usvc_seconds();
    usvc_qp_result qp;
    if (forecast) {
        horizon_terms(c, disturbance, tau_R, sway_weight * disturbance[1], wave_weight);
        usvc_mpc_solve(&c->mpc, err, c->tau_err, Ad, Bd, p->use_terminal_cost ? P : NULL, c->offsets, 2, c->drift,
                       &qp);
    } else {
        usvc_mpc_solve(&c->mpc, err, c->tau_err, Ad, Bd, p->use_terminal_cost ? P : NULL, offset, 0, NULL, &qp);
    }
    out->solve_time = usvc_seconds() - start;
    double tau[2];
    for (int b = 0; b < 2; b++) {
        tau[b] = fmin(fmax(offset[b] + c->tau_err[b] + qp.du0[b], p->tau_min[b]), p->tau_max[b]);
        c->tau_err[b] = tau[b] - offset[b];
    }
    if (delayed) {
        memmove(c->applied, c->applied + 2, (size_t)(2 * (c->delay - 1)) * sizeof *c->applied);
        c->applied[2 * (c->delay - 1)] = tau[0];
        c->applied[2 * (c->delay - 1) + 1] = tau[1];
    } else {
        double tau3[3] = {tau[0], 0.0, tau[1]};
        observer_hold(c, nu, tau3);
    }
    reference_of_the_sample(c, chi_R, out->reference);
    c->samples += 1;
    c->t_last = t;
    memcpy(out->tau, tau, sizeof tau);
    memcpy(out->disturbance_estimate, tau_d_hat, sizeof tau_d_hat);
    out->wave_frequency = c->wave_model ? c->wave.omega : 0.0;
    out->sway_weight = sway_weight;
    out->wave_weight = wave_weight;
    out->sway_ratio = c->sway_model ? c->sway_monitor.ratio : 0.0;
    out->wave_ratio = c->forecasting ? c->wave_monitor.ratio : 0.0;
    out->qp_status = qp.status;
    out->qp_status_text = qp.status_text;
    out->state_bounds_active = qp.state_bounds_active;
    return 0;
}

/* -- state ------------------------------------------------------------------------------------ */
/* Layout: header (magic, version, fingerprint halves, Np, Nc, d + a), then the fields of
 * controller_state below, in its order, its parts' fields where it names a part (state_table.h;
 * version 7: with the wave observer's, for disturbance_model = "wave", the references of
 * actuation_delay, the estimate's trend and the consistency monitors). The table sizes, saves,
 * checks and restores the state; a state of another version, size or parameter fingerprint is
 * refused. */
enum { HEADER = 7 };

static int has_wave_model(const void *c) {
    return ((const usvc_controller *)c)->wave_model;
}

static int has_sway_model(const void *c) {
    return ((const usvc_controller *)c)->sway_model;
}

static int is_forecasting(const void *c) {
    return ((const usvc_controller *)c)->forecasting;
}

static size_t applied_length(const void *c) {
    return 2 * (size_t)((const usvc_controller *)c)->delay;
}

static size_t references_length(const void *c) {
    return 6 * (size_t)((const usvc_controller *)c)->actuation;
}

static const usvc_state_field controller_fields[] = {
    {USVC_STATE_PART(usvc_controller, td, &usvc_differentiator_state)},
    {USVC_STATE_FIELD(usvc_controller, latched, 1, USVC_STATE_FLAG), .type = USVC_STATE_INT},
    {USVC_STATE_PART(usvc_controller, observer, &usvc_observer_state)},
    {USVC_STATE_PART(usvc_controller, wave, &usvc_wave_state), .present = has_wave_model},
    {USVC_STATE_FIELD(usvc_controller, tau_err, 2, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_controller, applied, 0, USVC_STATE_FINITE), .indirect = 1, .length = applied_length},
    {USVC_STATE_FIELD(usvc_controller, references, 0, USVC_STATE_FINITE), .indirect = 1, .length = references_length},
    {USVC_STATE_PART(usvc_controller, trend, &usvc_trend_state)},
    {USVC_STATE_FIELD(usvc_controller, heading, 1, USVC_STATE_FINITE)},
    {USVC_STATE_PART(usvc_controller, sway, &usvc_sway_state)},
    {USVC_STATE_PART(usvc_controller, sway_monitor, &usvc_monitor_state), .present = has_sway_model},
    {USVC_STATE_PART(usvc_controller, wave_monitor, &usvc_monitor_state), .present = is_forecasting},
    {USVC_STATE_FIELD(usvc_controller, paper_estimate, 3, USVC_STATE_FINITE), .present = is_forecasting},
    {USVC_STATE_FIELD(usvc_controller, samples, 1, USVC_STATE_COUNT)},
    {USVC_STATE_FIELD(usvc_controller, t_last, 1, USVC_STATE_FINITE)},
    {USVC_STATE_PART(usvc_controller, mpc, &usvc_mpc_state)},
    {USVC_STATE_PART(usvc_controller, terminal, &usvc_terminal_state)},
};
static const usvc_state_table controller_state = USVC_STATE_TABLE(controller_fields);

static void header(const usvc_controller *c, double h[HEADER]) {
    h[0] = STATE_MAGIC;
    h[1] = STATE_VERSION;
    h[2] = (double)(uint32_t)(c->fingerprint >> 32);
    h[3] = (double)(uint32_t)c->fingerprint;
    h[4] = c->p.Np;
    h[5] = c->p.Nc;
    h[6] = c->delay;
}

size_t usvc_state_size(const usvc_controller *c) {
    return HEADER + usvc_state_table_size(&controller_state, c);
}

void usvc_state_save(const usvc_controller *c, double *state) {
    header(c, state);
    usvc_state_table_save(&controller_state, c, state + HEADER);
}

int usvc_state_load(usvc_controller *c, const double *state, size_t count, char *message, size_t size) {
    double h[HEADER];
    header(c, h);
    size_t expected = usvc_state_size(c);
    if (count != expected || memcmp(state, h, sizeof h) != 0) {
        snprintf(message, size, "the controller state (%zu values) is not one of this controller (%zu values, same "
                 "parameters); restore a state saved by an instance with the same parameters", count, expected);
        return -1;
    }
    char name[96];
    if (usvc_state_table_check(&controller_state, c, state + HEADER, name, sizeof name) != 0) {
        snprintf(message, size, "the controller state holds an invalid %s; it is corrupt", name);
        return -1;
    }
    usvc_state_table_restore(&controller_state, c, state + HEADER);
    return 0;
}
