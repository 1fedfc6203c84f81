# The two commands: `make demo` and `make test`. Each builds .venv from nothing when missing.
# `make check` is the fast tier for while you work: lint, types, and the tests not marked slow.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test check bench suite clean

$(STAMP): requirements.lock pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation --config-settings editable_mode=compat -e .
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/blindhex demo --out out/demo

LINTED := blindhex services robot schemas tests

test: $(STAMP)
	$(BIN)/ruff check $(LINTED)
	$(BIN)/mypy
	$(BIN)/python -m pytest -q

check: $(STAMP)
	$(BIN)/ruff check $(LINTED)
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -m "not slow" --hypothesis-profile=check

bench: $(STAMP)
	$(BIN)/blindhex bench --out docs/bench.md

suite: $(STAMP)
	$(BIN)/blindhex experiment --suite paper --out docs/results

clean:
	rm -rf $(VENV) out .pytest_cache
