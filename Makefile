# Every target does its own set-up: a fresh clone needs only `make derive` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
NODE_STAMP := node_modules/.installed
ROOT   ?= .

.PHONY: derive test check-generated lint clean figures fmu eva

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test]'
	@touch $@

# The MicroPython interpreter (npm) that runs the generated Python in the tests.
$(NODE_STAMP): package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	@touch $@

derive: $(STAMP)
	$(PY) -m derive generate

# One pytest-xdist worker per core; tests/conftest.py keeps each file (and the users of one compiled
# library) in one worker and starts the MISRA and EVA checks once, beside them.
test: $(STAMP) $(NODE_STAMP)
	$(PY) -m pytest -n auto --dist loadgroup

check-generated: $(STAMP)
	$(PY) -m derive check --root $(ROOT)

# docs/figures/: every shipped scenario flown (derive/sim/scenarios), its figures (README shows them).
figures: $(STAMP)
	@for s in $$($(PY) -c "from derive.sim.scenario import SCENARIOS; print(*SCENARIOS)"); do \
		$(PY) -m derive simulate $$s --out docs/figures --no-csv || exit 1; done

# FMI 2.0 FMUs (Model Exchange and Co-Simulation) of every model, or of MODEL=<model>: build/fmu/<model>.fmu.
fmu: $(STAMP)
	$(PY) -m derive fmu --out build/fmu $(if $(MODEL),--model $(MODEL))

# Frama-C EVA over the generated C of every model, or of MODEL=<model> (README: "Proof of no run-time errors").
eva: $(STAMP)
	$(PY) -m derive.eva $(MODEL)

lint: $(STAMP)
	$(VENV)/bin/ruff check derive tests bench

clean:
	rm -rf build .pytest_cache

# The bare-metal example (examples/firmware): the generated float C in a 1 kHz closed loop on a
# Cortex-M4F in QEMU (mps2-an386). MODEL=<model> picks the plant (default table6_plus).
FIRMWARE_BUILD ?= build/firmware
FIRMWARE_MAKE  := $(MAKE) --no-print-directory -C examples/firmware BUILD=$(abspath $(FIRMWARE_BUILD))

.PHONY: firmware firmware-run firmware-size

firmware:
	+@$(FIRMWARE_MAKE) elf

firmware-run:
	+@$(FIRMWARE_MAKE) run

firmware-size:
	+@$(FIRMWARE_MAKE) size

# Benchmarks (docs/benchmarks.md), separate from `make test`. SymForce, the optional group "bench" of
# pyproject.toml, goes into its own .venv-bench so that .venv, which make derive and make test use,
# never changes; build products go to build/bench (git-ignored).
BENCH_VENV  := .venv-bench
BENCH_STAMP := $(BENCH_VENV)/.installed

.PHONY: bench

$(BENCH_STAMP): pyproject.toml
	$(PYTHON) -m venv $(BENCH_VENV)
	$(BENCH_VENV)/bin/python -m pip install --quiet --disable-pip-version-check -e '.[bench]'
	@touch $@

bench: $(STAMP) $(BENCH_STAMP)
	@mkdir -p build/bench
	$(PY) -m bench.run --build build/bench --out docs/benchmarks.md
