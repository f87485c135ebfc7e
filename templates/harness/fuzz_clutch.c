/*
 * libFuzzer harness for the generated clutch controller (issue 6).
 *
 * Built with clang -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all
 * against the generated sources of one firmware folder (gen/checks/harness.py). The
 * fuzz bytes are a program for the harness:
 *
 *   byte 0          flags: bit 0 set = the state starts as raw bytes taken from
 *                   the input (the state is the caller's memory: any bit
 *                   pattern), otherwise clutch_ctrl_init();
 *   then            operations, each an opcode byte and its operands, until the
 *                   bytes run out (missing bytes read as 0).
 *
 * Operations (opcode % OP_COUNT): set every input and hold it; jump one input;
 * an edge value into one input; CAN frames frozen (stale) while the gearbox
 * speed moves; pedal released and pressed again; a ramp of every input; re-arm
 * with clutch_ctrl_init() or abort with clutch_ctrl_abort(); flip one byte of the state; overwrite the whole
 * state; a closed-loop launch against a small plant model (with a CAN freeze
 * and a pedal release inside it); one call of a single block (the friction
 * observer's among them) with arbitrary arguments and an arbitrary block state; and the re-arm check: after
 * whatever came before, clutch_ctrl_init() and the reference launch must give
 * exactly the outputs of a fresh instance.
 *
 * After every step the outputs are checked against the raw min/max of
 * interface.json (fuzz_limits.h, generated from it) and the state against the
 * invariants every step restores; any violation abort()s, like a sanitizer
 * finding. With -DCLUTCH_FUZZ_TRACE every call and its results are written to
 * a text trace that gen/checks/replay.py replays through the integer twin.
 */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "clutch_consts.h"
#include "clutch_ctrl.h"
#include "clutch_friction.h"
#include "clutch_interp.h"
#include "clutch_observer.h"
#include "clutch_predictor.h"
#include "clutch_stab.h"
#include "clutch_tables.h"
#include "fuzz_limits.h"

#define OP_COUNT 12U
#define MAX_STEPS_PER_INPUT 20000U  /* keeps one input well below libFuzzer's timeout */
#define REF_STEPS 800U              /* reference launch: 4 s at 5 ms */
#define REF_IDLE 40U                /* periods of idle before the pedal is pressed */

/* ------------------------------------------------------------------ counters */

static unsigned long long n_inputs;
static unsigned long long n_steps;
static unsigned long long n_blocks;
static unsigned long long n_rearm;
static unsigned long long n_steps_input;

static void report(void)
{
    fprintf(stderr, "clutch_fuzz: inputs=%llu steps=%llu block_calls=%llu rearm_checks=%llu\n",
            n_inputs, n_steps, n_blocks, n_rearm);
}

static void fail(const char *what, long long value)
{
    fprintf(stderr, "clutch_fuzz: FAILED %s (value %lld) after %llu steps\n", what, value, n_steps);
    abort();
}

/* -------------------------------------------------------------------- trace */

#ifdef CLUTCH_FUZZ_TRACE
FILE *clutch_fuzz_trace; /* set by replay_main.c */
#define TRACE(...) do { if (clutch_fuzz_trace != NULL) { fprintf(clutch_fuzz_trace, __VA_ARGS__); } } while (0)
#else
/* Without tracing the arguments are still evaluated (and so used), then dropped. */
static void trace_nop(const char *fmt, ...)
{
    (void)fmt;
}
#define TRACE(...) trace_nop(__VA_ARGS__)
#endif

/* The state's members in memory order (CLUTCH_FIELDS_clutch_ctrl_t of fuzz_limits.h, generated from
 * gen/codegen/layout.py), as the trace lists them: signed members as %ld, unsigned as %lu. */
#define TR_S(m) TRACE(" %ld", (long)tr_p->m);
#define TR_U(m) TRACE(" %lu", (unsigned long)tr_p->m);
#define TR_AS(m, n) for (i = 0U; i < (n); i++) { TRACE(" %ld", (long)tr_p->m[i]); }
#define TR_AU(m, n) for (i = 0U; i < (n); i++) { TRACE(" %lu", (unsigned long)tr_p->m[i]); }

