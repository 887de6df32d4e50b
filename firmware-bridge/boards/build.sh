#!/usr/bin/env bash
# Builds the firmware for a real chip: every board port in firmware-bridge/boards/*/, and with it
# the no_std crates firmware-bridge, ismc-core, ismc-proto and m0-float (the boards' f64 soft
# float), for thumbv6m-none-eabi (ARMv6-M, the RP2040's Cortex-M0+). Prints each board's flash and RAM use and fails when they exceed
# the chip's (the board's memory.x).
#
# The toolchain, the first that is present:
#   1. rustup with the target installed (rustup target add thumbv6m-none-eabi);
#   2. Debian's rustc-web + rust-web-src + lld: the standard library's source lets cargo build
#      `core` for the target (-Z build-std, with RUSTC_BOOTSTRAP=1), and ld.lld links it;
#   3. under CI (CI=true, as root, with apt-get), step 2's packages are installed first.
# With none of them it says so and exits 0, so a laptop without an embedded toolchain can still
# run the test suite.
#
# The processor-in-the-loop tests (tests/test_pil.py) run the qemu-m0 board's ELF under
# qemu-system-arm: under CI (CI=true, as root, with apt-get) it is installed here too; elsewhere
# a missing QEMU is reported and left to you (apt-get install qemu-system-arm).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
target=thumbv6m-none-eabi
export CARGO_TARGET_DIR="$root/target/mcu"

ci_root_apt() {
    [ "${CI:-}" = "true" ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1
}

apt_updated=""
apt_install() {
    if [ -z "$apt_updated" ]; then
        apt-get update -qq
        apt_updated=1
    fi
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
}

if command -v qemu-system-arm >/dev/null 2>&1; then
    echo "PIL: $(qemu-system-arm --version | head -1)"
elif ci_root_apt; then
    echo "installing Debian's qemu-system-arm for the processor-in-the-loop tests"
    apt_install qemu-system-arm
else
    echo "skipped installing qemu-system-arm (not CI as root): the PIL tests need it" \
        "(apt-get install qemu-system-arm)"
fi

debian_ready() {
    [ -x /usr/bin/rustc ] && command -v ld.lld >/dev/null 2>&1 &&
        [ -d "$(/usr/bin/rustc --print sysroot)/lib/rustlib/src/rust/library/core" ]
}

mode=""
if command -v rustup >/dev/null 2>&1 && rustup target list --installed 2>/dev/null | grep -qx "$target"; then
    mode=rustup
elif debian_ready; then
    mode=debian
elif ci_root_apt; then
    echo "installing Debian's rustc-web, rust-web-src and lld for the $target build"
    apt_install rustc-web rust-web-src lld
    debian_ready && mode=debian
fi

if [ -z "$mode" ]; then
    echo "skipped the MCU builds: no no_std toolchain for $target (rustup target add $target," \
        "or apt-get install rustc-web rust-web-src lld)"
    exit 0
fi

build=(cargo build --release --quiet)
if [ "$mode" = debian ]; then
    export RUSTC=/usr/bin/rustc RUSTC_BOOTSTRAP=1
    export CARGO_TARGET_THUMBV6M_NONE_EABI_LINKER=ld.lld
    build+=(-Z build-std=core -Z build-std-features=compiler-builtins-mem)
    echo "MCU builds with $(/usr/bin/rustc --version), core built from source, ld.lld"
else
    echo "MCU builds with rustup's $target target"
fi

# The no_std crates (ismc-core, ismc-proto, firmware-bridge, m0-float) are compiled for the chip
# by the boards, with their default features, as the boards' dependencies: a separate build of
# them here cost as much again (mostly `core`) and showed nothing more.
status=0
for board in "$here"/*/; do
    [ -f "$board/Cargo.toml" ] || continue
    name=$(sed -n 's/^name = "\(.*\)"/\1/p' "$board/Cargo.toml" | head -1)
    echo "-- board $(basename "$board") ($name)"
    (cd "$board" && "${build[@]}")
    elf="$CARGO_TARGET_DIR/$target/release/$name"
    python3 "$here/elf_size.py" "$elf" "$board/memory.x" || status=1
done
exit $status
