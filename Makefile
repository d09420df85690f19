# Vantage: `make demo` serves the dashboard, `make test` runs the whole suite. `make help` lists all.
SHELL := /bin/bash
.DEFAULT_GOAL := help

# uv from PATH, or installed once into a project-local tools folder.
UV := $(shell command -v uv 2>/dev/null || echo $(CURDIR)/.tools/bin/uv)
PYTHON ?= python3
PYTEST_ARGS ?=

.PHONY: help setup demo test lint bench clean

help: ## List the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-8s %s\n", $$1, $$2}'

$(CURDIR)/.tools/bin/uv:
	$(PYTHON) -m venv $(CURDIR)/.tools
	$(CURDIR)/.tools/bin/pip install --quiet uv

.venv/.synced: pyproject.toml uv.lock | $(UV)
	$(UV) sync --frozen
	@touch $@

setup: .venv/.synced ## Install uv (if missing) and the locked dependencies into .venv

demo: setup ## Seed a simulated demo session (once), migrate and serve on http://127.0.0.1:8000 (VANTAGE_HOST/PORT)
	$(UV) run --frozen vantage demo


test: setup ## Run the whole test suite (fails if no test ran)
	@$(UV) run --frozen pytest $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

bench: setup ## Run the benchmarks (minutes): ratios against same-run baselines into bench/results.json
	$(UV) run --frozen python -m bench.run

lint: setup ## ruff over the code
	$(UV) run --frozen ruff check backend viewer tests migrations bench

clean: ## Remove the venv, tools and data folder
	rm -rf .venv .tools var
