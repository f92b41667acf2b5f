# DVC pipeline mirroring `make reproduce-table1` (quick preset, synthetic town by default).
# `dvc repro` runs the same stages; for real KITTI-360 set vars.root to the copy (see
# data.dvc.example) and vars.source to kitti360.
vars:
  - root: data/synthetic/KITTI-360
  - preset: quick

stages:
  synth:
    foreach: [0, 2, 3]
    do:
      cmd: occplan synth --seq ${item} --out ${root} --force
      outs:
        - ${root}/.occplan-synth/2013_05_28_drive_000${item}_sync.json:
            cache: false
  render:
    foreach: [0, 2, 3]
    do:
      cmd: occplan render --seq ${item} --root ${root} --out data/frames_seq0${item}.h5 --workers 2 --force
      deps:
        - ${root}/.occplan-synth/2013_05_28_drive_000${item}_sync.json
      outs:
        - data/frames_seq0${item}.h5
  train:
    foreach: [ours, pix2pix, pix2pixhd, deepfillv2]
    do:
      cmd: occplan train --model ${item} --preset ${preset} --frames data/frames_seq00.h5 data/frames_seq02.h5 data/frames_seq03.h5 --out models/${item}.h5 --force
      deps: [data/frames_seq00.h5, data/frames_seq02.h5, data/frames_seq03.h5]
      outs: [models/${item}.h5]
  inpaint_plan:
    foreach: [ours, pix2pix, pix2pixhd, deepfillv2]
    do:
      cmd: >-
        for s in 00 02 03; do
        occplan inpaint --model models/${item}.h5 --frames data/frames_seq$s.h5 --split test --out data/${item}_seq$s.h5 --force &&
        occplan plan --map data/${item}_seq$s.h5 --out data/${item}_seq$s.plan.h5 --force || exit 1; done
      deps: [models/${item}.h5, data/frames_seq00.h5, data/frames_seq02.h5, data/frames_seq03.h5]
      outs: [data/${item}_seq00.plan.h5, data/${item}_seq02.plan.h5, data/${item}_seq03.plan.h5]
  plan_ol_gt:
    foreach: ["00", "02", "03"]
    do:
      cmd: occplan plan --map data/frames_seq${item}.h5 --split test --out data/frames_seq${item}.plan.h5 --force
      deps: [data/frames_seq${item}.h5]
      outs: [data/frames_seq${item}.plan.h5]
  score:
    cmd: >-
      occplan score --out results --force --plans
      data/frames_seq00.plan.h5 data/frames_seq02.plan.h5 data/frames_seq03.plan.h5
      data/deepfillv2_seq00.plan.h5 data/deepfillv2_seq02.plan.h5 data/deepfillv2_seq03.plan.h5
      data/pix2pix_seq00.plan.h5 data/pix2pix_seq02.plan.h5 data/pix2pix_seq03.plan.h5
      data/pix2pixhd_seq00.plan.h5 data/pix2pixhd_seq02.plan.h5 data/pix2pixhd_seq03.plan.h5
      data/ours_seq00.plan.h5 data/ours_seq02.plan.h5 data/ours_seq03.plan.h5
    deps:
      - data/frames_seq00.plan.h5
      - data/ours_seq00.plan.h5
    outs:
      - results/table1.md:
          cache: false
      - results/table2.md:
          cache: false
