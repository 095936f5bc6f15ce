# The README's two commands: `make demo` and `make test`. Each creates .venv if missing and
# installs the project into it first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow bench install clean

$(STAMP): pyproject.toml setup.py hostsim/_kernels.c   # pip builds hostsim/_kernels.c in place (a C compiler)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]' --config-settings editable_mode=compat   # a path .pth: no import hook at every start
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/shoal demo

test: $(STAMP)
	$(PY) -m pytest -q -n 2 -m "not slow"   # two workers: the suite is half waiting on robot processes, half CPU

test-slow: $(STAMP)
	$(PY) -m pytest -q -n 2 -m slow         # the long runs (real time, reboots, passages): CI runs them too

bench: $(STAMP)
	$(VENV)/bin/shoal bench

clean:
	rm -rf $(VENV) results .pytest_cache
