# clutchgen: two commands on a fresh machine, `make firmware` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: firmware test bench lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

firmware: $(STAMP)
	$(BIN)/clutchgen firmware --out firmware

test: lint
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python -m gen.bench

# A reproducible tarball of the regenerated firmware/ with SHA256SUMS, into dist/.
.PHONY: dist
dist: firmware
	$(BIN)/python -m gen.checks.dist firmware dist

# The generated C under hostile input (README, "Robustness"): the long libFuzzer pass under
# ASan + UBSan (at least 10^6 controller steps), its corpus through the integer twin with the
# declared ranges checked, and source coverage; then the Frama-C Eva proof from any state.
.PHONY: fuzz prove
fuzz: $(STAMP)
	$(BIN)/python -m gen.checks.robust fuzz --fw firmware --out build/fuzz --time 120 --min-steps 1000000

prove: $(STAMP)
	$(BIN)/python -m gen.checks.robust prove --fw firmware --out build/prove

# ruff over the package and the tests, mypy --strict over gen/ ([tool.mypy] in pyproject.toml),
# and the pipeline's layer contract (import-linter).
lint: $(STAMP)
	$(BIN)/ruff check gen tests
	$(BIN)/mypy --strict gen
	$(BIN)/lint-imports

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