static void trace_state(const char *tag, const clutch_ctrl_t *c)
{
#ifdef CLUTCH_FUZZ_TRACE
    const clutch_ctrl_t *tr_p = c;
    unsigned i;
    TRACE("%s", tag);
    CLUTCH_FIELDS_clutch_ctrl_t(TR_S, TR_U, TR_AS, TR_AU)
    TRACE("\n");
#else
    (void)tag;
    (void)c;
#endif
}

#ifdef CLUTCH_FUZZ_TRACE
/* A 64-bit FNV-style digest of the state's members, traced after every step. */
static unsigned long long state_digest(const clutch_ctrl_t *c)
{
    unsigned long long h = 14695981039346656037ULL;
    unsigned i;
#define DG_S(m) h = (h ^ (unsigned long long)(long long)c->m) * 1099511628211ULL;
#define DG_U(m) h = (h ^ (unsigned long long)c->m) * 1099511628211ULL;
#define DG_AS(m, n) for (i = 0U; i < (n); i++) { DG_S(m[i]) }
#define DG_AU(m, n) for (i = 0U; i < (n); i++) { DG_U(m[i]) }
    CLUTCH_FIELDS_clutch_ctrl_t(DG_S, DG_U, DG_AS, DG_AU)
#undef DG_S
#undef DG_U
#undef DG_AS
#undef DG_AU
    return h;
}
#endif

/* ------------------------------------------------------------------- reader */

typedef struct {
    const uint8_t *p;
    size_t n;
} rd_t;

static uint8_t rd_u8(rd_t *r)
{
    uint8_t v = 0U;
    if (r->n > 0U) {
        v = *r->p;
        r->p++;
        r->n--;
    }
    return v;
}

static uint16_t rd_u16(rd_t *r)
{
    uint16_t lo = rd_u8(r);
    return (uint16_t)(lo | ((uint16_t)rd_u8(r) << 8));
}

static uint32_t rd_u32(rd_t *r)
{
    uint32_t lo = rd_u16(r);
    return lo | ((uint32_t)rd_u16(r) << 16);
}

/* Two's complement reinterpretation without implementation-defined conversions. */
static int16_t rd_i16(rd_t *r)
{
    int16_t v;
    uint16_t u = rd_u16(r);
    memcpy(&v, &u, sizeof v);
    return v;
}

static int32_t rd_i32(rd_t *r)
{
    int32_t v;
    uint32_t u = rd_u32(r);
    memcpy(&v, &u, sizeof v);
    return v;
}

static int8_t rd_i8(rd_t *r)
{
    int8_t v;
    uint8_t u = rd_u8(r);
    memcpy(&v, &u, sizeof v);
    return v;
}

static void rd_bytes(rd_t *r, void *dst, size_t n)
{
    uint8_t *d = (uint8_t *)dst;
    size_t i;
    for (i = 0U; i < n; i++) {
        d[i] = rd_u8(r);
    }
}

/* Readers by C type name, for the X-macros of fuzz_limits.h. */
#define rd_int8_t rd_i8
#define rd_uint8_t rd_u8
#define rd_int16_t rd_i16
#define rd_uint16_t rd_u16
#define rd_int32_t rd_i32
#define rd_uint32_t rd_u32

/* ------------------------------------------------------------ checked step */

static clutch_ctrl_in_t cur; /* the inputs being applied */

