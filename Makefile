# riskcvar: every target bootstraps .venv on first use (quick afterwards).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
PY     := $(BIN)/python
STAMP  := $(VENV)/.riskcvar-installed
# The CPU wheel that lies on this disk; a bare `torch` would pull a multi-GB CUDA build.
TORCH_SPEC ?= torch==2.13.0
ARGS ?=
# Idle OpenMP threads sleep instead of spinning: on a shared machine, spinning threads that lose
# their core made training ~6x slower (1.2 vs 7.4 steps/s with other jobs running).
export OMP_WAIT_POLICY ?= PASSIVE

.PHONY: help venv train train-full toy test test-slow lint format tensorboard clean figure-kitti figure-readme bench-mapping \
	bench-models bench-stream data figure-dataset bench-sim sweep compare report plan timing frontier \
	results docs-results eval soak ship

help:
	@echo "make train        main job: data/small, the component-cost residual head, judged vs handcrafted"
	@echo "make train-full   the most accurate recipe: make train's on data/medium"
	@echo "make data         generate the synthetic dataset (ARGS=\"data=tiny|paper\")"
	@echo "make sweep        leave-one-environment-out holdouts (all six), then the report"
	@echo "make compare      make train's network with loss=cvar_mean,l1,gaussian_nll, then the report"
	@echo "make results      3 seeds of make train's recipe, L1, NLL and train-full: the headline table"
	@echo "make ship         put make train-full's model into the package (RUN=<run dir> for another)"
	@echo "make docs-results fill the results tables of README.md and docs/ from the reports"
	@echo "make eval         test a checkpoint: ARGS=\"ckpt_path=<run>/checkpoints/last.ckpt\""
	@echo "make report       figures + summary of every run under DIR (default logs)"
	@echo "make plan         plan on every run's costmaps under DIR, judged by the truth"
	@echo "make figure-dataset  the paper's Figure dataset from data/small"
	@echo "make bench-sim    one paper-sized and one small sample, stage by stage"
	@echo "make timing       the paper's Table computation_time at 400 x 400, N = 250"
	@echo "make test         fast test suite"
	@echo "make toy          the paper's toy 1-D experiment (figure + table in outputs/toy_1d)"
	@echo "make figure-kitti every mapping stage of a real KITTI scan (outputs/kitti)"
	@echo "make figure-readme the README figure: the shipped model on a KITTI scan"
	@echo "make bench-mapping stage times at 400 x 400 next to the paper's"
	@echo "make bench-models timings and FLOPs of the costmap networks"
	@echo "make bench-stream the stream's steady-state rate at 400 x 400 (24 KITTI clouds)"
	@echo "make soak         the stream for 30 min: memory and rate over time (outputs/soak)"
	@echo "make frontier     accuracy-latency frontier of the runs under RUNS (default logs/abl/*)"
	@echo "make lint         ruff"
	@echo "make tensorboard  serve logs/"
	@echo "make clean        remove caches and outputs (keeps .venv and data)"

venv: $(STAMP)

$(STAMP): pyproject.toml setup.py
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --upgrade pip
	@$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q "$(TORCH_SPEC)"
	@ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0 || $(MAKE) --no-print-directory system-deps
	@$(PY) -m pip install -q -e ".[dev]"
	@touch $(STAMP)

# open3d's wheel links against libusb-1.0; install it with apt when it is missing.
.PHONY: system-deps
system-deps:
	@SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	$$SUDO apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1 || \
	  { $$SUDO apt-get update -q >/dev/null && $$SUDO apt-get install -y -q libusb-1.0-0 >/dev/null; } || \
	  { echo "error: open3d needs the system library libusb-1.0 (Debian/Ubuntu: apt-get install libusb-1.0-0)"; exit 1; }

# The main job: data=small (generated first if missing), the component-cost residual head,
# tested against the handcrafted baseline, TensorBoard logs under logs/.
train: $(STAMP)
	$(BIN)/riskcvar-train $(ARGS)

# The most accurate recipe: make train's on data=medium (generated first if missing).
train-full: $(STAMP)
	$(BIN)/riskcvar-train experiment=most_accurate $(ARGS)

data: $(STAMP)
	$(BIN)/riskcvar-generate $(ARGS)

