# AssistLab: `make run` serves the demo on SQLite, `make test` runs the whole suite.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
UV     := $(VENV)/bin/uv
HOST   ?= 127.0.0.1
PORT   ?= 8000

.PHONY: run test test-pg bench bench-load lock clean

$(VENV)/bin/uv:
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q uv

$(VENV)/.run-installed: $(VENV)/bin/uv requirements.lock pyproject.toml
	$(UV) pip install -q --python $(PY) -r requirements.lock
	$(UV) pip install -q --python $(PY) --no-deps -e .
	touch $@

$(VENV)/.test-installed: $(VENV)/.run-installed requirements-test.lock
	$(UV) pip install -q --python $(PY) -r requirements-test.lock
	touch $@

run: $(VENV)/.run-installed
	$(VENV)/bin/assistlab migrate
	$(VENV)/bin/assistlab demo
	ASSISTLAB_RIG=$${ASSISTLAB_RIG:-sim-paced} $(VENV)/bin/assistlab serve --host $(HOST) --port $(PORT)

test: $(VENV)/.test-installed
	$(PY) -m pytest -q $(PYTEST_ARGS)

bench: $(VENV)/.test-installed
	$(PY) -m bench

# The server under a lab's load, then a ramp to saturation, on SQLite then PostgreSQL
# (127.0.0.1:5432, user postgres): about 6 minutes, loopback only.
bench-load: $(VENV)/.test-installed
	$(PY) -m bench.load

lock: $(VENV)/bin/uv
	$(UV) pip compile -q pyproject.toml -o requirements.lock --python $(PY)
	$(UV) pip compile -q pyproject.toml --extra test -o requirements-test.lock --python $(PY)

clean:
	rm -rf $(VENV) var/*.db var/*.db-* .pytest_cache
