"""Vehicle files: the reference is accepted as is, defaults are documented, bad input is one clear line.

Every malformed vehicle in ``tests/config/bad_vehicles/`` starts with two comment lines
naming what the error must say::

    # key: <key path, or - for a file-level error>
    # expect: <text the expectation must contain>

and is run through the real console script, as a user would.
"""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from gen.config import (
    FIRMWARE_SECTIONS,
    KEY_TABLE_DOC,
    SCHEMA,
    TABLES_SECTIONS,
    default_vehicle_path,
    load_vehicle,
    schema_markdown,
    with_overrides,
    with_schema_table,
)
from gen.errors import UserError

REPO = Path(__file__).resolve().parents[2]
#: The packaged reference vehicle: the source of every test (a clone needs nothing beside it).
REFERENCE = REPO / "gen" / "config" / "reference.toml"
#: The project's shared copy, compared when it sits beside the repository (required with CI=true).
SHARED_REFERENCE = REPO.parent / "shared" / "vehicles" / "reference.toml"
BAD = Path(__file__).resolve().parent / "bad_vehicles"
CLUTCHGEN = REPO / ".venv" / "bin" / "clutchgen"
BAD_FILES = sorted(BAD.glob("*.toml"))


def run_tables(vehicle: Path, out: Path, key: str = "-") -> subprocess.CompletedProcess[str]:
    """The command that reads the section of ``key``, as a user runs it: ``clutchgen tables --vehicle F --out
    OUT``, or ``firmware`` for the controller's sections, or ``simulate --plot OUT`` for the simulator's."""
    section = key.split(".")[0]
    if key == "-" or section in TABLES_SECTIONS:
        args = ["tables", "--out", str(out)]
    elif section in FIRMWARE_SECTIONS:
        args = ["firmware", "--out", str(out)]
    else:
        args = ["simulate", "--scenario", "nominal_p40", "--strategy", "standard", "--plot", str(out)]
    return subprocess.run([str(CLUTCHGEN), *args, "--vehicle", str(vehicle)],
                          capture_output=True, text=True, timeout=300, check=False)


def expectation(path: Path) -> tuple[str, str]:
    """(key path, expected text) from the two header comment lines of a bad vehicle file."""
    head = path.read_bytes().decode("utf-8", errors="replace").splitlines()[:2]
    key = re.fullmatch(r"# key: (.+)", head[0])
    expect = re.fullmatch(r"# expect: (.+)", head[1])
    assert key and expect, f"{path.name} lacks its '# key:' / '# expect:' header"
    return key.group(1).strip(), expect.group(1).strip()


