# clutchgen: two commands on a fresh machine, `make firmware` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: firmware test bench check lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

firmware: $(STAMP)
	$(BIN)/clutchgen firmware --out firmware

test: $(STAMP)
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/clutchgen bench

# The ECU hand-off checks of firmware/: cross builds, stack, MISRA, clang --analyze.
check: $(STAMP)
	$(BIN)/clutchgen check firmware

# A reproducible tarball of the regenerated firmware/ with SHA256SUMS, into dist/.
.PHONY: dist
dist: firmware
	$(BIN)/clutchgen dist firmware --out dist

# The generated C under hostile input (README, "Robustness"): the long libFuzzer pass under
# ASan + UBSan (at least 10^6 controller steps), its corpus through the integer twin with the
# declared ranges checked, and source coverage; then the Frama-C Eva proof from any state.
.PHONY: fuzz prove
fuzz: $(STAMP)
	$(BIN)/clutchgen fuzz firmware --out build/fuzz --time 120 --min-steps 1000000

prove: $(STAMP)
	$(BIN)/clutchgen prove firmware --out build/prove

lint: $(STAMP)
	$(BIN)/ruff check gen tests

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
