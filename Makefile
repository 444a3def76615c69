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

# The demo scene itself (textures, bump, lighting, AA) renders through the golden model until
# the accelerator top carries the texture and lighting units (issue 7); the three RTL paths
# that exist render their scenes cycle by cycle on the compiled engine, each with golden.png,
# diff.png and report.json beside the RTL's frame.png.
demo: $(STAMP)
	$(BIN)/akcel render demo --backend model --out out/demo
	$(BIN)/akcel render gouraud --backend rtl --engine compiled --out out/gouraud
	$(BIN)/akcel render bump_sphere --backend rtl --engine compiled --out out/bump_sphere
	$(BIN)/akcel render aa_lines --backend rtl --engine compiled --out out/aa_lines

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
