# Two commands for a fresh machine with Python 3.11+, pip and make: `make run` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell $(PYTHON) -c "import hashlib,sys;print(hashlib.sha1(open('pyproject.toml','rb').read()).hexdigest()[:12])")
ARGS   ?=

.PHONY: run test test-full bench install clean

$(STAMP): pyproject.toml
	@$(PYTHON) -m venv $(VENV) 2>/dev/null || { $(PYTHON) -m pip install --user --quiet virtualenv && $(PYTHON) -m virtualenv $(VENV); }
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,bag,view,secure,plot]'
	@rm -f $(VENV)/.installed-* && touch $@

install: $(STAMP)

run: $(STAMP)
	$(VENV)/bin/odos up $(ARGS)

# four workers (pytest-xdist) on two cores (the system tests mostly wait), each test module whole on
# one (its module-scoped router and services); tests marked long run in `make bench`
test: $(STAMP)
	$(PY) -m pytest -n 4 --dist loadfile --durations=15 $(ARGS)

# the same with every property test's full number of examples (hypothesis profile "full")
test-full: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadfile --hypothesis-profile=full $(ARGS)

bench: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile --hypothesis-profile=full tests/unit
	$(PY) -m pytest -q --long -m long tests
	$(PY) -m bench $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache bench/results
