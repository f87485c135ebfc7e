"""A proof, not only tests: Frama-C's Eva analyses clutch_ctrl_step from an arbitrary state with every
input over its type's full range, and every block with arbitrary arguments (issue 6).

Any alarm fails the test unless firmware/DEVIATIONS.md (section "Frama-C Eva") justifies it. The
entry point is templates/harness/prove_main.c; the options are in gen/checks/prove.py. In CI (CI=true) a
missing frama-c is a failure, never a skip.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from helpers.fwfixtures import Built, build_firmware

from gen.checks.prove import EVA_SECTION, Alarm, EvaResult, justified_alarms, prove, unjustified
from gen.checks.tools import ToolMissingError

pytestmark = [pytest.mark.slow, pytest.mark.cost(60)]  # Frama-C Eva runs

REPO = Path(__file__).resolve().parents[2]
CI = os.environ.get("CI") == "true"
#: Every kind of run-time error Eva must have checked (and proved) in the generated C.
KINDS = {"signed_overflow", "unsigned_overflow", "shift", "index_bound", "mem_access",
         "signed_downcast", "unsigned_downcast"}


def _prove(fw: Path, out: Path, rte: bool = False, machdep: str = "x86_64") -> EvaResult:
    try:
        r = prove(fw, out, rte, machdep)
    except ToolMissingError as exc:
        if CI:
            pytest.fail(f"{exc}: .ci/run installs frama-c-base")
        pytest.skip(str(exc))
    assert r.completed, r.log[-4000:]
    return r


def _deviations(fw: Path) -> str:
    p = fw / "DEVIATIONS.md"
    return p.read_text() if p.exists() else ""


@pytest.mark.parametrize("machdep", ["x86_64", "x86_32", "x86_16"])
def test_eva_proves_the_committed_firmware_from_any_state(tmp_path: Path, machdep: str) -> None:
    """LP64 (the host), ILP32 (the Cortex-M targets' type sizes) and a 16-bit int."""
    fw = REPO / "firmware"
    r = _prove(fw, tmp_path, machdep=machdep)
    print(f"\n{r.summary()}")
    left = unjustified(r.alarms, _deviations(fw))
    assert not left, "alarms not justified in firmware/DEVIATIONS.md:\n" + "\n".join(map(str, left))
    if not r.alarms:
        assert r.summary_alarms == 0, r.log[-3000:]
    # The output-range checks of the entry point: every call of prove_fail is proved dead.
    assert r.statuses.get("precondition", {}).get("Dead", 0) >= 3, r.statuses


def test_every_run_time_check_is_proved_valid(tmp_path: Path) -> None:
    """With the RTE plug-in's explicit assertion for every possible run-time error, Eva proves
    each one (or proves its code unreachable): the proof covers each kind, not only silence."""
    r = _prove(REPO / "firmware", tmp_path, rte=True)
    print(f"\n{r.summary()}")
    assert not unjustified(r.alarms, _deviations(REPO / "firmware"))
    assert KINDS <= set(r.statuses), r.statuses
    for kind in KINDS:
        assert set(r.statuses[kind]) <= {"Valid", "Dead"}, (kind, r.statuses[kind])
    assert r.checked > 200


@pytest.mark.parametrize("opts", [{"table_layout": "separable"}, {"word_length": 32},
                                  {"word_length": 32, "table_layout": "separable"}])
def test_eva_proves_the_other_layouts(fw_root: Path, tmp_path: Path, opts: dict[str, object]) -> None:
    b = build_firmware(fw_root, **opts)
    r = _prove(b.path, tmp_path)
    left = unjustified(r.alarms, _deviations(b.path))
    assert not left, "\n".join(map(str, left))


def test_a_planted_overflow_is_an_alarm_until_justified(fw_default: Built, tmp_path: Path) -> None:
    """The proof can fail: an overflow planted in the stabiliser is reported, and only a matching
    justification in DEVIATIONS.md's Eva section silences it."""
    from helpers.mutants import STAB_ANCHOR, STAB_OVERFLOW, mutant

    fw = mutant(fw_default.path, tmp_path / "fw", "clutch_stab.c", STAB_ANCHOR, STAB_OVERFLOW)
    r = _prove(fw, tmp_path / "out")
    planted = [a for a in r.alarms if a.function == "clutch_stab" and a.kind == "signed_overflow"]
    assert planted, r.alarms
    dev = _deviations(fw)
    assert unjustified(r.alarms, dev), "a planted overflow must not be justified already"
    a = planted[0]
    lines = [f"- `{a.file}` | `{a.function}` | `{a.kind}` | `{x.property}` | planted by the test"
             for x in r.alarms if x.function == a.function]
    text = dev.rstrip() + "\n" if EVA_SECTION in dev else f"{dev}\n{EVA_SECTION}\n\n"
    (fw / "DEVIATIONS.md").write_text(text + "\n".join(lines) + "\n")
    assert not [x for x in unjustified(r.alarms, _deviations(fw)) if x.function == a.function]


def test_justifications_are_read_from_the_eva_section_only() -> None:
    md = ("# Deviations\n\n## Deviations\n\n- `x.c` | `f` | `shift` | `0 <= s` | not here\n\n"
          f"{EVA_SECTION}\n\nText.\n\n- `clutch_stab.c` | `clutch_stab` | `signed_overflow` | "
          "`y1 + y1 <= 2147483647` | bounded by the caller\n\n## Next\n\n"
          "- `y.c` | `g` | `shift` | `s < 32` | neither\n")
    just = justified_alarms(md)
    assert list(just) == [("clutch_stab.c", "clutch_stab", "signed_overflow", "y1 + y1 <= 2147483647")]
    a = Alarm("clutch_stab.c", 12, "clutch_stab", "signed_overflow", "Unknown", "y1  +  y1 <= 2147483647")
    b = Alarm("x.c", 3, "f", "shift", "Unknown", "0 <= s")
    assert unjustified([a, b], md) == [b]


def test_the_committed_deviations_carry_the_eva_section() -> None:
    text = _deviations(REPO / "firmware")
    assert text, "firmware/DEVIATIONS.md is missing: run `make firmware`"
    assert EVA_SECTION in text and "make prove" in text
    assert shutil.which("frama-c") or not CI
