#!/usr/bin/env bash
# Per-joint RMS of the estimator's tau_ext (N·m) on the moving rows (max |qd| > 0.01 rad/s) of
# a free-motion recording: with no contact that is the model's joint-torque residual as the
# estimator sees it (after its filter). Pair with scripts/ur5_real.sh's outputs, e.g.
#   OUT=/tmp/u scripts/ur5_real.sh && scripts/ur5_joint_residuals.sh DATA/test.csv /tmp/u/test.csv
# Usage: scripts/ur5_joint_residuals.sh RECORDING.csv ESTIMATE.csv   → "j1 … j6"
set -euo pipefail
[ $# -eq 2 ] || { echo "usage: $0 RECORDING.csv ESTIMATE.csv" >&2; exit 2; }
paste -d, "$1" "$2" | awk -F, '
  NR == 1 { for (i = 1; i <= NF; i++) c[$i] = i
            if (!("qd_6" in c) || !("tau_ext_6" in c)) { print "need qd_1..6 in the recording and tau_ext_1..6 in the estimate" > "/dev/stderr"; exit 2 }
            next }
  { m = 0; for (j = 1; j <= 6; j++) { q = $c["qd_" j]; if (q < 0) q = -q; if (q > m) m = q }
    if (m > 0.01) { n++; for (j = 1; j <= 6; j++) { t = $c["tau_ext_" j]; s[j] += t * t } } }
  END { if (!n) { print "no moving rows" > "/dev/stderr"; exit 1 }
        for (j = 1; j <= 6; j++) printf "%6.2f ", sqrt(s[j] / n); printf "\n" }'
