# The two set-up commands: `make demo` and `make test`. Both bootstrap .venv
# from the pinned requirement files on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench venv clean models nav-models table1 table1-flown headroom

$(STAMP): requirements.txt requirements-dev.txt setup.cfg pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.txt -r requirements-dev.txt
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation --config-settings editable_mode=compat -e .
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/vantage demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

test: lint
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/vantage bench sim --json

# Rebuild the shipped detector from scratch (models/README.md): render the
# dataset of 128 appearance-randomised training worlds
# (configs/detection/train_dr128.yaml: each seed draws its ground and car
# layout; 22,400 train + 600 val images), train the first stage 3 epochs from
# scratch at wider layers than the default (--widths 16 32 48 64 96
# --extra-width 96; anchors fitted to the training boxes, the top-down path,
# each box's 4 best anchors matched, the dataset's ignored regions left out and
# box voting after NMS are the defaults), every decoded training image kept in
# memory (--cache-mb 8000: 6.8 GB); then its second stage
# (perception.detectors.refine): a small network that looks again at each
# frame's 24 best detections, up close, and gives its class and a box
# correction, trained 4 epochs on the first stage's own detections of every
# second training image, written into models/ssd_vgg.pt beside the first stage
# and calibrated again. About 10 min of rendering and 45 min of training on 2
# cores.
models: $(STAMP)
	$(BIN)/vantage data detection --config configs/detection/train_dr128.yaml --out data/detection_dr128 --workers 2
	$(BIN)/vantage train detector --data data/detection_dr128 --out models/ssd_vgg.pt --epochs 3 \
		--widths 16 32 48 64 96 --extra-width 96 --cache-mb 8000
	$(BIN)/vantage train refiner --data data/detection_dr128 --detector models/ssd_vgg.pt

# Rebuild the navigation networks from the detector in models/: the training
# manifold (configs/manifold/train.yaml: 40 targets, 44k viewpoints), then the
# proposed network and the classification baseline (ResNet-18 at a 96x168
# internal size, 120 views per target). Labels point to the nearest viewpoint
# >= 0.95: deeper inside the region the pipeline counts as sure (0.9), measured
# better than 0.9 labels (docs/navigation.md). This recipe does not give back
# the shipped pair, which came from the manifold of an older detector
# (models/README.md).
NAV_TRAIN := --manifold data/manifold --samples-per-target 120 --internal-size 96x168 \
	--val-seeds 3 --batch-size 32 --threshold 0.95
nav-models: $(STAMP)
	$(BIN)/vantage manifold build --config configs/manifold/train.yaml --out data/manifold
	$(BIN)/vantage train nav --model proposed $(NAV_TRAIN) --epochs 6 --patience 3
	$(BIN)/vantage train nav --model classification $(NAV_TRAIN) --epochs 4 --patience 2

# The paper's Table I in teleport mode on the evaluation worlds (~5 min), with
# the approach reference (fly straight at the target; not in the paper) beside it
TABLE1_POLICIES := static random classification proposed approach
table1: $(STAMP)
	$(BIN)/vantage eval --mode teleport --episodes 100 --policies $(TABLE1_POLICIES) \
		--out out/eval

# The headroom of one proposal (~15 min): the oracle renders 49 moves from each
# spawn and keeps the best; approach beside it (docs/navigation.md section 5)
headroom: $(STAMP)
	$(BIN)/vantage eval --mode teleport --episodes 100 --policies approach oracle \
		--out out/eval_headroom

# Table I flown: every episode through vantage sim + vantage companion processes
# (~30 min on 2 cores, a job per core; docs/table1_flown.md)
table1-flown: $(STAMP)
	$(BIN)/vantage eval --mode sitl --episodes 100 --policies $(TABLE1_POLICIES) \
		--out out/eval_sitl

clean:
	rm -rf $(VENV) out .pytest_cache
