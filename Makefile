# Two commands do all the set-up from a fresh clone: `make train` and `make test`.
# Both create .venv when it is missing and install what they need first.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
ARGS ?=
PYTEST_ARGS ?=
# pytest-xdist: one worker per core, at most 4 (most tests are single-threaded and many start subprocesses)
TEST_WORKERS ?= -n auto --maxprocesses=4 --dist worksteal

.PHONY: install train test test-fast lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first and pinned: this takes the CPU build, where a bare `torch` requirement could pull
	# a multi-GB CUDA build as a side effect of installing the project.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[dev,metaworld,loggers,launchers]"
	touch $(STAMP)

install: $(STAMP)

train: $(STAMP)   ## the default run (experiment=tuned, the paper's grid); overrides as ARGS="experiment=paper iterations=50"
	$(PY) train.py $(ARGS)

test: $(STAMP)    ## the whole suite, learning-sanity checks included
	$(PY) -m pytest $(TEST_WORKERS) $(PYTEST_ARGS)

test-fast: $(STAMP)
	$(PY) -m pytest $(TEST_WORKERS) -m "not slow" $(PYTEST_ARGS)

lint: $(STAMP)
	$(PY) -m ruff check memrl_trl tests benchmarks experiments examples train.py setup.py

clean:
	rm -rf outputs multirun .pytest_cache
