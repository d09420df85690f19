# Vantage: `make demo` serves the dashboard, `make test` runs the whole suite. `make help` lists all.
SHELL := /bin/bash
.DEFAULT_GOAL := help

# uv from PATH, or installed once into a project-local tools folder.
UV := $(shell command -v uv 2>/dev/null || echo $(CURDIR)/.tools/bin/uv)
PYTHON ?= python3
PYTEST_ARGS ?=

.PHONY: help setup demo test test-fast test-postgres lint bench bench-queue clean

help: ## List the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-13s %s\n", $$1, $$2}'

$(CURDIR)/.tools/bin/uv:
	$(PYTHON) -m venv $(CURDIR)/.tools
	$(CURDIR)/.tools/bin/pip install --quiet uv

# Bytecode is compiled at install time: with PYTHONDONTWRITEBYTECODE set (as on the CI machines) every
# process, detection workers included, would otherwise compile SciPy, OpenCV bindings etc. from source.
.venv/.synced: pyproject.toml uv.lock | $(UV)
	$(UV) sync --frozen --compile-bytecode
	@touch $@

.venv/.compiled: .venv/.synced $(shell find backend viewer -name '*.py' 2>/dev/null)
	@$(UV) run --frozen python -m compileall -q backend viewer tests > /dev/null
	@touch $@

# The compiled kernel (vantage.core.native): the same figures as its numpy reference to the bit, ≈ 2.5× quicker
# at the calibration's normal equations. Without a C compiler the build says so, setup goes on and the numpy reference
# runs (tests/test_native.py then fails, naming the missing library).
NATIVE := backend/vantage/core/native
$(NATIVE)/libvantage_native.so: $(NATIVE)/jacobian.c $(NATIVE)/build.py .venv/.synced
	@$(UV) run --frozen python -m vantage.core.native.build || echo "make: going on without the kernel" >&2

setup: .venv/.compiled $(NATIVE)/libvantage_native.so ## Install uv (if missing), the locked dependencies into .venv, and build the C kernel

demo: setup ## Seed a simulated demo session (once), migrate and serve on http://127.0.0.1:8000 (VANTAGE_HOST/PORT)
	$(UV) run --frozen vantage demo


# Both list the 15 tests and files that used the most CPU (`--cpu-durations`, tests/conftest.py): unlike wall
# time, a figure that a loaded machine hardly moves. `make test` lists the 15 longest by wall time too.
# PYTESTENV lets pytest keep the test modules it rewrites for its assertion messages (in __pycache__): with
# PYTHONDONTWRITEBYTECODE set it rewrites all of them, and every module of the schemathesis and hypothesis
# plugins, again on every run (≈ 10 CPU-s of a `make test-fast`; docs/development.md).
PYTESTENV := PYTHONDONTWRITEBYTECODE=
test: setup ## Run the whole test suite (fails if no test ran)
	@$(PYTESTENV) $(UV) run --frozen pytest --durations=15 --cpu-durations=15 $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

test-fast: setup ## The edit loop: the suite without slow and browser tests
	@$(PYTESTENV) $(UV) run --frozen pytest -m "not slow and not browser" --cpu-durations=15 $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test-fast: pytest collected no tests" >&2; exit 1; fi; exit $$rc

test-postgres: setup ## Run the database tests again on PostgreSQL: the quick ones and the slow ones marked postgres
	@url=$$(.ci/postgres) && VANTAGE_TEST_DATABASE_URL=$$url $(MAKE) --no-print-directory test \
		PYTEST_ARGS='-m "db and not browser and (not slow or postgres)" $(PYTEST_ARGS)'

bench: setup ## Run the benchmarks (minutes): ratios against same-run baselines into bench/results.json
	$(UV) run --frozen python -m bench.run

bench-queue: setup ## Benchmark 13 (minutes, needs PostgreSQL: .ci/postgres): 8 imports through 2 `vantage worker`s vs 1
	@url=$$(.ci/postgres) && VANTAGE_BENCH_DATABASE_URL=$$url $(UV) run --frozen python -m bench.queue_workers

lint: setup ## ruff over the code, then mypy --strict (settings in pyproject.toml)
	$(UV) run --frozen ruff check backend viewer tests migrations bench
	$(UV) run --frozen mypy

clean: ## Remove the venv, tools, data folder and the built kernel
	rm -rf .venv .tools var .mypy_cache $(NATIVE)/libvantage_native.so
