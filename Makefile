# Two entry points that work on a fresh clone:
#   make demo   set everything up and render the demo scene through the RTL, with golden comparison
#   make test   set everything up and run the test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test test-slow lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[test]"
	touch $(STAMP)

setup: $(STAMP)

# The demo scene through the whole accelerator top (texture units reading DXT1 mip chains from
# the board memory, lighting unit, combine, pixel engine, accumulation unit for the rgss4
# passes) on the compiled engine: frame.png (RTL), golden.png (float model), diff.png,
# report.json / report.csv. The first run builds the Verilator model (cached in build/).
demo: $(STAMP)
	$(BIN)/akcel render demo --backend rtl --engine compiled --out out/demo

test: $(STAMP)
	$(BIN)/pytest -n 2 -m "not slow" -q

test-slow: $(STAMP)
	$(BIN)/pytest -n 2 -m slow -q || [ $$? -eq 5 ]  # 5: no slow tests selected

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: $(STAMP)
	for b in bench/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out build .pytest_cache