static void check_outputs(const clutch_ctrl_out_t *out)
{
#define CHECK_OUT(name, ctype, lo, hi) \
    if ((long long)out->name < (long long)(lo) || (long long)out->name > (long long)(hi)) { \
        fail("output " #name " outside interface.json min/max", (long long)out->name); \
    }
    IFACE_OUTPUTS(CHECK_OUT)
#undef CHECK_OUT
}

static void check_state(const clutch_ctrl_t *c)
{
    if (c->phase > IFACE_PHASE_MAX) {
        fail("phase in the state is none of interface.json's phases", c->phase);
    }
    if (c->delay.head >= CLUTCH_DELAY_STEPS) {
        fail("delay head outside the line", c->delay.head);
    }
}

static void step(clutch_ctrl_t *c, clutch_ctrl_out_t *out)
{
    clutch_ctrl_step(c, &cur, out);
    n_steps++;
    n_steps_input++;
    check_outputs(out);
    check_state(c);
#ifdef CLUTCH_FUZZ_TRACE
#define TR_IN(name, ctype, lo, hi) TRACE(" %ld", (long)cur.name);
#define TR_OUT(name, ctype, lo, hi) TRACE(" %ld", (long)out->name);
    TRACE("X");
    IFACE_INPUTS(TR_IN)
    TRACE(" :");
    IFACE_OUTPUTS(TR_OUT)
    TRACE(" # %llu\n", state_digest(c));
#undef TR_IN
#undef TR_OUT
#endif
}

static int budget_left(void)
{
    return n_steps_input < MAX_STEPS_PER_INPUT;
}

static void hold(clutch_ctrl_t *c, unsigned periods)
{
    clutch_ctrl_out_t out;
    unsigned i;
    for (i = 0U; i < periods && budget_left(); i++) {
        step(c, &out);
    }
}

static void reinit(clutch_ctrl_t *c)
{
    clutch_ctrl_init(c);
    TRACE("I\n");
    check_state(c);
}

/* --------------------------------------------------------------- the plant */

/* A small launch plant, only to steer the controller through realistic
 * sequences (idle, slip, activation, lock-up): engine and lumped vehicle
 * inertias of the reference vehicle, a rigid shaft, a clutch transmitting
 * mu times the command, an engine torque lag and an idle governor, and the
 * CAN view of the engine (delayed, broadcast every other period). */
#define PL_T 0.005
#define PL_JE 0.16
#define PL_JV 0.54
#define PL_IDLE 84.0
#define PL_HIST 32U

typedef struct {
    double we;        /* engine speed [rad/s] */
    double wg;        /* gearbox input speed [rad/s] */
    double te;        /* engine torque [N m] */
    double mu;        /* transmitted / commanded clutch torque */
    double load;      /* road load at the gearbox input [N m] */
    double est_gain;  /* engine ECU's torque estimate / actual torque */
    unsigned delay;   /* CAN delay [periods] */
    unsigned k;       /* periods since the start */
    int locked;
    double hist_w[PL_HIST];
    double hist_t[PL_HIST];
    double can_w;
    double can_t;
    uint8_t can_n;    /* alive counter of the last frame received */
} plant_t;

static void plant_init(plant_t *p, double mu, double load, double est_gain, unsigned delay, double we0)
{
    unsigned i;
    memset(p, 0, sizeof *p);
    p->we = we0;
    p->te = 8.0;
    p->mu = mu;
    p->load = load;
    p->est_gain = est_gain;
    p->delay = delay % PL_HIST;
    for (i = 0U; i < PL_HIST; i++) {
        p->hist_w[i] = we0;
        p->hist_t[i] = p->te;
    }
    p->can_w = we0;
    p->can_t = p->te;
}

static int16_t to_raw(double v, int frac, long lo, long hi)
{
    double x = v * (double)(1L << frac);
    x = (x >= 0.0) ? (x + 0.5) : (x - 0.5);
    if (x < (double)lo) {
        x = (double)lo;
    }
    if (x > (double)hi) {
        x = (double)hi;
    }
    return (int16_t)(long)x;
}

static double from_raw(long raw, int frac)
{
    return (double)raw / (double)(1L << frac);
}

/* One period of the plant under the controller's last outputs; writes the
 * CAN and gearbox inputs into cur (the pedal is the caller's). */
static void plant_step(plant_t *p, const clutch_ctrl_out_t *out, int freeze_can)
{
    double tc_cmd = from_raw(out->clutch_torque_cmd, IFACE_FRAC_clutch_torque_cmd);
    double te_req = from_raw(out->engine_torque_cmd, IFACE_FRAC_engine_torque_cmd);
    double gov = 4.0 * (PL_IDLE - p->we);
    double cap = p->mu * (tc_cmd > 0.0 ? tc_cmd : 0.0);
    unsigned h;
    if (te_req < gov) {
        te_req = gov;
    }
    if (te_req > 250.0) {
        te_req = 250.0;
    }
    if (te_req < -20.0) {
        te_req = -20.0;
    }
    p->te += (te_req - p->te) * (PL_T / 0.04);
    if (p->locked) {
        double need = (PL_JV * p->te + PL_JE * p->load) / (PL_JE + PL_JV);
        if (need <= cap && need >= -cap) {
            p->we += PL_T * (p->te - p->load) / (PL_JE + PL_JV);
            p->wg = p->we;
        } else {
            p->locked = 0;
        }
    }
    if (!p->locked) {
        double slip = p->we - p->wg;
        double tc = (slip >= 0.0) ? cap : -cap;
        double we = p->we + PL_T * (p->te - tc) / PL_JE;
        double wg = p->wg + PL_T * (tc - p->load) / PL_JV;
        if (wg < 0.0) {
            wg = 0.0; /* the car does not roll back */
        }
        if ((slip > 0.0 && we - wg <= 0.0) || (slip < 0.0 && we - wg >= 0.0)) {
            double w = (PL_JE * we + PL_JV * wg) / (PL_JE + PL_JV);
            we = w;
            wg = w;
            p->locked = 1;
        }
        p->we = we;
        p->wg = wg;
    }
    if (p->we < 0.0) {
        p->we = 0.0; /* stalled */
    }
    /* CAN: history of the engine's view, broadcast every other period. */
    h = p->k % PL_HIST;
    p->hist_w[h] = p->we;
    p->hist_t[h] = p->te * p->est_gain;
    if (!freeze_can && (p->k % 2U) == 0U) {
        unsigned d = (p->k + PL_HIST - p->delay) % PL_HIST;
        p->can_w = p->hist_w[d];
        p->can_t = p->hist_t[d];
        p->can_n = (uint8_t)((p->can_n + 1U) & 15U);
    }
    p->k++;
    cur.engine_speed_can = to_raw(p->can_w, IFACE_FRAC_engine_speed_can, -32768L, 32767L);
    cur.engine_torque_can = to_raw(p->can_t, IFACE_FRAC_engine_torque_can, -32768L, 32767L);
    cur.gearbox_speed = to_raw(p->wg, IFACE_FRAC_gearbox_speed, -32768L, 32767L);
    cur.engine_frame_counter = p->can_n;
}

typedef struct {
    int16_t pedal;
    int16_t pedal_low;      /* pedal value during the release */
    double mu;
    double load;
    double est_gain;
    unsigned delay;
    double we0;
    unsigned idle;          /* periods before the pedal is pressed */
    unsigned n;             /* periods in all */
    unsigned freeze_at;     /* CAN frames frozen from this period ... */
    unsigned freeze_len;    /* ... for this many periods */
    unsigned release_at;    /* pedal released from this period ... */
    unsigned release_len;   /* ... for this many periods, then pressed again */
} launch_t;

/* A closed-loop launch; outs (if given) receives every output. */
static void run_launch(clutch_ctrl_t *c, const launch_t *l, clutch_ctrl_out_t *outs)
{
    plant_t p;
    clutch_ctrl_out_t out;
    unsigned k;
    memset(&out, 0, sizeof out);
    plant_init(&p, l->mu, l->load, l->est_gain, l->delay, l->we0);
    for (k = 0U; k < l->n && budget_left(); k++) {
        int frozen = (k >= l->freeze_at) && (k < l->freeze_at + l->freeze_len);
        int released = (k >= l->release_at) && (k < l->release_at + l->release_len);
        plant_step(&p, &out, frozen);
        cur.pedal = (k < l->idle) ? (int16_t)0 : (released ? l->pedal_low : l->pedal);
        step(c, &out);
        if (outs != NULL) {
            outs[k] = out;
        }
    }
}

/* ------------------------------------------------------ re-arm equivalence */

#define REF_PHASES ((1U << IFACE_PHASE_IDLE) | (1U << IFACE_PHASE_OPEN_LOOP) | (1U << IFACE_PHASE_OPTIMAL) \
                    | (1U << IFACE_PHASE_LOCKED))

