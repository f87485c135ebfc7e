"""The firmware generator: determinism, the committed firmware/, C rules, formats, layouts, other vehicles."""

from __future__ import annotations

import hashlib
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.ecu_tools import need
from helpers.fwfixtures import Built, build_firmware
from helpers.measured import as_generated

from gen.codegen.firmware import generate
from gen.codegen.spec import MAX_ERROR_DIGITS
from gen.codegen.toolchain import compile_firmware
from gen.config import load_vehicle
from gen.offline.design import choose_pole, design_observer, observer_bound

REPO = Path(__file__).resolve().parents[2]
CLUTCHGEN = [sys.executable, "-m", "gen.cli"]


def c_code(text: str) -> str:
    """C source without comments and string literals."""
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    text = re.sub(r"//[^\n]*", " ", text)
    return re.sub(r'"(\\.|[^"\\])*"', '""', text)


def test_committed_firmware_is_up_to_date(fw_default: Built) -> None:
    """firmware/ must be exactly what the generator makes for the default vehicle: run `make firmware`."""
    committed = {p.name: p.read_bytes() for p in (REPO / "firmware").iterdir() if p.is_file()}
    assert sorted(committed) == sorted(fw_default.fw.files), "firmware/ has missing or extra files"
    # README.md's measured block is clutchgen check's: compared with the block as generated.
    generated = dict(fw_default.fw.files)
    committed = as_generated(committed, generated)
    stale = [name for name, data in generated.items() if committed[name] != data]
    # The manifest records the solver versions: a fresh install of others than pyproject.toml's pins
    # shows here first, and regenerating would only hide it.
    was, now = (json.loads(files["manifest.json"])["tables"] for files in (committed, generated))
    drift = {k: (was.get(k), now[k]) for k in ("cvxpy", "clarabel") if was.get(k) != now[k]}
    assert not drift, (f"installed solver versions differ from the committed tables' (committed, installed): {drift}; "
                       "install pyproject.toml's pins, or move the pins and regenerate firmware/ on purpose")
    assert not stale, f"firmware/ is stale ({', '.join(stale)}): run `make firmware` and commit"


def test_generation_is_byte_identical_and_records_hashes(fw_default: Built) -> None:
    again = generate(load_vehicle())
    assert again.files == fw_default.fw.files
    manifest = json.loads(fw_default.fw.files["manifest.json"])
    vehicle_file = REPO / "gen" / "config" / "reference.toml"

    assert manifest["vehicle"]["sha256"] == hashlib.sha256(vehicle_file.read_bytes()).hexdigest()
    for name, digest in manifest["files"].items():
        assert hashlib.sha256(fw_default.fw.files[name]).hexdigest() == digest
    assert "version" in manifest["generator"]
    for data in fw_default.fw.files.values():
        assert not re.search(rb"20\d\d-[01]\d-[0-3]\d|[0-2]\d:[0-5]\d:[0-5]\d", data), "a date or time"


def test_c_has_no_float_no_heap_no_recursion_and_bounded_loops(fw_default: Built) -> None:
    sources = {n: c_code(d.decode()) for n, d in fw_default.fw.files.items() if n.endswith((".c", ".h"))}
    banned = re.compile(r"\b(float|double|malloc|calloc|realloc|free|alloca|printf|long\s+double)\b")
    for name, code in sources.items():
        assert not banned.search(code), f"{name}: {banned.search(code)}"
        assert not re.search(r"\d\.\d|\d[eE][+-]?\d", code.replace("1U", "")), f"{name}: a float literal"
        # Every loop runs to a constant bound.
        for m in re.finditer(r"\bfor\s*\(([^;]*);([^;]*);", code):
            assert re.search(r"<\s*(\d+U|[A-Z_][A-Z0-9_]*)\s*$", m.group(2).strip()), f"{name}: {m.group(0)}"
        assert "while" not in code and "goto" not in code
        # No VLA: every array dimension is a literal or a macro.
        for m in re.finditer(r"\b(?:u?int\d+_t|clutch_\w+_t)\s+\w+((?:\[[^\]]*\])+)\s*[=;]", code):
            for dim in re.findall(r"\[([^\]]*)\]", m.group(1)):
                assert re.fullmatch(r"\s*(\d+U?|[A-Z_][A-Z0-9_]*)\s*", dim), f"{name}: {m.group(0)}"
    # No recursion: no function calls itself (the call graph is a tree of named functions).
    code = "\n".join(sources.values())
    for m in re.finditer(r"\n(?:static\s+)?(?:inline\s+)?[a-z0-9_]+\s+\*?([a-z_0-9]+)\(([^)]*)\)\s*\{", code):
        name = m.group(1)
        body = code[m.end():code.find("\n}", m.end())]
        assert not re.search(rf"\b{name}\s*\(", body), f"{name} is recursive"


