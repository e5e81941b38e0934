#!/usr/bin/env bash
# The shipped agent against do-nothing on each week of a generated env folder, one evaluate.py run per week (issue 24;
# docs/scenarios.md). Week i (in the folder's sorted order) is played with env and agent seed SEED_START + i, as a
# whole-folder run `evaluate.py --env FOLDER --seeds SEED_START-...` would play it; one run per week writes each
# week's JSON as soon as it is scored, and a rerun skips the weeks already scored.
# Usage: bash scripts/evaluate_weeks.sh FOLDER SEED_START OUT_DIR [WEEK_INDEX ...]   (default: every week)
# SUBMISSION=DIR scores another submission folder (a candidate's copy) instead of the repo's. AGAINST=DIR2 with
# AGAINST_OUT=OUT2 also scores DIR2 on the same episodes, against the same do-nothing baseline (paid once), its JSONs
# in OUT2: a paired comparison without a second baseline (docs/scenarios.md: ~45 s a week against ~80 s for two
# runs, both mixes side by side); a week is skipped once all are scored. Several: AGAINST="DIR2 DIR3" with
# AGAINST_OUT="OUT2 OUT3" (space-separated, in the same order; paths without spaces).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
folder=${1:?generated env folder}; seed_start=${2:?first seed}; out=${3:?output folder}; shift 3
python=${PYTHON:-.venv/bin/python}
submissions=("${SUBMISSION:-submission}"); outs=("$out")
if [ -n "${AGAINST:-}" ]; then
  read -ra against <<< "$AGAINST"
  read -ra against_out <<< "${AGAINST_OUT:?AGAINST needs AGAINST_OUT, the folders of their JSONs}"
  if [ ${#against[@]} != ${#against_out[@]} ]; then
    echo "evaluate_weeks.sh: AGAINST names ${#against[@]} folder(s) and AGAINST_OUT ${#against_out[@]}: one each" >&2
    exit 2
  fi
  submissions+=("${against[@]}"); outs+=("${against_out[@]}")
fi
mapfile -t weeks < <(ls "$folder/chronics" | grep -v '^\.' | sort)
indices=("$@")
[ ${#indices[@]} -gt 0 ] || indices=("${!weeks[@]}")
mkdir -p "${outs[@]}"
for i in "${indices[@]}"; do
  week=${weeks[$i]}
  jsons=(); for o in "${outs[@]}"; do jsons+=("$o/$week.json"); done
  done_all=1; for j in "${jsons[@]}"; do [ -f "$j" ] || done_all=0; done
  [ $done_all = 1 ] && continue
  one="$out/envs/$week"  # the folder's files with this one week (hard links: no copy of the data)
  rm -rf "$one" && mkdir -p "$one/chronics"
  find "$folder" -maxdepth 1 -type f -exec ln {} "$one/" \;
  cp -al "$folder/chronics/$week" "$one/chronics/$week"
  tmps=(); for j in "${jsons[@]}"; do tmps+=("$j.tmp"); done
  "$python" evaluate.py --submission "${submissions[@]}" --env "$one" --seeds $((seed_start + i)) \
    --json "${tmps[@]}" > "$out/$week.log" 2>&1
  for j in "${jsons[@]}"; do mv "$j.tmp" "$j"; done
  rm -rf "$one"
done
