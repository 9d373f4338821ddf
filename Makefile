# gsdata: the two commands a new user needs are `make demo` and `make test`; both set up first.
SHELL := /bin/bash
PYTHON ?= python3
UV_VERSION := 0.13.8
VENV := .venv
TOOLS := .tools
UV := $(shell command -v uv 2>/dev/null || echo $(TOOLS)/bin/uv)
GS := $(VENV)/bin/gsdata
OUT ?= out/demo
CAMERAS ?= 4
SENTENCES ?= 3
ROOT ?= $(OUT)/data
SUBJECT ?=
VERSION ?= v1
PYTEST_ARGS ?=
TEST_WORKERS ?= 2
FRESH ?=
# Python may write its bytecode caches (.venv and the tree's __pycache__, both ignored by git) even where the
# environment sets PYTHONDONTWRITEBYTECODE, as many images do: otherwise every gsdata process the demo and the
# tests spawn compiles torch and the repo from source again (about 8 CPU-s per process importing torch).
unexport PYTHONDONTWRITEBYTECODE

.PHONY: setup demo test lint bench train release clean system-deps

setup: $(VENV)/.synced

system-deps:
	@bash scripts/install-system-deps.sh

$(TOOLS)/bin/uv:
	$(PYTHON) -m venv $(TOOLS)
	$(TOOLS)/bin/pip install --quiet --disable-pip-version-check uv==$(UV_VERSION)

$(VENV)/.synced: pyproject.toml uv.lock | $(UV)
	@bash scripts/install-system-deps.sh
	UV_PYTHON_DOWNLOADS=never $(UV) sync --frozen --python $(PYTHON)
	@touch $@

demo: setup
	$(VENV)/bin/python -m gsdata.demo --out $(OUT) --cameras $(CAMERAS) --sentences $(SENTENCES) $(if $(FRESH),--fresh)

lint: setup
	$(VENV)/bin/ruff check .

test: lint
	$(VENV)/bin/python -m pytest -n $(TEST_WORKERS) --dist loadgroup $(PYTEST_ARGS)

bench: setup
	$(VENV)/bin/python -m benchmarks

train: setup
	@if [ -z "$(SUBJECT)" ]; then echo "usage: make train SUBJECT=<id> [ROOT=<dataset root>]"; exit 2; fi
	$(GS) train --root $(ROOT) --subject $(if $(shell echo '$(SUBJECT)' | grep -E '^[0-9]+$$'),S$(SUBJECT),$(SUBJECT))

release: setup
	$(GS) release --root $(ROOT) --version $(VERSION)

clean:
	rm -rf out .pytest_cache .hypothesis build dist
	find . -name __pycache__ -type d -prune -not -path './.venv/*' -exec rm -rf {} +
