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
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test,sweep]'
	touch $@

DEMO := outputs/demo

# The main job: the simulated campaign (generated on first use), its inspection table, a brief
# training of each model family on the training sorties, then their evaluation on the held-out
# sorties against persistence and the least-squares ARX, and the side-by-side table of the runs.
# The FFNN and LSTM are the best_ffnn and best_lstm recipes cut to 4 epochs: each a network over
# a least-squares ARX trained with it, stepping on 3 rows whose states a start encoder estimates
# from a 20-row window, trained by simulation error (rollouts on its own predictions: 5 s for
# the FFNN, which sees altitude only as its change over those rows; 3 s for the LSTM), its best
# epoch picked on the validation sortie. The third run is
# the linear baseline trained as the FFNN is (experiment=linear_output_error, 4 epochs too): the
# best linear model in free-run, which the networks have to beat beside persistence and the ARX.
# The LSTM and then the linear model train beside the FFNN, one core and one torch thread each
# (these small networks gain little from a second thread); their output goes to a log. Ctrl-C
# stops both (a background job ignores SIGINT, hence the trap). About eleven minutes on two cores.
DEMO_SIDE_LOG := $(DEMO)/lstm_and_linear.log
demo: $(STAMP)
	@test -f $(CAMPAIGN)/manifest.yaml || $(BIN)/flexid-simulate out_dir=$(CAMPAIGN)
	$(BIN)/flexid-data inspect --brief $(CAMPAIGN)
	rm -rf $(DEMO) && mkdir -p $(DEMO)
	@echo "Training the LSTM, then the linear baseline, beside the FFNN; their output: $(DEMO_SIDE_LOG)"
	@trap 'trap "" INT TERM; kill 0; exit 130' INT TERM; \
	( $(BIN)/flexid-train experiment=best_lstm trainer.max_epochs=4 threads=1 hydra.run.dir=$(DEMO)/lstm && \
	  $(BIN)/flexid-train experiment=linear_output_error trainer.max_epochs=4 threads=1 \
	    hydra.run.dir=$(DEMO)/linear_output_error ) > $(DEMO_SIDE_LOG) 2>&1 & side=$$!; \
	$(BIN)/flexid-train experiment=best_ffnn trainer.max_epochs=4 threads=1 hydra.run.dir=$(DEMO)/ffnn && \
	$(BIN)/flexid-evaluate run=$(DEMO)/ffnn threads=1; ffnn=$$?; \
	echo "Waiting for the LSTM and linear baseline ($(DEMO_SIDE_LOG))"; wait $$side; other=$$?; \
	if [ $$other -ne 0 ]; then tail -n 40 $(DEMO_SIDE_LOG); \
	  echo "make demo: training the LSTM or the linear baseline failed; its output: $(DEMO_SIDE_LOG)" >&2; fi; \
	[ $$ffnn -eq 0 ] && [ $$other -eq 0 ]
	$(BIN)/flexid-evaluate run=$(DEMO)/lstm
	$(BIN)/flexid-evaluate run=$(DEMO)/linear_output_error
	$(BIN)/flexid-compare $(DEMO)/ffnn $(DEMO)/lstm $(DEMO)/linear_output_error --out $(DEMO)/comparison
	@echo "Held-out reports: $(DEMO)/ffnn/evaluation/report.md, $(DEMO)/lstm/evaluation/report.md;" \
		"side by side: $(DEMO)/comparison.md"
	@echo "TensorBoard: $(BIN)/tensorboard --logdir $(DEMO)   (then open http://localhost:6006)"

# One pytest-xdist worker per core (at most 4), each test file on one worker so that a file's
# trained fixtures are built once: 11 minutes serially on two cores, under 8 this way.
PYTEST_WORKERS := -n auto --maxprocesses 4 --dist loadfile

test: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" $(PYTEST_WORKERS)

test-all: $(STAMP)
	$(BIN)/python -m pytest $(PYTEST_WORKERS)

bench: $(STAMP)
	$(BIN)/python benchmarks/read_sortie.py
	$(BIN)/python benchmarks/simulate.py
	$(BIN)/python benchmarks/evaluate.py

clean-venv:
	rm -rf $(VENV)