static const launch_t REF_LAUNCH = {
    16384, 0, 1.0, 4.0, 1.0, 8U, PL_IDLE, REF_IDLE, REF_STEPS, 0U, 0U, 0U, 0U
};
static clutch_ctrl_out_t ref_outs[REF_STEPS];
static clutch_ctrl_t ref_fresh;
static int ref_ready;

static int same_state(const clutch_ctrl_t *a, const clutch_ctrl_t *b)
{
    unsigned i;
    int same = 1;
#define SAME(m) same = same && a->m == b->m;
#define SAME_A(m, n) for (i = 0U; i < (n); i++) { SAME(m[i]) }
    CLUTCH_FIELDS_clutch_ctrl_t(SAME, SAME, SAME_A, SAME_A)
#undef SAME
#undef SAME_A
    return same;
}

static int same_out(const clutch_ctrl_out_t *a, const clutch_ctrl_out_t *b)
{
    int same = 1;
#define SAME_OUT(name, ctype, lo, hi) same = same && a->name == b->name;
    IFACE_OUTPUTS(SAME_OUT)
#undef SAME_OUT
    return same;
}

static void reference_prepare(void)
{
    clutch_ctrl_t c;
    unsigned k;
    unsigned seen = 0U;
    unsigned long long saved = n_steps_input;
    if (ref_ready) {
        return;
    }
    n_steps_input = 0U;
    memset(&ref_fresh, 0xA5, sizeof ref_fresh);
    clutch_ctrl_init(&ref_fresh);
    c = ref_fresh;
    run_launch(&c, &REF_LAUNCH, ref_outs);
    for (k = 0U; k < REF_STEPS; k++) {
        seen |= 1U << (ref_outs[k].phase & 31U);
    }
    if ((seen & REF_PHASES) != REF_PHASES) {
        fail("the reference launch does not go through idle, open loop, optimal and locked", (long long)seen);
    }
    n_steps_input = saved;
    ref_ready = 1;
}

