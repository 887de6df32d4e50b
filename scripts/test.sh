#!/usr/bin/env bash
# The whole test suite: Rust (fmt, clippy, cargo test) and Python (ruff, mypy, the stub check,
# pytest). Installs what it needs from the project's own files; run from anywhere.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== install: twmr (builds the Rust extension from source) with its test extras"
python3 -m pip install --quiet --disable-pip-version-check -e ".[test]"

echo "== rust: fmt, clippy, tests"
cargo fmt --all --check
cargo clippy --workspace --all-targets --quiet -- -D warnings
cargo test --workspace --quiet

echo "== firmware for the MCU: board ports and no_std crates for thumbv6m-none-eabi (installs Debian's toolchain under CI)"
bash firmware-bridge/boards/build.sh

echo "== python: ruff, mypy, stub check"
python3 -m ruff check python tests benches
python3 -m ruff format --check python tests benches
python3 -m mypy python/twmr
python3 -m mypy.stubtest twmr._core

echo "== python: pytest"
# pytest exits 5 when it collects nothing; set -e turns that (like any failure) into a red run
python3 -m pytest -q -p no:cacheprovider tests
