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

.PHONY: demo weights test test-slow lint bench clean reproduce-table1 reproduce-ablations reproduce-closed-loop study

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

## demo: the product on a street no released model trained on (the held-out seq 9, 620 scans):
##   inpainted by the released Ours (weights/), planned OL / Ours / Ours risk-aware / GT, scored,
##   one closed-loop episode of the risk-aware car as an H.264 video, figures (results/demo/)
DEMO ?= data/demo
DEMO_SEQ ?= 9
DEMO_FRAMES ?= 620
DEMO_RESULTS ?= results/demo
WEIGHTS ?= weights
DEMO_ROUTE_M ?= 150
DEMO_COLUMNS = frechet_px,branch_f1_pct,compliant_pct,ahead_frames,failed_pct
demo: $(STAMP)
	test -f $(DEMO)/frames.h5 || ( $(BIN)/occplan synth --seq $(DEMO_SEQ) --frames $(DEMO_FRAMES) --out $(DEMO)/KITTI-360 --force && \
		$(BIN)/occplan render --seq $(DEMO_SEQ) --root $(DEMO)/KITTI-360 --out $(DEMO)/frames.h5 --workers $(WORKERS) )
	$(BIN)/occplan inpaint --model $(WEIGHTS)/ours.h5 --frames $(DEMO)/frames.h5 --split all --out $(DEMO)/ours.h5 --force
	$(BIN)/occplan plan --map $(DEMO)/frames.h5 --split all --out $(DEMO)/frames.plan.h5 --workers $(WORKERS) --force
	$(BIN)/occplan plan --map $(DEMO)/ours.h5 --out $(DEMO)/ours.plan.h5 --workers $(WORKERS) --force
	$(BIN)/occplan plan --map $(DEMO)/ours.h5 --mode risk --calibration $(WEIGHTS)/ours.calibration.h5 \
		--out $(DEMO)/ours_risk.plan.h5 --workers $(WORKERS) --force
	$(BIN)/occplan score --plans $(DEMO)/frames.plan.h5 $(DEMO)/ours.plan.h5 $(DEMO)/ours_risk.plan.h5 \
		--out $(DEMO_RESULTS) --split all --columns $(DEMO_COLUMNS) --force
	$(BIN)/occplan sim --town $(DEMO_SEQ) --model $(WEIGHTS)/ours.h5 --mode risk --calibration $(WEIGHTS)/ours.calibration.h5 \
		--episodes 1 --first-seed 1000 --route-m $(DEMO_ROUTE_M) --out $(DEMO)/sim.h5 --video $(DEMO_RESULTS)/sim.mp4 --force
	$(BIN)/occplan show $(DEMO)/frames.h5 --turn 0 --plan $(DEMO)/frames.plan.h5 --plan $(DEMO)/ours.plan.h5 \
		--plan $(DEMO)/ours_risk.plan.h5 -o $(DEMO_RESULTS)/turn0.png
	$(BIN)/occplan show $(DEMO)/frames.h5 --turn 0 --plan $(DEMO)/frames.plan.h5 --plan $(DEMO)/ours.plan.h5 --figure 1 \
		-o $(DEMO_RESULTS)/figure1.png
	@echo "demo outputs:"
	@echo "  $(DEMO_RESULTS)/table1.md, table2.md   OL, Ours, Ours risk-aware and GT on $(DEMO_FRAMES) scans of seq $(DEMO_SEQ)"
	@echo "  $(DEMO_RESULTS)/sim.mp4                one closed-loop episode of the risk-aware car (H.264)"
	@echo "  $(DEMO_RESULTS)/turn0.png, figure1.png the first turn: maps, skeletons, plans"
	@echo "  $(DEMO)/                              frames, maps and plans (HDF5; occplan show FILE draws one)"
	@echo "next: make test (the suite CI runs), make reproduce-table1 FROM=weights (the tables from these"
	@echo "      weights, no training), make reproduce-table1 (train everything, about two hours)"

## weights: retrain the released weights (weights/) with reproduce-table1's own steps and check
##   that they hash as weights/manifest.json says (the same CPU kind gives the same bits)
weights: $(STAMP)
	$(BIN)/occplan reproduce --preset quick --workers $(WORKERS) --write-weights $(WEIGHTS) $(if $(FORCE),--force)

## reproduce-table1: the paper's Table 1 and 2 end to end (PRESET=quick|paper, KITTI360=DIR, FORCE=1;
##   FROM=weights: from the released weights, no training;
##   DATASET=semantickitti SEMANTICKITTI=DIR: train on 00-07, 09-10, score 08, in results/semantickitti/)
reproduce-table1: $(STAMP)
	$(BIN)/occplan reproduce --preset $(PRESET) --workers $(WORKERS) --dataset $(DATASET) \
		$(if $(KITTI360),--kitti360 $(KITTI360)) $(if $(SEMANTICKITTI),--semantickitti $(SEMANTICKITTI)) \
		$(if $(FROM),--from-weights $(FROM)) $(if $(FORCE),--force)

## reproduce-ablations: ablations of ours, 3 seeds (SEEDS=N) of ours and Pix2PixHD, cleaned maps (results/ablations.md)
reproduce-ablations: $(STAMP)
	$(BIN)/occplan reproduce --ablations --preset $(PRESET) --workers $(WORKERS) $(if $(SEEDS),--seeds $(SEEDS)) \
		$(if $(KITTI360),--kitti360 $(KITTI360)) $(if $(FORCE),--force)

## reproduce-closed-loop: every closed-loop row on towns 9 and 11, EPISODES=N per row (results/closed_loop.md);
##   CORE=1: the five core rows on town 9; FROM=weights: the released Ours
reproduce-closed-loop: $(STAMP)
	$(BIN)/occplan reproduce --closed-loop --workers $(WORKERS) $(if $(EPISODES),--episodes $(EPISODES)) \
		$(if $(CORE),--core-only) $(if $(FROM),--from-weights $(FROM)) $(if $(FORCE),--force)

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
