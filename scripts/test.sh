#!/usr/bin/env bash
# Run every test: the Rust workspace (cargo) and the Python suite (pytest).
# Installs first (scripts/setup.sh), so it works from a clean clone.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/setup.sh
# --release: shares the optimised dependency builds with the estimator binary (the zenoh
# crate is the slowest thing to compile), and the numerical tests run much faster.
cargo test --workspace --release --locked
# pytest exits 5 when it collects nothing: that is a failure here too.
.venv/bin/python -m pytest "$@"
