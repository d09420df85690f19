# Vantage: `make demo` serves the dashboard, `make test` runs the whole suite. `make help` lists all.
SHELL := /bin/bash
.DEFAULT_GOAL := help

# uv from PATH, or installed once into a project-local tools folder.
UV := $(shell command -v uv 2>/dev/null || echo $(CURDIR)/.tools/bin/uv)
PYTHON ?= python3
PYTEST_ARGS ?=

.PHONY: help setup demo test test-postgres lint clean

help: ## List the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-13s %s\n", $$1, $$2}'

$(CURDIR)/.tools/bin/uv:
	$(PYTHON) -m venv $(CURDIR)/.tools
	$(CURDIR)/.tools/bin/pip install --quiet uv

.venv/.synced: pyproject.toml uv.lock | $(UV)
	$(UV) sync --frozen
	@touch $@

setup: .venv/.synced ## Install uv (if missing) and the locked dependencies into .venv

demo: setup ## Migrate the database and serve Vantage on http://$VANTAGE_HOST:$VANTAGE_PORT (127.0.0.1:8000)
	$(UV) run --frozen vantage serve


test: setup ## Run the whole test suite (fails if no test ran)
	@$(UV) run --frozen pytest $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

test-postgres: setup ## Run the database tests again on PostgreSQL (.ci/postgres starts a local server)
	@url=$$(.ci/postgres) && VANTAGE_TEST_DATABASE_URL=$$url $(MAKE) --no-print-directory test \
		PYTEST_ARGS='-m "db and not browser" $(PYTEST_ARGS)'

lint: setup ## ruff over the code
	$(UV) run --frozen ruff check backend viewer tests migrations

clean: ## Remove the venv, tools and data folder
	rm -rf .venv .tools var
