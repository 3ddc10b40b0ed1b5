# bdlab's set-up and its two commands. Each target creates (or reuses) .venv
# from environment.lock by itself, so on a fresh clone either one is enough:
#
#   make demo    set up, then run the contrastive_only ablation (MAP-Elites vs
#                PGA-MAP-Elites vs BD-aware PGA) on point-omni at the demo
#                budget into a versioned report under runs/reports/ (outside
#                the tracked tree; committed reports use --reports-dir reports)
#   make test    set up, then run the whole test suite on every core (what
#                CI runs)
#
# make lab        open the notebooks in JupyterLab (kernel 'bdlab')
# make test-fast  the suite without tests marked slow, on every core
# make lock       regenerate environment.lock from pyproject.toml

PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.bdlab-installed

KERNEL := $(VENV)/share/jupyter/kernels/bdlab

.PHONY: venv demo test test-fast lock lint lab

# Reused while environment.lock and pyproject.toml are unchanged; rebuilt otherwise.
venv:
	@want=$$(cat environment.lock pyproject.toml | sha256sum | cut -d' ' -f1); \
	if [ -x $(BIN)/python ] && [ "$$(cat $(STAMP) 2>/dev/null)" = "$$want" ]; then \
	  echo "reusing $(VENV) (matches environment.lock)"; \
	else \
	  echo "setting up $(VENV) from environment.lock ..."; \
	  rm -rf $(VENV) && $(PYTHON) -m venv $(VENV) && \
	  $(BIN)/pip install --quiet --disable-pip-version-check -r environment.lock && \
	  $(BIN)/pip install --quiet --disable-pip-version-check --no-deps \
	      --no-build-isolation -e . && \
	  echo "$$want" > $(STAMP) && echo "$(VENV) ready"; \
	fi
	@[ -d $(KERNEL) ] || $(BIN)/python -m ipykernel install --sys-prefix \
	    --name bdlab --display-name bdlab >/dev/null

demo: venv
	$(BIN)/bdlab ablate ablations/contrastive_only.toml --budget demo --task point-omni --jobs 2

lab: venv
	$(BIN)/jupyter lab notebooks/

# Both suites spread their tests over every core (pytest-xdist, -n auto; the
# tests that share a module-scoped fixture stay on one worker, see
# pyproject.toml's --dist loadgroup and tests/conftest.py). Every test writes
# only under its own temporary folder and signals only processes it started,
# so the slow ones run side by side too. PYTEST_ARGS='-n 0' keeps one process.
# pytest exits 5 when a selection collects no test; that is not a failure of
# the suite, so it is reported and mapped to 0. Any other code is passed on.
test: venv
	@$(BIN)/python -m pytest -n auto $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests (exit 5)"; exit 0; fi; \
	exit $$rc

test-fast:
	@$(MAKE) --no-print-directory test PYTEST_ARGS='-m "not slow" $(PYTEST_ARGS)'

lint: venv
	$(BIN)/python -m ruff check src tests benchmarks notebooks

# Resolve pyproject.toml's dependencies afresh in a scratch venv and pin all of
# them (transitive ones included) into environment.lock.
lock:
	rm -rf .lock-venv && $(PYTHON) -m venv .lock-venv
	.lock-venv/bin/pip install --quiet --disable-pip-version-check ".[dev,dask]"
	{ echo "# Exact versions of every package bdlab installs. Regenerate: make lock"; \
	  .lock-venv/bin/pip freeze --all --exclude-editable \
	    | grep -v -E '^(pip|bdlab)[= ]'; } > environment.lock
	rm -rf .lock-venv build src/*.egg-info
