"""The firmware's f64 soft float on the emulated Cortex-M0 against this machine's FPU.

``crates/m0-float`` (the board ports' ``__aeabi_d*`` routines) has its own tests, bit for bit
against the host's f64, but they run the host's build of its code. The PIL runs of
``tests/test_pil.py`` compare duties and states that a last-bit error in one operation does
not reach (a soft float that truncated every result instead of rounding it passed them). So
this test runs the target's build: the qemu-m0 board's second image,
``src/bin/softfloat_check.rs``, does ``+ - * /``, the comparisons and the conversions the
firmware's code compiles to, through fat LTO as in the firmware, on six draws of 32 768
operand pairs and on every pair of 24 edge values, and prints a digest of the results' bits
per draw and operation. The oracle
draws the same operands here and computes them with numpy's float64 (the CPU's SSE2: IEEE
754, round to nearest even). NaNs count as one NaN on both sides: their bits are each FPU's
own choice.
"""

from __future__ import annotations

import os
import subprocess
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from twmr import pil
from vr_helpers import require_pil

#: needs the MCU firmware build: runs after the other tests (conftest.py)
pytestmark = pytest.mark.firmware

PAIRS = 32768
SIGN = np.uint64(1 << 63)
FRAC = np.uint64((1 << 52) - 1)
FNV_OFFSET = 0xCBF29CE484222325
FNV_PRIME = 0x100000001B3
M64 = (1 << 64) - 1
OPS = ("add", "sub", "mul", "div", "cmp", "conv")


def check_elf() -> Path:
    """The check image beside the firmware ELF (build.sh builds both)."""
    return pil.default_elf().parent / "softfloat_check"


