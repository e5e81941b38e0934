#!/usr/bin/env bash
# Produce the policies of the model folders as they ship (see each model folder's MANIFEST.json: stages
# "configure", "training" and "remedies"). Needs the tables of scripts/build_tables.sh in submission/models (the
# committed track-1 table holds the 8 remedies the track-1 block below appends: rebuild the tables first).
# Track 1 ships the imitation warm start (training.pretrain, bit-identical on rerun), exported through the ES trainer
# with --iterations 0; its ES runs (the "not shipped" lines) did not beat it on whole validation episodes. Track 2
# ships ES from its warm start (docs/training.md, "Training the policy"). ES checkpoints every iteration: after an
# interruption, rerun the failed train command with --resume.
# Wall times measured here (2 cores): pre-training 2-6 s each, an export seconds, track 1's remedies ~30 min, the
# track-1 ES run ~10 min, the track-2 one ~72 min with 1 worker (on a slow day of this machine).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
py=${PYTHON:-.venv/bin/python}
models=submission/models

# ---- track 1 ----------------------------------------------------------------------------------------------------
"$py" -m training.pretrain --labels data/labels/l2rpn_neurips_2020_track1.npz \
  --out runs/pretrain_track1_e200/weights.npz --epochs 200
# measured on validation seeds 50000-50009 (docs/experiments.md, "Corrective redispatch"): redispatch helps
# (widen_when_lost, set here until issue 22, is gone: the one pipeline reads widen_rho, set below)
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track1" --set redispatch=true \
  --why "evaluate.py --seeds 50000-50009 (validation): no redispatch 69.33, redispatch 73.63, redispatch + widen_when_lost 73.70 (redispatch + emergency_full_table 67.59, + islanding check 70.37, + preventive n1 shifts 53.3-63.8: not kept). Seeds 0-9 with this config: 61.21 -> 61.34, every episode beyond do-nothing"
# measured on validation seeds (docs/experiments.md, "How the screened search was chosen"): the screened search
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track1" --set screen=true --set confirm=3 --set widen_rho=1.0 \
  --why "evaluate.py --seeds 50000-50009 (validation): simulate-only 73.66 (3.76 simulate/step); screened, top-K first then the rest while max rho >= 1, confirm 3: 73.67 (1.03 simulate/step); whole table at once 70.45; attack-weighted risk 66.20; posture 59.92"
# measured on validation seeds (docs/experiments.md, "How the screened search was chosen"): the policy's top-100 first
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track1" --set k=100 \
  --why "evaluate.py --seeds 50000-50009 (validation), the previous table: K=100 73.67, K=20 67.57, K=50 67.56, the whole table screened at once 70.45"
# measured on validation seeds (docs/experiments.md, "Generation shifts under a running dispatch"): shifts under a running
# dispatch ranked approximately by the screen, the best 5 confirmed
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track1" --set shift_confirm=5 \
  --why "evaluate.py --seeds 50000-50029 (validation), one day, the shipped config otherwise: shifts under a running dispatch all simulated 63.14 (1.45 simulate/step); ranked approximately by the screen, shift_confirm 5 65.73 (1.01), 10 65.73 (1.08): 50021 to the end instead of 1.93 at step 213, every other episode within 0.32. Seeds 0-9, one after the other: 61.49 both, 1.95 -> 1.33 simulate/step, act p99 290.8 -> 179.0 ms"
