"""Shared helpers for the twmr test suite."""

from __future__ import annotations

import functools
from pathlib import Path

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


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "firmware: needs the MCU firmware build (QEMU and the PIL ELF); runs after the others",
    )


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


def golden(name: str) -> bytes:
    """The bytes of the golden vector ``name`` (e.g. ``"frame.command"``, ``"can.sensor.3"``)."""
    return _golden_vectors()[name]
