# Set-up, run, test and benchmark. Every target installs what it needs first.
VENV    ?= .venv
PYTHON  ?= python3
PY      := $(VENV)/bin/python
TELEOP  := $(VENV)/bin/teleop
export MUJOCO_GL ?= egl

.PHONY: setup run check test bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml webxr_client/package-lock.json
	bash .ci/system-packages
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	cd webxr_client && npm ci --no-audit --no-fund --loglevel=error
	touch $@

# The teleop server on the simulated Spot, over HTTPS, ready for a headset.
run: setup
	$(TELEOP) serve $(SERVE_ARGS)

# The habits first (seconds): import layers, lint and format, the hardware contracts' types.
check: setup
	$(VENV)/bin/lint-imports
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

test: check
	$(PY) -m pytest -q

bench: setup
	$(TELEOP) bench sim --out results/sim --json results/sim/figures.json
	$(TELEOP) bench ik --out results/ik --json results/ik/figures.json
	$(TELEOP) bench pedal --out results/pedal --json results/pedal/figures.json
	$(TELEOP) bench sgraph --out results/sgraph --json results/sgraph/figures.json
	$(TELEOP) bench console --out results/console --json results/console/figures.json
	$(TELEOP) bench latency --out results/latency --json results/latency/figures.json
	$(TELEOP) bench drop --out results/drop --json results/drop/figures.json

clean:
	rm -rf $(VENV) results .pytest_cache
