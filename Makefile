# Quick start:  make train   (venv + install + train DSAC-T on Pendulum-v1, progress, plot)
#               make test    (venv + install + the whole test suite, as CI runs it)
# Development:  make test-fast (the suite without the slow end-to-end and Ray tests)
#               make docs    (the documentation site into build/site, strict: broken links fail)
VENV ?= .venv
PY := $(VENV)/bin/python
RUN ?= runs/pendulum-dsac-t

.PHONY: setup train test test-fast docs bench mutants reliability clean

# constraints.txt pins the exact versions the README's figures were measured with
# (`pip freeze` of this venv); pyproject.toml keeps the compatible ranges for other installs.
$(VENV)/.installed: pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test,export,envpool,ray,minatar,docs]'
	touch $@

setup: $(VENV)/.installed

train: setup
	$(VENV)/bin/dsact train --env Pendulum-v1 --protocol sample-efficient --seed 1 \
		--iterations 10000 --eval-every 500 --out $(dir $(RUN)) --run-name $(notdir $(RUN)) --overwrite

# One pytest-xdist worker per core (one XLA thread each, the Ray tests in one worker: see
# tests/conftest.py); docs/testing.md has the times.
XDIST := -n auto --dist loadgroup

test: setup
	$(PY) -m pytest $(XDIST)

test-fast: setup
	$(PY) -m pytest $(XDIST) -m "not slow and not ray"

docs: setup
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --quiet

# Mutation testing (long: see docs/testing.md); exits 1 if any mutant survives that is not
# listed as equivalent. The maths and the plumbing; `--module NAME` runs one module's.
mutants: setup
	$(PY) tools/mutants.py --json mutants.json

reliability: setup
	$(PY) benchmarks/reliability.py

bench: setup
	$(VENV)/bin/dsact bench learner --obs-dim 376 --act-dim 17 --json
	$(VENV)/bin/dsact bench learner --obs-dim 17 --act-dim 6 --json

clean:
	rm -rf $(VENV) runs build .pytest_cache mutants.json