/* After any history: clutch_ctrl_init() must leave exactly a fresh state, and
 * the reference launch must then give exactly the fresh instance's outputs. */
static void rearm_check(clutch_ctrl_t *c)
{
    clutch_ctrl_out_t outs[REF_STEPS];
    unsigned long long saved = n_steps_input;
    unsigned k;
    reference_prepare();
    reinit(c);
    if (!same_state(c, &ref_fresh)) {
        fail("clutch_ctrl_init left state that a fresh instance does not have", 0);
    }
    n_steps_input = 0U; /* the check always runs to its end */
    run_launch(c, &REF_LAUNCH, outs);
    n_steps_input = saved + REF_STEPS;
    for (k = 0U; k < REF_STEPS; k++) {
        if (!same_out(&outs[k], &ref_outs[k])) {
            fail("re-armed launch differs from a fresh instance at period", (long long)k);
        }
    }
    n_rearm++;
}

/* ------------------------------------------------------------- single blocks */

/* The friction block's members, traced in memory order (CLUTCH_FIELDS_clutch_friction_t). */
static void trace_friction(const clutch_friction_t *tr_p)
{
    unsigned i;
    CLUTCH_FIELDS_clutch_friction_t(TR_S, TR_U, TR_AS, TR_AU)
}

/* One call of the friction block (TDC strategy) on a state of arbitrary bytes: restart, one period's
 * propagation, a sample, a skip, or a propagation and a sample in one call. Every member it writes must then lie within its declared range
 * (clutch_ranges.md, block friction): it clamps what it reads, so no stored value can carry it out.
 * The replay compares every member with the twin's (f_hat's clamp to its range among them). */
