# fleetbid — set-up, main job, tests. `make run` and `make test` work on a fresh machine.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
OUT ?= out

.PHONY: install run test lint format bench clean

# .[dev]: the base install (service, robot agent) with every extra (learn, experiments) and the
# test tools; `pip install fleetbid` alone gives the service and the robot agent without JAX.
$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "fleetbid needs Python 3.11+"'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

## The main job on embedded defaults: train the improved DQN bidder briefly on 4A20T_K5_N0
## (40 batches of 16 episodes, training seed 0), then evaluate it side by side with the
## classical dispatchers on held-out episodes (seed 1000) and draw its learning curves; at the end
## it prints where the figures, the JSON and the dashboard are (times: README, "Set-up").
run: $(STAMP)
	$(VENV)/bin/fleetbid train --preset fleetbid --agents 4 --tasks 20 --lookahead 5 --queue 0 \
		--episodes 40 --seed 0 --out $(OUT)/dqn_4A20T_K5_N0 --plot $(OUT)/learning_4A20T_K5_N0.png
	$(VENV)/bin/fleetbid evaluate --policy $(OUT)/dqn_4A20T_K5_N0 \
		--dispatcher dqn,hungarian,greedy,fifo,auction,random \
		--agents 4 --tasks 20 --lookahead 5 --queue 0 --episodes 100 --seed 1000 \
		--bound-episodes 10 --plot $(OUT)/compare_4A20T_K5_N0.png --save $(OUT)/compare_4A20T_K5_N0.json
	@echo ""
	@echo "make run: done. What to look at:"
	@echo "  learning curves   $(OUT)/learning_4A20T_K5_N0.png"
	@echo "  comparison        $(OUT)/compare_4A20T_K5_N0.png (figure), $(OUT)/compare_4A20T_K5_N0.json (SPEC 8 JSON)"
	@echo "  trained run       $(OUT)/dqn_4A20T_K5_N0/ (policy.json, metrics.csv, summary.json)"
	@echo "  dashboard         $(VENV)/bin/fleetbid demo --robots 4 --runs $(OUT)   (live fleet + this run)"
	@echo "                    or $(VENV)/bin/fleetbid serve --runs $(OUT)   (server only), then open"
	@echo "                    http://127.0.0.1:8000/ (live map) and http://127.0.0.1:8000/training (runs)"

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench
	$(VENV)/bin/ruff format --check src tests bench
	$(VENV)/bin/mypy

format: $(STAMP)
	$(VENV)/bin/ruff format src tests bench
	$(VENV)/bin/ruff check --fix src tests bench

# The VDA 5050 conformance vehicle (tests/vda5050/conformance) is Node.js on vda-5050-lib:
# its packages are installed when npm is there (CI installs Node.js too); without them those
# tests skip with a reason (and fail under FLEETBID_REQUIRE_SERVICES=1).
# The suite runs on TEST_WORKERS pytest-xdist workers (0: in this one process): most of its time
# is waiting on servers, brokers, browsers and timeouts. `--dist loadgroup` keeps the tests that
# share a fixture (tests/conftest.py) on one worker; the 25 slowest tests are listed at the end.
TEST_WORKERS ?= 2
test: $(STAMP) lint
	@if command -v npm >/dev/null 2>&1 || [ -n "$$CI" ]; then bash scripts/ensure-node-deps.sh; fi
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --durations=25

bench: $(STAMP)
	$(PY) bench/bench_sim.py
	$(PY) bench/bench_dispatch.py
	command -v wrk >/dev/null || (apt-get update -q && apt-get install -y -q wrk) || true
	$(PY) bench/bench_service.py
	$(PY) bench/bench_train.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache
