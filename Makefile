# trajopt: set-up, tests and reports. `make test` and `make report` work on a fresh machine with
# only Python 3.11 and pip: both build .venv first when it is missing or out of date.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
JOBS ?= 2
# small problems on 2 cores: one BLAS thread per process (multithreaded BLAS was 10x slower)
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1

.PHONY: all venv test test-all lint format report report-quick bench bench-doc lab clean

all: test

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

test: lint
	MPLBACKEND=Agg $(BIN)/python -m pytest -q

test-all: lint
	MPLBACKEND=Agg $(BIN)/python -m pytest -q -m ''

report: $(STAMP)
	MPLBACKEND=Agg $(BIN)/trajopt report --out reports

report-quick: $(STAMP)
	MPLBACKEND=Agg $(BIN)/trajopt report --quick --out reports

bench: $(STAMP)
	$(BIN)/trajopt bench --json reports/bench.json

# regenerate the tables of docs/performance.md from benchmarks/results/*.json
bench-doc: $(STAMP)
	$(BIN)/python -m trajopt.report.perfdoc docs/performance.md

lab: $(STAMP)
	$(BIN)/jupyter lab notebooks

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
