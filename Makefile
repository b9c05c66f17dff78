# Two commands for a fresh machine:  `make demo` (main job)  and  `make test` (tests).
# Both create the virtual environment first if it is missing.

PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed

.PHONY: venv demo test test-fast test-slow bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# torch first and pinned: this takes the CPU wheel on disk; an unpinned torch (pulled in
	# by stable-baselines3) would download a multi-GB CUDA build.
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e '.[test,ray]'
	# imitation 1.0.1 pins gymnasium~=0.29 and SB3~=2.2.1, which pip cannot resolve beside
	# metaworld 3 (gymnasium>=1.1). Its GAIL/AIRL run unpatched on gymnasium 1.x / SB3 2.9,
	# so it goes in last without its pins; its run-time needs are declared in pyproject.toml.
	$(BIN)/pip install --no-deps imitation==1.0.1
	touch $(STAMP)

# The main job: train (or reuse) a TDRT-PPO victim on Meta-World window-open, attack it with
# every attack in window-close, write records to results/, then its tables, report and
# leaderboard under results/ (the committed ones, tables/generated/ and leaderboard/, are the
# published grid's: `bench publish`).
DEFENSE ?= tdrt
demo: venv
	$(BIN)/bench run --defense $(DEFENSE) --attacks all --budget quick
	$(BIN)/bench tables --results results --out results/tables
	$(BIN)/bench report --results results --out results/REPRODUCTION.md
	$(BIN)/bench leaderboard --results results --out results/leaderboard

# The default test run: the layering contract (import-linter), the submissions, the published
# grid (its records checked, its pages regenerated and compared), then real envs and real SB3
# at tiny budgets, a test file per core at a time (pytest-xdist; a file's tests share its fixtures).
test: venv
	$(BIN)/lint-imports --no-cache
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/bench submission validate submissions/*
	$(BIN)/bench publish --check
	$(BIN)/python -m pytest -q -n auto --dist loadfile

# The fast tier: lint and the unit tests that train nothing beyond seconds (under a minute).
test-fast: venv
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -x tests/test_specs.py tests/test_protocol.py tests/test_registry.py \
		tests/test_normalization.py tests/test_old_plugin_api.py tests/test_broken_plugins.py

# Tests that train at more than a smoke budget (minutes each).
test-slow: venv
	$(BIN)/python -m pytest -q -m slow

# Benchmarks (pytest-benchmark): each prints the ratio it measured in one run; the figures are
# kept in results/benchmarks.json. Sizes: BENCH_STEPS, BENCH_EPISODES, BENCH_SCENARIO.
bench: venv
	mkdir -p results
	$(BIN)/python -m pytest benchmarks -q -s -p no:cacheprovider -o addopts="" \
		--benchmark-only --benchmark-json=results/benchmarks.json

clean:
	rm -rf $(VENV) .bench-cache results
