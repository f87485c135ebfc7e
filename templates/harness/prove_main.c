/*
 * Entry point of the Frama-C Eva proof (gen/checks/prove.py, `clutchgen prove`).
 *
 * clutch_ctrl_step is analysed once with a state struct of arbitrary bytes
 * and every input over its type's full range. Every state the controller can
 * ever be in, after any input sequence, is some bit pattern, and so is covered
 * by this one call: zero alarms here means no overflow, invalid shift,
 * out-of-bounds index or uninitialised read in any step of any launch. Every
 * block is then called on its own with arbitrary arguments and state, for the
 * same guarantee on the blocks' own interfaces.
 *
 * The properties Eva must also prove (each a call of prove_fail, whose
 * precondition is false, on a path that must be dead):
 *   - every output is written and lies within interface.json's raw min/max;
 *   - the state after the step holds a known phase and an in-range delay head;
 *   - clutch_interp_cell always returns a cell inside the grid;
 *   - the friction observer's window head stays inside its window.
 */
#include "__fc_builtin.h"

#include "clutch_ctrl.h"
#include "clutch_friction.h"
#include "clutch_interp.h"
#include "clutch_observer.h"
#include "clutch_predictor.h"
#include "clutch_stab.h"
#include "clutch_tables.h"
#include "fuzz_limits.h"

/*@ requires \false;
    assigns \nothing; */
void prove_fail(void);

static void arbitrary(void *p, unsigned long n)
{
    Frama_C_make_unknown((char *)p, n);
}

static int32_t any32(void)
{
    int32_t v;
    arbitrary(&v, sizeof v);
    return v;
}

int main(void)
{
    clutch_ctrl_t c;
    clutch_ctrl_in_t in;
    clutch_ctrl_out_t out;
    clutch_cell_t cell;
    clutch_observer_t obs;
    clutch_delay_t dl;
    uint16_t k;
    uint16_t k2;
    clutch_friction_t fr;
    int16_t x;
    int32_t g;
    int32_t y;
    volatile int32_t sink;

    /* The controller: any state, any inputs. */
    arbitrary(&c, sizeof c);
    arbitrary(&in, sizeof in);
    clutch_ctrl_step(&c, &in, &out);
#define CHECK_OUT(name, ctype, lo, hi) \
    if ((long long)out.name < (long long)(lo) || (long long)out.name > (long long)(hi)) { \
        prove_fail(); \
    }
    IFACE_OUTPUTS(CHECK_OUT)
#undef CHECK_OUT
    if (c.phase > IFACE_PHASE_MAX || c.delay.head >= CLUTCH_DELAY_STEPS) {
        prove_fail();
    }

    /* Re-arming from any state. */
    arbitrary(&c, sizeof c);
    clutch_ctrl_init(&c);
    clutch_ctrl_step(&c, &in, &out);

    /* Every block on its own: arbitrary arguments and block state. */
    clutch_interp_cell(any32(), any32(), &cell);
    if (cell.ie > CLUTCH_NE - 2U || cell.ic > CLUTCH_NC - 2U || cell.we < 0 || cell.we > 32768
        || cell.wc < 0 || cell.wc > 32768) {
        prove_fail();
    }
    arbitrary(&cell, sizeof cell);
    arbitrary(&k, sizeof k);
    sink = clutch_interp_y10(&cell);
    clutch_interp_traj(&cell, k, &g, &y);
    sink = g;
    sink = y;
    arbitrary(&k2, sizeof k2);
    clutch_interp_traj_at(&cell, k, k2, &g, &y);
    sink = g;
    sink = y;
    arbitrary(&fr, sizeof fr);
    clutch_friction_propagate(&fr, any32(), any32());
    if (fr.head >= CLUTCH_FRIC_N) {
        prove_fail();
    }
    arbitrary(&fr, sizeof fr);
    clutch_friction_sample(&fr, any32());
    arbitrary(&fr, sizeof fr);
    clutch_friction_propagate_sample(&fr, any32(), any32(), any32());
    if (fr.head >= CLUTCH_FRIC_N) {
        prove_fail();
    }
    arbitrary(&fr, sizeof fr);
    clutch_friction_skip(&fr);
    clutch_friction_reset(&fr, any32());
    arbitrary(&obs, sizeof obs);
    clutch_observer_step(&obs, any32(), any32());
    sink = clutch_predict(&obs, any32());
    arbitrary(&obs, sizeof obs);
    sink = clutch_predict(&obs, any32());
    arbitrary(&dl, sizeof dl);
    arbitrary(&x, sizeof x);
    sink = clutch_delay_push(&dl, x);
    if (dl.head >= CLUTCH_DELAY_STEPS) {
        prove_fail();
    }
    sink = clutch_stab(any32(), any32());
    (void)sink;
    return 0;
}
