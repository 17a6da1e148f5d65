# Two entry points: `make demo` and `make test`. Both create the local venv on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
DEVKIT_VENV ?= .venv-devkit

.PHONY: demo test test-slow venv devkit bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	touch $@

# The official nuscenes-devkit pins numpy<2, so it lives in its own venv (used only by the cross-check test).
$(DEVKIT_VENV)/.installed:
	$(PYTHON) -m venv $(DEVKIT_VENV)
	$(DEVKIT_VENV)/bin/python -m pip install -q nuscenes-devkit==1.2.0
	touch $@

venv: $(VENV)/.installed
devkit: $(DEVKIT_VENV)/.installed

demo: venv
	$(VENV)/bin/placecell demo

test: venv devkit
	PLACECELL_DEVKIT_PYTHON=$(abspath $(DEVKIT_VENV))/bin/python OMP_NUM_THREADS=2 $(PY) -m pytest -q -m "not slow"

test-slow: venv devkit
	PLACECELL_DEVKIT_PYTHON=$(abspath $(DEVKIT_VENV))/bin/python $(PY) -m pytest -q -m slow

clean:
	rm -rf $(VENV) $(DEVKIT_VENV) build *.egg-info
