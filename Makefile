# Two entry points: `make demo` and `make test`. Both create the local venv on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
DEVKIT_VENV ?= .venv-devkit

.PHONY: demo test test-slow lint format docs venv devkit browser bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev,docs]'
	touch $@

# The official nuscenes-devkit pins numpy<2, so it lives in its own venv (used only by the cross-check test).
$(DEVKIT_VENV)/.installed:
	$(PYTHON) -m venv $(DEVKIT_VENV)
	$(DEVKIT_VENV)/bin/python -m pip install -q nuscenes-devkit==1.2.0
	touch $@

venv: $(VENV)/.installed
devkit: $(DEVKIT_VENV)/.installed

# The viewer's browser test drives Debian's chromium through Playwright (its own download is not used).
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
browser:
	@command -v chromium >/dev/null || ($(SUDO) apt-get update -q && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -q chromium)

demo: venv
	$(VENV)/bin/placecell demo

test: venv devkit browser lint
	PLACECELL_DEVKIT_PYTHON=$(abspath $(DEVKIT_VENV))/bin/python OMP_NUM_THREADS=2 $(PY) -m pytest -q -m "not slow"

# ruff, configured in pyproject.toml: lint and the formatter's check (`make format` applies it).
lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: venv
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

# The docs site (mkdocs-material), built strict: a broken link or a page missing from the nav fails.
docs: venv
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict -d site

test-slow: venv devkit
	PLACECELL_DEVKIT_PYTHON=$(abspath $(DEVKIT_VENV))/bin/python $(PY) -m pytest -q -m slow

# The speed benchmarks of docs/speed.md (minutes each; the quality runs are `placecell bench ...`).
bench: venv
	OMP_NUM_THREADS=1 $(PY) bench/bench_sensor.py --sweeps 200
	$(PY) bench/bench_sim.py --profiles tiny,small
	OMP_NUM_THREADS=1 $(PY) bench/bench_reader.py --load 1000
	OMP_NUM_THREADS=2 $(PY) bench/bench_model.py
	$(PY) bench/bench_train.py
	OMP_NUM_THREADS=2 $(PY) bench/bench_query.py
	OMP_NUM_THREADS=1 $(PY) bench/bench_labels.py --classes 1000000 --records 200000
	$(PY) bench/scale/bench_head.py

clean:
	rm -rf $(VENV) $(DEVKIT_VENV) build site *.egg-info
