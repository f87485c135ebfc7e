"""libFuzzer on the generated C: the seed corpus, one fuzzer run, its log, and the campaign of `clutchgen fuzz`.

The harness (``templates/harness/fuzz_clutch.c``, built by :func:`gen.checks.harness.build`)
checks every output against the raw min/max of ``interface.json``; its corpus
is then replayed through the twin (:mod:`gen.checks.replay`) and measured for
source coverage (:mod:`gen.checks.coverage`).
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from gen.checks.coverage import coverage_report, source_coverage
from gen.checks.harness import build, spec_for
from gen.checks.replay import observe_ranges, trace_corpus
from gen.checks.tools import ToolMissingError
from gen.codegen.toolchain import run

#: Lines of a libFuzzer/sanitizer log that mean a finding.
FINDING = re.compile(r"ERROR: (AddressSanitizer|LeakSanitizer|UndefinedBehaviorSanitizer|libFuzzer)"
                     r"|runtime error:|clutch_fuzz: FAILED|SUMMARY: \w+Sanitizer")


def _u8(v: float) -> int:
    return max(0, min(255, round(v)))


def _i8(v: float) -> int:
    return max(-128, min(127, round(v))) & 0xFF


def op_launch(pedal: float = 0.5, *, pedal_low: int = 0, mu: float = 1.0, load: float = 4.0,
              est_gain: float = 1.0, delay: int = 8, we0: float = 0.0, idle: int = 20, periods: int = 620,
              freeze_at: int = 0, freeze_len: int = 0, release_at: int = 0, release_len: int = 0) -> bytes:
    """Opcode 9 of the harness: a closed-loop launch against its plant (see launch_op in fuzz_clutch.c)."""
    p = max(0, min(32767, round(pedal * 32768)))
    return bytes([9, p & 0xFF, p >> 8, _i8(pedal_low / 16), _u8((mu - 0.4) * 200), _i8(load * 4),
                  _u8((est_gain - 0.6) * 320), delay % 24, _i8(we0), idle % 64, _u8((periods - 20) / 4),
                  _u8(freeze_at / 4), _u8(freeze_len / 2), _u8(release_at / 4), _u8(release_len)])


def _i16(v: int) -> bytes:
    return (v & 0xFFFF).to_bytes(2, "little")


def _i32(v: int) -> bytes:
    return (v & 0xFFFFFFFF).to_bytes(4, "little")


def seed_inputs() -> dict[str, bytes]:
    """A small deterministic seed corpus: launches with the faults of issue 6, stale CAN, pedal
    re-presses, arbitrary states, every block, the re-arm check."""
    rng = random.Random(6)
    rnd = bytes(rng.randrange(256) for _ in range(160))
    blocks = b"".join(bytes([10, k]) + bytes(rng.randrange(256) for _ in range(26)) for k in range(8))
    # The friction block alone (block 6), each of its five calls on a state of random bytes.
    friction = {f"friction_block_{name}": b"\0" + bytes([10, 6, op]) + bytes(rng.randrange(256) for _ in range(240))
                for op, name in enumerate(("reset", "propagate", "sample", "skip", "propagate_sample"))}
    all_in = bytes([0]) + _i16(16384) + _i16(9000) + _i16(8000) + _i16(0) + bytes([200])
    return {
        "launch": b"\0" + op_launch(),
        "launch_can_frozen_200ms": b"\0" + op_launch(freeze_at=120, freeze_len=40),
        "launch_pedal_repressed": b"\0" + op_launch(release_at=80, release_len=60) + bytes([11]),
        "launch_faults": b"\0" + op_launch(0.6, mu=0.7, load=20.0, est_gain=1.2, periods=900),
        "launch_torque_low": b"\0" + op_launch(0.3, est_gain=0.8, delay=12),
        "stale_can": b"\0" + all_in + bytes([3, 250, 3]) + bytes([4]) + _i16(20000) + bytes([0, 30, 90]),
        "edges": b"\0" + b"".join(bytes([2, i, s, 3]) for i in range(4) for s in range(11)),
        "ramps": b"\0" + bytes([5, 100]) + _i16(32767) + _i16(25600) + _i16(-32000) + _i16(-25600)
                 + bytes([5, 255]) + _i16(-32768) + _i16(-1) + _i16(32767) + _i16(32767),
        "arbitrary_state": b"\1" + rnd + all_in,
        "corrupted_mid_launch": b"\0" + op_launch(periods=200) + bytes([7]) + _i16(2) + bytes([0x7F])
                                + op_launch(periods=300) + bytes([8]) + rnd[:80] + bytes([11]),
        "blocks": b"\0" + blocks + bytes([10, 0]) + _i32(-(2**31)) + _i32(2**31 - 1)
                  + bytes([10, 6]) + _i32(2**31 - 1) + _i32(-(2**31)),
        "rearm": b"\0" + all_in + bytes([6, 11]),
        **friction,
    }


def write_seeds(seed_dir: Path) -> Path:
    """Write the seed corpus (one file per seed) into seed_dir."""
    seed_dir.mkdir(parents=True, exist_ok=True)
    for name, data in seed_inputs().items():
        (seed_dir / name).write_bytes(data)
    return seed_dir


# --------------------------------------------------------------------------- fuzzing


@dataclass
class FuzzResult:
    """One libFuzzer run: counts from the harness and libFuzzer, and any finding."""

    returncode: int
    seconds: float
    inputs: int = 0
    steps: int = 0
    block_calls: int = 0
    rearm_checks: int = 0
    executions: int = 0
    edges: int = 0
    features: int = 0
    corpus: int = 0
    findings: list[str] = field(default_factory=list)
    artifacts: list[Path] = field(default_factory=list)
    log: str = ""

    @property
    def clean(self) -> bool:
        """No sanitizer report, no failed check, no crash file, exit status 0."""
        return self.returncode == 0 and not self.findings and not self.artifacts

    def summary(self) -> str:
        return (f"{self.steps} controller steps, {self.block_calls} block calls, {self.rearm_checks} re-arm "
                f"checks in {self.executions} inputs, {self.seconds:.1f} s "
                f"({self.steps / max(self.seconds, 1e-9):.3g} steps/s); libFuzzer coverage {self.edges} edges, "
                f"{self.features} features, corpus {self.corpus}; findings: {len(self.findings)}")


def parse_fuzz_log(log: str, returncode: int, seconds: float, artifacts: list[Path]) -> FuzzResult:
    """Counts and findings from the stderr of a libFuzzer run of the harness."""
    r = FuzzResult(returncode, seconds, log=log, artifacts=artifacts)
    counts = re.findall(r"clutch_fuzz: inputs=(\d+) steps=(\d+) block_calls=(\d+) rearm_checks=(\d+)", log)
    if counts:
        r.inputs, r.steps, r.block_calls, r.rearm_checks = (int(g) for g in counts[-1])
    for m in re.finditer(r"stat::number_of_executed_units: (\d+)", log):
        r.executions = int(m.group(1))
    for m in re.finditer(r"cov: (\d+) ft: (\d+) corp: (\d+)", log):
        r.edges, r.features, r.corpus = (int(g) for g in m.groups())
    r.findings = [line for line in log.splitlines() if FINDING.search(line)]
    return r


def run_fuzzer(exe: Path, corpus: Path, seeds: Path | None = None, *, runs: int | None = None,
               max_time: int | None = None, seed: int = 1, max_len: int = 2048,
               artifacts: Path | None = None) -> FuzzResult:
    """Run libFuzzer on the harness; new inputs go into corpus. Bounded by runs and/or max_time."""
    corpus.mkdir(parents=True, exist_ok=True)
    art = artifacts or corpus.parent / "artifacts"
    art.mkdir(parents=True, exist_ok=True)
    cmd = [str(exe), f"-seed={seed}", f"-max_len={max_len}", "-timeout=20", "-rss_limit_mb=2048",
           "-print_final_stats=1", "-use_value_profile=1", f"-artifact_prefix={art}/"]
    if runs is not None:
        cmd.append(f"-runs={runs}")
    if max_time is not None:
        cmd.append(f"-max_total_time={max_time}")
    cmd.append(str(corpus))
    if seeds is not None:
        cmd.append(str(seeds))
    before = set(art.iterdir())
    env = dict(os.environ, ASAN_OPTIONS="abort_on_error=1:detect_leaks=1",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    t0 = time.monotonic()
    res = run(cmd, env=env)
    seconds = time.monotonic() - t0
    new = sorted(set(art.iterdir()) - before)
    return parse_fuzz_log(res.stderr, res.returncode, seconds, new)



@dataclass
class Campaign:
    """`clutchgen fuzz`: the rounds of libFuzzer, the replay through the twin, the coverage, what failed."""

    total: FuzzResult
    rounds: int
    failures: list[str] = field(default_factory=list)
    log: str = ""


def campaign(fw_dir: Path, out: Path, vehicle: str | None, *, seconds: int, runs: int | None, min_steps: int,
             seed: int, replay_steps: int, say: Callable[[str], None]) -> Campaign:
    """libFuzzer rounds until min_steps controller steps, then the corpus through the twin with the declared
    ranges checked, then source coverage (when llvm-cov is installed); say() receives the progress lines."""
    fw_dir, out = Path(fw_dir).resolve(), Path(out).resolve()
    spec = spec_for(fw_dir, vehicle)
    exe = build(fw_dir, out, "fuzz")
    seeds = write_seeds(out / "seeds")
    corpus = out / "corpus"
    total = FuzzResult(0, 0.0)
    rounds = 0
    while total.steps < min_steps or rounds == 0:
        r = run_fuzzer(exe, corpus, seeds, max_time=seconds, seed=seed + rounds, runs=runs)
        rounds += 1
        say(f"round {rounds}: {r.summary()}")
        for k in ("steps", "block_calls", "rearm_checks", "executions"):
            setattr(total, k, getattr(total, k) + getattr(r, k))
        total.seconds += r.seconds
        total.edges, total.features, total.corpus = r.edges, r.features, r.corpus
        if not r.clean:
            return Campaign(total, rounds, [f"FINDING in round {rounds}: {r.findings[:5]} {r.artifacts}"],
                            r.log[-6000:])
    say(f"fuzz: {total.summary()}")
    tr = build(fw_dir, out, "trace")
    trace = out / "trace.txt"
    res = trace_corpus(tr, [corpus, seeds], trace)
    if res.returncode != 0 or FINDING.search(res.stderr):
        return Campaign(total, rounds, ["the trace build failed on the corpus"], res.stderr[-4000:])
    rep, probe = observe_ranges(spec, trace, max_steps=replay_steps)
    say(f"replay through the twin: {rep.steps} steps, {rep.block_calls} block calls, {rep.state_checks} state "
        f"comparisons over {rep.inputs} corpus inputs; mismatches: {len(rep.mismatches)}")
    say(probe.table())
    with contextlib.suppress(ToolMissingError):
        cv = build(fw_dir, out, "coverage")
        cov = source_coverage(cv, [corpus, seeds], out, fw_dir)
        say(coverage_report(cv, [corpus, seeds], out, fw_dir))
        (out / "coverage.json").write_text(json.dumps(cov, indent=1))
    return Campaign(total, rounds, rep.mismatches + probe.violations())

