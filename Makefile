# The two commands of the README: `make demo` (the main job) and `make test`.
# Both create .venv and install what they need on first use.
VENV ?= .venv
STAMP := $(VENV)/.voxpose-installed

.PHONY: demo test setup bench dataset model model-accurate experiments experiments-quick clean-venv

$(STAMP): pyproject.toml scripts/bootstrap.sh scripts/build_msgs.sh $(wildcard msgs_schema/msg/*.msg)
	bash scripts/bootstrap.sh $(VENV)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/voxpose demo

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q tests

# Speed benchmarks (they print rates; none is a timed test).
bench: $(STAMP)
	$(VENV)/bin/python bench/bench_render.py --frames 200
	$(VENV)/bin/python bench/bench_carve.py --frames 200
	$(VENV)/bin/python bench/bench_features.py --frames 100 --skip mppca,kmeans
	$(VENV)/bin/python bench/bench_bag.py
	OPENBLAS_NUM_THREADS=1 $(VENV)/bin/python bench/bench_recarve.py

# The training and test bags of the documented split (experiments/split.yaml).
dataset: $(STAMP)
	$(VENV)/bin/python -m voxpose_core.dataset --split experiments/split.yaml --out build/dataset

# Re-create the bundled default model from the vendored motion capture: the split's training
# trials, each also turned 7 times (208 bags; the split's own 3 copies are build/dataset).
model: build/dataset_model/.complete
	$(VENV)/bin/voxpose train --bag build/dataset_model/train/*.mcap \
	  --config experiments/default_model.yaml --out voxpose_core/data/models/default.npz

# The more accurate, slower bundled model, from the same bags.
model-accurate: build/dataset_model/.complete
	$(VENV)/bin/voxpose train --bag build/dataset_model/train/*.mcap \
	  --config experiments/accurate_model.yaml --out voxpose_core/data/models/accurate.npz

build/dataset_model/.complete: experiments/split.yaml | $(STAMP)
	$(VENV)/bin/python -m voxpose_core.dataset --split experiments/split.yaml --side train \
	  --yaw-copies 7 --out build/dataset_model
	touch $@

# Every table and figure of docs/EXPERIMENTS.md (<= 60 min; cached in build/experiments/cache).
experiments: $(STAMP)
	$(VENV)/bin/python -m experiments.run

experiments-quick: $(STAMP)
	$(VENV)/bin/python -m experiments.run --quick

clean-venv:
	rm -rf $(VENV)
