# safepi: `make demo` solves problems/example1.yaml into results/, `make test` runs the tests.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench lint clean

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (or: make PYTHON=python3)"; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/safepi solve problems/example1.yaml --out results

test: $(STAMP)
	$(BIN)/ruff check safepi_cli tests benchmarks
	$(BIN)/pytest -q tests
	$(BIN)/safepi batch problems --profile quick --check --jobs 2 --out results/batch

bench: $(STAMP)
	$(BIN)/python benchmarks/sos_layer.py
	$(BIN)/python benchmarks/corpus.py
	$(BIN)/python benchmarks/exact_psd.py
	$(BIN)/python benchmarks/simulate.py

lint: $(STAMP)
	$(BIN)/ruff check safepi_cli tests benchmarks

clean:
	rm -rf $(VENV) results/*/
