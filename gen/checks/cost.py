"""Execution cost of the controller step: instructions per call under valgrind's callgrind, per phase.

A host build of the firmware (:data:`gen.codegen.toolchain.STRICT_FLAGS`) runs
scripted standing starts against a small driveline model, the driver rendered
from ``templates/harness/callgrind_driver.c.j2`` with the vehicle's figures.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gen.checks.stack import STEP
from gen.codegen import layout
from gen.codegen.layout import Phase
from gen.codegen.render import render_harness
from gen.codegen.spectypes import Spec
from gen.codegen.toolchain import (
    HARNESS_WARN,
    HOST_OPT,
    STRICT_FLAGS,
    c_sources,
    checked,
    compile_objects,
    run,
)
from gen.errors import ToolError

#: The callgrind driver's template (``templates/harness/``).
DRIVER_TEMPLATE = "callgrind_driver.c.j2"

#: One scripted launch: (pedal, clutch friction factor), or with (abort step, frames stop step,
#: stop length) after them, -1 for none.
Launch = tuple[float, ...]

#: The scripted standing starts (one launch each, re-armed by clutch_ctrl_init): (pedal, clutch friction
#: factor). The last one's clutch is too weak for the launch table: the open loop times out and the
#: fallback (phase 4) closes the clutch until it holds, so that every phase is measured.
DEFAULT_LAUNCHES: tuple[Launch, ...] = ((0.3, 1.0), (0.6, 1.0), (1.0, 1.0), (1.0, 0.6))
#: The fault launches the emulator adds (``(pedal, friction, abort, frames stop step, stop length)``,
#: -1 for none): clutch_ctrl_abort 20 periods into the optimal phase of a 0.6 launch (phase 5), and
#: the engine frames stopped for 60 periods of the open loop of a 0.6 launch (longer than the
#: reference's 0.1 s CAN timeout: the timeout path, then the frames coming back).
FAULT_LAUNCHES: tuple[Launch, ...] = ((0.6, 1.0, 20, -1, 0), (0.6, 1.0, -1, 60, 60))
#: Every launch the emulator replays.
EMU_LAUNCHES = DEFAULT_LAUNCHES + FAULT_LAUNCHES


def launches_text(launches: Sequence[Launch] = DEFAULT_LAUNCHES) -> str:
    """E.g. 'pedal 0.3, 0.6, 1 and 1 with the clutch friction x 0.6'."""
    nominal = [f"{la[0]:g}" for la in launches if la[1] == 1.0 and len(la) == 2]
    weak = [f"{la[0]:g} with the clutch friction x {la[1]:g}" for la in launches if la[1] != 1.0]
    faults = [f"{la[0]:g} aborted {la[2]} periods into the optimal phase" if la[2] >= 0 else
              f"{la[0]:g} with the engine frames stopped for {la[4]} periods from step {la[3]}"
              for la in launches if len(la) == 5]
    return "pedal " + ", ".join(nominal) + "".join(f" and {w}" for w in weak + faults)


def driver_source(spec: Spec, veh: Any, idle_steps: int = 40, locked_steps: int = 40) -> str:
    """The C of the callgrind driver for this firmware's interface and vehicle."""
    sig = {s["name"]: s for s in spec["inputs"] + spec["outputs"]}
    period = spec["period_s"]
    horizon_steps = spec["design"]["horizon_steps"]
    return render_harness(DRIVER_TEMPLATE, **{
        "J_e": veh.driveline.J_e, "J_d": veh.driveline.J_g + veh.driveline.J_v,
        "idle_speed": veh.plant.idle_speed, "idle_gain": veh.plant.idle_gain,
        "engine_lag": veh.plant.engine_lag, "actuator_lag": veh.plant.actuator_lag,
        "engine_max": veh.plant.engine_max_torque, "static_ratio": veh.plant.static_ratio,
        "friction": veh.plant.friction_scale, "period": period,
        "can_every": max(1, round(veh.can.period / period)), "can_delay": round(veh.can.delay / period),
        "torque_delay": round(veh.can.torque_delay / period),
        "idle_steps": idle_steps, "locked_steps": locked_steps,
        "max_steps": idle_steps + locked_steps + 8 * horizon_steps + 400,
        "lsb_pedal": sig["pedal"]["lsb"], "min_pedal": sig["pedal"]["min"], "max_pedal": sig["pedal"]["max"],
        "lsb_speed": sig["engine_speed_can"]["lsb"],
        "min_esc": sig["engine_speed_can"]["min"], "max_esc": sig["engine_speed_can"]["max"],
        "lsb_torque": sig["engine_torque_can"]["lsb"],
        "min_etc": sig["engine_torque_can"]["min"], "max_etc": sig["engine_torque_can"]["max"],
        "min_gs": sig["gearbox_speed"]["min"], "max_gs": sig["gearbox_speed"]["max"],
        "lsb_out_c": sig["clutch_torque_cmd"]["lsb"], "lsb_out_e": sig["engine_torque_cmd"]["lsb"],
        "inputs": [s.name for s in layout.INPUTS], "outputs": [s.name for s in layout.OUTPUTS],
    })


@dataclass(frozen=True)
class StepCost:
    """One call of clutch_ctrl_step: which launch and step, the phase before and after, instructions."""

    launch: int
    step: int
    phase_in: int
    phase_out: int
    instructions: int


def _parts(callgrind_out: str) -> list[int]:
    """The 'summary:' of each part of a combined callgrind dump, in order."""
    return [int(line.split()[1]) for line in callgrind_out.splitlines() if line.startswith("summary:")]


