# sga — make help lists the targets.
SHELL := /bin/bash
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1
export WANDB_MODE ?= offline
export WANDB_SILENT := true

.PHONY: help install test test-all demo bench docs lint format clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed 's/:.*## /\t/' | column -t -s $$'\t'

$(STAMP): pyproject.toml
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then \
	  echo "installing Debian libusb-1.0-0 (open3d needs it)"; \
	  (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null || \
	  { echo "could not install libusb-1.0-0 (needs root + apt)"; exit 1; }; fi
	@test -x $(BIN)/python || $(PY) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q "torch==2.13.0"
	$(BIN)/pip install -q -e ".[dev]"
	@# optional backends where a wheel exists for this platform; their tests skip
	@# otherwise: Spark-DSG files, KISS-Matcher registration, small_gicp ICP, FAISS
	@for extra in spark-dsg kiss gicp faiss; do $(BIN)/pip install -q -e ".[$$extra]" || \
	  echo "the optional extra $$extra does not install here: its tests will skip"; done
	@# the label-embedding table: the synthetic generator then needs no SBERT
	$(BIN)/python -m sga.data.synth --text-table > /dev/null
	@touch $(STAMP)

install: $(STAMP)  ## create .venv and install sga with its dev tools (idempotent)

test: install  ## run the default test suite (no slow, no gpu tests)
	$(BIN)/python -m pytest -q

test-all: install  ## run every test, slow ones included (not the gpu ones)
	$(BIN)/python -m pytest -q -m "not gpu"

demo: install  ## synthetic data + a short fit + evaluation (the main job)
	$(BIN)/python -m sga.demo

bench: install  ## run every bench/ script and write docs/benchmark-results.md
	@$(BIN)/python -c "import kornia" 2>/dev/null || $(BIN)/pip install -q -e ".[bench]"  # kornia: its LightGlue beside ours
	$(BIN)/python bench/run_all.py

docs: install  ## build the documentation site into site/ (mkdocs, strict)
	NO_MKDOCS_2_WARNING=1 $(BIN)/python -m mkdocs build --strict

lint: install  ## ruff lint + format check
	$(BIN)/ruff check src tests bench
	$(BIN)/ruff format --check src tests bench

format: install  ## apply ruff format and fixes
	$(BIN)/ruff format src tests bench
	$(BIN)/ruff check --fix src tests bench

clean:  ## remove caches and run outputs (keeps .venv)
	rm -rf .cache runs lightning_logs wandb .pytest_cache
