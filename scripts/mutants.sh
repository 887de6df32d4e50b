#!/usr/bin/env bash
# Mutation testing with cargo-mutants: plants small bugs (an operator flipped, a return value
# replaced, a match arm deleted) in ismc-core, ismc-proto and firmware-bridge one at a time and
# reports each one that no test catches ("missed"). It builds and tests every mutant (about
# 1 500 over the three crates, 10-20 s each on 2 cores), so a whole run takes hours: CI does
# not run it. Scope a run to the files you changed.
#
#   bash scripts/mutants.sh                                        # all three crates
#   bash scripts/mutants.sh -p ismc-core -f crates/ismc-core/src/control.rs
#   bash scripts/mutants.sh -p ismc-proto -f crates/ismc-proto/src/frame.rs --list
#
# Arguments are passed to `cargo mutants`; without a -p/--package the three crates are
# examined, without -j/--jobs one mutant at a time (MUTANTS_JOBS=N to change that). Each
# mutant builds in a scratch copy of the tree (never --in-place); results go to
# ./mutants.out (MUTANTS_OUT=DIR for another directory). Mutants known to be equivalent are
# excluded, each with its reason, in .cargo/mutants.toml. Needs cargo-mutants:
#   cargo install --locked cargo-mutants
set -euo pipefail
cd "$(dirname "$0")/.."

if ! cargo mutants --version >/dev/null 2>&1; then
    echo "mutants.sh: cargo-mutants is not installed; run: cargo install --locked cargo-mutants" >&2
    exit 2
fi

args=("$@")
has() {
    local a
    for a in "${args[@]}"; do
        for opt in "$@"; do
            [[ "$a" == "$opt" || "$a" == "$opt="* ]] && return 0
            [[ ${#opt} -eq 2 && "$a" == "$opt"* ]] && return 0 # -j2, -pfoo
        done
    done
    return 1
}
extra=()
has -p --package || extra+=(-p ismc-core -p ismc-proto -p firmware-bridge)
has -j --jobs || extra+=(-j "${MUTANTS_JOBS:-1}")
has -o --output || extra+=(--output "${MUTANTS_OUT:-.}")

# A shared CARGO_TARGET_DIR would make the scratch copies' builds overwrite one another's
# artifacts and the caller's: each copy builds in its own target directory.
unset CARGO_TARGET_DIR
exec cargo mutants "${extra[@]}" "${args[@]}"
