# AssistLab: `make run` serves the demo on SQLite, `make test` runs the whole suite.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
UV     := $(VENV)/bin/uv
HOST   ?= 127.0.0.1
PORT   ?= 8000

.PHONY: run test test-fast check chromium bench bench-load lock clean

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

# The whole suite: two workers (pytest-xdist), then the real-time tests alone. The browser
# tests need Debian's Chromium: installed here when we may (root with apt-get), else make
# says how and stops. Bytecode and the numba kernels are cached first, as for test-fast.
test: $(VENV)/.test-installed chromium
	env -u PYTHONDONTWRITEBYTECODE $(PY) -m tests.support.warm_kernels
	env -u PYTHONDONTWRITEBYTECODE $(PY) -m pytest -q -n 2 -m "not serial $(and $(MARKS),and ($(MARKS)))" $(PYTEST_ARGS)
	env -u PYTHONDONTWRITEBYTECODE $(PY) -m pytest -q -m "serial $(and $(MARKS),and ($(MARKS)))" $(PYTEST_ARGS) || [ $$? = 5 ]  # 5: none selected

# The quick loop: pure packages and unit tests, no browser, crash, fuzz, load or slow tests.
# Bytecode is cached even where PYTHONDONTWRITEBYTECODE is set: without .pyc files each
# worker compiles numpy, scipy, pandas, FastAPI and the tests from source on every run,
# about 20 CPU-seconds apiece. The numba kernels are compiled once before the workers start
# (two CPU-seconds when cached; on a new checkout it spares each worker the same 60).
test-fast: $(VENV)/.test-installed
	env -u PYTHONDONTWRITEBYTECODE $(PY) -m tests.support.warm_kernels
	env -u PYTHONDONTWRITEBYTECODE $(PY) -m pytest -q -n auto -m "not (browser or crash or fuzz or load or slow)" $(PYTEST_ARGS)

# Lint, format and the import-layer contracts of pyproject.toml.
check: $(VENV)/.test-installed
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports

chromium:
	@test -x /usr/bin/chromium || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium || \
	    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; }; \
	  else \
	    echo "make test: the browser tests need Debian's chromium at /usr/bin/chromium:"; \
	    echo "  sudo apt-get install chromium   (or run make test-fast, which has no browser tests)"; \
	    exit 1; \
	  fi; }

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
