#!/usr/bin/env bash
# Chooses the NTNU UR5's torque lag (`identify --torque-lag`, drive/align.rs) on the TUNE
# split of scripts/ur5_real.sh only: for each candidate lag it identifies on the tune files
# with that lag, estimates every file with `momentum` (defaults), and prints the tune
# criterion — the RMS over the tune files of their |F| RMSE while moving (free motion, so
# every newton is error) — next to each CHECK file's moving |F| RMSE, which take no part in
# the choice. The lag with the smallest criterion is printed last.
#
# Usage: scripts/ur5_torque_lag.sh [LAG_S...]   [default: 0 0.002 0.004 0.006 0.008 0.010]
# Env:   as scripts/ur5_real.sh (WRENCHFLOW, DATA); OUT scratch dir [default: a temp dir]
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${OUT:-$(mktemp -d)}"; mkdir -p "$out"
lags=("$@"); [ ${#lags[@]} -gt 0 ] || lags=(0 0.002 0.004 0.006 0.008 0.010)
best=""; best_c=""
printf '%-8s %10s   %s\n' lag_s tune_crit 'check moving |F| RMSE (no7 no9_nodist test F/T file)'
for lag in "${lags[@]}"; do
  IDENTIFY_EXTRA="${IDENTIFY_EXTRA:-} --torque-lag $lag" OUT="$out/lag_$lag" "$here/scripts/ur5_real.sh" >"$out/lag_$lag.txt"
  crit=$(awk '$1 == "tune" { s += $3 * $3; n++ } END { printf "%.3f", sqrt(s / n) }' "$out/lag_$lag.txt")
  check=$(awk '$1 == "check" { printf "%s ", $3 }' "$out/lag_$lag.txt")
  printf '%-8s %10s   %s\n' "$lag" "$crit" "$check"
  if [ -z "$best" ] || awk -v a="$crit" -v b="$best_c" 'BEGIN { exit !(a < b) }'; then best="$lag"; best_c="$crit"; fi
done
echo "chosen on the tune split: --torque-lag $best (criterion $best_c N); outputs: $out"
