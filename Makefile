# Every target creates or reuses .venv and installs what it needs.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: install test test-all lint bench demo results clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks scripts
	$(VENV)/bin/ruff format --check src tests benchmarks scripts

test: lint
	$(PY) -m pytest -m "not slow" -q

test-all: lint
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) benchmarks/bench_core.py --reference
	@if [ -f benchmarks/bench_sim.py ]; then $(PY) benchmarks/bench_sim.py; fi

# The end-to-end demo (equigrasp demo): the full-cloud model (MODEL, default full) on the
# built-in benchmark's test objects and the real ACRONYM mug, the partial-view model
# (CAPTURE_MODEL, default partial) on the real camera captures; report in demo_out/.
demo: $(STAMP)
	$(PY) -m equigrasp.cli demo $(if $(MODEL),--model $(MODEL)) $(if $(CAPTURE_MODEL),--capture-model $(CAPTURE_MODEL))

# The README's results table: equigrasp evaluate on the shipped models (OBJECTS per
# category of the test split, default 5), written to docs/results/
# (~23 min on 2 cores; OBJECTS=1 make results: ~5 min).
results: $(STAMP)
	PY=$(PY) benchmarks/evaluate_shipped.sh docs/results

clean:
	rm -rf $(VENV) build *.egg-info demo_out
