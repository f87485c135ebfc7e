"""The generated C under hostile input: libFuzzer with ASan and UBSan, the fuzz corpus through the
integer twin with the declared ranges checked, hypothesis through a sanitized cffi build, and the
re-arm guarantee from any history (issue 6).

The fuzz pass here is the short one (a fixed number of inputs, deterministic seed); `make fuzz`
runs the long one. In CI (CI=true) a missing tool is a failure, never a skip.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from helpers.fwfixtures import Built
from helpers.lockstep import c_ctrl_state, run_both, scripted_launch
from helpers.mutants import STAB_ANCHOR, STAB_OVERFLOW, mutant
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gen.checks.coverage import source_coverage
from gen.checks.fuzz import FINDING, FuzzResult, op_launch, run_fuzzer, write_seeds
from gen.checks.harness import SANITIZE, build, limits_header
from gen.checks.ranges import ProbedTwin, RangeProbe
from gen.checks.replay import observe_ranges, replay_trace, trace_corpus
from gen.checks.tools import ToolMissingError

pytestmark = [pytest.mark.slow, pytest.mark.cost(140)]  # libFuzzer, sanitizer and valgrind builds and runs

REPO = Path(__file__).resolve().parents[2]
CI = os.environ.get("CI") == "true"
#: Inputs of the short pass, for each strategy's firmware: a few million controller steps in all
#: (at least the 10^6 asserted).
FUZZ_RUNS = 2000
#: Controller steps of the corpus replayed through the (Python) twin, per firmware, and per input.
REPLAY_STEPS, REPLAY_PER_INPUT = 100_000, 3000
#: The firmwares fuzzed: the calibration of each strategy (the code is the same; the closed-loop
#: launches of the harness start from clutch_ctrl_init, so each runs its calibration's strategy).
STRATEGIES = ("paper", "tdc")


def _missing(what: str) -> None:
    if CI:
        pytest.fail(f"{what} is missing: .ci/run installs it")
    pytest.skip(f"{what} is missing")


def _build(fw: Path, out: Path, kind: str, interface: dict[str, Any] | None = None) -> Path:
    try:
        return build(fw, out, kind, interface)
    except ToolMissingError as exc:
        _missing(str(exc))
    except RuntimeError as exc:
        if "fuzzer" in str(exc) and ("cannot find" in str(exc) or "No such file" in str(exc)):
            _missing(f"the libFuzzer runtime (libclang-rt-14-dev): {exc}")
        raise
    raise AssertionError("unreachable")


#: One strategy's fuzz pass: its firmware, corpus, seeds and result.
Fuzzed = dict[str, tuple[Built, Path, Path, FuzzResult]]


@pytest.fixture(scope="module")
def fuzzed(fw_paper: Built, fw_tdc: Built, tmp_path_factory: pytest.TempPathFactory) -> Fuzzed:
    """The short libFuzzer pass over each strategy's firmware: {strategy: (firmware, corpus, seeds, result)}."""
    out: Fuzzed = {}
    for strategy, fw in zip(STRATEGIES, (fw_paper, fw_tdc), strict=True):
        assert fw.spec["design"]["strategy"] == strategy
        where = tmp_path_factory.mktemp(f"fuzz_{strategy}")
        exe = _build(fw.path, where, "fuzz")
        seeds = write_seeds(where / "seeds")
        res = run_fuzzer(exe, where / "corpus", seeds, runs=FUZZ_RUNS, max_time=60, seed=1)
        print(f"\nfuzz ({strategy}): {res.summary()}")
        out[strategy] = (fw, where / "corpus", seeds, res)
    return out


def test_fuzzing_under_asan_and_ubsan_finds_nothing(fuzzed: Fuzzed) -> None:
    """Full-range raw inputs, jumps, stale CAN, pedal re-presses, arbitrary and corrupted states,
    closed-loop launches with faults, every block alone, for each strategy: no sanitizer finding, every
    output within interface.json's raw min/max (checked in C after every step)."""
    for strategy, (_, _, _, res) in fuzzed.items():
        assert res.clean, f"{strategy}: {res.findings[:10]} {res.artifacts}\n{res.log[-5000:]}"
        assert res.executions >= FUZZ_RUNS * 0.99 or res.seconds >= 55, strategy
        assert res.block_calls > 100 and res.rearm_checks > 100, res.summary()
    assert sum(r.steps for *_, r in fuzzed.values()) >= 1_000_000


