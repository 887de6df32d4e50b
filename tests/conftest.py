"""Shared helpers for the twmr test suite."""

from __future__ import annotations

import functools

from twmr import sim


@functools.cache
def run_preset(name: str, *overrides: str) -> sim.Trace:
    """Run a preset once per test session (the runs are deterministic)."""
    return sim.run(name, list(overrides))