@pytest.mark.slow
@pytest.mark.parametrize("cc", ["gcc", "clang"])
@pytest.mark.parametrize("opts", [{}, {"table_layout": "separable"}, {"word_length": 32},
                                  {"word_length": 32, "table_layout": "separable"}])
def test_strict_warning_free_build(fw_root: Path, cc: str, opts: dict[str, object]) -> None:
    need(cc)  # skips with its reason without the compiler (fails in CI), not a FileNotFoundError
    b = build_firmware(fw_root, **opts)
    compile_firmware(b.path, fw_root / f"obj-{cc}-{len(opts)}-{sorted(opts.items())!s:.20}", cc=cc)


@pytest.mark.slow
def test_table_memory_matches_the_paper(fw_root: Path, fw_default: Built) -> None:
    """Paper: 4320 samples of 32 bits per trajectory table, 2 x 17,280 bytes; the 16-bit default half that."""
    b32 = build_firmware(fw_root, word_length=32)
    traj = ("gamma_c_opt", "y1_opt")
    assert [b32.spec["tables"][t]["bytes"] for t in traj] == [17_280, 17_280]
    assert [fw_default.spec["tables"][t]["bytes"] for t in traj] == [8_640, 8_640]
    for b in (b32, fw_default):
        for t in b.spec["tables"].values():
            assert np.prod(t["shape"]) * (int(t["ctype"][3:5]) // 8) == t["bytes"]
            # Rounding to nearest; interface.json states the error to MAX_ERROR_DIGITS significant digits.
            assert t["max_error"] <= t["lsb"] / 2 * (1 + 10.0 ** (1 - MAX_ERROR_DIGITS))
            # The binary point is the finest that holds the table: one more bit would overflow.
            hi = 2 ** (int(t["ctype"][3:5]) - 1) - 1
            vmax = max(abs(v) for v in np.ravel(t["raw"]))
            assert vmax <= hi and 2 * vmax * (1 + 1e-9) > hi / 2


@pytest.mark.slow
def test_separable_layout_is_smaller_and_agrees_with_full(fw_root: Path, fw_default: Built) -> None:
    sep = build_firmware(fw_root, table_layout="separable")
    assert sep.spec["table_bytes"] < fw_default.spec["table_bytes"] / 20
    from gen.codegen.firmware import summary

    saved = fw_default.spec["table_bytes"] - sep.spec["table_bytes"]
    assert f"{saved} bytes saved" in "\n".join(summary(sep.fw))
    ft, fs = sep.spec["fmt"]["torque"]["frac"], sep.spec["fmt"]["speed"]["frac"]
    rng = np.random.default_rng(5)
    full_c, sep_c = fw_default.twin, sep.twin
    for _ in range(300):
        ge, dg, k = rng.uniform(30, 120), rng.uniform(5, 40), int(rng.integers(0, 121))
        a, b = full_c.interp_cell(round(ge * 2**ft), round(dg * 2**ft)), sep_c.interp_cell(
            round(ge * 2**ft), round(dg * 2**ft))
        gf, yf = full_c.interp_traj(a, k)
        gs, ys = sep_c.interp_traj(b, k)
        # Both are interpolations of the same trajectories (linear in dGamma_c), quantised differently:
        # within one lsb of each stored table plus the separable fit's deviation.
        assert abs(gf - gs) / 2**ft <= 0.01 + sep.spec["separable_error"] * 40
        assert abs(yf - ys) / 2**fs <= 0.02 + sep.spec["separable_error"] * 90
        assert abs(full_c.interp_y10(a) - sep_c.interp_y10(b)) / 2**fs <= 0.02


@pytest.mark.slow
def test_separable_refused_when_a_rate_limit_breaks_homogeneity(tmp_path: Path) -> None:
    vehicle = tmp_path / "limited.toml"
    vehicle.write_text("[optimal]\nu_max = 80.0\n[fixedpoint]\ntable_layout = \"separable\"\n")
    out = tmp_path / "out"
    res = subprocess.run([*CLUTCHGEN, "firmware", "--vehicle", str(vehicle), "--out", str(out)],
                         capture_output=True, text=True, cwd=REPO, check=False)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "table_layout" in res.stderr
    assert "Traceback" not in res.stderr and not out.exists()


def test_other_vehicle_grid_horizon_and_period(fw_root: Path, tmp_path: Path) -> None:
    """A different grid, horizon, table step and controller period (non-dyadic T/dt) still matches its twin."""
    vehicle = tmp_path / "other.toml"
    vehicle.write_text(
        "[vehicle]\nname = \"other\"\n[optimal]\nhorizon = 0.4\ndt = 0.005\n"
        "[grid]\ngamma_e0 = { min = 40.0, max = 100.0, samples = 3 }\n"
        "dgamma_c = { min = 4.0, max = 28.0, samples = 4 }\n"
        "[controller]\nperiod = 0.004\n[can]\ndelay = 0.048\n"
    )
    b = build_firmware(fw_root, load_vehicle(vehicle))
    assert b.spec["tables"]["gamma_c_opt"]["shape"] == [3, 4, 80]
    assert b.spec["design"]["delay_steps"] == 12
    from helpers.lockstep import run_both, scripted_launch

    outs, _ = run_both(b, scripted_launch(b, n=600))
    assert {1, 2, 3} <= {o["phase"] for o in outs}


def test_observer_gains_follow_the_double_pole_and_minimise_the_bound() -> None:
    veh = load_vehicle()
    ob = design_observer(veh)
    J_e, T = veh.driveline.J_e, veh.controller.period
    assert ob.k1 == pytest.approx(-2 * ob.lam) and ob.k2 == pytest.approx(J_e * ob.lam**2)
    # The error dynamics [[-k1, -1/J_e], [k2, 0]] have the double pole lambda: trace and determinant.
    assert np.trace(ob.F) == pytest.approx(2 * ob.lam) and np.linalg.det(ob.F) == pytest.approx(ob.lam**2)
    # Its exact discretisation has the double eigenvalue exp(lambda T), inside the unit circle.
    eig = np.linalg.eigvals(np.eye(2) - ob.M)
    assert np.allclose(eig, math.exp(ob.lam * T), atol=1e-6) and np.all(np.abs(eig) < 1)
    # lambda minimises gamma_1 a + gamma_2 b (a, b from [observer]).
    f = observer_bound(J_e, ob.lam, ob.a, ob.b)
    for s in (0.9, 0.99, 1.01, 1.1):
        assert f < observer_bound(J_e, ob.lam * s, ob.a, ob.b)
    assert ob.a == pytest.approx(math.hypot(veh.observer.torque_error, veh.observer.u_max))
    assert choose_pole(J_e, 1e9, 1e-9, 60.0) == -60.0  # the configured limit


def test_interface_json_and_header_agree(fw_default: Built) -> None:
    doc = json.loads(fw_default.fw.files["interface.json"])
    assert doc["period_s"] == load_vehicle().controller.period
    assert [s["name"] for s in doc["inputs"]] == ["pedal", "engine_speed_can", "engine_torque_can", "gearbox_speed",
                                                  "engine_frame_counter"]
    names = [s["name"] for s in doc["outputs"]]
    assert names[:2] == ["clutch_torque_cmd", "engine_torque_cmd"]
    assert names[-3:] == ["phase", "engine_torque_request_active", "can_frames_lost"]
    # The four phases, plus the documented fallback of the robustness issue and the abort (issue 11).
    assert doc["phases"] == {"idle": 0, "open_loop": 1, "optimal": 2, "locked": 3, "fallback": 4, "aborted": 5}
    out = {s["name"]: s for s in doc["outputs"]}
    assert out["phase"]["max"] == max(doc["phases"].values())
    # The integers: a 4-bit alive counter, a 0/1 flag, a saturating uint16 count; raw = value.
    ints = {s["name"]: s for s in doc["inputs"] + doc["outputs"] if s["lsb"] == 1}
    assert {n: (s["ctype"], s["raw_min"], s["raw_max"]) for n, s in ints.items()} == {
        "engine_frame_counter": ("uint8_t", 0, 2**4 - 1), "phase": ("uint8_t", 0, 5),
        "engine_torque_request_active": ("uint8_t", 0, 1), "can_frames_lost": ("uint16_t", 0, 2**16 - 1)}
    t = doc["tables"]["gamma_c_opt"]
    assert t["shape"] == [9, 8, 60] and t["axes"] == ["gamma_e0", "dgamma_c", "t"] and t["ctype"] == "int16_t"
    header = fw_default.fw.files["clutch_ctrl.h"].decode()
    for s in doc["inputs"] + doc["outputs"]:
        assert {"name", "ctype", "lsb", "offset", "unit", "min", "max"} <= set(s)
        if s["lsb"] == 1:  # an integer signal: no binary point
            continue
        frac = int(re.search(rf"CLUTCH_{s['name'].upper()}_FRAC \((\d+)\)", header).group(1))
        assert s["lsb"] == 2.0**-frac
        lo = int(re.search(rf"CLUTCH_{s['name'].upper()}_RAW_MIN \(\(int16_t\)(-?\d+)\)", header).group(1))
        hi = int(re.search(rf"CLUTCH_{s['name'].upper()}_RAW_MAX \(\(int16_t\)(-?\d+)\)", header).group(1))
        assert lo * s["lsb"] == s["min"] and hi * s["lsb"] == s["max"]
        assert re.search(rf"\b{s['ctype']}\s+{s['name']};", header)


def test_every_recorded_range_fits_its_type(fw_default: Built) -> None:
    limits = {"int16_t": 2**15, "int32_t": 2**31, "int64_t": 2**63}
    for row in fw_default.spec["ranges"]:
        lim = limits[row["ctype"]]
        assert -lim <= row["min_raw"] <= row["max_raw"] < lim, row
        if row["name"].endswith("_product"):
            assert max(abs(row["min_raw"]), abs(row["max_raw"])) <= 2**62  # cf_shr_rnd's domain
    md = fw_default.fw.files["clutch_ranges.md"].decode()
    for block in ("interp", "observer", "predictor", "stab"):
        assert f"## {block}" in md


@pytest.mark.slow
def test_firmware_cli_prints_design_and_replaces_folder(tmp_path: Path) -> None:
    from gen.output import write_tree_atomic

    out = tmp_path / "fw"
    write_tree_atomic(out, {"old.c": b"stale"})  # a previous output of clutchgen: its manifest lists old.c
    res = subprocess.run([*CLUTCHGEN, "firmware", "--out", str(out)], capture_output=True, text=True,
                         cwd=REPO, check=True)
    assert re.search(r"lambda = -?\d", res.stdout) and "k1 =" in res.stdout and "k2 =" in res.stdout
    assert "max error" in res.stdout and "bytes" in res.stdout
    assert not (out / "old.c").exists() and (out / "clutch_ctrl.c").exists()
