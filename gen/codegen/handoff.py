"""The ECU team's documents, rendered from the one description (:mod:`gen.codegen.spec`).

* ``README.md``: the integration guide (call period, init and re-arming,
  signals with their raw scaling and ranges, phases, tables, memory, files,
  the library symbols the objects may reference, how to regenerate);
* ``clutch.a2l``: ASAM MCD-2 MC (ASAP2 1.71) description of the calibration
  tables (CUBOID / MAP / CURVE / VALUE with fixed axes, COMPU_METHODs from the
  fixed-point scaling, RECORD_LAYOUTs of the C arrays) and of the controller's
  inputs, outputs and phase as MEASUREMENTs;
* ``DEVIATIONS.md``: the MISRA C 2012 deviations, from ``gen/codegen/misra_deviations.toml``.

Each is a jinja2 template in ``templates/`` rendered with the spec, like the C.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from gen.codegen.layout import CAL_GLOBAL, CAL_STRUCT
from gen.codegen.render import context, environment
from gen.codegen.spectypes import Design, Spec, Table
from gen.codegen.toolchain import (
    CPPCHECK_PLATFORM,
    STRICT_FLAGS,
    STRICT_WARNINGS,
    TARGETS,
    array_lengths,
    struct_layout,
)

#: The documents this module renders, in the order of the README's file list.
HANDOFF_FILES = ("README.md", "clutch.a2l", "DEVIATIONS.md")
#: Where the deviations are kept.
DEVIATIONS_FILE = Path(__file__).resolve().parent / "misra_deviations.toml"

#: External symbols the objects may reference, per target: "yes" (referenced by the
#: arm-none-eabi-gcc 12.2 build), "permitted" (allowed, not referenced today), "-" (not allowed).
ALLOWED_SYMBOLS: tuple[dict[str, Any], ...] = (
    {"symbols": ("memset",), "library": "libc",
     "targets": {"cortex-m4": "permitted", "cortex-m0": "yes"},
     "why": "gcc turns the zeroing loop of `clutch_delay_init` into a call (loop distribution; "
            "`-fno-tree-loop-distribute-patterns` keeps the loop); at -O2 the Cortex-M4 build stores the "
            "words inline instead. Called from `clutch_ctrl_init` only, never from the step."},
    {"symbols": ("__aeabi_lmul",), "library": "libgcc",
     "targets": {"cortex-m4": "-", "cortex-m0": "yes"},
     "why": "the 64-bit product of `cf_mul` / `cf_gain` / `cf_lerp`: ARMv6-M has no 32 x 32 -> 64 "
            "multiply (the Cortex-M4 uses SMULL inline). A leaf of 28 bytes of stack, no division."},
    {"symbols": ("__gnu_thumb1_case_uqi", "__gnu_thumb1_case_sqi", "__gnu_thumb1_case_uhi",
                 "__gnu_thumb1_case_shi", "__gnu_thumb1_case_si"), "library": "libgcc",
     "targets": {"cortex-m4": "-", "cortex-m0": "permitted"},
     "why": "the jump table of the `switch` on the phase in `clutch_ctrl_step`: Thumb-1 has no table "
            "branch, so at -Os gcc calls one of these leaves (4 bytes of stack); at -O2 it loads the "
            "address from a table in `.rodata` instead (the Cortex-M4 uses TBB inline)."},
    {"symbols": ("__aeabi_llsl", "__aeabi_llsr", "__aeabi_lasr"), "library": "libgcc",
     "targets": {"cortex-m4": "permitted", "cortex-m0": "permitted"},
     "why": "64-bit shifts of `cf_shr_rnd`; gcc 12 inlines them, another compiler or version may call "
            "these helpers instead. Constant-time, no division."},
)

#: What each generated file is, for the README's file list.
FILE_DOCS = {
    "clutch_ctrl.h": "the API: `clutch_ctrl_t`, `clutch_ctrl_in_t`, `clutch_ctrl_out_t`, `clutch_ctrl_init`, "
                     "`clutch_ctrl_step`, the phase values and the raw ranges of every signal",
    "clutch_ctrl.c": "the supervisor: the phases of a launch",
    "clutch_fixed.h": "fixed-point primitives (`static inline`): rounding shift, saturation, gain, interpolation",
    "clutch_consts.h": "the constants more than one block uses (gains, bounds, horizon), each defined once",
    "clutch_cal.h": "the calibration: `clutch_cal_t` (every member with its format and limits), the global "
                    "`clutch_cal` and the section macro `CLUTCH_CAL_SECTION`",
    "clutch_cal.c": "the calibration's values, derived from the vehicle file (`const`, placed by `CLUTCH_CAL_SECTION`)",
    "clutch_tables.h": "declarations and formats of the optimal tables",
    "clutch_tables.c": "the optimal tables (`const`, solved offline; generated, not calibration data)",
    "clutch_interp.h": "look-up of the tables: grid cell and trajectory",
    "clutch_interp.c": "trilinear / bilinear interpolation over uniform axes (no division)",
    "clutch_observer.h": "the unknown-input observer of the clutch torque: state and API",
    "clutch_observer.c": "the observer discretised exactly at the controller period",
    "clutch_predictor.h": "the CAN delay compensation: delay line state and API",
    "clutch_predictor.c": "the delay line and the one-step predictor over the CAN delay",
    "clutch_stab.h": "the trajectory stabiliser: API and gain",
    "clutch_stab.c": "the stabiliser: proportional slip feedback, limited",
    "clutch_friction.h": "the TDC strategy's friction observer: state struct and API",
    "clutch_friction.c": "the friction observer: engine speed now and clutch friction factor from the TDC speed "
                         "samples, O(1) a period",
    "interface.json": "the interface in machine-readable form (signals, scaling, ranges, phases, tables, axes)",
    "clutch_ranges.md": "the value range of every fixed-point intermediate, as proved by the generator",
    "clutch.a2l": "ASAM MCD-2 MC description of the calibration and the tables (CHARACTERISTICs) and signals "
                  "(MEASUREMENTs)",
    "DEVIATIONS.md": "the MISRA C 2012 deviations, each with its reason",
    "README.md": "this file",
    "manifest.json": "SHA-256 of every other file, of the vehicle file, and the generator version",
}

#: ASAM data types of the C types.
A2L_DATATYPE = {"int8_t": "SBYTE", "uint8_t": "UBYTE", "int16_t": "SWORD", "uint16_t": "UWORD",
                "int32_t": "SLONG", "uint32_t": "ULONG"}
#: Value range of each C type.
C_RANGE = {"int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-(2**15), 2**15 - 1),
           "uint16_t": (0, 2**16 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1)}
#: CHARACTERISTIC type by number of dimensions (ASAP2 1.6+: CUBOID for 3-D).
A2L_CHAR_TYPE = {0: "VALUE", 1: "CURVE", 2: "MAP", 3: "CUBOID"}


def phase_docs(design: Design) -> dict[str, str]:
    """What the controller does in each phase it knows, from the design figures."""
    d = design
    docs = {
        "idle": f"clutch opening (its command falls to 0 at {d['clutch_rate']:g} N m/s), no engine torque "
                f"request; a pedal of at least {d['pedal_on']:g} starts a launch",
        "open_loop": "engine torque and clutch torque targets from the open-loop launch tables over the pedal "
                     f"(the clutch command moves to its target at {d['clutch_rate']:g} N m/s); the switch to the "
                     "optimal phase comes when the slip has fallen to the activation slip y10 of the present "
                     "engine torque and clutch torque offset; releasing the pedal goes back to idle",
        "optimal": f"engine torque held; clutch torque from the optimal trajectory over {d['horizon']:g} s "
                   "(corrected by the friction coefficient fixed at activation) plus the slip stabiliser; "
                   "the pedal no longer changes the trajectory",
        "locked": f"the clutch closes to {d['clamp_torque']:g} N m at {d['close_rate']:g} N m/s and stays "
                  "closed; the engine request returns to the pedal's. Only `clutch_ctrl_init()` leaves it",
    }
    if "stall_guard" in d:
        docs["fallback"] = (f"entered when the engine speed estimate falls under {d['stall_guard']:g} rad/s or the "
                            f"open loop lasts {d['open_loop_timeout']:g} s: engine torque from the pedal; under the "
                            f"guard the clutch torque heads for {d['fallback_ratio']:g} x the engine torque (the "
                            f"engine speeds up), {d['stall_margin']:g} rad/s above it the clutch closes at "
                            f"{d['fallback_rate']:g} N m/s, in between it is held; the slip closing leads to "
                            "locked, releasing the pedal to idle. Also entered after a CAN timeout "
                            f"({d['can_timeout']:g} s without a fresh engine frame): while it lasts the clutch torque "
                            f"heads for {d['fallback_ratio']:g} x the engine torque and no lock-up is detected")
    if "abort_rate" in d:
        docs["aborted"] = (f"after `clutch_ctrl_abort()`: the clutch opens (its command falls to 0 N m at "
                           f"{d['abort_rate']:g} N m/s, never in a step), no engine torque request, whatever the "
                           "inputs. Only `clutch_ctrl_init()` leaves it")
    return docs


def load_deviations(path: Path = DEVIATIONS_FILE) -> list[dict[str, Any]]:
    """The deviation entries of the TOML data file."""
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    return list(doc.get("deviation", []))


def a2l_format(lsb: float) -> str:
    """An ASAM display format %Length.Layout with enough decimals for one lsb."""
    decimals = max(0, math.ceil(-math.log10(lsb))) if lsb < 1 else 0
    return f"%{decimals + 7}.{decimals}"


def a2l_axis_format(values: list[float]) -> str:
    """An ASAM display format with the decimals that show every value exactly (at most 9)."""
    decimals = next((d for d in range(10) if all(abs(v * 10**d - round(v * 10**d)) < 1e-6 for v in values)), 9)
    return f"%{decimals + 7}.{decimals}"


def a2l_string(text: str) -> str:
    """Text for a quoted A2L string: no double quotes, no backslashes, no newlines."""
    return " ".join(str(text).replace('"', "'").replace("\\", "/").split())


def _table_view(t: Table) -> dict[str, Any]:
    """A table as the A2L sees it: dimensions without the 'one' placeholder of a scalar."""
    axes = [a for a in t["axes"] if a != "one"]
    lo, hi = C_RANGE[t["ctype"]]
    return {**t, "a2l_axes": axes, "a2l_type": A2L_CHAR_TYPE[len(axes)], "datatype": A2L_DATATYPE[t["ctype"]],
            "phys_min": lo * t["lsb"], "phys_max": hi * t["lsb"]}


#: The markers of the measured block of the package's README.md, which `clutchgen check DIR --readme
#: DIR/README.md` (gen.checks.ecu_report) rewrites with the figures measured on the folder.
TARGET_FIGURES_BEGIN = "<!-- target-figures:begin (clutchgen check DIR --readme DIR/README.md rewrites this block) -->"
TARGET_FIGURES_END = "<!-- target-figures:end -->"


def handoff_context(spec: Spec, file_names: list[str]) -> dict[str, Any]:
    """The template variables of the hand-off documents."""
    ctx = context(spec)
    ctx["file_list"] = [(n, FILE_DOCS.get(n, "")) for n in sorted(file_names)]
    ctx["allowed_symbols"] = ALLOWED_SYMBOLS
    ctx["measured_begin"], ctx["measured_end"] = TARGET_FIGURES_BEGIN, TARGET_FIGURES_END
    ctx["targets"] = {name: " ".join(flags) for name, flags in TARGETS.items()}
    ctx["strict_flags"] = " ".join(STRICT_WARNINGS)
    ctx["host_flags"] = " ".join(STRICT_FLAGS)
    ctx["deviations"] = load_deviations()
    ctx["cppcheck_platform"] = CPPCHECK_PLATFORM
    ctx["a2l_tables"] = [_table_view(t) for t in spec["tables"].values()]
    axes = spec["axes"]  # the spacing of each axis's samples [its unit]
    ctx["axis_step"] = {"gamma_e0": float(axes["gamma_e0"]["step"]), "dgamma_c": float(axes["dgamma_c"]["step"]),
                        "t": float(axes["t"]["dt"])}
    ctx["datatype"] = A2L_DATATYPE
    ctx["phase_docs"] = phase_docs(spec["design"])
    ctx["memory"] = struct_layout(array_lengths(spec))
    cal_offsets = ctx["memory"][CAL_STRUCT]["offsets"]
    axes_of = {e["axis"] for e in spec["cal"]}
    ctx["cal_view"] = [{**e, "offset": cal_offsets[e["name"]], "datatype": A2L_DATATYPE[e["ctype"]],
                        "is_axis": e["name"] in axes_of} for e in spec["cal"]]
    ctx["cal_by_name"] = {e["name"]: e for e in ctx["cal_view"]}
    ctx["cal_global"] = CAL_GLOBAL
    ctx["signal_struct"] = {**{s["name"]: "clutch_ctrl_in" for s in spec["inputs"]},
                            **{s["name"]: "clutch_ctrl_out" for s in spec["outputs"]}}
    return ctx


def render_handoff(spec: Spec, file_names: list[str]) -> dict[str, bytes]:
    """README.md, clutch.a2l and DEVIATIONS.md; ``file_names`` lists every file of the package."""
    env = environment()
    env.filters["a2l_format"] = a2l_format
    env.filters["a2l_string"] = a2l_string
    env.filters["a2l_axis_format"] = a2l_axis_format
    ctx = handoff_context(spec, file_names)
    return {name: env.get_template(f"docs/{name}.j2").render(ctx, template=f"docs/{name}.j2").encode()
            for name in HANDOFF_FILES}
