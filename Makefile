# Setup, tests and the demo. Every target is idempotent; `make test` on a fresh
# Debian 12/13 machine installs everything it needs.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
ARCH := $(shell uname -m)
ifeq ($(ARCH),aarch64)
TORCH_PINS := torch==2.9.1 torchvision==0.24.1
else
TORCH_PINS := torch==2.14.1 torchvision==0.29.1
endif
STAMP := $(VENV)/.installed

.PHONY: setup system venv test test-all lint demo clean-venv

setup: system $(STAMP)

system:
	@bash scripts/setup-debian.sh

venv: $(VENV)/bin/python

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)

# The packages go in through uv (the version constraints.txt pins, itself from PyPI): the same
# versions pip resolves, about 30 s against pip's 140 s for torch and the project on a 2-core
# machine (docs/installation.md). `make setup INSTALLER=pip` installs with pip instead (pip's own
# configuration, e.g. a private index, then applies; uv reads only UV_* variables and uv.toml).
INSTALLER ?= uv
ifeq ($(INSTALLER),uv)
INSTALL := $(VENV)/bin/uv pip install -q --python $(PY)
else
INSTALL := $(PIP) install -q
endif
$(STAMP): $(VENV)/bin/python pyproject.toml constraints.txt
	$(PIP) install -q --upgrade pip
	@if [ "$(INSTALLER)" = uv ]; then $(PIP) install -q "$$(grep -E '^uv==' constraints.txt)"; fi
	$(INSTALL) $(TORCH_PINS)
	$(INSTALL) -c constraints.txt -e ".[dev,distributed]"
	@touch $(STAMP)

# The default tiers (unit, sim and the e2e tests that guard the README's commands; tests/conftest.py),
# with the 25 slowest tests listed; test-all runs every tier (e2e and slow too). One pytest-xdist
# worker a core, up to four (TEST_JOBS=0: one process), each test file on one worker, one thread each.
TEST_JOBS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); [ $$n -gt 4 ] && n=4; [ $$n -lt 2 ] && n=0; echo $$n)
PYTEST := $(PY) -m pytest -q --durations=25 $(if $(filter 0,$(TEST_JOBS)),,-n $(TEST_JOBS) --dist loadfile)
test: setup
	$(PYTEST)

test-all: setup
	$(PYTEST) --tier all

# The main job on the embedded defaults: the paper's protocol on ReachShape, cpu preset,
# SGRv2 against the PointNeXt-from-scratch baseline, offline encoder, with the planner's
# keyframes as the oracle row; prints the leaderboard.
# bf16 where this CPU multiplies it in hardware (avx512_bf16 or amx_bf16), fp32 elsewhere: the same
# success, about half the training time (docs/results.md#mixed-precision).
DEMO_OUT ?= runs/demo-ReachShape
DEMO_PRECISION ?= $(shell grep -qwE 'avx512_bf16|amx_bf16' /proc/cpuinfo 2>/dev/null && echo bf16 || echo fp32)
demo: setup
	$(PY) -m eval.protocol --task ReachShape --preset cpu --methods sgrv2 pointnext-lfs --workers 2 --precision $(DEMO_PRECISION) --out $(DEMO_OUT)

# Lint needs only ruff (its own small venv, the version constraints.txt pins), not the project.
LINT_VENV := .venv-lint
RUFF := $(LINT_VENV)/bin/ruff
$(RUFF): constraints.txt
	$(PYTHON) -m venv $(LINT_VENV)
	$(LINT_VENV)/bin/pip install -q "$$(grep -E '^ruff==' constraints.txt)"
	@touch $(RUFF)

lint: $(RUFF)
	$(RUFF) format --check .
	$(RUFF) check .

clean-venv:
	rm -rf $(VENV)
