# The README's two commands: `make demo` (the main job) and `make test` (the test suite).
# Each creates .venv and installs what it needs when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.flexid-installed
CAMPAIGN := data/eolo_sim

.PHONY: demo test test-all bench clean-venv

# torch is pinned through constraints.txt: a plain or open-ended `torch` makes pip pull a
# multi-GB CUDA build (DEVELOPERS.md).
$(STAMP): pyproject.toml setup.py constraints.txt
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "flexid needs Python >= 3.11")'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test]'
	touch $@

DEMO := outputs/demo

# The main job: the simulated campaign (generated on first use), its inspection table, a brief
# training of each model family on the training sorties, then their evaluation on the held-out
# sorties against persistence and a linear ARX, and the side-by-side table of both runs. Both
# train by simulation error (loss=simulation: rollouts of the model on its own predictions),
# each picking its best epoch by the 5-s free-run on the validation sortie. A rollout costs one
# network call per step, so each epoch sees every 10th (FFNN) or 20th (LSTM) training window:
# all of the training flights, thinned. The FFNN is the best_ffnn recipe cut to its first
# epoch of full 5-s rollouts (its best on the validation sortie): the network over a
# least-squares ARX trained with it, stepping on 3 rows whose states a start encoder estimates
# from a 20-row window, increment targets. The LSTM is the best_lstm recipe cut the same way:
# the same structure with a 1 x 64 LSTM and 3-s rollouts. The third run is the linear baseline
# trained as the FFNN is (experiment=linear_output_error, cut to 4 epochs too): the best linear
# model in free-run, which the networks have to beat beside persistence and the least-squares
# ARX (about ten minutes on two cores in all).
demo: $(STAMP)
	@test -f $(CAMPAIGN)/manifest.yaml || $(BIN)/flexid-simulate out_dir=$(CAMPAIGN)
	$(BIN)/flexid-data inspect --brief $(CAMPAIGN)
	rm -rf $(DEMO)
	$(BIN)/flexid-train experiment=best_ffnn trainer.max_epochs=4 hydra.run.dir=$(DEMO)/ffnn
	$(BIN)/flexid-train experiment=best_lstm trainer.max_epochs=4 hydra.run.dir=$(DEMO)/lstm
	$(BIN)/flexid-train experiment=linear_output_error trainer.max_epochs=4 hydra.run.dir=$(DEMO)/linear_output_error
	$(BIN)/flexid-evaluate run=$(DEMO)/ffnn
	$(BIN)/flexid-evaluate run=$(DEMO)/lstm
	$(BIN)/flexid-evaluate run=$(DEMO)/linear_output_error
	$(BIN)/flexid-compare $(DEMO)/ffnn $(DEMO)/lstm $(DEMO)/linear_output_error --out $(DEMO)/comparison
	@echo "Held-out reports: $(DEMO)/ffnn/evaluation/report.md, $(DEMO)/lstm/evaluation/report.md;" \
		"side by side: $(DEMO)/comparison.md"
	@echo "TensorBoard: $(BIN)/tensorboard --logdir $(DEMO)   (then open http://localhost:6006)"

test: $(STAMP)
	$(BIN)/python -m pytest -m "not slow"

test-all: $(STAMP)
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python benchmarks/read_sortie.py
	$(BIN)/python benchmarks/simulate.py
	$(BIN)/python benchmarks/evaluate.py

clean-venv:
	rm -rf $(VENV)
