# Two commands: `make run` (the node, default scene) and `make test` (the whole suite).
# Both build .venv from nothing with the system python3 (3.11) and pip.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

# Every DDS process started from here stays on this machine.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
# `make run` uses its own domain; override with `make run ROS_DOMAIN_ID=7`.
ROS_DOMAIN_ID ?= 42
export ROS_DOMAIN_ID
PYTEST_ARGS ?=
ARGS ?=

.PHONY: setup run damper test bench clean

setup: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade -q pip setuptools wheel
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	# Compile and cache the default scenes' Numba kernels now, so the first start is quick.
	$(PY) -m water_tank_sim.jitcache
	touch $(STAMP)

run: setup
	$(VENV)/bin/water-tank-sim $(ARGS)

# The example closed loop beside `make run` (same domain): see the README's robot section.
damper: setup
	$(VENV)/bin/slosh_damper $(ARGS)

test: setup
	$(VENV)/bin/ruff check water_tank_sim msg_adapters benchmarks test
	$(PY) -m pytest -q $(PYTEST_ARGS)

bench: setup
	$(VENV)/bin/water-tank bench perf --quick

# Also Numba's cache: it does not notice an edited module in the kernels that inline it.
clean:
	rm -rf $(VENV) build install log *.egg-info
	find water_tank_sim msg_adapters benchmarks \( -name '*.nbi' -o -name '*.nbc' \) -delete
