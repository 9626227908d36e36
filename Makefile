# riskcvar: every target bootstraps .venv on first use (quick afterwards).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
PY     := $(BIN)/python
STAMP  := $(VENV)/.riskcvar-installed
# The CPU wheel that lies on this disk; a bare `torch` would pull a multi-GB CUDA build.
TORCH_SPEC ?= torch==2.13.0
ARGS ?=

.PHONY: help venv train toy test test-slow lint format tensorboard clean figure-kitti bench-mapping bench-models

help:
	@echo "make train        main job (see README)"
	@echo "make test         fast test suite"
	@echo "make toy          the paper's toy 1-D experiment (figure + table in outputs/toy_1d)"
	@echo "make figure-kitti every mapping stage of a real KITTI scan (outputs/kitti)"
	@echo "make bench-mapping stage times at 400 x 400 next to the paper's"
	@echo "make bench-models timings and FLOPs of the costmap networks"
	@echo "make lint         ruff"
	@echo "make tensorboard  serve logs/"
	@echo "make clean        remove caches and outputs (keeps .venv and data)"

venv: $(STAMP)

$(STAMP): pyproject.toml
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

# Until the training framework lands, the main job is the toy 1-D experiment.
train: $(STAMP)
	$(PY) experiments/toy_1d.py $(ARGS)

toy: $(STAMP)
	$(PY) experiments/toy_1d.py $(ARGS)

figure-kitti: $(STAMP)
	$(PY) experiments/figure_kitti.py $(ARGS)

bench-mapping: $(STAMP)
	$(PY) experiments/bench_mapping.py $(ARGS)

bench-models: $(STAMP)
	$(PY) experiments/bench_models.py $(ARGS)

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