@dataclass(frozen=True)
class TraceStep:
    """One call of clutch_ctrl_step in the host driver: launch, step, phases, and the raw in/out values.

    ``inputs`` and ``outputs`` are in interface order (:data:`gen.codegen.layout.INPUTS`, ``OUTPUTS``).
    """

    launch: int
    step: int
    phase_in: int
    phase_out: int
    aborted: bool
    inputs: tuple[int, ...]
    outputs: tuple[int, ...]


def build_driver(fw_dir: Path, work_dir: Path, spec: Spec, veh: Any, cc: str = "gcc") -> Path:
    """The host executable of the scripted launches: the firmware (:data:`STRICT_FLAGS`, -O2) and the driver."""
    fw_dir, work_dir = Path(fw_dir).resolve(), Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    objs = [str(c.obj) for c in compile_objects(cc, [*STRICT_FLAGS, "-g"], c_sources(fw_dir), work_dir,
                                                include=[fw_dir])]
    drv = work_dir / "clutch_cg_driver.c"
    drv.write_text(driver_source(spec, veh))
    exe = work_dir / "clutch_cg_driver"
    checked([cc, *HARNESS_WARN, HOST_OPT, "-I", str(fw_dir), str(drv), *objs, "-o", str(exe), "-lm"])
    return exe


def launch_args(launches: Sequence[Launch]) -> list[str]:
    """The driver's arguments: one 'pedal@friction[@abort@stop@stop_len]' per launch."""
    return ["@".join([f"{float(la[0])!r}", f"{float(la[1])!r}", *(str(int(x)) for x in la[2:])])
            for la in launches]


def parse_trace(stdout: str) -> list[TraceStep]:
    """The driver's lines: launch, step, phase before and after, abort called, every input, every output."""
    n_in = len(layout.INPUTS)
    out = []
    for line in stdout.splitlines():
        if line.strip():
            v = [int(x) for x in line.split()]
            out.append(TraceStep(v[0], v[1], v[2], v[3], v[4] != 0, tuple(v[5:5 + n_in]), tuple(v[5 + n_in:])))
    return out


def host_trace(exe: Path, launches: Sequence[Launch] = DEFAULT_LAUNCHES) -> list[TraceStep]:
    """Every step of the scripted launches, run natively on the host build."""
    return parse_trace(checked([exe, *launch_args(launches)], cwd=exe.parent).stdout)


def callgrind_steps(fw_dir: Path, work_dir: Path, spec: Spec, veh: Any,
                    launches: Sequence[Launch] = DEFAULT_LAUNCHES, cc: str = "gcc",
                    valgrind: str = "valgrind") -> list[StepCost]:
    """Instructions of every clutch_ctrl_step over scripted standing starts, on a host build.

    The firmware is compiled with the host's strict flags (:data:`gen.codegen.toolchain.STRICT_FLAGS`,
    -O2); valgrind's callgrind collects only inside clutch_ctrl_step
    (``--toggle-collect``) and dumps after every call (``--dump-after``), so each
    dump part holds exactly one call's instruction count.
    """
    work_dir = Path(work_dir)
    exe = build_driver(fw_dir, work_dir, spec, veh, cc)
    out_file = work_dir / "callgrind.out"
    res = run([valgrind, "--tool=callgrind", f"--toggle-collect={STEP}", f"--dump-after={STEP}",
                "--combine-dumps=yes", f"--callgrind-out-file={out_file}", "-q", str(exe),
                *launch_args(launches)], cwd=work_dir)
    if res.returncode != 0:
        raise ToolError(f"valgrind failed ({res.returncode}):\n{res.stderr}")
    steps = parse_trace(res.stdout)
    counts = _parts(out_file.read_text())
    if len(counts) < len(steps):
        raise ToolError(f"callgrind wrote {len(counts)} dumps for {len(steps)} steps")
    return [StepCost(s.launch, s.step, s.phase_in, s.phase_out, n) for s, n in zip(steps, counts, strict=False)]


def worst_per_phase(steps: Iterable[StepCost]) -> dict[int, tuple[int, int, float]]:
    """{phase after the step: (steps, worst instructions, mean)}."""
    by: dict[int, list[int]] = {}
    for s in steps:
        by.setdefault(s.phase_out, []).append(s.instructions)
    return {p: (len(v), max(v), sum(v) / len(v)) for p, v in sorted(by.items())}


#: The issue's budget for one clutch_ctrl_step [instructions].
STEP_BUDGET = 1000


def cost_lines(steps: Sequence[StepCost], budget: int = STEP_BUDGET) -> list[str]:
    """The benchmark's lines: worst and mean instructions per phase, steady steps and phase changes apart."""
    names = {int(p): p.key for p in Phase}
    lines = []
    for phase, (n, worst, mean) in worst_per_phase(steps).items():
        steady = [s.instructions for s in steps if s.phase_in == s.phase_out == phase]
        entering = [s for s in steps if s.phase_out == phase and s.phase_in != phase]
        mark = "PASS" if worst <= budget else "MISS"
        label = f"phase {phase} {names.get(phase, '?')}: {n} steps, worst / mean"
        extra = ""
        if entering and steady and max(s.instructions for s in entering) > max(steady):
            extra = f"  (worst is the step entering it; steady worst {max(steady)})"
        lines.append(f"  {label:<52} {worst:6d} / {mean:6.0f} instr   target <= {budget}   {mark}{extra}")
    changes: dict[tuple[int, int], list[int]] = {}
    for s in steps:
        if s.phase_in != s.phase_out:
            changes.setdefault((s.phase_in, s.phase_out), []).append(s.instructions)
    for (a, b), v in sorted(changes.items()):
        label = f"change {names.get(a, a)} -> {names.get(b, b)}: {len(v)} steps, worst"
        lines.append(f"  {label:<52} {max(v):6d} instr")
    return lines

