# EndoVO Bench. `make help` lists the targets.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.setup-stamp
PROFILE ?= cpu
EXPERIMENT ?= real_endovo
UI_PORT ?= 5000
MLFLOW_HOST ?= 127.0.0.1
MLFLOW_PORT ?= 5000
MLFLOW_WORKERS ?= 2
ARGS ?=

.DEFAULT_GOAL := help

help: ## Show this help
	@grep -E '^[a-zA-Z_-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*?## "}; {printf "  \033[36m%-14s\033[0m %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP) ## Create .venv and install the project (editable) with the dev extra

test: $(STAMP) ## Fast test suite (sets up first if needed)
	$(BIN)/python -m pytest -q

lint: $(STAMP) ## ruff check and ruff format --check (configured in pyproject.toml); `ruff format` + `ruff check --fix` repair most
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test-full: $(STAMP) ## All tests, slow ones included
	$(BIN)/python -m pytest -q -m ''

generate: $(STAMP) ## Build the simulated datasets of PROFILE (default cpu) into ./data
	$(BIN)/endovo-generate profile=$(PROFILE) $(ARGS)

train: $(STAMP) ## Train EXPERIMENT (default real_endovo) at PROFILE, tracked in MLflow
	$(BIN)/endovo-train experiment=$(EXPERIMENT) profile=$(PROFILE) $(ARGS)

reproduce: $(STAMP) ## The paper's experiment at PROFILE (default cpu): data, 4 trainings, 12 methods evaluated, report (resumable)
	$(BIN)/python -m bench.studies.reproduce profile=$(PROFILE) $(ARGS)

ablation: $(STAMP) ## Each departure of PROFILE's realEndoVO recipe from the paper on its own -> results/ablation-PROFILE/ (resumable)
	$(BIN)/python -m bench.studies.ablation profile=$(PROFILE) $(ARGS)

converge: $(STAMP) ## Every learned method of PROFILE trained until validation stops improving (seed 0), evaluated -> results/converge-PROFILE/ (resumable)
	$(BIN)/python -m bench.studies.converge profile=$(PROFILE) $(ARGS)

robustness: $(STAMP) ## Every trained model, ORB-SLAM3 and the trivial baselines on PROFILE's test subset under 8 perturbations x 3 severities -> results/robustness/ at cpu (resumable)
	$(BIN)/python -m bench.studies.robustness profile=$(PROFILE) $(ARGS)

export-onnx: $(STAMP) ## A trained EndoVO's streaming step as ONNX files (fp32, int8) logged to its run: ARGS='training_run=<id>'
	$(BIN)/endovo-export $(ARGS)

evaluate: $(STAMP) ## Evaluate every method of conf/evaluate.yaml at PROFILE on the test organs (MLflow, resumable)
	$(BIN)/endovo-evaluate profile=$(PROFILE) $(ARGS)

report: $(STAMP) ## Rebuild results/reproduce-PROFILE/ from the tracked evaluation runs (no retraining)
	$(BIN)/endovo-report study=reproduce-$(PROFILE) $(ARGS)

ui: $(STAMP) ## Browse the runs: mlflow ui on 127.0.0.1, port UI_PORT (default 5000), over the project store
	$(BIN)/mlflow ui --backend-store-uri sqlite:///$(CURDIR)/mlflow.db --default-artifact-root $(CURDIR)/mlartifacts --host 127.0.0.1 --port $(UI_PORT)

bench-train: $(STAMP) ## EndoVO training throughput (pairs/s) at the cpu profile -> results/bench-train/
	$(BIN)/python -m bench.speed.training $(ARGS)

bench-latency: $(STAMP) ## EndoVO per-frame streaming latency on this CPU -> results/bench-latency/
	$(BIN)/python -m bench.speed.latency $(ARGS)

motion-signal: $(STAMP) ## How much motion a linear model on optical flow predicts (learnability check) -> results/motion-signal/
	$(BIN)/python -m bench.diagnostics.motion_signal --profile $(PROFILE) $(ARGS)

