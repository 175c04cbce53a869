#!/usr/bin/env bash
# Install everything relnav needs into ./.venv and build the Rust parts. Idempotent.
# Needs only what this kind of machine has: python3 (3.11+), cargo, and the package
# registries (PyPI, crates.io).
set -euo pipefail
cd "$(dirname "$0")/.."

if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
# The extension (relnav._relnav) is built by maturin through pip; editable, so sim/ edits
# take effect without reinstalling (Rust edits need this script again).
.venv/bin/python -m pip install --quiet -e ".[dev]"

# The estimator binary (Zenoh) is a separate release build, kept out of the extension.
if [ -d rust/relnav-estimator ]; then
  cargo build --release --locked -p relnav-estimator -p relnav-loadgen
fi
# Debian's chromium, headless, for the report's browser test (scripts/install_chromium.sh).
bash scripts/install_chromium.sh
echo "relnav installed in $(pwd)/.venv"
