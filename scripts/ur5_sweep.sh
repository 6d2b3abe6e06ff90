#!/usr/bin/env bash
# Sweeps one `wrenchflow identify` option on the NTNU UR5 with the tune/check split of
# scripts/ur5_real.sh: for each value it identifies on the TUNE files only (the shipped
# params' options plus FLAG VALUE), estimates every file with `momentum` (defaults), and
# prints two tune criteria — the RMS over the tune files of their moving |F| RMSE (free
# motion: every newton is error) and the tune files' false stops at the default rule
# (scripts/ur5_false_stops.sh) — next to each CHECK file's moving |F| RMSE and the check
# files' false stops, which take no part in a choice.
#
# Usage: scripts/ur5_sweep.sh FLAG VALUE...   e.g. scripts/ur5_sweep.sh --torque-lag 0 0.002 0.004
# Env:   as scripts/ur5_real.sh (WRENCHFLOW, DATA, IDENTIFY_EXTRA); OUT scratch dir [default: a temp dir]
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
[ $# -ge 2 ] || { sed -n '2,12p' "$0" >&2; exit 2; }
flag="$1"; shift
out="${OUT:-$(mktemp -d)}"; mkdir -p "$out"
tune_re='^movement_no(1|2|4_acc|5_acc_slow_no_disturbance|6_acc_slow_verify_model|8_singularity_free_1) '
printf '%-10s %10s %8s   %s\n' "$flag" tune_rms tune_fs 'check: moving |F| RMSE (no7 no9_nodist test F/T file), false stops'
for v in "$@"; do
  d="$out/$v"
  IDENTIFY_EXTRA="${IDENTIFY_EXTRA:-} $flag $v" OUT="$d" "$here/scripts/ur5_real.sh" >"$d.txt"
  PARAMS="$d/params_tune.toml" "$here/scripts/ur5_false_stops.sh" >"$d.fs.txt"
  crit=$(awk '$1 == "tune" { s += $3 * $3; n++ } END { printf "%.3f", sqrt(s / n) }' "$d.txt")
  check=$(awk '$1 == "check" { printf "%s ", $3 }' "$d.txt")
  fs_tune=$(grep -E "$tune_re" "$d.fs.txt" | awk '{ s += $2 } END { print s + 0 }')
  fs_check=$(grep -vE "$tune_re|^file|^total" "$d.fs.txt" | awk '{ s += $2 } END { print s + 0 }')
  printf '%-10s %10s %8s   %s %s\n' "$v" "$crit" "$fs_tune" "$check" "$fs_check"
done
echo "outputs: $out"
