#!/usr/bin/env bash
# Installs what a fresh machine of this project's kind lacks. Idempotent.
# The Rust toolchain is expected (rustup); protobuf is compiled by the pure-Rust `protox`
# crate, so no protoc is needed. The Python example compiles it with grpcio-tools' own.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v cargo >/dev/null; then
  echo "setup: cargo not found; install Rust with rustup first" >&2
  exit 1
fi
# Fetch every crate up front so the build step fails early and clearly when offline.
cargo fetch --locked 2>/dev/null || cargo fetch

# The remote-monitoring tests: Debian's chromium (tests/dashboard.rs drives it headless
# over the DevTools protocol) and the Python example's packages (tests/python_subscriber.rs).
if ! command -v chromium >/dev/null && [ ! -x /usr/bin/chromium ]; then
  if command -v apt-get >/dev/null; then
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
  else
    echo "setup: chromium not found and no apt-get; install Chromium for the dashboard test" >&2
    exit 1
  fi
fi
PY="${WRENCHFLOW_PYTHON:-python3}"
if ! "$PY" -c "import zenoh, grpc_tools, google.protobuf" 2>/dev/null; then
  PKGS=("eclipse-zenoh==1.10.*" "grpcio-tools==1.86.*" "protobuf")
  # A Debian-managed Python refuses plain pip installs (PEP 668); pyenv's does not.
  "$PY" -m pip install --quiet "${PKGS[@]}" 2>/dev/null \
    || "$PY" -m pip install --quiet --break-system-packages "${PKGS[@]}"
fi
# The RTDE test server's check (tests/ur_rtde.rs): SDU's ur_rtde client, a wheel on PyPI.
if ! "$PY" -c "import rtde_receive, dashboard_client" 2>/dev/null; then
  "$PY" -m pip install --quiet "ur_rtde==1.6.*" 2>/dev/null \
    || "$PY" -m pip install --quiet --break-system-packages "ur_rtde==1.6.*"
fi
echo "setup: ok"
