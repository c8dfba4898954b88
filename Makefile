# Quick start:  make train   (venv + install + train DSAC-T on Pendulum-v1, progress, plot)
#               make test    (venv + install + the test suite)
VENV ?= .venv
PY := $(VENV)/bin/python
RUN ?= runs/pendulum-dsac-t

.PHONY: setup train test bench mutants reliability clean

# constraints.txt pins the exact versions the README's figures were measured with
# (`pip freeze` of this venv); pyproject.toml keeps the compatible ranges for other installs.
$(VENV)/.installed: pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test,export,envpool,ray]'
	touch $@

setup: $(VENV)/.installed

train: setup
	$(VENV)/bin/dsact train --env Pendulum-v1 --protocol sample-efficient --seed 1 \
		--iterations 10000 --eval-every 500 --out $(dir $(RUN)) --run-name $(notdir $(RUN)) --overwrite

test: setup
	$(PY) -m pytest

# Mutation testing of the maths (long: see README "Tests"); exits 1 if a mutant of the
# DSAC family's update survives.
mutants: setup
	$(PY) tools/mutants.py --json mutants.json

reliability: setup
	$(PY) benchmarks/reliability.py

bench: setup
	$(VENV)/bin/dsact bench learner --obs-dim 376 --act-dim 17 --json
	$(VENV)/bin/dsact bench learner --obs-dim 17 --act-dim 6 --json

clean:
	rm -rf $(VENV) runs .pytest_cache mutants.json
