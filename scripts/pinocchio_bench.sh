#!/usr/bin/env bash
# The dynamics algorithms against Pinocchio 3.x (C++), in one run on this machine.
#
#   scripts/pinocchio_bench.sh [ROUNDS]        (default 3)
#
# Each round runs Pinocchio's side (services/core/benches/pinocchio.cpp: the same URDFs,
# the same pool of random states, one call per iteration, the median of 41 batches) and then
# ours (the criterion bench `dynamics`), alternating, because this VM's speed comes in bursts.
# Prints per robot and algorithm the median over rounds of each side's per-call median, and
# the median and range of ours over Pinocchio's within a round. Pinocchio comes from PyPI's
# `pin` wheels (C++ headers and libraries under site-packages/cmeel.prefix); the C++ is built
# like our release code (-O3, no -march).
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS="${1:-3}"
PY="${WRENCHFLOW_PYTHON:-python3}"

# pin 3.9's libraries link urdfdom 4 and tinyxml2 10; pip's resolver picks newer ones.
PKGS=("pin==3.9.*" "cmeel-urdfdom==4.*" "cmeel-tinyxml2==10.*" "cmeel-eigen==3.4.*")
PREFIX="$("$PY" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")/cmeel.prefix"
if [ ! -f "$PREFIX/include/pinocchio/algorithm/crba.hpp" ] || [ ! -d "$PREFIX/include/eigen3" ] \
  || [ ! -e "$PREFIX/lib/liburdfdom_model.so.4.0" ]; then
  "$PY" -m pip install --quiet "${PKGS[@]}" 2>/dev/null \
    || "$PY" -m pip install --quiet --break-system-packages "${PKGS[@]}"
fi

OUT=target/pinocchio-bench
mkdir -p "$OUT"
BIN="$OUT/pinocchio_bench"
SRC=services/core/benches/pinocchio.cpp
if [ ! -x "$BIN" ] || [ "$SRC" -nt "$BIN" ]; then
  echo "building $BIN (a few minutes: Pinocchio is templates)" >&2
  "${CXX:-g++}" -O3 -DNDEBUG -std=c++17 -I"$PREFIX/include" -I"$PREFIX/include/eigen3" "$SRC" \
    -L"$PREFIX/lib" -lpinocchio_parsers -lpinocchio_default -Wl,-rpath,"$PREFIX/lib" -o "$BIN"
fi

URDFS=services/core/robots
: > "$OUT/pinocchio.txt"
: > "$OUT/ours.txt"
for r in $(seq 1 "$ROUNDS"); do
  echo "round $r/$ROUNDS: pinocchio" >&2
  "$BIN" ur5 "$URDFS/ur5_robot.urdf" tool0 | sed "s/^/$r /" >> "$OUT/pinocchio.txt"
  "$BIN" panda "$URDFS/panda_arm_hand.urdf" panda_hand_tcp | sed "s/^/$r /" >> "$OUT/pinocchio.txt"
  echo "round $r/$ROUNDS: ours (criterion)" >&2
  cargo bench -q -p wrenchflow-core --bench dynamics -- --warm-up-time 1 --measurement-time 3 >/dev/null 2>&1
  for robot in ur5 panda; do
    for alg in rnea crba coriolis_matrix forward_dynamics aba frame_jacobian; do
      est="target/criterion/$robot/$alg/new/estimates.json"
      ns=$("$PY" -c "import json,sys; print(round(json.load(open(sys.argv[1]))['median']['point_estimate'], 1))" "$est")
      echo "$r $robot $alg $ns" >> "$OUT/ours.txt"
    done
  done
done

"$PY" - "$OUT/ours.txt" "$OUT/pinocchio.txt" "$ROUNDS" <<'EOF'
import statistics, sys
ours, pin = {}, {}
for line in open(sys.argv[1]):
    r, robot, alg, ns = line.split()
    ours[(int(r), robot, alg)] = float(ns)
for line in open(sys.argv[2]):
    r, robot, alg, med, _best = line.split()
    pin[(int(r), robot, alg)] = float(med)
rounds = range(1, int(sys.argv[3]) + 1)
# Ours <-> Pinocchio's: forward dynamics is CRBA + Cholesky here, ABA there; Pinocchio's CRBA
# fills the upper triangle (crba_full: and the copy to the lower one, what ours returns).
pairs = [("rnea", "rnea"), ("crba", "crba"), ("crba", "crba_world"), ("crba", "crba_full"),
         ("coriolis_matrix", "coriolis_matrix"), ("forward_dynamics", "aba"), ("aba", "aba"),
         ("frame_jacobian", "frame_jacobian")]
# The ratio is taken within each round (the two sides minutes apart, not tens of minutes),
# then its median and range over the rounds.
print(f"ns per call, median over {len(rounds)} alternating rounds; ours/pin: the median (min-max) of each round's ratio")
print(f"{'robot':6} {'ours':17} {'ns':>8} {'pinocchio':16} {'ns':>8} {'ours/pin':>8}  range")
for robot in ("ur5", "panda"):
    for a, b in pairs:
        o = [ours[(r, robot, a)] for r in rounds]
        p = [pin[(r, robot, b)] for r in rounds]
        ratios = [x / y for x, y in zip(o, p)]
        print(f"{robot:6} {a:17} {statistics.median(o):8.1f} {b:16} {statistics.median(p):8.1f} "
              f"{statistics.median(ratios):8.2f}  {min(ratios):.2f}-{max(ratios):.2f}")
EOF
