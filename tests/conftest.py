"""Shared helpers for the twmr test suite."""

from __future__ import annotations

import functools
from typing import Any

import pytest
from twmr import design, reference, scenario, sim


@functools.cache
def run_preset(name: str, *overrides: str) -> sim.Trace:
    """Run a preset once per test session (the runs are deterministic)."""
    return sim.run(name, list(overrides))


def reference_controller(cfg: dict[str, Any]) -> reference.ReferenceController:
    """The pure-Python reference controller for a resolved scenario config."""
    c = cfg["controller"]
    return reference.ReferenceController.from_model(
        design.RobotModel.from_mapping(cfg["model"]),
        cfg["period_s"],
        c["gains"],
        c["s"],
        mode=c["mode"],
        rho0=c["rho"]["rho0"],
        rho_x2=c["rho"]["rho_x2"],
        rho_x4=c["rho"]["rho_x4"],
        switching=c["switching"],
        eps=c["eps"],
        st_lambda=c["super_twisting"]["lambda"],
        st_alpha=c["super_twisting"]["alpha"],
    )


def reference_plant(cfg: dict[str, Any]) -> reference.PlantParams:
    """The pure-Python reference plant for a resolved scenario config."""
    p = cfg["plant"]
    f = p["friction"]
    return reference.PlantParams(
        **p["params"],
        slope_rad=p["slope_rad"],
        joint_viscous_nms_per_rad=f["joint_viscous_nms_per_rad"],
        joint_coulomb_nm=f["joint_coulomb_nm"],
        ground_viscous_ns_per_m=f["ground_viscous_ns_per_m"],
        ground_coulomb_n=f["ground_coulomb_n"],
        stick_band=f["stick_band"],
        stick_relax_s=f["stick_relax_s"],
    )


@pytest.fixture
def load():
    """``scenario.load`` for tests."""
    return scenario.load