static void friction_call(rd_t *r)
{
    clutch_friction_t fr;
    uint8_t op = (uint8_t)(rd_u8(r) % 5U);
    int32_t a;
    int32_t b;
    int32_t w;
    rd_bytes(r, &fr, sizeof fr);
    a = rd_i32(r);
    b = rd_i32(r);
    w = rd_i32(r);
    TRACE("BF %u %ld %ld %ld", (unsigned)op, (long)a, (long)b, (long)w);
    trace_friction(&fr);
    switch (op) {
    case 0: clutch_friction_reset(&fr, a); break;
    case 1: clutch_friction_propagate(&fr, a, b); break;
    case 2: clutch_friction_sample(&fr, a); break;
    case 3: clutch_friction_skip(&fr); break;
    default: clutch_friction_propagate_sample(&fr, a, b, w); break;
    }
    TRACE(" :");
    trace_friction(&fr);
    TRACE("\n");
    if ((op <= 1U || op == 4U) && fr.head >= CLUTCH_FRIC_N) {
        fail("friction: window head outside the window", fr.head);
    }
    if ((op <= 2U || op == 4U) && (fr.omega_hat < SPEED_STATE_MIN || fr.omega_hat > SPEED_STATE_MAX)) {
        fail("friction: speed estimate outside the speed state's range", fr.omega_hat);
    }
    if ((op <= 1U || op == 4U) && (fr.a_hat < 0 || fr.a_hat > TORQUE_STATE_MAX)) {
        fail("friction: actuator estimate outside 0 .. the torque state's bound", fr.a_hat);
    }
}

static void block_call(rd_t *r)
{
    uint8_t which = (uint8_t)(rd_u8(r) % 8U);
    clutch_cell_t cell;
    clutch_observer_t obs;
    clutch_delay_t dl;
    const clutch_cell_t *tr_p = &cell;
    int32_t a;
    int32_t b;
    unsigned i;
    (void)tr_p;
    n_blocks++;
    switch (which) {
    case 0: {
        a = rd_i32(r);
        b = rd_i32(r);
        memset(&cell, 0xA5, sizeof cell);
        clutch_interp_cell(a, b, &cell);
        if (cell.ie > CLUTCH_NE - 2U || cell.ic > CLUTCH_NC - 2U) {
            fail("interp_cell: cell index outside the grid", (long long)cell.ie * 65536 + cell.ic);
        }
        if (cell.we < 0 || cell.we > 32768 || cell.wc < 0 || cell.wc > 32768) {
            fail("interp_cell: weight outside 0..1", (long long)cell.we);
        }
        tr_p = &cell;
        TRACE("BC %ld %ld :", (long)a, (long)b);
        CLUTCH_FIELDS_clutch_cell_t(TR_S, TR_U, TR_AS, TR_AU)
        TRACE("\n");
        break;
    }
    case 1:
    case 2: {
        uint16_t k = rd_u16(r);
        int32_t g = 0;
        int32_t y = 0;
        int32_t y10;
        rd_bytes(r, &cell, sizeof cell);
        y10 = clutch_interp_y10(&cell);
        clutch_interp_traj(&cell, k, &g, &y);
        tr_p = &cell;
        TRACE("BT");
        CLUTCH_FIELDS_clutch_cell_t(TR_S, TR_U, TR_AS, TR_AU)
        TRACE(" %u : %ld %ld %ld\n", (unsigned)k, (long)y10, (long)g, (long)y);
        break;
    }
    case 3: {
        obs.omega_hat = rd_i32(r);
        obs.gamma_c_hat = rd_i32(r);
        a = rd_i32(r);
        b = rd_i32(r);
        TRACE("BO %ld %ld %ld %ld :", (long)obs.omega_hat, (long)obs.gamma_c_hat, (long)a, (long)b);
        clutch_observer_step(&obs, a, b);
        TRACE(" %ld %ld\n", (long)obs.omega_hat, (long)obs.gamma_c_hat);
        break;
    }
    case 4: {
        int16_t x;
        int16_t old;
        int16_t expect;
        uint16_t h;
        rd_bytes(r, &dl, sizeof dl);
        x = rd_i16(r);
        h = (dl.head < CLUTCH_DELAY_STEPS) ? dl.head : 0U;
        expect = dl.line[h];
        TRACE("BD %u", (unsigned)dl.head);
        for (i = 0U; i < CLUTCH_DELAY_STEPS; i++) {
            TRACE(" %d", (int)dl.line[i]);
        }
        old = clutch_delay_push(&dl, x);
        if (dl.head >= CLUTCH_DELAY_STEPS) {
            fail("delay_push: head outside the line", dl.head);
        }
        if (old != expect || dl.line[h] != x) {
            fail("delay_push: not a first-in first-out line", old);
        }
        TRACE(" %d : %d %u", (int)x, (int)old, (unsigned)dl.head);
        for (i = 0U; i < CLUTCH_DELAY_STEPS; i++) {
            TRACE(" %d", (int)dl.line[i]);
        }
        TRACE("\n");
        break;
    }
    case 5: {
        int32_t w;
        obs.omega_hat = rd_i32(r);
        obs.gamma_c_hat = rd_i32(r);
        a = rd_i32(r);
        w = clutch_predict(&obs, a);
        TRACE("BP %ld %ld %ld : %ld\n", (long)obs.omega_hat, (long)obs.gamma_c_hat, (long)a, (long)w);
        break;
    }
    case 6:
        friction_call(r);
        break;
    default: {
        int32_t s;
        a = rd_i32(r);
        b = rd_i32(r);
        s = clutch_stab(a, b);
        TRACE("BS %ld %ld : %ld\n", (long)a, (long)b, (long)s);
        break;
    }
    }
}

