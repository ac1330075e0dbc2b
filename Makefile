# fleetbid — set-up, main job, tests. `make run` and `make test` work on a fresh machine.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
OUT ?= out

.PHONY: install run test lint format bench clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "fleetbid needs Python 3.11+"'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

## The main job on embedded defaults: all classical dispatchers side by side on 4A20T_K5_N0.
run: $(STAMP)
	$(VENV)/bin/fleetbid evaluate --dispatcher hungarian,greedy,fifo,auction,random \
		--agents 4 --tasks 20 --lookahead 5 --queue 0 --episodes 100 --seed 1 \
		--bound-episodes 10 --plot $(OUT)/compare_4A20T_K5_N0.png --save $(OUT)/compare_4A20T_K5_N0.json

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench
	$(VENV)/bin/ruff format --check src tests bench
	$(VENV)/bin/mypy

format: $(STAMP)
	$(VENV)/bin/ruff format src tests bench
	$(VENV)/bin/ruff check --fix src tests bench

test: $(STAMP) lint
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) bench/bench_sim.py
	$(PY) bench/bench_dispatch.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache
