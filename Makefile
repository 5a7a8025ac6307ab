# The two set-up commands of the README.
#   make demo   creates .venv, installs, runs the main example
#   make test   creates .venv if needed, installs, runs pytest
PYTHON ?= python3
VENV ?= .venv
# Override e.g. `make test TORCH_SPEC="torch==2.14.1"`; installed before the rest so that
# the resolver never pulls a CUDA build of torch on its own.
TORCH_SPEC ?= torch==2.13.0
BIN := $(VENV)/bin

.PHONY: demo test install venv metaverse results

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip

# ray: the suite runs two trials on a local Ray instance (the --ray path of the experiments)
$(VENV)/.installed: $(BIN)/python pyproject.toml Makefile
	$(BIN)/pip install "$(TORCH_SPEC)"
	$(BIN)/pip install -e ".[rl,dev,ray]"
	touch $@

install: $(VENV)/.installed

# OffRoad-v0's own map: the online-adapted METAVerse map on the shipped weights (lap figures by
# world and weights: docs/RESULTS.md, section 2; earlier runs docs/RESULTS_HISTORY.md).
demo: install
	$(BIN)/python examples/smppi_offroad.py --planner process

# The suite in TEST_WORKERS processes (pytest-xdist), each test file in one of them (its module
# fixtures built once); `make test TEST_WORKERS=0` runs it in this process alone.
TEST_WORKERS ?= 2
test: install
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile

# The METAVerse network from nothing: collect data/sim, train the baseline and METAVerse (cpu
# preset, side by side), evaluate (Table II, Fig. 4a) into outputs/metaverse; resumable.
metaverse: install
	$(BIN)/python -m traversability.reproduce --out outputs/metaverse

# Tables II-IV of docs/RESULTS.md from the shipped weights (resumable; see its --help for the stages
# and the time it takes); `make results ARGS=--quick` for a smoke run of every stage.
results: install
	$(BIN)/python -m experiments.reproduce $(ARGS)
