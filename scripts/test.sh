#!/usr/bin/env bash
# Run every test and every check: formatting, lints, types, stubs, the Rust workspace
# (cargo) and the Python suite (pytest). Installs first (scripts/setup.sh), so it works
# from a clean clone. Any failing step fails the script.
#
# Fast loop while editing Python: `.venv/bin/python -m pytest -m "not slow"` (about 80 s).
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n== %s\n' "$*"; }

step "cargo fmt --check"
cargo fmt --all --check

step "install (scripts/setup.sh)"
bash scripts/setup.sh

# --release everywhere: clippy and the tests share the optimised dependency builds with the
# estimator binary (the zenoh crate is the slowest thing to compile), and the numerical tests
# run much faster.
step "cargo clippy (-D warnings)"
cargo clippy --workspace --all-targets --release --locked -- -D warnings

step "cargo doc (broken intra-doc links are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc -p relnav-core --no-deps --release --locked

step "cargo test"
cargo test --workspace --release --locked

step "mypy"
.venv/bin/python -m mypy

step "stubtest (sim/relnav/_relnav.pyi against the built extension)"
.venv/bin/python -m mypy.stubtest relnav._relnav

step "pytest"
# pytest exits 5 when it collects nothing: that is a failure here too.
.venv/bin/python -m pytest "$@"
