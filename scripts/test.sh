#!/usr/bin/env bash
# The whole test suite: Rust (fmt, clippy, cargo test) and Python (ruff, mypy, the stub check,
# pytest). Installs what it needs from the project's own files; run from anywhere.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$SECONDS
# each phase says when it starts, in seconds since the start of the run
phase() { echo "== [$((SECONDS - start)) s] $*"; }

# the teleop test drives `twmr run --teleop` in a terminal as a person would: tmux
if ! command -v tmux >/dev/null 2>&1; then
    if [ "${CI:-}" = "true" ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        phase "install: Debian's tmux for the terminal teleop test"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq tmux >/dev/null
    else
        echo "== tmux is missing and this is not CI as root: install it (apt-get install tmux)" \
            "or the terminal teleop test fails"
    fi
fi

# The firmware build (with, under CI, Debian's toolchain and QEMU installed: mostly downloads
# and unpacking) runs beside the install and the Rust phase, which keep the CPU busy; its own
# target directory (target/mcu) shares no lock with theirs. Its output is shown when it is
# waited for, before the Python checks (the PIL tests need its ELF).
phase "firmware for the MCU: board ports and no_std crates for thumbv6m-none-eabi (installs Debian's toolchain under CI), in the background"
fw_log=$(mktemp)
bash firmware-bridge/boards/build.sh >"$fw_log" 2>&1 &
fw_pid=$!
trap 'kill "$fw_pid" 2>/dev/null || true; rm -f "$fw_log"' EXIT

phase "install: twmr (builds the Rust extension from source) with its test extras"
python3 -m pip install --quiet --disable-pip-version-check -e ".[test]"

phase "rust: fmt, clippy, tests"
cargo fmt --all --check
cargo clippy --workspace --all-targets --quiet -- -D warnings
cargo test --workspace --quiet

phase "firmware for the MCU: waiting for the background build"
fw_status=0
wait "$fw_pid" || fw_status=$?
cat "$fw_log"
if [ "$fw_status" != 0 ]; then
    echo "== the firmware build failed (exit $fw_status)"
    exit "$fw_status"
fi

phase "python: ruff, mypy, stub check"
python3 -m ruff check python tests benches
python3 -m ruff format --check python tests benches
python3 -m mypy python/twmr
python3 -m mypy.stubtest twmr._core

phase "python: pytest"
# pytest exits 5 when it collects nothing; set -e turns that (like any failure) into a red run
python3 -m pytest -q -p no:cacheprovider --durations=25 tests
phase "done"
