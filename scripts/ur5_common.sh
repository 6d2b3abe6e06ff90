# Sourced by scripts/ur5_*.sh: the repository root, the wrenchflow binary and the NTNU UR5
# data folder, from WRENCHFLOW [default: $CARGO_TARGET_DIR/debug/wrenchflow or
# target/debug/wrenchflow] and DATA [default: /work/shared/data].
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="${WRENCHFLOW:-${CARGO_TARGET_DIR:-$here/target}/debug/wrenchflow}"
data="${DATA:-/work/shared/data}/ur5-ntnu"
[ -x "$bin" ] || { echo "$(basename "$0"): no binary at $bin (cargo build -p wrenchflow)" >&2; exit 2; }
