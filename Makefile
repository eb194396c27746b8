# The two set-up commands of the README: `make demo` (the main job) and `make test`.
# Each creates the virtual environment on first use: the CPU build of torch first (a bare
# `torch` requirement would pull a multi-GB CUDA build), then the package with its extras,
# pinned by constraints.txt.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= results
# how demo and demo-n treat an earlier run in OUT: --overwrite replaces it (make demo
# RUN=--resume continues an interrupted one, keeping its finished parts)
RUN ?= --overwrite

.PHONY: install demo demo-n demo-seeds test lint bench clean

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -c constraints.txt -e ".[train,dev,bench,torchrl,benchmarl,ray]"
	# the distribution was named "colav" before colav-shield: drop that editable install of
	# this checkout from a venv made by an older Makefile (it is not the index's "colav")
	$(PY) -m pip show colav 2>/dev/null | grep -q "Editable project location: $(CURDIR)" && \
		$(PY) -m pip uninstall --quiet -y colav || true
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m train.demo --out $(OUT) $(RUN)

# the N-agent experiment (issue 12): ~8 min more; a target of its own, so that the main job
# stays within its 20-minute budget on slower machines
demo-n: $(STAMP)
	$(PY) -m train.n_agents --out $(OUT)/n_agents $(RUN)

# results over training seeds: PPO shielded and unshielded, seeds 0-2 (~10 min more)
demo-seeds: $(STAMP)
	$(PY) -m train.seeds --out $(OUT)/seeds --overwrite

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test: lint
	$(VENV)/bin/pytest -n 2 --dist loadgroup -q

bench: $(STAMP)
	$(PY) benchmarks/env_step.py

clean:
	rm -rf $(VENV) results .pytest_cache .ruff_cache
