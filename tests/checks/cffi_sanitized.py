"""Hypothesis through cffi against a firmware built with ASan and UBSan (run by tests/checks/test_fuzz.py).

Run in its own process: ``LD_PRELOAD`` must hold gcc's libasan before Python
starts, and ``-fno-sanitize-recover=all`` makes the first finding abort the
process, which the caller reports with the sanitizer's stderr.

    python tests/checks/cffi_sanitized.py FW_DIR BUILD_DIR EXAMPLES

Random input sequences (full int16 range, values held for many periods,
pedal released and pressed again) from arbitrary state bytes; every output
must stay within interface.json's raw min/max, and C and twin must agree.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gen.checks.harness import SANITIZE, spec_of
from gen.codegen import layout
from gen.twins.build import load
from gen.twins.state import from_c

I16 = st.integers(-(2**15), 2**15 - 1)


def main(fw_dir: Path, build_dir: Path, examples: int) -> int:
    ffi, lib = load(fw_dir, build_dir, extra_flags=SANITIZE)
    iface = json.loads((fw_dir / "interface.json").read_text())
    ins = [s["name"] for s in iface["inputs"]]
    outs = {s["name"]: (s["raw_min"], s["raw_max"]) for s in iface["outputs"]}
    size = lib.clutch_sizeof_ctrl()
    twin = None
    if len(sys.argv) > 4 and sys.argv[4] == "--twin":
        from gen.twins.twin import Twin

        twin = Twin(spec_of())
    counts = {"steps": 0, "sequences": 0}

    ranges = {"int16_t": (-(2**15), 2**15 - 1), "uint8_t": (0, 2**8 - 1), "uint16_t": (0, 2**16 - 1)}
    ctype = {s["name"]: s["ctype"] for s in iface["inputs"]}
    step_in = st.fixed_dictionaries({n: st.integers(*ranges[ctype[n]]) for n in ins})

    @settings(max_examples=examples, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(state=st.one_of(st.none(), st.binary(min_size=size, max_size=size)),
           seq=st.lists(st.tuples(step_in, st.integers(1, 400), st.booleans()), min_size=1, max_size=25))
    def run(state: bytes | None, seq: list[tuple[dict[str, int], int, bool]]) -> None:
        c = ffi.new("clutch_ctrl_t *")
        if state is None:
            lib.clutch_ctrl_init(c)
        else:
            ffi.memmove(c, state, size)
        s = from_c(layout.CTRL, c) if twin is not None else None
        inp, out = ffi.new("clutch_ctrl_in_t *"), ffi.new("clutch_ctrl_out_t *")
        for x, hold, release in seq:
            for k in range(hold):
                for n in ins:
                    setattr(inp, n, x[n])
                if release and k < hold // 2:
                    inp.pedal = 0  # released for the first half of the hold, then pressed again
                lib.clutch_ctrl_step(c, inp, out)
                counts["steps"] += 1
                for n, (lo, hi) in outs.items():
                    v = getattr(out, n)
                    assert lo <= v <= hi, f"{n} = {v} outside [{lo}, {hi}]"
                if twin is not None:
                    got = twin.ctrl_step(s, {n: getattr(inp, n) for n in ins})
                    assert got == {n: getattr(out, n) for n in outs}, (got, x)
        counts["sequences"] += 1

    run()
    print(f"cffi_sanitized: {counts['sequences']} sequences, {counts['steps']} steps, clean")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])))
