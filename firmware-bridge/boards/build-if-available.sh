#!/usr/bin/env sh
# Builds boards/rp-pico only when the thumbv6m-none-eabi target is installed; otherwise skips
# (exit 0), so CI without the embedded toolchain stays green.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
if command -v rustup >/dev/null 2>&1 && rustup target list --installed | grep -qx 'thumbv6m-none-eabi'; then
    cd "$here/rp-pico"
    exec cargo build --release "$@"
else
    echo "skipped boards/rp-pico: target thumbv6m-none-eabi not installed (rustup target add thumbv6m-none-eabi)"
    exit 0
fi
