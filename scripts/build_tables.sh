#!/usr/bin/env bash
# Rebuild the shipped action tables exactly as they were built (see each model folder's MANIFEST.json).
# Every step checkpoints per episode: rerun this script after an interruption and it resumes.
# Wall times measured on 2 cores shared with other jobs: case14 ~1 min, track 1 ~8 + ~23 min, track 2 ~4 min.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
py=${PYTHON:-.venv/bin/python}
models=submission/models

"$py" -m training.action_set --env l2rpn_case14_sandbox --episodes 3 --budget 400 --critical-rho 0.8 --keep 100 \
  --out runs/table_case14 --install "$models/l2rpn_case14_sandbox"

# track 1, round 1: greedy brute-force collector; its table is kept aside as the round-2 collector
# (the _v2 folders: the rebuild of 2026-12-15, with line attacks counted as critical states; the first build's
# folders, runs/table_track1 and runs/table_track1_r2, came from the builder before that fix)
"$py" -m training.action_set --env l2rpn_neurips_2020_track1 --episodes 16 --budget 800 --critical-rho 0.9 \
  --keep 500 --workers 2 --out runs/table_track1_v2 --install runs/model_track1_v2_r1
# track 1, round 2: the SAS agent with the round-1 table plays, brute force at its critical states; both rounds ranked
"$py" -m training.action_set --env l2rpn_neurips_2020_track1 --episodes 16 --seed 10016 --budget 800 \
  --critical-rho 0.9 --keep 500 --workers 1 --collector-model runs/model_track1_v2_r1 --merge runs/table_track1_v2 \
  --out runs/table_track1_v2_r2 --install "$models/l2rpn_neurips_2020_track1"
cp runs/table_track1_v2_r2/labels.npz data/labels/l2rpn_neurips_2020_track1.npz  # the committed imitation labels
# not shipped: the table of the 50 generated training weeks (bash scripts/generate_weeks.sh), the first day of each;
# it and its policy tie with the shipped ones on validation (docs/scenarios.md, "Retraining on generated weeks"):
#   "$py" -m training.action_set --env data/weeks/l2rpn_neurips_2020_track1_train --episodes 50 --max-steps 288 \
#     --budget 800 --critical-rho 0.9 --keep 500 --workers 2 --out runs/table_gen_track1 --install runs/model_gen_track1_r1

"$py" -m training.action_set --env l2rpn_neurips_2020_track2 --episodes 2 --budget 1000 --critical-rho 0.9 \
  --keep 1000 --workers 2 --out runs/table_track2 --install "$models/l2rpn_neurips_2020_track2"
