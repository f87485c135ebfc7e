"""Names vulture (``vulture gen vulture_whitelist.py``, tests/cli/test_lint.py) cannot see used.

Each line is used where its comment says: by a jinja2 template, through a
decorator or a library's attribute protocol, as a record field that is
serialised or compared as a whole, or by the tests that check it.
"""
# ruff: noqa
from gen import bench
from gen.checks import dist, ranges, static, target
from gen import interrupt
from gen.codegen import fixedpoint, layout, quantise, render, spectypes
from gen.config import sections
from gen.interop import fmu, mdf
from gen.offline import design, friction, model
from gen.twins import state
from gen.sim import can, hil, metrics, plant, simulate

bench._default_compiled_once  # registered by the @section decorator, run by bench.run_all
bench._default_rebuilt  # registered by @section
bench._other_strategy  # registered by @section
bench._default_1ms  # registered by @section
bench._firmware  # registered by @section
bench._step_instructions  # registered by @section
bench._target_instructions  # registered by @section
bench._simulator  # registered by @section
bench._fmu  # registered by @section
bench._proof  # registered by @section
bench._campaign  # registered by @section
bench._mutation  # registered by @section
dist.tarfile.TarInfo.mode  # set for tarfile, which writes it into the archive header
dist.tarfile.TarInfo.mtime  # idem
dist.tarfile.TarInfo.uid  # idem
dist.tarfile.TarInfo.gid  # idem
dist.tarfile.TarInfo.uname  # idem
dist.tarfile.TarInfo.gname  # idem
ranges.RangeProbe.unobserved  # the declared rows a corpus never reached: tests/checks/test_fuzz.py
static.Finding.severity  # a record field: in `clutchgen check --json` (dataclasses.asdict)
static.Finding.message  # idem, and tests/checks/test_static.py
target.Frame.qualifier  # a record field of gcc's .su line: tests/checks/test_target.py (all static)
target.CallGraph.ci_edges  # gcc's own call graph edges, apart: tests/checks/test_target.py
target.allowed_symbol_table  # firmware/README.md's symbol table read back: tests/checks/test_target.py
fixedpoint.Fmt.comment  # templates/c/*.j2 ({{ fmt.torque.comment }})
render._Fmt.comment  # templates/c/*.j2 and templates/_macros.j2
layout.Field.signed  # templates/harness/fuzz_limits.h.j2
layout.Field.declaration  # templates/_macros.j2, templates/harness/cffi.cdef.j2
layout.Struct.width  # templates/_macros.j2 (the comment column)
quantise.QTable.physical  # the tables in SI units: tests/codegen/test_firmware_gen.py
design.observer_bound  # Theorem 1's bound: tests/codegen/test_firmware_gen.py
model.STATE_NAMES  # the five states' names: tests/offline/test_model.py
model.driveline_rhs  # equation (1): tests/offline/test_model.py against the paper
can.CanBus.updates  # register updates so far: tests/sim/test_can.py
hil.CController.observer_state  # the C observer's state: tests/sim/test_hil.py
metrics.Metrics.oscillation  # a metrics field: reported by gen/sim/report.py (dataclasses.fields)
metrics.Metrics.shaft_oscillation  # idem
metrics.Metrics.window_complete  # idem
metrics.Metrics.y1_rms  # idem
metrics.Metrics.t_sync_predicted  # idem
metrics.Metrics.sync_error  # idem
plant.PlantState.omega_v  # vehicle speed: tests/sim/test_plant.py
plant.StepInfo.unlocked_now  # an event field of one plant step: tests/sim/test_plant.py
plant.StepInfo.stalled_now  # idem
plant.EnergyBudget.residual  # the energy balance's residual: tests/sim/test_plant.py
simulate.SimResult.energy  # a result field: tests/sim/test_plant.py, gen/sim/montecarlo.py
simulate.SimResult.final  # the plant state at the end: tests/sim/test_sim_cli.py
state.from_c  # the twin of a cffi struct: tests/helpers/lockstep.py, tests/checks/cffi_sanitized.py
fmu.zipfile.ZipInfo.compress_type  # set for zipfile, which writes it into the FMU's entry headers
fmu.zipfile.ZipInfo.external_attr  # idem (the entries' modes)
fmu.zipfile.ZipInfo.create_system  # idem (Unix, so that the modes are read)
mdf.MDF.start_time  # set on asammdf's header object, written into the MDF4 file
mdf.FileHistory.abs_time  # set for asammdf, written into the file history block
mdf.FileHistory.tz_offset  # idem
mdf.FileHistory.daylight_save_time  # idem
mdf.MDF.file_history  # set for asammdf, written into the MDF4 file
spectypes.Signal.lsb_text  # a spec key (TypedDict): templates/c/*.j2, interface.json
spectypes.Signal.raw_min  # idem: templates/harness/fuzz_limits.h.j2, interface.json
spectypes.Signal.raw_max  # idem
spectypes.CalEntry.length_macro  # idem: templates/c/clutch_cal.h.j2 (the array length's macro)
spectypes.Table.c_name  # idem: templates/c/clutch_tables.{c,h}.j2, templates/docs/clutch.a2l.j2
spectypes.Table.internal  # idem: templates/c/clutch_interp.c.j2
spectypes.Table.corner_shift  # idem: templates/c/clutch_interp.c.j2 (and the twin, as a key)
spectypes.Formats.torque  # idem: the format keys, read as spec["fmt"][...] and in the templates
spectypes.Formats.weight  # idem
spectypes.Formats.kcorr  # idem
spectypes.Range.min_raw  # idem: clutch_ranges.md (gen/codegen/render.py), gen/checks/ranges.py
spectypes.Range.max_raw  # idem
spectypes.LaunchTables.engine_slope  # idem: templates/c/clutch_ctrl.c.j2
spectypes.LaunchTables.clutch_slope  # idem
spectypes.Design.can_timeout_steps  # idem: templates/c/clutch_ctrl.c.j2, templates/docs/README.md.j2
spectypes.Spec.generator  # idem: every banner (templates/_macros.j2)
spectypes.Spec.period_s  # idem: templates/c/*.j2
spectypes.Spec.period_us  # idem: templates/c/clutch_ctrl.h.j2
spectypes.Spec.shared_consts  # idem: templates/c/clutch_consts.h.j2
spectypes.Spec.ctrl_consts  # idem: templates/c/clutch_ctrl.c.j2
sections.Vehicle.plausibility  # a record field: the [vehicle] switch kept in the typed vehicle (gen/config/vehicle.py)
interrupt.POINTS  # the checkpoint names in order: tests/cli/test_interrupt.py
interrupt._handler.signum  # the signal handler's signature, fixed by signal.signal
friction.FrictionGains.f_sd  # the filter's posterior spread, checked against the batch estimate's by its test
