#!/usr/bin/env bash
# Generated weeks for every grid (issue 24; docs/scenarios.md): 50 training and 20 validation weeks per grid, as env
# folders under data/weeks/ (git-ignored: ~1 MB a week). One chronix2grid run at a time (~20-40 s a week here);
# re-running resumes (weeks already written are kept) and writes the same bytes for the same seeds.
#   training:   generator seed 10000, 50 consecutive weeks from Monday 2012-01-02 (to 2012-12-16)
#   validation: generator seed 20000, 20 weeks spread over the year, one every 18 days from Thursday 2012-01-05
#   validation2: generator seed 21000, 30 more, one every 12 days from Monday 2012-01-09 (track 2, where the env
#               seed does not change an episode: 20 + 30 weeks per mix make 100 validation episodes); not in 'all'
#   validation3: generator seed 22000, 50 more, one every 7 days from Wednesday 2012-01-04 but 2012-02-29 (fresh
#               weeks to confirm a choice made on the first two sets: 2 x 50 track-2 episodes); not in 'all'.
#               chronix2grid's February dispatch fails on a week starting on 2012-02-29 (6 draws, both track-2
#               mixes), so the weeks after it start one week later, from 2012-03-07
#   validation4: generator seed 23000, 50 more, one every 7 days from Friday 2012-01-06 (to 12-14): fresh weeks for
#               the next track-2 choice, once validation3 has been used; not in 'all'
#   validation5: generator seed 24000, 50 more, one every 7 days from Saturday 2012-01-07 (to 12-15); not in 'all'
#   validation6: generator seed 25000, 50 more, one every 7 days from Sunday 2012-01-08 (to 12-16); not in 'all'
#   validation7: generator seed 26000, 50 more, one every 7 days from Tuesday 2012-01-10 (to 12-18); not in 'all'.
#               validation3 to 7 have each been used for one track-2 choice (docs/scenarios.md)
#   validation8: generator seed 27000, 50 more, one every 7 days from Thursday 2012-01-12 (to 12-20); not in 'all':
#               used once, for F's second look
#   validation9: generator seed 28000, 50 more, one every 7 days from Tuesday 2012-01-03 (to 12-11); not in 'all':
#               used once, for catchup_rho (49 starts are validation7's, with other draws)
#   validation10: generator seed 29000, 50 more, one every 7 days from Saturday 2012-01-07 (to 12-15); not in 'all'
#               (every start is validation5's, with other draws: each weekday has been used once). On x2.5 the
#               week from 2012-06-30 has no feasible dispatch in 6 draws: it is skipped, and 12-22 is the 50th
#   validation11: generator seed 30000, 50 more, one every 7 days from Friday 2012-01-06 (to 12-14); not in 'all'
#               (every start is validation4's, with other draws). Used once, for sufficient_rho
#   validation12: generator seed 31000, 50 more, one every 7 days from Sunday 2012-01-08 (to 12-16); not in 'all'
#               (every start is validation6's, with other draws): sufficient_rho's second look
# Usage: bash scripts/generate_weeks.sh [SET|all] [GRID ...]   (default: all = validation + train, every grid)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# Every generator run, as "SET[@GRID] FLAG...": the one list of the sets (validation3 takes two runs, around
# 2012-02-29); a run with @GRID is made for that grid only.
runs=(
  "train --seed 10000 --start 2012-01-02 --weeks 50"
  "validation --seed 20000 --start 2012-01-05 --weeks 20 --every 18"
  "validation2 --seed 21000 --start 2012-01-09 --weeks 30 --every 12"
  "validation3 --seed 22000 --start 2012-01-04 --weeks 8 --every 7"
  "validation3 --seed 22000 --start 2012-03-07 --weeks 42 --every 7"
  "validation4 --seed 23000 --start 2012-01-06 --weeks 50 --every 7"
  "validation5 --seed 24000 --start 2012-01-07 --weeks 50 --every 7"
  "validation6 --seed 25000 --start 2012-01-08 --weeks 50 --every 7"
  "validation7 --seed 26000 --start 2012-01-10 --weeks 50 --every 7"
  "validation8 --seed 27000 --start 2012-01-12 --weeks 50 --every 7"
  "validation9 --seed 28000 --start 2012-01-03 --weeks 50 --every 7"
  "validation10@l2rpn_neurips_2020_track2/x1 --seed 29000 --start 2012-01-07 --weeks 50 --every 7"
  "validation10@l2rpn_neurips_2020_track1 --seed 29000 --start 2012-01-07 --weeks 50 --every 7"
  "validation10@l2rpn_neurips_2020_track2/x2.5 --seed 29000 --start 2012-01-07 --weeks 25 --every 7"
  "validation10@l2rpn_neurips_2020_track2/x2.5 --seed 29000 --start 2012-07-07 --weeks 25 --every 7"
  "validation11 --seed 30000 --start 2012-01-06 --weeks 50 --every 7"
  "validation12 --seed 31000 --start 2012-01-08 --weeks 50 --every 7"
)
sets=(all)
for run in "${runs[@]}"; do
  set=${run%% *}; set=${set%@*}
  [[ " ${sets[*]} " == *" $set "* ]] || sets+=("$set")
done

what=${1:-all}
if [[ " ${sets[*]} " != *" $what "* ]]; then
  echo "generate_weeks.sh: unknown set '$what' (one of: ${sets[*]})" >&2; exit 2
fi
shift || true
grids=("$@")
[ ${#grids[@]} -gt 0 ] || grids=(l2rpn_neurips_2020_track2/x1 l2rpn_neurips_2020_track2/x2.5 l2rpn_neurips_2020_track1)
python=${PYTHON:-.venv/bin/python}

make_set() {  # make_set GRID SET: the set's runs, into data/weeks/<grid with / as _>_<set>
  local run flags
  for run in "${runs[@]}"; do
    local head=${run%% *}
    [ "${head%@*}" = "$2" ] || continue
    [ "$head" = "${head%@*}" ] || [ "${head#*@}" = "$1" ] || continue
    read -ra flags <<< "${run#* }"
    "$python" -m training.generate --env "$1" "${flags[@]}" --out "data/weeks/${1//\//_}_$2"
  done
}

for grid in "${grids[@]}"; do  # every grid's validation weeks first, then the training weeks
  case "$what" in
    all) make_set "$grid" validation ;;
    train) ;;
    *) make_set "$grid" "$what" ;;
  esac
done
for grid in "${grids[@]}"; do
  if [ "$what" = train ] || [ "$what" = all ]; then
    make_set "$grid" train
  fi
done
