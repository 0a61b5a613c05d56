# make demo: set up .venv and run the main job.  make test: set up .venv and run every test.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed-stamp

.PHONY: demo test setup clean

setup: $(STAMP)

# torch==2.13.0 first: it is the CPU build; an open torch range would pull a multi-GB CUDA build.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/aog demo

test: $(STAMP)
	$(PY) -m pytest

clean:
	rm -rf $(VENV) demo-output .pytest_cache .hypothesis
