# Two commands for a fresh machine with Python 3.11+, pip and make: `make run` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell $(PYTHON) -c "import hashlib,sys;print(hashlib.sha1(open('pyproject.toml','rb').read()).hexdigest()[:12])")
ARGS   ?=

.PHONY: run test test-full bench install bytecode clean

$(STAMP): pyproject.toml
	@$(PYTHON) -m venv $(VENV) 2>/dev/null || { $(PYTHON) -m pip install --user --quiet virtualenv && $(PYTHON) -m virtualenv $(VENV); }
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,bag,view,secure,plot]'
	@rm -f $(VENV)/.installed-* && touch $@

install: $(STAMP)

# odos's own bytecode, written here: where PYTHONDONTWRITEBYTECODE is set (CI images and many
# containers) no process writes it, and every process compiled odos again from source (a
# service's start 0.41 -> 0.23 CPU-s here; `make test` starts ~450 processes). compileall skips
# what is up to date; the tests' own modules are pytest's to rewrite and cache.
bytecode: $(STAMP)
	@$(PY) -m compileall -q -j 0 odos services schemas bench

run: bytecode
	$(VENV)/bin/odos up $(ARGS)

# four workers (pytest-xdist) on two cores (the system tests mostly wait), each test module whole on
# one (its module-scoped router and services); tests marked long run in `make bench`
test: bytecode
	$(PY) -m pytest -n 4 --dist loadfile --durations=15 $(ARGS)

# the same with every property test's full number of examples (hypothesis profile "full")
test-full: bytecode
	$(PY) -m pytest -n 2 --dist loadfile --hypothesis-profile=full $(ARGS)

bench: bytecode
	$(PY) -m pytest -q -n 2 --dist loadfile --hypothesis-profile=full tests/unit
	$(PY) -m pytest -q --long -m long tests
	$(PY) -m bench $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache bench/results
