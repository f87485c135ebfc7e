# clutchgen: two commands on a fresh machine, `make firmware` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: firmware test bench check lint clean tools

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The system tools of the tool-bound checks (compilers, analysers, prover, fuzzing runtimes); needs root.
# Without them those checks skip with their reason (outside CI), and `make test` ends by counting them.
TOOLS_APT := build-essential python3-venv python3-dev \
	gcc-arm-none-eabi libnewlib-arm-none-eabi \
	cppcheck clang valgrind frama-c-base \
	libclang-rt-14-dev llvm-14

tools:
	DEBIAN_FRONTEND=noninteractive apt-get update -qq
	DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(TOOLS_APT) >/dev/null

firmware: $(STAMP)
	$(BIN)/clutchgen firmware --out firmware

# pytest-xdist: one worker per CPU; --dist loadscope keeps each test module (and its module fixtures) on one worker,
# and --no-loadscope-reorder sends the modules in collection order: the costliest first (tests/helpers/schedule.py).
# --durations: the 40 slowest steps in the log, so that the CI run's 20-minute budget can be watched.
JOBS ?= $(shell nproc 2>/dev/null || echo 2)
# No `lint` prerequisite: tests/cli/test_lint.py runs ruff, mypy --strict and import-linter inside the suite,
# in parallel with the rest, instead of a serial minute before it.
test: $(STAMP)
	$(BIN)/python -m pytest -n $(JOBS) --dist loadscope --no-loadscope-reorder --durations=40

bench: $(STAMP)
	$(BIN)/clutchgen bench

# The ECU hand-off checks of firmware/: cross builds, stack, MISRA, clang --analyze.
check: $(STAMP)
	$(BIN)/clutchgen check firmware

# A reproducible tarball of the regenerated firmware/ with SHA256SUMS, into dist/.
.PHONY: dist
dist: firmware
	$(BIN)/clutchgen dist firmware --out dist

# The generated C under hostile input (docs/robustness.md): the long libFuzzer pass under
# ASan + UBSan (at least 10^6 controller steps), its corpus through the integer twin with the
# declared ranges checked, and source coverage; then the Frama-C Eva proof from any state.
.PHONY: fuzz prove
fuzz: $(STAMP)
	$(BIN)/clutchgen fuzz firmware --out build/fuzz --time 120 --min-steps 1000000

prove: $(STAMP)
	$(BIN)/clutchgen prove firmware --out build/prove

# ruff over the package and the tests, mypy --strict over gen/ ([tool.mypy] in pyproject.toml),
# and the pipeline's layer contract (import-linter).
lint: $(STAMP)
	$(BIN)/ruff check gen tests
	$(BIN)/mypy --strict gen
	$(BIN)/lint-imports

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache

# The standing mutation check (tests/mutation): the curated mutants against their tests, then mutmut over
# the model, the design and the quantisation with their fast tests. Prints both scores; build/mutation.json.
.PHONY: mutate
mutate: $(STAMP)
	$(BIN)/python tests/mutation/run.py --json build/mutation.json
	$(BIN)/mutmut run
	$(BIN)/mutmut export-cicd-stats
	$(BIN)/python tests/mutation/mutmut_score.py
