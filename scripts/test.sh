#!/usr/bin/env bash
# The whole test suite: Rust (fmt, clippy, cargo test) and Python (ruff, mypy, the stub check,
# pytest). Installs what it needs from the project's own files; run from anywhere. The firmware
# build and the Rust builds run in the background (below); a failure in either fails the run.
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

# Background work: the firmware build and, after the install, the Rust builds. Each chain runs in
# its own process group (setsid), so that the exit trap stops it and its cargo and rustc children
# whatever way this script ends.
bg_pids=()
bg_logs=()
cleanup() {
    for pid in "${bg_pids[@]}"; do kill -- "-$pid" 2>/dev/null || true; done
    for log in "${bg_logs[@]}"; do rm -f "$log"; done
}
trap cleanup EXIT
# a signal ends the run through `exit`, so the EXIT trap stops the background work too
trap 'exit 130' INT
trap 'exit 143' TERM
# wait_for NAME PID LOG: wait for a background chain, show what it printed, stop on its failure
wait_for() {
    local status=0
    wait "$2" || status=$?
    cat "$3"
    if [ "$status" != 0 ]; then
        echo "== $1 failed (exit $status)"
        exit "$status"
    fi
}

# The firmware build (with, under CI, Debian's toolchain and QEMU installed: mostly downloads
# and unpacking) runs beside the install, which keeps the CPU busy; its own target directory
# (target/mcu) shares no lock with the others. When it ends it writes its exit status to
# $fw_status, which the tests that need the firmware (the PIL tests and the benchmark commands,
# run last by tests/conftest.py) wait for: pytest starts without it.
phase "firmware for the MCU: board ports and no_std crates for thumbv6m-none-eabi (installs Debian's toolchain under CI), in the background"
fw_log=$(mktemp)
fw_status=$(mktemp -u)
bg_logs+=("$fw_log" "$fw_status" "$fw_status.part")
setsid bash -c 'status=0; bash firmware-bridge/boards/build.sh || status=$?
    echo "$status" >"$1.part" && mv "$1.part" "$1"; exit "$status"' fw "$fw_status" \
    >"$fw_log" 2>&1 &
fw_pid=$!
bg_pids+=("$fw_pid")
export TWMR_FIRMWARE_BUILD_STATUS="$fw_status"

phase "install: twmr (builds the Rust extension from source) with its test extras"
python3 -m pip install --quiet --disable-pip-version-check -e ".[test]"
# from here on the firmware build shares the CPU with the checks and pytest: at nice 19, and
# idle I/O priority, the scheduler gives way to pytest's real-time tests, as for the Rust builds
renice -n 19 -g "$fw_pid" >/dev/null 2>&1 || true
ionice -c 3 -P "$fw_pid" >/dev/null 2>&1 || true

# The Rust builds (the benchmark binary that the benchmark-command test runs, clippy, the test
# binaries) take minutes of CPU and no wall clock of their own: at nice 19 they use the CPU that
# the Python checks and pytest leave idle (much of pytest waits on real-time clocks), and the
# scheduler gives way to pytest's real-time tests at once. The Rust tests themselves run at
# normal priority after pytest, when their binaries are built.
phase "rust: fmt; then, in the background at nice 19, the benchmark binary, clippy and the test binaries"
cargo fmt --all --check
rust_log=$(mktemp)
bg_logs+=("$rust_log")
setsid nice -n 19 bash -c '
    set -e
    cargo build --release --quiet -p ismc-bench
    cargo clippy --workspace --all-targets --quiet -- -D warnings
    cargo test --workspace --quiet --no-run
' >"$rust_log" 2>&1 &
rust_pid=$!
bg_pids+=("$rust_pid")

phase "python: ruff, mypy, stub check"
python3 -m ruff check python tests benches
python3 -m ruff format --check python tests benches
python3 -m mypy python/twmr
python3 -m mypy.stubtest twmr._core

# One pytest: the tests marked `realtime` (conftest.py) run at normal priority among the others.
# Run beside the CPU-bound rest in a second pytest at nice 19, the whole run took 692 s against
# 741 s on one VM (the CPU was busy throughout either way), and a real-time test saw a 106 ms gap
# in a robot's frames: not worth the flake.
phase "python: pytest (the firmware's tests last, once its background build has ended)"
# pytest exits 5 when it collects nothing: that, like any failure, makes the run red (below,
# once the firmware build's log, which a failing PIL test points to, has been shown)
pytest_status=0
python3 -m pytest -q -p no:cacheprovider --durations=25 tests || pytest_status=$?

phase "firmware for the MCU: the background build's log and status"
wait_for "the firmware build" "$fw_pid" "$fw_log"
if [ "$pytest_status" != 0 ]; then
    echo "== pytest failed (exit $pytest_status)"
    exit "$pytest_status"
fi

phase "rust: waiting for the background builds (benchmark binary, clippy -D warnings, test binaries)"
wait_for "a Rust build or clippy" "$rust_pid" "$rust_log"
phase "rust: tests"
cargo test --workspace --quiet
phase "done"
