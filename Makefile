# Two entry points, each bootstrapping .venv on a fresh machine:
#   make run    the whole DAG on the embedded synthetic dataset (config/config.yaml)
#   make test   the test suite
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CONFIG ?= config/config.yaml
CORES ?= $(shell nproc)
# make test runs the suite on this many pytest workers (pytest-xdist; 1 for one process)
TEST_WORKERS ?= 2
# Without a GPU, take the CPU build of torch first (on this project's machines it lies on disk);
# the project's own range then installs nothing more. With a GPU, pip picks the CUDA build.
TORCH_CPU ?= torch==2.13.0
HAS_GPU := $(shell command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1 && echo yes)

export PATH := $(abspath $(BIN)):$(PATH)

.PHONY: run test lint dry-run clean bench-docs

# Bytecode: pip installs with --no-compile, and Python writes each module's bytecode the first
# time a process imports it (PYTHONDONTWRITEBYTECODE cleared for make's commands, where a machine
# sets it), into .venv/pycache rather than beside the sources. Compiling only what is imported,
# when it is first imported, costs less than compiling every installed module up front.
export PYTHONDONTWRITEBYTECODE :=
export PYTHONPYCACHEPREFIX := $(abspath $(VENV))/pycache
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
ifneq ($(HAS_GPU),yes)
	$(BIN)/python -m pip install --quiet --no-compile "$(TORCH_CPU)"
endif
	$(BIN)/python -m pip install --quiet --no-compile -e ".[dev]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/snakemake --profile profiles/local --configfile $(CONFIG) --cores $(CORES)
	$(BIN)/snakemake --profile profiles/local --configfile $(CONFIG) --cores 1 --report results/report.html
	@echo "cvr: report written to results/report.html"

test: $(STAMP)
	$(BIN)/ruff check cvr tests bench
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup --durations=15

# every bench, each writing its table to docs/benchmarks/ (hours on a 2-core CPU; see docs/benchmarks/README.md)
BENCHES ?= commands user_data baselines strict_bound bound_ideas decode_speed render error_bound presets precision fine_tune train_budget ingest scale second_field rate_distortion view versus_baselines sz3_search sperr_axes screenshots temporal temporal_terms view_time decode_time
bench-docs: $(STAMP)
	for b in $(BENCHES); do $(BIN)/python bench/$$b.py || exit 1; done

dry-run: $(STAMP)
	$(BIN)/snakemake --profile profiles/local --configfile $(CONFIG) -n

clean:
	rm -rf results .snakemake
