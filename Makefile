# occplan: the two commands a newcomer runs are `make demo` and `make test`.
# Both create the virtualenv (.venv) when it is missing.

PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.occplan-installed
WORKERS ?= 2

PRESET  ?= auto
KITTI360 ?=
DATASET ?= kitti360
SEMANTICKITTI ?=
FORCE   ?=

.PHONY: demo test test-slow lint bench clean reproduce-table1 reproduce-ablations reproduce-closed-loop study

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

## demo: a 1,200-frame stretch of the synthetic town (seq 0) in data/demo/, planned on OL and GT, scored, drawn
DEMO ?= data/demo
DEMO_FRAMES ?= 1200
DEMO_RESULTS ?= results/demo
demo: $(STAMP)
	test -f $(DEMO)/frames_seq00.h5 || ( $(BIN)/occplan synth --seq 0 --frames $(DEMO_FRAMES) --out $(DEMO)/KITTI-360 --force && \
		$(BIN)/occplan render --seq 0 --root $(DEMO)/KITTI-360 --out $(DEMO)/frames_seq00.h5 --workers $(WORKERS) )
	test -f $(DEMO)/frames_seq00.skeleton.h5 || $(BIN)/occplan skeletonize --map $(DEMO)/frames_seq00.h5
	test -f $(DEMO)/frames_seq00.plan.h5 || $(BIN)/occplan plan --map $(DEMO)/frames_seq00.h5 --workers $(WORKERS)
	mkdir -p $(DEMO_RESULTS)
	$(BIN)/occplan show $(DEMO)/frames_seq00.h5 --turn 0 -o $(DEMO_RESULTS)/seq00_turn0.png
	$(BIN)/occplan show $(DEMO)/frames_seq00.h5 --turn 0 --plan $(DEMO)/frames_seq00.plan.h5 -o $(DEMO_RESULTS)/seq00_turn0_plan.png
	$(BIN)/occplan score --plans $(DEMO)/frames_seq00.plan.h5 --out $(DEMO_RESULTS) --split all --force
	$(BIN)/occplan stats $(DEMO)/frames_seq00.h5 --every 5

## reproduce-table1: the paper's Table 1 and 2 end to end (PRESET=quick|paper, KITTI360=DIR, FORCE=1;
##   DATASET=semantickitti SEMANTICKITTI=DIR: train on 00-07, 09-10, score 08, in results/semantickitti/)
reproduce-table1: $(STAMP)
	$(BIN)/occplan reproduce --preset $(PRESET) --workers $(WORKERS) --dataset $(DATASET) \
		$(if $(KITTI360),--kitti360 $(KITTI360)) $(if $(SEMANTICKITTI),--semantickitti $(SEMANTICKITTI)) \
		$(if $(FORCE),--force)

## reproduce-ablations: ablations of ours, 3 seeds (SEEDS=N) of ours and Pix2PixHD, cleaned maps (results/ablations.md)
reproduce-ablations: $(STAMP)
	$(BIN)/occplan reproduce --ablations --preset $(PRESET) --workers $(WORKERS) $(if $(SEEDS),--seeds $(SEEDS)) \
		$(if $(KITTI360),--kitti360 $(KITTI360)) $(if $(FORCE),--force)

## reproduce-closed-loop: every closed-loop row on the held-out town, EPISODES=N per row (results/closed_loop.md)
reproduce-closed-loop: $(STAMP)
	$(BIN)/occplan reproduce --closed-loop --workers $(WORKERS) $(if $(EPISODES),--episodes $(EPISODES)) \
		$(if $(FORCE),--force)

## study: one study on val of the tables' data and models, STUDY=NAME (results/studies/NAME.md; docs/studies.md)
study: $(STAMP)
	$(if $(STUDY),,$(error STUDY=NAME: one of risk topology seen-obstacles val-table1 road-iou-by-distance work-size-ceiling bf16 branches))
	$(BIN)/occplan reproduce --study $(STUDY) --preset $(PRESET) --workers $(WORKERS) \
		$(if $(KITTI360),--kitti360 $(KITTI360)) $(if $(FORCE),--force)

## test: the test suite CI runs (fast, CPU only; heavy checks are marked slow)
test: $(STAMP)
	$(BIN)/python -m pytest -q

## test-slow: the heavy checks (10,000 byte flips per artifact kind, 8 kills per stage, ...)
test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

lint: $(STAMP)
	$(BIN)/python tools/check_floors.py
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

## bench: speed and memory figures (prints them; not part of CI)
bench: $(STAMP)
	$(BIN)/python bench/synth_bench.py
	$(BIN)/python bench/render_bench.py --workers $(WORKERS)
	$(BIN)/python bench/plan_bench.py
	$(BIN)/python bench/score_bench.py
	$(BIN)/python bench/models_bench.py
	$(BIN)/python bench/drive_bench.py

clean:
	rm -rf .pytest_cache .ruff_cache bench/.data
