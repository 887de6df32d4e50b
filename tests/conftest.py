"""Shared helpers for the twmr test suite."""

from __future__ import annotations

import functools
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import pytest
from twmr import cli

# before numpy is imported: one BLAS thread in this process and every `twmr` it starts, as the
# command itself runs (an OpenBLAS pool spinning after a small solve took the second core from
# the real-time tests' virtual robots, and a 0.1 s test once took 24 s under load)
cli.one_blas_thread()

from twmr import sim  # noqa: E402

#: The wire protocol's golden vectors, computed by the independent generator
#: crates/ismc-proto/tests/oracle/golden_vectors.py (see tests/test_golden_vectors.py).
GOLDEN_VECTORS = Path(__file__).resolve().parents[1] / "crates/ismc-proto/tests/golden_vectors.txt"


#: The control sockets of the runs the tests start go to this session's own runtime directory
#: (``twmr.control_socket.socket_dir``), not the user's: there, a plain ``twmr tune set ...``
#: looks for the one live run, and would find a test's run beside (or instead of) a developer's
#: real one; and each run started there sweeps that directory's stale sockets.
_RUNTIME_DIR: str | None = None


def pytest_configure(config: pytest.Config) -> None:
    global _RUNTIME_DIR
    config.addinivalue_line(
        "markers",
        "firmware: needs the MCU firmware build (QEMU and the PIL ELF); runs after the others",
    )
    config.addinivalue_line(
        "markers",
        "realtime: runs a robot against a real-time clock or waits on one (ptys, terminals, "
        "sockets); -m 'not realtime' leaves them out, for a quick run beside other work",
    )
    _RUNTIME_DIR = tempfile.mkdtemp(prefix="twmr-tests-run-")  # mode 0700, as socket_dir wants
    os.environ["XDG_RUNTIME_DIR"] = _RUNTIME_DIR


def pytest_unconfigure(config: pytest.Config) -> None:
    if _RUNTIME_DIR is not None:
        shutil.rmtree(_RUNTIME_DIR, ignore_errors=True)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The tests that need the firmware run last, in their own order: scripts/test.sh builds
    the firmware in the background while the others run (``vr_helpers.wait_for_firmware_build``
    waits for it)."""
    items.sort(key=lambda item: item.get_closest_marker("firmware") is not None)


@functools.cache
def run_preset(name: str, *overrides: str) -> sim.Trace:
    """Run a preset once per test session (the runs are deterministic)."""
    return sim.run(name, list(overrides))


@functools.cache
def _golden_vectors() -> dict[str, bytes]:
    lines = GOLDEN_VECTORS.read_text().splitlines()
    pairs = (ln.split(" = ", 1) for ln in lines if ln and not ln.startswith("#"))
    return {name: bytes.fromhex(value) for name, value in pairs}


def distinct_colours(img: Any) -> int:
    """How many distinct colours an image from ``matplotlib.image.imread`` of one of our PNGs
    holds. Its 8-bit channels (``imread`` gives each as value / 255) are packed into one
    integer per pixel: ``np.unique(..., axis=0)`` over the pixel rows took 2-3 s a figure."""
    import numpy as np

    u8 = np.rint(np.asarray(img, dtype=np.float64) * 255.0).astype(np.uint32)
    packed = np.zeros(u8.shape[:2], dtype=np.uint32)
    for c in range(u8.shape[2]):
        packed = (packed << np.uint32(8)) | u8[..., c]
    return int(np.unique(packed).size)


def golden(name: str) -> bytes:
    """The bytes of the golden vector ``name`` (e.g. ``"frame.command"``, ``"can.sensor.3"``)."""
    return _golden_vectors()[name]
