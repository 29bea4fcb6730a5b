# Every target installs what it needs into .venv first, so a fresh clone needs nothing else.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: install quickstart test test-install lint format type docs benchmark clean

$(VENV)/.installed: pyproject.toml requirements-dev.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements-dev.txt
	touch $@

install: $(VENV)/.installed

quickstart: install
	$(PY) examples/quickstart.py

test: install
	$(PY) -m pytest -n 2 --dist loadgroup $(PYTEST_ARGS)

# A wheel built from the repository, installed without extras into an empty venv, run from outside the repository
test-install: install
	$(PY) -m pytest -m install tests/test_install.py

lint: install
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

format: install
	$(PY) -m ruff check --fix .
	$(PY) -m ruff format .

# mypy, as SB3 and sb3-contrib type-check
type: install
	$(PY) -m mypy sb3_dbrm

# The Sphinx site in docs/_build/html; a warning is an error
docs: install
	$(PY) -m sphinx -W --keep-going -b html docs docs/_build/html

benchmark: install
	$(PY) benchmarks/throughput.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache docs/_build
