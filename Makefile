# pbrmap: `make demo` runs the main job on the shipped sample log,
# `make test` runs every check. Both build the environment they need.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO_RUN ?= demo-run

.PHONY: all demo test lint typecheck pytest bench evaluate sysdeps browser clean sample-data

all: test

# open3d cannot import without libusb-1.0; install it when we may, else say what is missing.
sysdeps:
	@if ! /sbin/ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "installing libusb-1.0-0 (needed by open3d)"; \
	    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null)); \
	  else \
	    echo "pbrmap needs the system library libusb-1.0: run 'sudo apt-get install libusb-1.0-0' and retry" >&2; exit 1; \
	  fi; \
	fi

# Headless Chromium for the report's browser test (Debian's package).
browser:
	@if ! command -v chromium >/dev/null; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "installing chromium (for the report's browser test)"; \
	    (apt-get install -y -qq chromium >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq chromium >/dev/null)); \
	  else \
	    echo "the browser test needs Debian's chromium: run 'sudo apt-get install chromium'" >&2; \
	  fi; \
	fi

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	@touch $(STAMP)

venv: sysdeps $(STAMP)

# The main job on the shipped sample log: what is in it, replay, reconstruction, the report.
demo: venv
	$(BIN)/pbrmap inspect sample_data/granite_dells.bag
	$(BIN)/pbrmap replay sample_data/granite_dells.bag -o $(DEMO_RUN) --quiet
	$(BIN)/pbrmap reconstruct $(DEMO_RUN) --quiet
	$(BIN)/pbrmap report $(DEMO_RUN) --quiet
	$(BIN)/pbrmap evaluate $(DEMO_RUN) --truth sample_data/granite_dells.truth.json
	@echo "report: $(CURDIR)/$(DEMO_RUN)/report/index.html"

lint: venv
	$(BIN)/ruff check pbrcli tests

typecheck: venv
	$(BIN)/mypy

pytest: venv browser
	$(BIN)/python -m pytest -q

test: lint typecheck pytest

# Every benchmark, each in its own process (its own peak memory); figures go into docs/performance.md.
bench: venv
	$(BIN)/python tests/benchmarks/run_all.py --write docs/performance.md

# Table I over five seeds of the seven-PBR closed-loop survey (about 15 minutes a seed on 2 cores).
evaluate: venv
	$(BIN)/python -m pbrcli.evaluation.study --scenario blender_field --seeds 0 1 2 3 4 -o evaluation-study

clean:
	rm -rf $(VENV) $(DEMO_RUN) evaluation-study .pytest_cache .mypy_cache .ruff_cache