# Put a finished run's model into the package as the default (riskcvar/shipped, card.json):
# by default the seed-0 run of make results' train-full; RUN=<run dir> for another.
RUN ?= $(firstword $(wildcard logs/results/medium/*_s0) $(lastword $(wildcard logs/train/runs/*_most_accurate)))
# The fallback rule shipped with it: make sweep's (RULE=<rule file> for another; none: kept).
RULE ?= $(wildcard logs/sweeps/ood/report/fallback/rule_all.json)
ship: $(STAMP)
	@test -n "$(RUN)" || { echo "error: no run to ship: make train-full (or make results) first, or RUN=<run dir>"; exit 2; }
	$(PY) -m riskcvar.commands.ship $(RUN) $(if $(RULE),--fallback $(RULE)) $(ARGS)

# Sweeps generate the data once up front, so parallel jobs never race to write it.
sweep: $(STAMP)
	$(BIN)/riskcvar-generate
	$(BIN)/riskcvar-train -m experiment=sweep_ood $(ARGS)
	$(BIN)/riskcvar-plan logs/sweeps/ood
	$(BIN)/riskcvar-study calibration logs/sweeps/ood --out logs/sweeps/ood/report/calibration
	$(BIN)/riskcvar-study unfamiliar logs/sweeps/ood --out logs/sweeps/ood/report/unfamiliar
	$(BIN)/riskcvar-study fallback logs/sweeps/ood --out logs/sweeps/ood/report/fallback
	$(BIN)/riskcvar-report logs/sweeps/ood

# make train's recipe, its network with the L1 and Gaussian NLL losses, and make train-full's, three
# seeds each, two jobs at a time; the report writes the headline tables (logs/results/report).
results: $(STAMP)
	$(BIN)/riskcvar-generate
	$(BIN)/riskcvar-generate data=medium
	$(BIN)/riskcvar-train -m experiment=results $(ARGS)
	$(BIN)/riskcvar-train -m experiment=results_full $(ARGS)
	$(BIN)/riskcvar-report logs/results

# The results blocks of README.md and docs/ from the reports of results, compare, sweep, the
# stream bench, the training levers (experiments/training_levers) and the shipped model
# (those not run yet are left as they are).
docs-results: $(STAMP)
	$(BIN)/riskcvar-report --docs logs/results/report compare=logs/sweeps/compare/report \
	  sweep=logs/sweeps/ood/report outputs/bench-stream outputs/bench_mapping outputs/soak \
	  outputs/timing outputs/bench-models outputs/levers riskcvar/shipped

compare: $(STAMP)
	$(BIN)/riskcvar-generate
	$(BIN)/riskcvar-train -m experiment=compare $(ARGS)
	$(BIN)/riskcvar-plan logs/sweeps/compare
	$(BIN)/riskcvar-report logs/sweeps/compare

# Test a trained checkpoint: make eval ARGS="ckpt_path=<run>/checkpoints/last.ckpt"
eval: $(STAMP)
	$(BIN)/riskcvar-eval $(ARGS)

DIR ?= logs
report: $(STAMP)
	$(BIN)/riskcvar-report $(DIR) $(ARGS)

plan: $(STAMP)
	$(BIN)/riskcvar-plan $(DIR) $(ARGS)

timing: $(STAMP)
	$(PY) -m benchmarks.timing $(ARGS)

figure-dataset: $(STAMP)
	$(PY) -m experiments.figure_dataset --root data/small $(ARGS)

bench-sim: $(STAMP)
	$(PY) -m benchmarks.sim $(ARGS)

toy: $(STAMP)
	$(PY) -m experiments.toy_1d $(ARGS)

figure-kitti: $(STAMP)
	$(PY) -m experiments.figure_kitti $(ARGS)

# The README's figure: the shipped model's costmap of a real KITTI scan (riskcvar-costmap's PNG).
figure-readme: $(STAMP)
	$(BIN)/riskcvar-costmap tests/fixtures/kitti/000000.bin --kitti --alpha 0.9 -o outputs/readme/kitti.npz
	mkdir -p docs/figures
	cp outputs/readme/kitti.png docs/figures/.kitti-costmap.png.tmp
	mv docs/figures/.kitti-costmap.png.tmp docs/figures/kitti-costmap.png

bench-mapping: $(STAMP)
	$(PY) -m benchmarks.mapping $(ARGS)

bench-models: $(STAMP)
	$(PY) -m benchmarks.models $(ARGS)

bench-stream: $(STAMP)
	$(PY) -m benchmarks.stream $(ARGS)

soak: $(STAMP)
	$(PY) -m benchmarks.soak $(ARGS)

RUNS ?= logs/abl/*
frontier: $(STAMP)
	$(BIN)/riskcvar-report --frontier $(RUNS) $(ARGS)

test: $(STAMP)
	$(PY) -m pytest -q $(ARGS)

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

tensorboard: $(STAMP)
	$(BIN)/tensorboard --logdir logs

clean:
	rm -rf outputs .pytest_cache .ruff_cache .hypothesis
	find . -name __pycache__ -not -path "./$(VENV)/*" -prune -exec rm -rf {} +
