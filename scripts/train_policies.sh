#!/usr/bin/env bash
# Train the policies of the model folders (see each model folder's MANIFEST.json, stage "training").
# Needs the tables of scripts/build_tables.sh in submission/models (they are committed). ES checkpoints every
# iteration: after an interruption, rerun the failed train command with --resume.
# The rollouts play the model folder's config exactly as it ships (the screened search), on critical-moment
# episodes (training/episodes.py). Each model folder's MANIFEST.json names the commit its weights came from.
# Wall times measured here (2 cores): pre-training ~2-6 s each, ES track 1 ~10 min.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
py=${PYTHON:-.venv/bin/python}
models=submission/models

"$py" -m training.pretrain --labels data/labels/l2rpn_neurips_2020_track1.npz \
  --out runs/pretrain_track1_e200/weights.npz --epochs 200
"$py" -m training.train --env l2rpn_neurips_2020_track1 --model-dir "$models/l2rpn_neurips_2020_track1" \
  --init runs/pretrain_track1_e200/weights.npz --iterations 20 --pairs 16 --sigma 0.02 --lr 0.01 --workers 2 \
  --episodes critical --episode-steps 96 --lead 6 --scan 288 --validate-every 5 --validation-episodes 16 \
  --out runs/es_track1_critical

"$py" -m training.pretrain --labels data/labels/l2rpn_neurips_2020_track2.npz \
  --out runs/pretrain_track2/weights.npz --epochs 200
"$py" -m training.train --env l2rpn_neurips_2020_track2 --model-dir "$models/l2rpn_neurips_2020_track2" \
  --init runs/pretrain_track2/weights.npz --iterations 10 --pairs 2 --sigma 0.02 --lr 0.01 --train-k 100 \
  --workers 0 --episode-steps 575 --validate-every 5 --validation-episodes 2 --out runs/es_track2
# measured: the learned K=100 agent lost full survival on track 2, so the shipped config keeps table order
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track2" --set 'policy="table-order"' --set k=null \
  --why "evaluate.py --env l2rpn_neurips_2020_track2 --seeds 0-9: learned K=100 ends scenario 002 at step 399 (x1) and 401 (x2.5), with emergency_full_table at 400 (x1); table order with K=N survives all 20 episodes"
# measured on validation seeds 50000-50009 (README, "Corrective redispatch"): redispatch and widen_when_lost help track 1
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track1" --set redispatch=true --set widen_when_lost=true \
  --why "evaluate.py --seeds 50000-50009 (validation): no redispatch 69.33, redispatch 73.63, redispatch + widen_when_lost 73.70 (redispatch + emergency_full_table 67.59, + islanding check 70.37, + preventive n1 shifts 53.3-63.8: not kept). Seeds 0-9 with this config: 61.21 -> 61.34, every episode beyond do-nothing"
# measured on validation seeds (README, "How the screened search was chosen" and "Track 2"): the screened search
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track1" --set screen=true --set confirm=3 --set widen_rho=1.0 \
  --why "evaluate.py --seeds 50000-50009 (validation): simulate-only 73.66 (3.76 simulate/step); screened, top-K first then the rest while max rho >= 1, confirm 3: 73.67 (1.03 simulate/step); whole table at once 70.45; attack-weighted risk 66.20; posture 59.92"
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track2" --set screen=true --set confirm=3 --set loss_margin=0.02 \
  --why "evaluate.py --env l2rpn_neurips_2020_track2 --seeds 50000-50001 (validation; the same episodes as seeds 0-9, no opponent): screen + confirm 3 73.85, + loss_margin 0.02 73.99; every episode to 575"
