# The two commands of a fresh machine (see README):
#   make demo   - set up .venv if needed, then run the main job
#   make test   - set up .venv if needed, then run the tests
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= out/demo
FLAVOUR ?= px4
JOBS ?= 3

.PHONY: demo test test-fast lint venv clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

venv: $(BIN)/.installed

demo: $(BIN)/.installed
	$(BIN)/companion demo --flavour $(FLAVOUR) --target -25,15 --seed 1 --out $(OUT)

test: $(BIN)/.installed
	$(BIN)/python -m pytest -q -n $(JOBS) --dist worksteal -m "not soak"

test-fast: $(BIN)/.installed
	$(BIN)/python -m pytest -q -n $(JOBS) --dist worksteal -m "not slow"

lint: $(BIN)/.installed
	$(BIN)/ruff check companion sitl_mock tests benchmarks tools
	$(BIN)/mypy companion sitl_mock
	$(BIN)/lint-imports

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