def test_fuzz_corpus_is_bit_exact_with_the_twin_and_stays_in_the_declared_ranges(
        fuzzed: Fuzzed, tmp_path: Path) -> None:
    """Each corpus replayed by the traced harness, then through the probed twin: C == twin for every
    step and block call from whatever state the fuzzer made, and no intermediate named in
    spec["ranges"] (clutch_ranges.md) ever leaves its declared range; every row is reached by one of
    the two (the strategies share their code and their rows)."""
    unobserved: set[str] | None = None
    state_checks = 0
    for strategy, (fw, corpus, seeds, _) in fuzzed.items():
        exe = _build(fw.path, tmp_path / strategy, "trace")
        trace = tmp_path / f"trace_{strategy}.txt"
        res = trace_corpus(exe, [seeds, corpus], trace)
        assert res.returncode == 0 and not FINDING.search(res.stderr), res.stderr[-4000:]
        rep, probe = observe_ranges(fw.spec, trace, max_steps=REPLAY_STEPS,
                                    max_steps_per_input=REPLAY_PER_INPUT)
        print(f"\nreplay ({strategy}): {rep.steps} steps, {rep.block_calls} block calls, "
              f"{rep.state_checks} state checks, {rep.inputs} inputs\n{probe.table()}")
        assert not rep.mismatches, "\n".join(rep.mismatches)
        assert rep.steps >= 50_000 and rep.block_calls > 0
        # The friction block alone from arbitrary bytes: each of its five calls (restart, propagation, sample,
        # skip, propagation and sample in one) among them (the seeds hold one of each).
        text = trace.read_text()
        assert all(f"\nBF {op} " in text for op in range(5)), strategy
        state_checks += rep.state_checks
        assert not probe.violations(), "\n".join(probe.violations())
        assert not {u for u in probe.unknown if u.startswith("gain")}, \
            f"products of the C with no row in the range table: {probe.unknown}"
        here = set(probe.unobserved())
        unobserved = here if unobserved is None else unobserved & here
    assert not unobserved, f"declared rows no fuzzed value reached: {sorted(unobserved)}"
    assert state_checks > 500


def test_fuzz_corpus_covers_the_generated_c(fuzzed: Fuzzed, tmp_path: Path) -> None:
    """Source coverage of the two corpora, each on its firmware's coverage build, the profiles merged:
    every function of every generated file, nearly every line (the one line left is launch_lookup's last
    breakpoint, pedal 1.0, which an int16 Q15 pedal cannot reach)."""
    runs = []
    for strategy, (fw, corpus, seeds, _) in fuzzed.items():
        runs.append((_build(fw.path, tmp_path / strategy, "coverage"), [seeds, corpus]))
    first = next(iter(fuzzed.values()))[0]  # the sources are the same in both: only the calibration differs
    try:
        cov = source_coverage(runs[0][0], runs[0][1], tmp_path, first.path, more=runs[1:])
    except ToolMissingError as exc:
        _missing(f"{exc} (package llvm-14)")
    print("\ncoverage:", json.dumps(cov, indent=1))
    for name, c in cov.items():
        if name.endswith(".c"):
            assert c["functions"] == 100, (name, c)
            assert c["lines"] >= 97, (name, c)


