# occplan: the two commands a newcomer runs are `make demo` and `make test`.
# Both create the virtualenv (.venv) when it is missing.

PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.occplan-installed
WORKERS ?= 2

PRESET  ?= auto
KITTI360 ?=
FORCE   ?=

.PHONY: demo test lint bench clean reproduce-table1

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

## demo: render the embedded default (synthetic town, seq 0), plan on OL and GT, score OL, draw a turn
demo: $(STAMP)
	test -f data/frames_seq00.h5 || $(BIN)/occplan render --seq 0 --workers $(WORKERS)
	test -f data/frames_seq00.skeleton.h5 || $(BIN)/occplan skeletonize --map data/frames_seq00.h5
	test -f data/frames_seq00.plan.h5 || $(BIN)/occplan plan --map data/frames_seq00.h5
	mkdir -p results
	$(BIN)/occplan show data/frames_seq00.h5 --turn 0 -o results/demo_seq00_turn0.png
	$(BIN)/occplan show data/frames_seq00.h5 --turn 0 --plan data/frames_seq00.plan.h5 -o results/demo_seq00_turn0_plan.png
	$(BIN)/occplan score --plans data/frames_seq00.plan.h5 --out results/demo --force

## reproduce-table1: the paper's Table 1 and 2 end to end (PRESET=quick|paper, KITTI360=DIR, FORCE=1)
reproduce-table1: $(STAMP)
	$(BIN)/occplan reproduce --preset $(PRESET) --workers $(WORKERS) \
		$(if $(KITTI360),--kitti360 $(KITTI360)) $(if $(FORCE),--force)

## test: the test suite CI runs (fast, CPU only; heavy checks are marked slow)
test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

## bench: speed and memory figures (prints them; not part of CI)
bench: $(STAMP)
	$(BIN)/python bench/synth_bench.py
	$(BIN)/python bench/render_bench.py --workers $(WORKERS)
	$(BIN)/python bench/plan_bench.py
	$(BIN)/python bench/score_bench.py
	$(BIN)/python bench/models_bench.py

clean:
	rm -rf .pytest_cache .ruff_cache bench/.data
