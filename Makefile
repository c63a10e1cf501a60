# Each target creates .venv on first use (and refreshes it when pyproject.toml changes).
# `figures` installs only what the figures need; `test` adds the test extras.
VENV := .venv
PY := $(VENV)/bin/python
BASE := $(VENV)/.installed-base
TEST := $(VENV)/.installed-test
DOCS := $(VENV)/.installed-docs

.PHONY: figures test test-all bench lint docs clean

$(BASE): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	touch $(BASE)

$(TEST): $(BASE)
	$(PY) -m pip install -q -e ".[test]"
	touch $(TEST)

$(DOCS): $(BASE)
	$(PY) -m pip install -q -e ".[docs]"
	touch $(DOCS)

figures: $(BASE)
	$(VENV)/bin/camobs-jax figures --out paper_figs

# One worker per core (at most 4): the suite is mostly XLA compilation, one core per program.
test: $(TEST)
	$(PY) -m pytest -q -n auto --maxprocesses 4 --dist loadfile

test-all: $(TEST)
	$(PY) -m pytest -q -m "" -n auto --maxprocesses 4 --dist loadfile

bench: $(TEST)
	$(PY) benchmarks/bench_observer.py --large
	$(PY) benchmarks/bench_batch_vs_scipy.py
	$(PY) benchmarks/bench_sweep.py

# The documentation site (mkdocs, mkdocstrings) into site/; strict: any warning fails the build.
docs: $(DOCS)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir site

lint: $(TEST)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) .pytest_cache
