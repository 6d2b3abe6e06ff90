#!/usr/bin/env bash
# The real UR5 (shared/data/ur5-ntnu) with a tune/check split, as a proxy for the held-back
# recordings of issue 3: identify on the TUNE free-motion files only, then estimate every
# file with `momentum` (defaults, stiction dead-zone on) and score |F| against the reference
# — the F/T sensor on the F/T file, zero on the free-motion files (no contact) — separately
# while the arm moves (max |qd| > 0.01 rad/s) and while it stands still, next to UR's own
# estimate (vendor_*) on the same rows. Both sides tared over the first 20 samples, as the
# data README does. Prints one row per file; CHECK rows were not used for identification.
#
# Usage: scripts/ur5_real.sh [ESTIMATE FLAGS...]   (e.g. --stiction-band 0 to switch it off)
# Env:   WRENCHFLOW the binary [default: $CARGO_TARGET_DIR/debug/wrenchflow or target/debug/wrenchflow]
#        DATA       the data dir [default: /work/shared/data]
#        OUT        scratch dir  [default: a fresh temp dir]
#        PARAMS     use these params instead of identifying on the TUNE split
#        IDENTIFY_EXTRA extra flags for `wrenchflow identify` (word-split)
set -euo pipefail

. "$(dirname "${BASH_SOURCE[0]}")/ur5_common.sh"
out="${OUT:-$(mktemp -d)}"
mkdir -p "$out"

tune=(movement_no1 movement_no2 movement_no4_acc movement_no5_acc_slow_no_disturbance
      movement_no6_acc_slow_verify_model movement_no8_singularity_free_1)
check=(movement_no7_acc_slow_verify_model_short movement_no9_singularity_free_nodist test
       movement_no10_standstill_forcesensor_fx)

params="${PARAMS:-}"
if [ -z "$params" ]; then
  params="$out/params_tune.toml"
  inputs=(); for f in "${tune[@]}"; do inputs+=("$data/$f.csv"); done
  # The options of the shipped services/core/robots/ur5_ntnu_params.toml (see its header);
  # an option also given in IDENTIFY_EXTRA takes the value given there.
  declare -A opt=([--velocity-scale]=0.06 [--velocity-timing]=at-sample [--torque-lag]=0.003 [--breakaway-distance]=0.02)
  extra=(${IDENTIFY_EXTRA:-})
  for ((i = 0; i < ${#extra[@]}; i++)); do [ -n "${opt[${extra[i]}]+x}" ] && unset "opt[${extra[i]}]"; done
  shipped=(); for k in "${!opt[@]}"; do shipped+=("$k" "${opt[$k]}"); done
  "$bin" identify --robot ur5 --input "${inputs[@]}" --fix-gains 1,2,3,4,5,6 --no-payload \
    --fit-bodies --body-prior 0.5,0.1,1.0 --fit-armature --sigma-from-estimate "${shipped[@]}" "${extra[@]}" -o "$params" >"$out/identify.log"
fi

score() {  # input estimate -> "moving_ours moving_ur still_ours still_ur n_moving n_still"
  paste -d, "$1" "$2" | awk -F, '
    NR == 1 { for (i = 1; i <= NF; i++) c[$i] = i; ft = ("ft_fx" in c); next }
    { k = NR - 1
      for (a = 0; a < 3; a++) { ax = substr("xyz", a + 1, 1)
        e[k, a] = $c["fext_f" ax]; v[k, a] = $c["vendor_f" ax]; s[k, a] = ft ? $c["ft_f" ax] : 0 }
      m = 0; for (j = 1; j <= 6; j++) { q = $c["qd_" j]; if (q < 0) q = -q; if (q > m) m = q }
      mv[k] = (m > 0.01); n = k }
    END {
      for (a = 0; a < 3; a++) { te[a] = tv[a] = ts[a] = 0
        for (k = 1; k <= 20 && k <= n; k++) { te[a] += e[k, a]; tv[a] += v[k, a]; ts[a] += s[k, a] }
        te[a] /= (k - 1); tv[a] /= (k - 1); ts[a] /= (k - 1) }
      for (k = 1; k <= n; k++) {
        fe = fv = fs = 0
        for (a = 0; a < 3; a++) { fe += (e[k, a] - te[a])^2; fv += (v[k, a] - tv[a])^2; fs += (s[k, a] - ts[a])^2 }
        fe = sqrt(fe); fv = sqrt(fv); fs = sqrt(fs); g = mv[k]
        se[g] += (fe - fs)^2; sv[g] += (fv - fs)^2; cnt[g]++ }
      r = ""
      for (g = 1; g >= 0; g--) r = r sprintf(" %8s %8s", cnt[g] ? sprintf("%.2f", sqrt(se[g] / cnt[g])) : "-", cnt[g] ? sprintf("%.2f", sqrt(sv[g] / cnt[g])) : "-")
      printf "%s %7d %7d\n", r, cnt[1], cnt[0] }'
}

printf '%-6s %-44s %8s %8s %8s %8s %7s %7s\n' split file 'mov[N]' 'movUR' 'still[N]' 'stillUR' 'n_mov' 'n_still'
for split in tune check; do
  declare -n list="$split"
  for f in "${list[@]}"; do
    "$bin" estimate --robot ur5 --params "$params" --input "$data/$f.csv" -o "$out/$f.csv" "$@" >/dev/null 2>>"$out/estimate.log"
    printf '%-6s %-44s%s\n' "$split" "$f" "$(score "$data/$f.csv" "$out/$f.csv")"
  done
done
echo "params: $params; outputs: $out"