def assert_user_error(proc: subprocess.CompletedProcess[str], vehicle: Path, out: Path, key: str, expect: str) -> None:
    """Exit 2, one stderr line naming file, key path and expectation, no traceback, nothing written."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    line = lines[0]
    assert line.startswith("clutchgen: error: "), line
    assert str(vehicle) in line, line
    if key != "-":
        assert f"{vehicle}: {key}: " in line, line
    assert expect in line, line
    assert "expected" in line, line
    assert not out.exists()


def test_there_are_enough_bad_vehicles() -> None:
    assert len(BAD_FILES) >= 22


@pytest.mark.parametrize("vehicle", BAD_FILES, ids=[p.stem for p in BAD_FILES])
def test_bad_vehicle_is_one_line_exit_2_and_writes_nothing(vehicle: Path, tmp_path: Path) -> None:
    key, expect = expectation(vehicle)
    out = tmp_path / "tables.npz"
    assert_user_error(run_tables(vehicle, out, key), vehicle, out, key, expect)


def test_missing_file(tmp_path: Path) -> None:
    vehicle, out = tmp_path / "no_such_car.toml", tmp_path / "tables.npz"
    assert_user_error(run_tables(vehicle, out), vehicle, out, "-", "expected a readable vehicle file")


def test_unreadable_file_a_directory(tmp_path: Path) -> None:
    # Tests run as root in CI, where mode 000 does not stop a read; a directory always does.
    vehicle, out = tmp_path / "car.toml", tmp_path / "tables.npz"
    vehicle.mkdir()
    assert_user_error(run_tables(vehicle, out), vehicle, out, "-", "expected a readable vehicle file")


def test_bad_file_leaves_an_existing_output_untouched(tmp_path: Path) -> None:
    out = tmp_path / "tables.npz"
    out.write_bytes(b"previous tables")
    proc = run_tables(BAD / "nan.toml", out)
    assert proc.returncode == 2
    assert out.read_bytes() == b"previous tables"


# --------------------------------------------------------------------------- the reference and defaults


def test_packaged_reference_is_byte_identical_to_shared() -> None:
    if not SHARED_REFERENCE.is_file():
        why = f"no shared folder beside the repository ({SHARED_REFERENCE})"
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI: {why}")
        pytest.skip(why)
    assert default_vehicle_path().read_bytes() == SHARED_REFERENCE.read_bytes()
    assert REFERENCE.read_bytes() == SHARED_REFERENCE.read_bytes()


def test_packaged_reference_is_the_default() -> None:
    assert default_vehicle_path().read_bytes() == REFERENCE.read_bytes()


def test_reference_accepted_exactly_as_is() -> None:
    doc = tomllib.loads(REFERENCE.read_text(encoding="utf-8"))
    veh = load_vehicle(REFERENCE)
    assert veh.name == doc["vehicle"]["name"] == "reference"
    assert veh.sha256 == hashlib.sha256(REFERENCE.read_bytes()).hexdigest()
    # Every value the file gives is the value loaded, unchanged.
    for section, keys in doc.items():
        for key, value in keys.items():
            assert veh.raw[section][key] == value, f"{section}.{key}"
    assert veh.optimal.N == 60
    assert veh.grid.gamma_e0.samples * veh.grid.dgamma_c.samples * veh.optimal.N == 4320  # Table 1 of the paper


def test_default_vehicle_is_the_reference() -> None:
    assert load_vehicle(None).raw == load_vehicle(REFERENCE).raw


def test_empty_file_yields_the_documented_defaults(tmp_path: Path) -> None:
    empty = tmp_path / "bare_car.toml"
    empty.write_bytes(b"")
    veh = load_vehicle(empty)
    assert veh.name == "bare_car"  # the file name without extension
    for section, keys in SCHEMA.items():
        for key, spec in keys.items():
            if section == "vehicle" and key == "name":
                continue
            assert veh.raw[section][key] == spec.default, f"{section}.{key}"
    assert veh.optimal.u_max is None  # no rate limit unless asked for
    # The reference file sets a subset of the keys, all at their documented defaults.
    ref = tomllib.loads(REFERENCE.read_text(encoding="utf-8"))
    for section, keys in ref.items():
        for key, value in keys.items():
            if (section, key) != ("vehicle", "name"):
                assert SCHEMA[section][key].default == value, f"{section}.{key}"


#: A value that breaks each declared check, and the check's boundary value that must still pass.
_BREAKS = {"pos": (0.0, None), "nonneg": (-1e-9, 0.0), "unit": (1.0 + 1e-9, 1.0)}


def _scalar_keys() -> list[tuple[str, str, str]]:
    return [(s, k, spec.check) for s, keys in SCHEMA.items() for k, spec in keys.items()
            if spec.kind == "float" and spec.check in _BREAKS]


@pytest.mark.parametrize("section,key,check", _scalar_keys())
def test_each_declared_check_refuses_just_past_its_bound(tmp_path: Path, section: str, key: str,
                                                         check: str) -> None:
    """Every scalar key with a sign or range check: a value just past the bound is refused naming the key;
    the default, written out explicitly, loads to the same vehicle as the file that omits it."""
    bad, _ = _BREAKS[check]
    f = tmp_path / "v.toml"
    f.write_text(f"[{section}]\n{key} = {bad!r}\n", encoding="utf-8")
    with pytest.raises(UserError) as exc:
        load_vehicle(f)
    assert f"{section}.{key}" in str(exc.value)
    f.write_text(f"[{section}]\n{key} = {SCHEMA[section][key].default!r}\n", encoding="utf-8")
    assert getattr(getattr(load_vehicle(f), section), key) == SCHEMA[section][key].default


def test_integers_are_accepted_where_numbers_are_expected(tmp_path: Path) -> None:
    f = tmp_path / "ints.toml"
    f.write_text("[driveline]\nk = 60\n[optimal]\nr = 1\n", encoding="utf-8")
    veh = load_vehicle(f)
    assert veh.driveline.k == 60.0 and isinstance(veh.driveline.k, float)


def test_overrides_round_trip_an_absent_optional_key() -> None:
    veh = load_vehicle(None)
    again = with_overrides(veh, "optimal", dt=0.005)
    assert again.optimal.u_max is None and again.optimal.N == 120
    limited = with_overrides(veh, "optimal", u_max=100.0)
    assert limited.optimal.u_max == 100.0


def test_the_flat_lockup_window_defaults_by_strategy_and_the_can_timing(tmp_path: Path) -> None:
    """optimal.lockup_window absent: 0 (the paper's problem) with controller.strategy "paper", and 30 ms plus
    can.delay plus can.period with "tdc" (docs/model-and-problem.md); stated, the file's value with either.
    with_overrides derives it again from the overridden keys."""
    veh = load_vehicle(None)
    assert veh.controller.strategy == "tdc" and veh.raw["optimal"]["lockup_window"] is None  # the file is silent
    assert veh.optimal.lockup_window == pytest.approx(0.030 + veh.can.delay + veh.can.period, abs=1e-15)
    assert veh.optimal.window_steps == 8  # 80 ms at dt = 10 ms
    assert with_overrides(veh, "controller", strategy="paper").optimal.lockup_window == 0.0
    assert with_overrides(veh, "can", delay=0.06).optimal.lockup_window == pytest.approx(0.10, abs=1e-15)
    f = tmp_path / "stated.toml"
    for strategy in ("paper", "tdc"):
        f.write_text(f'[optimal]\nlockup_window = 0.05\n[controller]\nstrategy = "{strategy}"\n', encoding="utf-8")
        assert load_vehicle(f).optimal.lockup_window == 0.05
    f.write_text("[optimal]\nlockup_window = 0.0\n", encoding="utf-8")
    assert load_vehicle(f).optimal.window_steps == 0  # the paper's problem with the TDC strategy


def test_overrides_are_validated() -> None:
    with pytest.raises(UserError, match=r"optimal\.dt"):
        with_overrides(load_vehicle(None), "optimal", dt=-1.0)


def test_error_line_format() -> None:
    err = UserError("car.toml", "driveline.k", "expected a positive number, got -1")
    assert err.line() == "clutchgen: error: car.toml: driveline.k: expected a positive number, got -1"


# --------------------------------------------------------------------------- key table of docs/configuration.md


def doc_key_table() -> str:
    text = (REPO / KEY_TABLE_DOC).read_text(encoding="utf-8")
    m = re.search(r"<!-- config-table:begin -->\n(.*?)<!-- config-table:end -->", text, re.S)
    assert m, f"{KEY_TABLE_DOC} lacks the config-table markers"
    return m.group(1)


def test_doc_key_table_is_the_schema() -> None:
    assert doc_key_table() == schema_markdown()


def test_schema_table_writer_touches_only_the_block() -> None:
    """with_schema_table replaces what lies between the markers and keeps the rest byte for byte."""
    doc = "# head\n\ntext\n<!-- config-table:begin -->\nstale | row\n<!-- config-table:end -->\n\ntail\n"
    new = with_schema_table(doc)
    assert new.startswith("# head\n\ntext\n<!-- config-table:begin -->\n")
    assert new.endswith("<!-- config-table:end -->\n\ntail\n")
    assert "stale" not in new and schema_markdown() in new
    assert with_schema_table(new) == new
    with pytest.raises(ValueError):
        with_schema_table("# no markers\n")


def test_schema_table_lists_every_key() -> None:
    rows = [r for r in schema_markdown().splitlines()[2:] if r.startswith("| ")]
    listed = {tuple(c.strip(" |`[]") for c in r.split(" | ")[:2]) for r in rows}
    assert listed == {(s, k) for s, keys in SCHEMA.items() for k in keys}


@pytest.mark.parametrize(("value", "ok"), [(0.1, True), (0.02, True), (0.15, True), (0.01, False), (0.16, False),
                                           (0.0525, False)])
def test_can_timeout_lies_within_2_and_15_frames_and_is_whole_periods(tmp_path: Path, value: float,
                                                                     ok: bool) -> None:
    """[can] timeout: at least 2 CAN periods (one lost frame never times out), at most 15 (the 4-bit alive
    counter reads 15 lost frames in a row as none), a whole number of controller periods."""
    f = tmp_path / "v.toml"
    f.write_text(f"[can]\ntimeout = {value!r}\n", encoding="utf-8")
    if ok:
        assert load_vehicle(f).can.timeout == value
        return
    with pytest.raises(UserError) as exc:
        load_vehicle(f)
    text = str(exc.value)
    assert "can.timeout" in text and "\n" not in text and "15 CAN periods" in text


def test_abort_rate_below_one_torque_lsb_per_period_is_refused_on_the_command_line(tmp_path: Path) -> None:
    """controller.abort_rate x period must move the clutch torque by at least the interface lsb (2^-7 N m)."""
    f = tmp_path / "v.toml"
    f.write_text("[vehicle]\nplausibility = \"off\"\n[controller]\nabort_rate = 1.0\n", encoding="utf-8")
    out = tmp_path / "fw"
    done = subprocess.run([sys.executable, "-m", "gen.cli", "firmware", "--vehicle", str(f), "--out", str(out),
                           "--quiet"], capture_output=True, text=True, check=False)
    assert done.returncode == 2, done.stderr
    assert "controller.abort_rate" in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert "Traceback" not in done.stderr and not out.exists()
    f.write_text("[controller]\nabort_rate = 400.0\n", encoding="utf-8")
    assert load_vehicle(f).controller.abort_rate == 400.0
