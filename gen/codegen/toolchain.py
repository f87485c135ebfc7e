"""The toolchain facts of the generated C, in one place: warning flags, targets, the API structs' layout.

Every build of a generated folder (the cffi host build in :mod:`gen.twins.build`,
the target builds and analysers in :mod:`gen.checks`) and every document that
states them (the ECU README) take them from here.
"""

from __future__ import annotations

from typing import Any

#: Flags of the host build: the ECU build's strictness, warnings as errors.
STRICT_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wsign-conversion",
                "-Wshadow", "-Werror", "-O2"]

CDEF = """
typedef struct { uint16_t ie; uint16_t ic; int32_t we; int32_t wc; int32_t dg; int32_t gcf; } clutch_cell_t;
typedef struct { int32_t omega_hat; int32_t gamma_c_hat; } clutch_observer_t;
typedef struct { int16_t line[%(delay)d]; uint16_t head; } clutch_delay_t;
typedef struct {
    int16_t pedal; int16_t engine_speed_can; int16_t engine_torque_can; int16_t gearbox_speed;
} clutch_ctrl_in_t;
typedef struct {
    int16_t clutch_torque_cmd; int16_t engine_torque_cmd; int16_t engine_speed_pred;
    int16_t clutch_torque_est; int16_t slip_ref; uint8_t phase;
} clutch_ctrl_out_t;
typedef struct {
    clutch_observer_t obs; clutch_delay_t delay; clutch_cell_t cell;
    int32_t clutch_cmd; int32_t engine_cmd; int32_t gamma_e0; int32_t k_corr; int32_t slip_ref;
    uint16_t k; uint8_t phase;
} clutch_ctrl_t;
void clutch_interp_cell(int32_t gamma_e0, int32_t dgamma_c, clutch_cell_t *cell);
int32_t clutch_interp_y10(const clutch_cell_t *cell);
void clutch_interp_traj(const clutch_cell_t *cell, uint16_t k, int32_t *gamma_c_ref, int32_t *y1_ref);
void clutch_observer_init(clutch_observer_t *o);
void clutch_observer_step(clutch_observer_t *o, int32_t omega_bar, int32_t gamma_e_bar);
void clutch_delay_init(clutch_delay_t *d);
int16_t clutch_delay_push(clutch_delay_t *d, int16_t gamma_e_raw);
int32_t clutch_predict(const clutch_observer_t *o, int32_t gamma_e_bar_delayed);
int32_t clutch_stab(int32_t y1, int32_t y1_ref);
void clutch_ctrl_init(clutch_ctrl_t *c);
void clutch_ctrl_step(clutch_ctrl_t *c, const clutch_ctrl_in_t *in, clutch_ctrl_out_t *out);
size_t clutch_sizeof_ctrl(void);
void clutch_ctrl_step_batch(size_t n, clutch_ctrl_t *c, const clutch_ctrl_in_t *in, clutch_ctrl_out_t *out);
"""

#: Flags shared by both targets (besides the strict warning set).
ARM_COMMON = ["-mthumb", "-mfloat-abi=soft", "-Os", "-ffunction-sections"]
#: The two targets of the hand-off and their machine flags.
TARGETS: dict[str, list[str]] = {
    "cortex-m4": ["-mcpu=cortex-m4", *ARM_COMMON],
    "cortex-m0": ["-mcpu=cortex-m0", *ARM_COMMON],
}
#: The analysis flags added to every target compile.
ANALYSIS_FLAGS = ["-fstack-usage", "-fcallgraph-info=su"]
#: cppcheck's platform file closest to a 32-bit ARM target (int 32-bit, long 32-bit).
CPPCHECK_PLATFORM = "arm32-wchar_t4"



def strict_target_flags(target: str) -> list[str]:
    """The compile flags of a target: the host's strict set minus -O2, then the target's."""
    return [f for f in STRICT_FLAGS if f != "-O2"] + TARGETS[target]



def struct_layout(delay_steps: int) -> dict[str, Any]:
    """Sizes and field offsets of the API structs, from the cffi declarations of :mod:`gen.twins.build`.

    cffi lays the declared structs out by the C rules of the host ABI, which
    for these members (int16/int32/uint8/uint16 only) are those of AAPCS too;
    the tests compare the result with the cross-compiled objects, and the cffi
    API-mode build checks the declarations against the generated headers.
    """
    import cffi

    ffi = cffi.FFI()
    ffi.cdef(CDEF % {"delay": delay_steps})
    out: dict[str, Any] = {}
    for ctype in ("clutch_ctrl_t", "clutch_ctrl_in_t", "clutch_ctrl_out_t"):
        fields = ffi.typeof(ctype).fields
        out[ctype] = {
            "sizeof": ffi.sizeof(ctype),
            "alignof": ffi.alignof(ctype),
            "offsets": {name: ffi.offsetof(ctype, name) for name, _ in fields},
        }
    return out
