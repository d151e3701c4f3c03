# The two commands: `make demo` and `make test`. Both set up .venv on first use.
# `make demo` installs what droneswarm needs to fly; `make test` adds the test tools
# (pytest, mavsdk, ruff, mypy) and Node.js packages for the MCAP/Foxglove reader tests.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
NODE_STAMP := tests/node/node_modules/.installed

.PHONY: demo test lint typecheck pytest bench clean

$(PY):
	@echo "droneswarm: creating $(VENV) (first run only)"
	$(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	@echo "droneswarm: installing droneswarm and its dependencies into $(VENV) (first run: a few minutes)"
	$(PY) -m pip install --upgrade pip --progress-bar on
	$(PY) -m pip install -e . --progress-bar on
	@echo "droneswarm: compiling droneswarm's bytecode (an editable install has none; each command then starts about 1 s sooner)"
	$(PY) -m compileall -q droneswarm sitl missions
	@echo "droneswarm: compiling the fusion kernels (numba, once, about 10 s)"
	$(PY) -c "from droneswarm.fusion.kernels import warm; warm()"
	touch $(STAMP)

$(TEST_STAMP): $(STAMP)
	@echo "droneswarm: installing the test tools into $(VENV)"
	$(PY) -m pip install -e '.[test]' --progress-bar on
	touch $(TEST_STAMP)

# @mcap/core (the MCAP library Foxglove uses) reads our logs in a test; Node.js is a
# system package, @mcap/core comes from the npm registry.
$(NODE_STAMP): tests/node/package.json
	command -v node >/dev/null 2>&1 || (apt-get update -q && apt-get install -y -q nodejs npm)
	cd tests/node && npm install --no-audit --no-fund --silent
	touch $(NODE_STAMP)

demo: $(STAMP)
	$(VENV)/bin/droneswarm fly --drones 4

lint: $(TEST_STAMP)
	$(VENV)/bin/ruff check droneswarm sitl tests bench missions

typecheck: $(TEST_STAMP)
	$(VENV)/bin/mypy droneswarm sitl

pytest: $(TEST_STAMP) $(NODE_STAMP)
	$(VENV)/bin/pytest -q

test: $(TEST_STAMP) $(NODE_STAMP)
	$(VENV)/bin/ruff check droneswarm sitl tests bench missions
	$(VENV)/bin/mypy droneswarm sitl
	$(VENV)/bin/pytest -q

bench: $(STAMP)
	$(PY) bench/ingest.py
	$(PY) bench/fusion.py

clean:
	rm -rf $(VENV) tests/node/node_modules
