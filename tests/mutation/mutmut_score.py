"""mutmut's score over the offline model, the design and the quantisation (``make mutate``, second half).

Reads the statistics ``mutmut export-cicd-stats`` wrote under the mutants folder of
``[tool.mutmut]`` and prints the score the way ``make bench`` reports it, with the
surviving mutants that ``equivalent.toml`` explains listed apart. Exit 1 below the
target (90 % of the mutants that are not listed as equivalent).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TARGET = 90.0


def main() -> int:
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["mutmut"]
    stats_path = REPO / cfg.get("mutants_dir", "mutants") / "mutmut-cicd-stats.json"
    stats = json.loads(stats_path.read_text())
    equivalent = tomllib.loads((Path(__file__).parent / "equivalent.toml").read_text()).get("mutant", [])
    eq_names = {e["name"] for e in equivalent}
    res = subprocess.run([str(Path(sys.executable).parent / "mutmut"), "results"], cwd=REPO, capture_output=True,
                         text=True, check=False)
    survivors = [ln.split(":")[0].strip() for ln in res.stdout.splitlines() if ln.strip().endswith("survived")]
    unexplained = [s for s in survivors if s not in eq_names]
    tested = int(stats["total"]) - int(stats.get("skipped", 0)) - len(eq_names & set(survivors))
    killed = int(stats["killed"]) + int(stats.get("timeout", 0))
    score = 100.0 * killed / max(tested, 1)
    excluded = len(eq_names & set(survivors))
    print(f"mutmut score: {killed}/{tested} = {score:.1f} % (model, design, quantise; "
          f"{excluded} equivalent mutants excluded, listed in tests/mutation/equivalent.toml)")
    # what `make bench` prints (gen/bench.py reads it; the score is computed here only)
    (stats_path.parent.parent / "mutmut-score.json").write_text(json.dumps(
        {"killed": killed, "tested": tested, "equivalent": excluded, "score": round(score, 1),
         "survivors": unexplained}, indent=1) + "\n")
    for s in unexplained:
        print(f"  survived: {s}")
    return 0 if score >= TARGET else 1


if __name__ == "__main__":
    sys.exit(main())