def splitmix64(seed: int, n: int) -> np.ndarray:
    """The first ``n`` outputs of splitmix64 from ``seed`` (its state advances by a constant,
    so they can be drawn at once)."""
    with np.errstate(over="ignore"):
        k = np.arange(1, n + 1, dtype=np.uint64)
        z = np.uint64(seed) + k * np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def operands(kind: int, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The operand bits of draw ``kind`` from the words ``w`` (``PAIRS`` x 4), as the image's
    ``operands`` makes them."""
    u = np.uint64
    w0, w1, w2, w3 = w[:, 0], w[:, 1], w[:, 2], w[:, 3]
    hi2, hi3 = w2 >> u(32), w3 >> u(32)

    def exp(e: np.ndarray) -> np.ndarray:
        return e << u(52)

    if kind == 0:
        return w0, w1
    if kind == 1:
        return (
            (w2 & SIGN) | exp(u(988) + hi2 % u(70)) | (w0 & FRAC),
            (w3 & SIGN) | exp(u(988) + hi3 % u(70)) | (w1 & FRAC),
        )
    if kind == 2:
        a = (w2 & SIGN) | exp(u(1) + hi2 % u(2046)) | (w0 & FRAC)
        return a, (a ^ (w1 & u(0xFF))) ^ (w3 & SIGN)
    if kind == 3:
        ka = u(1) + hi2 % u(52)
        kb = u(52) - ka + (w3 >> u(63))

        def short(r: np.ndarray, k: np.ndarray) -> np.ndarray:
            return (((r << u(1)) | u(1)) << (u(52) - np.minimum(k, u(52)))) & FRAC

        return (
            (w2 & SIGN) | exp(u(1008) + (w2 >> u(8)) % u(30)) | short(w0, ka),
            (w3 & SIGN) | exp(u(1008) + (w3 >> u(8)) % u(30)) | short(w1, kb),
        )
    if kind == 4:
        return (
            (w2 & SIGN) | ((w0 & FRAC) >> (hi2 % u(52))),
            (w3 & SIGN) | exp(hi3 % u(1100)) | (w1 & FRAC),
        )

    def end(r: np.ndarray) -> np.ndarray:
        return np.where(r & u(1) == 0, u(1) + (r >> u(32)) % u(60), u(1987) + (r >> u(32)) % u(60))

    return (
        (w2 & SIGN) | exp(end(w2)) | (w0 & FRAC),
        (w3 & SIGN) | exp(u(953) + hi3 % u(140)) | (w1 & FRAC),
    )


#: Edge values (the image's ``EDGES``), each with both signs in the seventh draw: zero, the
#: least and the largest subnormal, the least normal, 1 - ulp/2, 1, 1 + ulp, 3, the largest
#: finite, infinity, a quiet and a signalling NaN.
EDGES = [
    0,
    1,
    0x000FFFFFFFFFFFFF,
    0x0010000000000000,
    0x3FEFFFFFFFFFFFFF,
    0x3FF0000000000000,
    0x3FF0000000000001,
    0x4008000000000000,
    0x7FEFFFFFFFFFFFFF,
    0x7FF0000000000000,
    0x7FF8000000000000,
    0x7FF0000000000001,
]
N_DRAWS = 7


def edge_pairs() -> tuple[np.ndarray, np.ndarray]:
    """Every pair of the edge values with both signs, in the image's order."""
    values = np.array([e | s for e in EDGES for s in (0, 1 << 63)], dtype=np.uint64)
    return np.repeat(values, len(values)), np.tile(values, len(values))


def canon(x: np.ndarray) -> np.ndarray:
    """float64 results as bits, any NaN as the one quiet NaN."""
    return np.where(np.isnan(x), np.uint64(0x7FF8000000000000), x.view(np.uint64))


def canon32(x: np.ndarray) -> np.ndarray:
    """float32 results as bits (widened), any NaN as the one quiet NaN."""
    return np.where(np.isnan(x), np.uint32(0x7FC00000), x.view(np.uint32)).astype(np.uint64)


def fnv(columns: list[np.ndarray]) -> int:
    """FNV-1a over 64-bit words: the columns' values pair by pair, in column order."""
    h = FNV_OFFSET
    for row in np.stack(columns, axis=1).tolist():
        for v in row:
            h = ((h ^ v) * FNV_PRIME) & M64
    return h


def expected(kind: int) -> list[int]:
    """The digests of draw ``kind``, computed by this machine's FPU."""
    if kind == 6:
        a, b = edge_pairs()
    else:
        a, b = operands(kind, splitmix64(kind, 4 * PAIRS).reshape(PAIRS, 4))
    x, y = a.view(np.float64), b.view(np.float64)
    with np.errstate(all="ignore"):
        results = [canon(x + y), canon(x - y), canon(x * y), canon(x / y)]
        cmp = (
            (x < y).astype(np.uint64)
            | (x <= y).astype(np.uint64) << np.uint64(1)
            | (x == y).astype(np.uint64) << np.uint64(2)
            | (x > y).astype(np.uint64) << np.uint64(3)
            | (x >= y).astype(np.uint64) << np.uint64(4)
            | (np.isnan(x) | np.isnan(y)).astype(np.uint64) << np.uint64(5)
        )
        i = (a & np.uint64(0xFFFFFFFF)).astype(np.uint32)
        f = (b & np.uint64(0xFFFFFFFF)).astype(np.uint32).view(np.float32)
        conv = [
            canon(i.view(np.int32).astype(np.float64)),
            canon(i.astype(np.float64)),
            canon(f.astype(np.float64)),
            canon32(x.astype(np.float32)),
        ]
    return [fnv([r]) for r in results] + [fnv([cmp]), fnv(conv)]


@pytest.fixture(scope="module")
def target_digests() -> dict[int, list[int]]:
    require_pil()
    elf = check_elf()
    if not elf.exists():
        msg = f"{elf} is missing: {pil.BUILD_COMMAND} builds it with the firmware"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    # the semihosting console without a chardev is QEMU's stderr
    p = subprocess.run(
        [pil.find_qemu(), "-M", pil.MACHINE, "-nodefaults", "-display", "none"]
        + ["-semihosting-config", "enable=on,target=native", "-kernel", str(elf)],
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert p.returncode == 0, p.stderr
    out = {}
    for line in p.stderr.splitlines():
        f = line.split()
        if f and f[0] == "softfloat":
            out[int(f[1])] = [int(v, 16) for v in f[2:]]
    assert sorted(out) == list(range(N_DRAWS)), p.stderr
    return out


@pytest.mark.parametrize(
    "kind",
    range(N_DRAWS),
    ids=["any-bits", "alignment", "cancellation", "ties", "subnormal", "range-ends", "edges"],
)
def test_the_emulated_cores_soft_float_is_this_fpus_bit_for_bit(
    kind: int, target_digests: dict[int, list[int]]
) -> None:
    want = expected(kind)
    got = target_digests[kind]
    wrong = [op for op, g, e in zip(OPS, got, want, strict=True) if g != e]
    assert not wrong, f"draw {kind}: {wrong} differ from this machine's float64"


def test_the_draws_reach_what_they_are_for() -> None:
    """The oracle's own draws: each kind produces the cases it is named for, so that a digest
    match means something (no skip: this part needs no QEMU)."""
    w = [splitmix64(k, 4 * PAIRS).reshape(PAIRS, 4) for k in range(6)]
    ops = [operands(k, w[k]) for k in range(6)]
    with np.errstate(all="ignore"):
        x, y = (v.view(np.float64) for v in ops[0])
        assert np.isnan(x).sum() > 10 and np.isinf(x * y).sum() > 100
        x, y = (v.view(np.float64) for v in ops[2])
        s = x + y
        assert (np.abs(s) < np.abs(x) * 2.0**-40).sum() > PAIRS // 10, "cancellation"
        # exact ties of the product: x * y - fl(x * y) is exactly half an ulp
        x, y = (v.view(np.float64) for v in ops[3])
        p = x * y
        ties = 0
        for xi, yi, pi in zip(x[:2000].tolist(), y[:2000].tolist(), p[:2000].tolist(), strict=True):
            err = abs(Fraction(xi) * Fraction(yi) - Fraction(pi))
            ties += err != 0 and err == Fraction(np.spacing(abs(pi))) / 2
        assert ties > 500, ties
        x, y = (v.view(np.float64) for v in ops[4])
        assert (np.abs(x) < 2.0**-1022).all() and ((x + y) != 0).sum() > PAIRS // 2
        x, y = (v.view(np.float64) for v in ops[5])
        p = x * y
        q = x / y
        for r in (p, q):
            assert np.isinf(r).sum() > PAIRS // 20, "overflow"
            assert (r == 0).sum() > 100, "underflow to zero"
            assert ((np.abs(r) < 2.0**-1022) & (r != 0)).sum() > PAIRS // 20, "subnormal results"
