# The two commands a newcomer needs: `make run` and `make test`. Both set up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# The CPU wheel on this machine's disk; an unpinned torch would pull a CUDA build of several GB.
TORCH := torch==2.13.0
STAMP := $(VENV)/.installed
# The Aria VRS reader for the aria: dataset and its tests, installed without its declared
# dependencies: those (jupyter, rerun-sdk, pyarrow, moviepy, plotly) add about 1.2 GB for the
# library's viewers and notebooks, while the reader hmbench uses needs only numpy (13 MB
# wheel, 47 MB installed). A user who wants the whole package: pip install 'hmbench[aria]'.
ARIA := projectaria-tools==2.3.0
# The readers of the neon: and telemetry: datasets, pinned: Pupil Labs' Neon recording reader
# (pure Python; it brings PyAV for the scene video and protobuf for the IMU) and Gyroflow's
# telemetry parser (one 1.6 MB wheel, no dependencies). `pip install 'hmbench[neon,telemetry]'`.
READERS := pupil-labs-neon-recording==2.1.6 telemetry-parser==0.3.0

# Several training seeds for the recipes below (docs/seeds.md): make run SEEDS=0,1,2 ENSEMBLE=1 trains
# each learned estimator once per seed and adds their median ensembles; unset, one seed, as the paper.
SEEDS ?=
ENSEMBLE ?=
comma := ,
SEED_FLAGS := $(if $(SEEDS),--seeds $(SEEDS)) $(if $(ENSEMBLE),--ensemble)
# The figure's FlowNet+ are those of the first seed.
FIGURE_SEED := $(if $(SEEDS),--seed $(firstword $(subst $(comma), ,$(SEEDS))))

.PHONY: setup run lint test bench sim-to-real clean

setup: $(STAMP)

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet $(TORCH)
	$(BIN)/pip install --quiet -e '.[test]'
	$(BIN)/pip install --quiet --no-deps $(ARIA)
	$(BIN)/pip install --quiet $(READERS)
	touch $(STAMP)

# The main job: every registered estimator on the embedded synthetic dataset (replacing the
# previous make run's folder: --overwrite), then the committed leaderboard is refreshed from
# that run (--paired: which rows differ from the next by a paired test), with the paper's
# Figure 4c (where the trained FlowNet+ suppresses flow) from the two FlowNet+ it trained.
run: setup
	$(BIN)/hmbench run --estimators all $(SEED_FLAGS) --out results/make-run --overwrite
	$(BIN)/hmbench report results/make-run --out reports/synthetic.md --with-paper --paired
	$(BIN)/hmbench figure flow-difference --limit 2000 $(FIGURE_SEED) --out reports/synthetic-figures/flow-difference.png

# Every estimator trained on synthetic data only, scored on the real files in ../shared/data (a
# GoPro HERO5 clip, a Project Aria sample, a Pupil Labs Neon recording): the paper's recipe (one
# seed, or SEEDS), then the transfer recipe, which trains on the varied synthetic world with the
# three opt-in departures from the paper, three seeds of each network and their ensembles
# (TRANSFER_SEEDS; docs/sim-to-real.md); one report of both.
REAL := -d gopro:../shared/data/gopro/hero5-karma.mp4 -d aria:../shared/data/aria/aea-sample.vrs \
	-d neon:../shared/data/neon/multi-part-ps1
# The natural share was chosen on the varied world's own test split (docs/sim-to-real.md).
NATURAL_SHARE ?= 0.5
TRANSFER := --train-on synthetic:varied --speed-loss log --natural-share $(NATURAL_SHARE) --input-camera canonical
TRANSFER_SEEDS ?= 0,1,2
sim-to-real: setup
	$(BIN)/hmbench run --estimators all --train-on synthetic $(REAL) $(SEED_FLAGS) --out results/sim-to-real-paper --overwrite
	$(BIN)/hmbench run --estimators all $(TRANSFER) $(REAL) -d synthetic --seeds $(TRANSFER_SEEDS) --ensemble \
		--out results/sim-to-real-transfer --overwrite
	$(BIN)/hmbench report results/sim-to-real-paper results/sim-to-real-transfer --out reports/sim-to-real.md

# The linter and the type checker (pyproject.toml's [tool.ruff] and [tool.mypy]). estimators/
# and datasets/ install as hmbench_estimators and hmbench_datasets: mypy reads them through
# links under those names in build/typecheck.
lint: setup
	mkdir -p build/typecheck
	ln -sfn ../../estimators build/typecheck/hmbench_estimators
	ln -sfn ../../datasets build/typecheck/hmbench_datasets
	$(BIN)/ruff check .
	$(BIN)/mypy

# Lint and types, then the tests; benchmarks run once each as correctness checks here
# (`make bench` times them).
test: setup lint
	$(BIN)/python -m pytest -q --benchmark-disable

bench: setup
	$(BIN)/python -m pytest -q tests/benchmarks --benchmark-only --benchmark-autosave

clean:
	rm -rf $(VENV) build *.egg-info
