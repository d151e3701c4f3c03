# The two commands: `make demo` and `make test`. Both set up .venv on first use.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
NODE_STAMP := tests/node/node_modules/.installed

.PHONY: demo test lint typecheck pytest bench clean

$(PY):
	$(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	# Compile the fusion kernels (numba) once, into their cache, instead of mid-flight.
	$(PY) -c "from droneswarm.fusion.kernels import warm; warm()"
	touch $(STAMP)

# @mcap/core (the MCAP library Foxglove uses) reads our logs in a test; Node.js is a
# system package, @mcap/core comes from the npm registry.
$(NODE_STAMP): tests/node/package.json
	command -v node >/dev/null 2>&1 || (apt-get update -q && apt-get install -y -q nodejs npm)
	cd tests/node && npm install --no-audit --no-fund --silent
	touch $(NODE_STAMP)

demo: $(STAMP)
	$(VENV)/bin/droneswarm fly --sim 4

lint: $(STAMP)
	$(VENV)/bin/ruff check droneswarm sitl tests bench missions

typecheck: $(STAMP)
	$(VENV)/bin/mypy droneswarm sitl

pytest: $(STAMP)
	$(VENV)/bin/pytest -q

test: $(STAMP) $(NODE_STAMP)
	$(VENV)/bin/ruff check droneswarm sitl tests bench missions
	$(VENV)/bin/mypy droneswarm sitl
	$(VENV)/bin/pytest -q

bench: $(STAMP)
	$(PY) bench/ingest.py
	$(PY) bench/fusion.py

clean:
	rm -rf $(VENV) tests/node/node_modules
