#!/usr/bin/env bash
# False stops on the real UR5's free-motion recordings: `wrenchflow estimate` with the
# shipped params (defaults otherwise, or the flags given), then the number of collision
# events — rising edges of the `collision` column, i.e. the safety monitor's default rule
# (35 N for 10 ms) — per file, next to UR's own estimate (vendor_*, tared over the first 20
# samples) under the same rule. None of these files has a contact: every event is false.
#
# Usage: scripts/ur5_false_stops.sh [ESTIMATE FLAGS...]   (e.g. --wrench-prior off)
# Env:   WRENCHFLOW the binary [default: target/debug/wrenchflow]
#        DATA       the data dir [default: /work/shared/data]
#        PARAMS     params file [default: services/core/robots/ur5_ntnu_params.toml]
set -euo pipefail

. "$(dirname "${BASH_SOURCE[0]}")/ur5_common.sh"
params="${PARAMS:-$here/services/core/robots/ur5_ntnu_params.toml}"
out="$(mktemp -d)"

files=(movement_no1 movement_no2 movement_no4_acc movement_no5_acc_slow_no_disturbance
       movement_no6_acc_slow_verify_model movement_no7_acc_slow_verify_model_short
       movement_no8_singularity_free_1 movement_no9_singularity_free_nodist test)
printf '%-40s %6s %6s\n' file ours UR
tot=0; totur=0
for f in "${files[@]}"; do
  "$bin" estimate --robot ur5 --params "$params" --input "$data/$f.csv" -o "$out/$f.csv" "$@" >/dev/null 2>"$out/$f.log" \
    || { cat "$out/$f.log" >&2; exit 1; }
  ours=$(awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) if ($i == "collision") c = i; next }
                  { if ($c == 1 && prev != 1) n++; prev = $c } END { print n + 0 }' "$out/$f.csv")
  # UR's own: |vendor F| (tared) above 35 N for at least 10 ms, one event per excursion.
  ur=$(awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) c[$i] = i; next }
       { k++; t = $c["t"]; x = $c["vendor_fx"]; y = $c["vendor_fy"]; z = $c["vendor_fz"]
         if (k <= 20) { sx += x; sy += y; sz += z; if (k == 20) { sx /= 20; sy /= 20; sz /= 20 } }
         if (k < 20) next
         f = sqrt((x - sx)^2 + (y - sy)^2 + (z - sz)^2)
         if (f > 35) { if (start == "") { start = t; flagged = 0 } if (!flagged && t - start >= 0.010) { n++; flagged = 1 } }
         else start = "" }
       END { print n + 0 }' "$data/$f.csv")
  printf '%-40s %6d %6d\n' "$f" "$ours" "$ur"
  tot=$((tot + ours)); totur=$((totur + ur))
done
printf '%-40s %6d %6d\n' total "$tot" "$totur"
rm -rf "$out"
