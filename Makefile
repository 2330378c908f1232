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

.PHONY: all venv test test-all lint format report report-quick bench bench-doc lab clean trap-search \
	monte-carlo-7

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

# the stored studies (long; resumable: run again after a stop), read back by `make report`;
# the traps found are copied to examples/traps/
trap-search: $(STAMP)
	MPLBACKEND=Agg $(BIN)/trajopt study trap-search --out reports --jobs $(JOBS)
	mkdir -p examples/traps
	for f in reports/studies/trap-search/full/traps/*.toml; do \
		if [ -f "$$f" ]; then cp "$$f" examples/traps/; fi; done

monte-carlo-7: $(STAMP)
	MPLBACKEND=Agg $(BIN)/trajopt study monte-carlo-7 --out reports --jobs $(JOBS)

bench: $(STAMP)
	$(BIN)/trajopt bench --json reports/bench.json

# regenerate the tables of docs/performance.md from benchmarks/results/*.json
bench-doc: $(STAMP)
	$(BIN)/python -m trajopt.report.perfdoc docs/performance.md

lab: $(STAMP)
	$(BIN)/jupyter lab notebooks

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
