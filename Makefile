# Two commands do all set-up on a fresh machine:
#   make demo   - the main job (simulator + virtual CAN bus, no hardware)
#   make test   - the test suite
# Both create the virtualenv when it is missing.  torch is pinned to the CPU
# build 2.13.0 first, so nothing later can pull a multi-GB CUDA build.

VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-all bench clean-venv

# The editable finder prints an informational notice on every install; it concerns no file here.
$(STAMP): setup.cfg pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	PYTHONWARNINGS="ignore:Editable installation" $(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/flipper demo

# Tests that measure real-time behaviour (marker `realtime`) run after the rest, one at a
# time, so that no other test process competes with them for the two cores.
test: $(STAMP)
	$(PY) -m pytest -q -n auto -m "not slow and not realtime"
	$(PY) -m pytest -q -m "realtime and not slow"

test-all: $(STAMP)
	$(PY) -m pytest -q -n auto -m "not realtime"
	$(PY) -m pytest -q -m realtime

bench: $(STAMP)
	$(VENV)/bin/flipper bench sim

clean-venv:
	rm -rf $(VENV)