profile: $(STAMP) ## Where the time goes: one training epoch and one learned method's evaluation at PROFILE, profiled -> results/profile/
	$(BIN)/python -m bench.speed.profile --profile $(PROFILE) $(ARGS)

gpu-check: $(STAMP) ## Paper-profile training throughput and memory on one CUDA GPU, fp32 / bf16 / channels_last (a few minutes; without CUDA: says so, exits 0) -> results/gpu-check/
	$(BIN)/python -m bench.speed.gpu_check $(ARGS)

bench-sim: $(STAMP) ## Simulator frames per second at 128x128 and 250x250 -> results/bench-sim/
	$(BIN)/python -m bench.speed.simulator $(ARGS)

figures: $(STAMP) ## The strip of rendered frames in docs/data.md -> results/sim_strip.png
	$(BIN)/python -m bench.diagnostics.sim_strip $(ARGS)

FUZZ_EXAMPLES ?= 2000

fuzz: $(STAMP) ## Property-based fuzzing of every file reader, FUZZ_EXAMPLES (2000) generated inputs each -> results/fuzz/ (fails on any defect)
	$(BIN)/python -m bench.diagnostics.fuzz --examples $(FUZZ_EXAMPLES) $(ARGS)

FAULT_TRIALS ?= 10

faults: $(STAMP) ## SIGKILL / SIGTERM at random moments of generate, train, evaluate, report, export (smoke), FAULT_TRIALS (10) per stage and signal, each rerun and checked -> results/faults/ (fails on any defect)
	$(BIN)/python -m bench.diagnostics.faults --trials $(FAULT_TRIALS) $(ARGS)

clean: ## Remove the virtual environment, caches and Hydra outputs (keeps ./data)
	rm -rf $(VENV) outputs multirun .pytest_cache build dist *.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +

clean-data: ## Remove the generated data cache ./data
	rm -rf data

mlflow-server: $(STAMP) ## Team tracking server over ./mlflow.db + ./mlartifacts on MLFLOW_HOST:MLFLOW_PORT (127.0.0.1:5000); NO authentication
	@echo "WARNING: the MLflow server has no authentication by default: anyone who can reach http://$(MLFLOW_HOST):$(MLFLOW_PORT) can read, change and delete every run." >&2
	@echo "         It binds to $(MLFLOW_HOST); keep 127.0.0.1 (the default) unless a firewall or an authenticating proxy guards it. Other hosts: MLFLOW_HOST=0.0.0.0 ARGS='--allowed-hosts NAME'." >&2
	@echo "         Jobs log to it with tracking.uri=http://$(MLFLOW_HOST):$(MLFLOW_PORT)" >&2
	MLFLOW_DISABLE_TELEMETRY=true MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false $(BIN)/mlflow server \
		--backend-store-uri sqlite:///$(CURDIR)/mlflow.db \
		--artifacts-destination $(CURDIR)/mlartifacts --serve-artifacts \
		--host $(MLFLOW_HOST) --port $(MLFLOW_PORT) --workers $(MLFLOW_WORKERS) $(ARGS)

browser: ## Headless Chromium for the dashboard test (Debian's chromium via apt-get; skipped when already installed)
	@if command -v chromium >/dev/null 2>&1; then \
		echo "chromium already installed: $$(command -v chromium)"; \
	else \
		SUDO=$$([ "$$(id -u)" -eq 0 ] || echo sudo); \
		$$SUDO apt-get update && $$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y chromium; \
	fi

BETAS ?= 1,10,100,1000,auto
JOBS ?= 1

sweep-beta: $(STAMP) ## Train EXPERIMENT at PROFILE for each loss.beta of BETAS (1,10,100,1000,auto), evaluate each -> results/sweep-beta/ (JOBS>1: parallel, via a local mlflow server)
	$(BIN)/python -m bench.studies.beta_sweep --profile $(PROFILE) --experiment $(EXPERIMENT) --betas $(BETAS) --jobs $(JOBS) $(ARGS)

.PHONY: help setup lint test test-full generate train reproduce ablation converge robustness export-onnx evaluate report ui bench-train bench-latency gpu-check profile motion-signal bench-sim figures fuzz faults clean clean-data mlflow-server browser sweep-beta
