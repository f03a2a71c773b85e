# One-command set-up: every target creates/uses the local virtual environment in .venv.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# torch and torchvision are pinned first to releases that lie on this machine's disk (timm needs torchvision, and
# PyPI's torchvision does not import beside the 2.13.0 CPU file); override freely, e.g. TORCH_SPEC="torch torchvision".
TORCH_SPEC ?= torch==2.14.1 torchvision==0.29.1
OUT ?= runs/demo

.PHONY: venv demo test test-all bench clean

# editable_mode=compat puts the checkout on sys.path: a regular package then wins over any unrelated asscg/ folder
# in the working directory (with the default finder, worker processes started there imported that folder).
$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	@echo "installing $(TORCH_SPEC): the pinned torch is the CUDA build (about 5.5 GB unpacked, 2-3 min from a local wheel)"
	$(PY) -m pip install --progress-bar on $(TORCH_SPEC) || $(PY) -m pip install torch torchvision
	@echo "installing asscg and its dependencies (timm, highway-env, ray, the llm extra, ...)"
	$(PY) -m pip install -q -e ".[dev,ray,llm]" --config-settings editable_mode=compat
	touch $@

venv: $(VENV)/.installed

demo: venv
	$(VENV)/bin/asscg demo --benchmark synthetic --out $(OUT)

# Two pytest workers (pytest-xdist): most tests run one process on one core, so two of them halve the wall time
# on a 2-core machine (578 tests: 410 s serial, 257 s with -n 2). TEST_WORKERS=0 runs them in this process.
TEST_WORKERS ?= 2
test: venv
	$(PY) -m pytest -q -n $(TEST_WORKERS)

test-all: venv
	$(PY) -m pytest -q -n $(TEST_WORKERS) -m ""

bench: venv
	$(PY) bench/gate_latency.py --quick --out runs/bench/gate_latency.json

clean:
	rm -rf $(VENV) runs