def test_corpus_under_valgrind_reads_nothing_uninitialised(fuzzed: Fuzzed, tmp_path: Path) -> None:
    """The seeds and a slice of the TDC corpus, built with gcc without sanitizers, under memcheck."""
    if shutil.which("valgrind") is None:
        _missing("valgrind")
    fw, corpus, seeds, _ = fuzzed["tdc"]
    exe = _build(fw.path, tmp_path, "plain")
    some = sorted(corpus.iterdir())[:40]
    res = subprocess.run(["valgrind", "--error-exitcode=99", "--track-origins=yes", "--quiet", str(exe),
                          str(seeds), *map(str, some)], capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr[-4000:]


# ------------------------------------------------------------ the checks can fail






def test_a_planted_overflow_is_found_by_the_fuzzer(fw_default: Built, tmp_path: Path) -> None:
    fw = mutant(fw_default.path, tmp_path / "fw", "clutch_stab.c", STAB_ANCHOR, STAB_OVERFLOW)
    exe = _build(fw, tmp_path / "b", "fuzz")
    res = run_fuzzer(exe, tmp_path / "corpus", write_seeds(tmp_path / "seeds"), runs=20000, max_time=60)
    assert not res.clean and any("runtime error" in f for f in res.findings), res.log[-3000:]
    assert res.artifacts, "the crashing input must be saved"


def test_an_output_outside_interface_json_is_found_by_the_fuzzer(fw_default: Built, tmp_path: Path) -> None:
    """The harness's output check, against an interface that declares a narrower clutch command."""
    doc = json.loads((fw_default.path / "interface.json").read_text())
    narrow = copy.deepcopy(doc)
    next(s for s in narrow["outputs"] if s["name"] == "clutch_torque_cmd")["raw_max"] = 1000
    assert "X(clutch_torque_cmd, int16_t, 0L, 1000L)" in limits_header(narrow)
    exe = _build(fw_default.path, tmp_path, "fuzz", narrow)
    res = run_fuzzer(exe, tmp_path / "corpus", write_seeds(tmp_path / "seeds"), runs=50)
    assert any("clutch_torque_cmd outside interface.json" in f for f in res.findings), res.log[-3000:]


def test_the_replay_detects_a_twin_that_differs_and_a_range_that_is_too_narrow(fw_default: Built,
                                                                               tmp_path: Path) -> None:
    exe = _build(fw_default.path, tmp_path, "trace")
    seed = tmp_path / "launch"
    seed.write_bytes(b"\0" + op_launch())
    trace = tmp_path / "trace.txt"
    assert trace_corpus(exe, [seed], trace).returncode == 0
    # A twin whose stabiliser is one lsb off.
    spec = fw_default.spec
    probe = RangeProbe.of(spec)
    tw = ProbedTwin(spec, probe)
    tw.stab = lambda y1, y1_ref: ProbedTwin.stab(tw, y1, y1_ref) + 1  # type: ignore[method-assign]
    with tw.probing(), open(trace) as f:
        rep = replay_trace(f, tw)
    assert rep.mismatches and "twin" in rep.mismatches[0]
    # A declared range narrower than what the launch reaches.
    narrow = copy.deepcopy(spec)
    row = next(r for r in narrow["ranges"] if r["name"] == "e_g")
    row["min_raw"], row["max_raw"] = -10, 10
    rep, probe = observe_ranges(narrow, trace)
    assert not rep.mismatches
    assert any(v.startswith("observer.e_g") for v in probe.violations())


# ------------------------------------------------------------ hypothesis, sanitized


def test_hypothesis_through_cffi_under_asan_and_ubsan(fw_default: Built, tmp_path: Path) -> None:
    """Random held sequences from arbitrary state bytes through a cffi module compiled with
    -fsanitize=address,undefined -fno-sanitize-recover=all (in a child process with libasan
    preloaded); every output within interface.json's min/max and equal to the twin's."""
    try:
        asan = subprocess.run(["gcc", "-print-file-name=libasan.so"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        _missing("gcc")
    if not Path(asan).exists():
        _missing("libasan (gcc)")
    env = dict(os.environ, LD_PRELOAD=asan, ASAN_OPTIONS="detect_leaks=0:abort_on_error=1",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1", PYTHONPATH=str(REPO))
    res = subprocess.run([sys.executable, str(REPO / "tests" / "checks" / "cffi_sanitized.py"), str(fw_default.path),
                          str(tmp_path), "150", "--twin"], capture_output=True, text=True, env=env, check=False,
                         cwd=REPO)
    assert res.returncode == 0 and "clean" in res.stdout, (res.stdout[-2000:], res.stderr[-4000:])
    assert not FINDING.search(res.stderr), res.stderr[-4000:]
    assert SANITIZE[0] == "-fsanitize=address,undefined"


# ------------------------------------------------------- re-arm from any history


I16 = st.integers(-(2**15), 2**15 - 1)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_init_after_any_state_and_history_rearms_like_a_fresh_instance(fw_default: Built,
                                                                       data: st.DataObject) -> None:
    """Arbitrary state bytes, then a random prefix (held inputs, pedal re-presses), then
    clutch_ctrl_init: the state equals a fresh one and a normal launch gives the same outputs."""
    b = fw_default
    ffi, lib = b.ffi, b.lib
    size = lib.clutch_sizeof_ctrl()
    c = ffi.new("clutch_ctrl_t *")
    ffi.memmove(c, data.draw(st.binary(min_size=size, max_size=size), label="state"), size)
    inp, out = ffi.new("clutch_ctrl_in_t *"), ffi.new("clutch_ctrl_out_t *")
    names = [s["name"] for s in b.spec["inputs"]]
    raw = {s["name"]: st.integers(s["raw_min"], s["raw_max"]) if s["ctype"] == "uint8_t" else I16
           for s in b.spec["inputs"]}
    for x, hold in data.draw(st.lists(st.tuples(st.fixed_dictionaries({n: raw[n] for n in names}),
                                                st.integers(1, 200)), max_size=8), label="prefix"):
        for n in names:
            setattr(inp, n, x[n])
        for _ in range(hold):
            lib.clutch_ctrl_step(c, inp, out)
    lib.clutch_ctrl_init(c)
    fresh = ffi.new("clutch_ctrl_t *")
    lib.clutch_ctrl_init(fresh)
    assert c_ctrl_state(c) == c_ctrl_state(fresh)
    launch = scripted_launch(b)
    want, _ = run_both(b, launch)
    got = []
    for x in launch:
        for n in names:
            setattr(inp, n, x[n])
        lib.clutch_ctrl_step(c, inp, out)
        got.append({k: getattr(out, k) for k in want[0]})
    assert got == want
