# halfcar: `make demo` runs the main job on bundled data, `make test` runs the tests.
# Both create .venv and install the pinned dependencies on first use.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PKGS := src/halfcar src/halfcar_sim src/halfcar_estimator src/halfcar_optimizer
OUT ?= out

# DDS must never leave this machine.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export MPLBACKEND := Agg

.PHONY: demo test lint bench venv clean

venv: $(STAMP)

$(STAMP): requirements.txt constraints.txt $(foreach p,$(PKGS),$(p)/setup.py)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt -c constraints.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps $(foreach p,$(PKGS),-e $(p))
	touch $@

demo: $(STAMP)
	$(VENV)/bin/halfcar demo --out $(OUT) --force

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: lint
	$(PY) -m pytest -n 2 --dist loadscope --no-loadscope-reorder tests

# The sweeps that take hours in full run their quick form here (their full form: run the
# script without --quick; docs/performance.md and docs/hidden_effects.md say how long).
QUICK_BENCHES := bench/bench_batch.py bench/bench_doe.py bench/bench_estimator.py bench/bench_fit.py \
  bench/bench_hidden_suite.py \
  bench/bench_independent.py bench/bench_solver.py bench/bench_startup.py

bench: $(STAMP)
	for b in bench/bench_*.py; do echo "== $$b"; \
	  case " $(QUICK_BENCHES) " in *" $$b "*) $(PY) $$b --quick || exit 1;; \
	  *) $(PY) $$b || exit 1;; esac; done

clean:
	rm -rf $(VENV) $(OUT) build install log