/* ---------------------------------------------------------------- the driver */

static int16_t edge_value(uint8_t sel, long lo, long hi)
{
    static const long fixed[] = { -32768L, 32767L, 0L, -1L, 1L };
    long v;
    uint8_t s = (uint8_t)(sel % 11U);
    if (s < 5U) {
        v = fixed[s];
    } else {
        switch (s) {
        case 5: v = lo; break;
        case 6: v = hi; break;
        case 7: v = lo - 1L; break;
        case 8: v = hi + 1L; break;
        case 9: v = lo + 1L; break;
        default: v = hi - 1L; break;
        }
    }
    if (v < -32768L) {
        v = -32768L;
    }
    if (v > 32767L) {
        v = 32767L;
    }
    return (int16_t)v;
}

static int16_t sat16(long v)
{
    return (int16_t)(v < -32768L ? -32768L : (v > 32767L ? 32767L : v));
}

static void set_input(unsigned idx, rd_t *r, int edge)
{
    unsigned i = 0U;
#define SET_IN(name, ctype, lo, hi) \
    if (i == idx) { cur.name = edge ? (ctype)edge_value(rd_u8(r), (lo), (hi)) : rd_##ctype(r); } \
    i++;
    IFACE_INPUTS(SET_IN)
#undef SET_IN
}

static void launch_op(clutch_ctrl_t *c, rd_t *r)
{
    launch_t l;
    l.pedal = (int16_t)(rd_u16(r) & 0x7FFFU);
    l.pedal_low = (int16_t)((int)rd_i8(r) * 16);
    l.mu = 0.4 + (double)rd_u8(r) / 200.0;         /* 0.4 .. 1.675 */
    l.load = (double)rd_i8(r) / 4.0;               /* -32 .. 31.75 N m (a slope either way) */
    l.est_gain = 0.6 + (double)rd_u8(r) / 320.0;   /* 0.6 .. 1.4 */
    l.delay = rd_u8(r) % 24U;
    l.we0 = PL_IDLE + (double)rd_i8(r);
    l.idle = rd_u8(r) % 64U;
    l.n = 20U + 4U * (unsigned)rd_u8(r);           /* up to 5.2 s */
    l.freeze_at = 4U * (unsigned)rd_u8(r);
    l.freeze_len = 2U * (unsigned)rd_u8(r);        /* up to 2.5 s of frozen CAN frames */
    l.release_at = 4U * (unsigned)rd_u8(r);
    l.release_len = (unsigned)rd_u8(r);
    run_launch(c, &l, NULL);
}

static void run_op(clutch_ctrl_t *c, rd_t *r)
{
    uint8_t op = (uint8_t)(rd_u8(r) % OP_COUNT);
    unsigned i;
    switch (op) {
    case 0: /* every input new, held (stale values included) */
#define SET_ALL(name, ctype, lo, hi) cur.name = rd_##ctype(r);
        IFACE_INPUTS(SET_ALL)
#undef SET_ALL
        hold(c, 1U + rd_u8(r));
        break;
    case 1: /* a sudden jump of one input */
        set_input(rd_u8(r) % IFACE_N_INPUTS, r, 0);
        hold(c, 1U + (rd_u8(r) & 7U));
        break;
    case 2: /* a range edge (or one past it) into one input */
        set_input(rd_u8(r) % IFACE_N_INPUTS, r, 1);
        hold(c, 1U + (rd_u8(r) & 7U));
        break;
    case 3: { /* CAN frames frozen for up to 10 s while the gearbox speed moves */
        unsigned n = 1U + 8U * (unsigned)rd_u8(r);
        int16_t d = (int16_t)rd_i8(r);
        clutch_ctrl_out_t out;
        for (i = 0U; i < n && budget_left(); i++) {
            cur.gearbox_speed = sat16((long)cur.gearbox_speed + d);
            step(c, &out);
        }
        break;
    }
    case 4: { /* pedal released, then pressed again */
        int16_t again = rd_i16(r);
        cur.pedal = (int16_t)((int)rd_i8(r) * 8);
        hold(c, 1U + rd_u8(r));
        cur.pedal = again;
        hold(c, 1U + rd_u8(r));
        break;
    }
    case 5: { /* every input ramps to a target */
        clutch_ctrl_in_t from = cur;
        clutch_ctrl_in_t to;
        clutch_ctrl_out_t out;
        unsigned n = 1U + rd_u8(r);
#define RD_TO(name, ctype, lo, hi) to.name = rd_##ctype(r);
        IFACE_INPUTS(RD_TO)
#undef RD_TO
        for (i = 1U; i <= n && budget_left(); i++) {
#define RAMP(name, ctype, lo, hi) \
    cur.name = (ctype)((long)from.name + ((long)to.name - (long)from.name) * (long)i / (long)n);
            IFACE_INPUTS(RAMP)
#undef RAMP
            step(c, &out);
        }
        break;
    }
    case 6: /* re-arm, or abort the launch (phase 5 until the next re-arm) */
        if ((rd_u8(r) & 1U) != 0U) {
            clutch_ctrl_abort(c);
            TRACE("A\n");
        } else {
            reinit(c);
        }
        break;
    case 7: { /* one byte of the caller's memory changes */
        size_t at = rd_u16(r) % sizeof *c;
        ((uint8_t *)c)[at] = rd_u8(r);
        trace_state("S", c);
        break;
    }
    case 8:
        rd_bytes(r, c, sizeof *c);
        trace_state("S", c);
        break;
    case 9:
        launch_op(c, r);
        break;
    case 10:
        block_call(r);
        break;
    default:
        rearm_check(c);
        break;
    }
    trace_state("P", c);
}

int LLVMFuzzerInitialize(int *argc, char ***argv);
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerInitialize(int *argc, char ***argv)
{
    (void)argc;
    (void)argv;
    atexit(report);
    reference_prepare();
    return 0;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    clutch_ctrl_t c;
    rd_t r;
    uint8_t flags;
    r.p = data;
    r.n = size;
    n_inputs++;
    n_steps_input = 0U;
    memset(&cur, 0, sizeof cur);
    TRACE("N\n");
    flags = rd_u8(&r);
    if ((flags & 1U) != 0U) {
        rd_bytes(&r, &c, sizeof c);
        trace_state("S", &c);
    } else {
        memset(&c, 0, sizeof c);
        reinit(&c);
    }
    while (r.n > 0U && budget_left()) {
        run_op(&c, &r);
    }
    return 0;
}