# measured on 100 fresh validation seeds (docs/lookahead.md, "The guard"): generation shifted ahead of the attack
# still to come in the opponent's window while losing a likely attack line would put max rho above 1.4
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track1" --set guard_limit=1.4 \
  --why "guard (preventive dispatch before the window's attack): 100 fresh validation episodes (evaluate.py --seeds s-(s+3), s = 50100..50196) 56.10 -> 64.34, +8.24 +- 2.82 paired; +10.05 +- 3.46 on the 76 not used to pick the limit (1.0/1.2/1.4/1.6/1.8 on 24: -7.31/-4.11/+2.51/-1.90/-0.04); none shorter than do-nothing"
# measured on 100 fresh validation seeds (docs/lookahead.md, "The guard's remedy limit"): each attack line's limit from
# how far the top-K topologies absorb its loss, each shift weighed by the attack odds of its own flows
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track1" --set guard_remedy=1.05 \
  --why "guard_remedy 1.05: 100 fresh validation episodes (evaluate.py --seeds s-(s+3), s = 50500..50596, side by side with the agent at d78a2db) 58.65 -> 63.99, +5.34 +- 1.95 paired, 72 to the end against 63, 1 shorter than do-nothing against 2; next 100 (50600-50699) +2.00 +- 1.41, over the 200 +3.67 +- 1.21; seeds 0-9 66.23 (63.84), none shorter than do-nothing"
# measured on seeds 0-9 on two clocks (docs/lookahead.md, "A budget in work"): a step bounded in work, not in time, so
# that a slower machine plays the same episodes; the limits sit above the most work one step took
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track1" --set max_rows_per_step=2500 \
  --set max_simulate_per_step=150 --set max_ms_per_step=20000.0 \
  --why "work budget: max_rows_per_step 2500, max_simulate_per_step 150, the time limit as the outer net (20 s): evaluate.py --seeds 0-9 on the real clock and with --slow-clock 10 give the same 10 episodes, step for step, and the scores of the 1000 ms budget (66.23; no step spent its budget); the most work of one step: 62 simulate calls, 1202 screened rows here, 86 and 1362 over 72 validation episodes (50600-50699)"
# the warm start, as it ships
"$py" -m training.train --env l2rpn_neurips_2020_track1 --model-dir "$models/l2rpn_neurips_2020_track1" \
  --init runs/pretrain_track1_e200/weights.npz --iterations 0 --episode-steps 96 --pairs 16 \
  --validation-episodes 16 --out runs/es_track1_warm
# remedies for the opponent's attacks that the table lacks (docs/lookahead.md, "Remedies the table lacks"): the shipped
# agent plays 6 training episodes, the whole topology space is screened after each loss no table topology keeps below
# 1.0, and the 8 best are appended to the table, ranked after the policy's (~30 min here; resumes per episode).
# Validation 50700-50799: 57.80 -> 64.49, +6.69 +- 1.95 paired. After the export above, which writes 500 columns.
"$py" -m training.remedies --submission submission --episodes 6 --seed 10200 --out runs/remedies_track1 --install
# not shipped: ES on critical-moment episodes (hard validation 86.42 -> 89.18; whole validation episodes 73.61,
# seeds 0-9 46.70 against the warm start's 61.54). To rerun it, on a copy of the model folder:
#   "$py" -m training.train --env l2rpn_neurips_2020_track1 --model-dir <copy of $models/l2rpn_neurips_2020_track1> \
#     --init runs/pretrain_track1_e200/weights.npz --iterations 20 --pairs 16 --sigma 0.02 --lr 0.01 --workers 2 \
#     --episodes critical --episode-steps 96 --lead 6 --scan 288 --validate-every 5 --validation-episodes 16 \
#     --out runs/es_track1_critical
# run D, the same with drawn maintenance (hard validation 89.52 -> 89.59, later iterations lower; not shipped):
#   add --maintenance drawn --seed 40000 --out runs/es_track1_drawn \
#     --maintenance-meta "$("$py" -c 'import grid2op, os; print(os.path.dirname(grid2op.__file__))')/data/l2rpn_neurips_2020_track2/x1/maintenance_meta.json"
# run G, the command above at K = 20, where the policy matters more (hard validation 83.62 -> 84.09, whole validation
# 67.59 against the K = 20 warm start's 67.57; not shipped): --train-k 20 --lr 0.005 --seed 45000 --out runs/es_track1_k20

# not shipped: the policy of the generated weeks' table (scripts/build_tables.sh; docs/scenarios.md, a tie):
#   "$py" -m training.pretrain --labels runs/table_gen_track1/labels.npz --out runs/pretrain_gen_track1/weights.npz --epochs 200

# ---- track 2 ----------------------------------------------------------------------------------------------------
"$py" -m training.pretrain --labels data/labels/l2rpn_neurips_2020_track2.npz \
  --out runs/pretrain_track2/weights.npz --epochs 200
# measured on validation seeds (docs/experiments.md, "Track 2"): the screened search
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track2" --set screen=true --set confirm=3 --set loss_margin=0.02 \
  --why "evaluate.py --env l2rpn_neurips_2020_track2 --seeds 50000-50001 (validation; the same episodes as seeds 0-9, no opponent): screen + confirm 3 73.85, + loss_margin 0.02 73.99; every episode to 575"
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track2" --set 'policy="learned"' --set k=100 \
  --why "evaluate.py --env l2rpn_neurips_2020_track2 --seeds 50000-50001 (validation; no opponent, so the same episodes as seeds 0-9, which the pre-training and ES also saw): learned K=100 with the screen 73.99, every episode to 575, 0.11 simulate/step (table order K=N: 73.99, 0.24 simulate/step)"
# measured on validation seeds (docs/experiments.md, "Track 2"): keep a topology the search played while it lowers the losses
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track2" --set revert_loss_margin=-0.1 \
  --why "evaluate.py --env l2rpn_neurips_2020_track2 --seeds 50000-50001 (validation; no opponent, so the same episodes as seeds 0-9): revert_loss_margin null 73.99, 0.5 73.99, 0.0 75.70, -0.1 77.72, -0.2 77.72, -1.0 77.72 (x1 002 79.99); no reverts at all (revert_rho 0) 77.72 (x1 002 79.99). Track 1 (validation 50000-50029): 0.0 60.18 against 61.80 without, -0.2 70.45 against 73.67 on 50000-50009: not set there"
# measured on validation seeds (docs/experiments.md, "Track 2"): on quiet steps, the top-K topology that lowers the losses
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track2" --set loss_topology_gain=0.1 \
  --why "evaluate.py --env l2rpn_neurips_2020_track2 --seeds 50000-50001 (validation; no opponent, so the same episodes as seeds 0-9): without 77.72; loss_topology_gain 0.05 80.03, 0.1 80.07 (0.13 simulate/step, act p99 91.8 ms); the whole table instead of the top-K: 0.1 80.21, 0.3 80.16 (573-626 screened rows/step, act p99 ~300 ms); every episode to 575. Track 1 (validation 50000-50009, whole table, with revert_loss_margin -0.1): 63.92 against 73.67: not set there"
# measured on both mixes on two clocks (docs/lookahead.md, "A budget in work"): a step bounded in work, not in time
"$py" -m training.configure --model-dir "$models/l2rpn_neurips_2020_track2" --set max_rows_per_step=3000 \
  --set max_simulate_per_step=150 --set max_ms_per_step=20000.0 \
  --why "work budget: max_rows_per_step 3000, max_simulate_per_step 150, the time limit as the outer net (20 s): evaluate.py --env l2rpn_neurips_2020_track2 --seeds 0-1 (both mixes, both scenarios) on the real clock and with --slow-clock 10 give the same 4 episodes, 80.08 (x1 80.11/80.05, x2.5 80.11/80.05; no step spent its budget); the most work of one step: 4 simulate calls, 2621 screened rows"
# ES, the shipped agent in the loop, 96-step episodes from random starts: the best validated θ (iteration 15) ships.
# Validation seeds 50000-50001 (whole episodes; no opponent, so the same episodes as seeds 0-9, which training also
# plays): warm start 80.04, this run 80.07, the same command with --seed 20000 80.07 (docs/training.md, "Training the policy").
# ~72 min with 1 worker here (a pure function of its flags: --workers 2 gives the same θ, faster); it exports into
# the model folder at its end. This release ran it with --model-dir on a copy and --init given as an absolute path,
# then exported into the model folder with the same flags and --export (MANIFEST.json records that command).
"$py" -m training.train --env l2rpn_neurips_2020_track2 --model-dir "$models/l2rpn_neurips_2020_track2" \
  --init runs/pretrain_track2/weights.npz --iterations 15 --pairs 16 --sigma 0.02 --lr 0.005 --workers 2 \
  --episodes random --episode-steps 96 --validate-every 5 --validation-episodes 16 --seed 10000 \
  --out runs/es_track2
# the warm start alone (shipped until this release), exported on a copy of the model folder:
#   "$py" -m training.train --env l2rpn_neurips_2020_track2 --model-dir <copy of $models/l2rpn_neurips_2020_track2> \
#     --init runs/pretrain_track2/weights.npz --iterations 0 --episode-steps 96 --pairs 16 \
#     --validation-episodes 16 --out runs/es_track2_warm
