"""One home for every default: the default robot file, the Rust core's defaults and the
Python view of them agree exactly.

The core (``ismc-core``'s ``Default`` of each config type, read through
``_core.core_defaults``) is the home of the defaults; ``robots/default.toml`` states the same
robot for users, and Python reads the core instead of declaring the values again. A value
changed in one place and not in the others fails here.
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from twmr import _core, cli, defaults, design, scenario, weights
from twmr._tomllib import tomllib

ROBOT_FILE = scenario.ROBOT_DIR / "default.toml"


def _robot() -> dict[str, Any]:
    with ROBOT_FILE.open("rb") as fh:
        return tomllib.load(fh)


CORE = json.loads(_core.core_defaults())

# (robot-file table, key) -> (core section, path inside it)
ROBOT_TO_CORE = {
    ("motor", "resistance_ohm"): ("drive", ("motor", "resistance_ohm")),
    ("motor", "torque_constant_nm_per_a"): ("drive", ("motor", "torque_constant_nm_per_a")),
    ("motor", "back_emf_v_s_per_rad"): ("drive", ("motor", "back_emf_v_s_per_rad")),
    ("motor", "gear_ratio"): ("drive", ("motor", "gear_ratio")),
    ("motor", "gear_efficiency"): ("drive", ("motor", "gear_efficiency")),
    ("motor", "sign_left"): ("drive", ("motor_sign", 0)),
    ("motor", "sign_right"): ("drive", ("motor_sign", 1)),
    ("encoder", "counts_per_rev"): ("estimator", ("encoder_counts_per_rev",)),
    ("encoder", "sign_left"): ("estimator", ("encoder_sign", 0)),
    ("encoder", "sign_right"): ("estimator", ("encoder_sign", 1)),
    ("imu", "accel_pitch_offset_rad"): ("estimator", ("accel_pitch_offset_rad",)),
    ("battery", "voltage_v"): ("drive", ("nominal_battery_v",)),
    ("driver", "deadband_duty"): ("drive", ("deadband_duty",)),
    ("driver", "pwm_resolution_counts"): ("drive", ("pwm_resolution_counts",)),
    ("driver", "duty_max"): ("drive", ("duty_max",)),
    ("chassis", "wheel_base_m"): ("yaw", ("wheel_base_m",)),
    ("chassis", "yaw_inertia_kgm2"): ("yaw", ("yaw_inertia_kgm2",)),
    ("chassis", "yaw_friction_nms_per_rad"): ("yaw", ("yaw_friction_nms_per_rad",)),
    ("imu", "gyro_z_bias_rad_s"): ("yaw", ("gyro_bias_rad_s",)),
    **{
        ("drive_limits", k): ("reference", ("limits", k))
        for k in (
            "max_speed_mps",
            "max_accel_mps2",
            "max_jerk_mps3",
            "max_yaw_rate_radps",
            "max_yaw_accel_radps2",
            "max_yaw_jerk_radps3",
            "deadman_s",
        )
    },
}


def _at(d: Any, path: tuple[Any, ...]) -> Any:
    for k in path:
        d = d[k]
    return d


@pytest.mark.parametrize(("table", "key"), sorted(ROBOT_TO_CORE))
def test_the_default_robot_file_states_the_core_defaults(table: str, key: str) -> None:
    section, path = ROBOT_TO_CORE[(table, key)]
    assert _robot()[table][key] == _at(CORE[section], path), f"{table}.{key}"


def test_the_sil_plants_yaw_defaults_are_the_default_robots_chassis() -> None:
    plant = json.loads(_core.normalize_scenario("{}"))["plant"]
    for k in ("wheel_base_m", "yaw_inertia_kgm2", "yaw_friction_nms_per_rad"):
        assert plant[k] == _robot()["chassis"][k] == CORE["yaw"][k], k
    assert plant["motor_constant_scale"] == plant["wheel_radius_scale"] == [1.0, 1.0]


def test_the_motor_gear_is_the_encoder_gear_and_the_wheel_is_the_model_wheel() -> None:
    assert CORE["estimator"]["gear_ratio"] == CORE["drive"]["motor"]["gear_ratio"]
    assert CORE["estimator"]["wheel_radius_m"] == CORE["model"]["wheel_radius_m"]


def test_python_design_model_defaults_are_the_core_model() -> None:
    m = design.RobotModel()
    assert {f: getattr(m, f) for f in m.field_names()} == CORE["model"]


def test_the_paper_gains_are_the_core_default_gains() -> None:
    # the paper's printed k (docs/MODEL.md section 6) is the core's default ControllerConfig
    assert CORE["controller"]["gains"] == [-7.0711, -9.6708, -27.0228, -2.8418]
    # and the LQR design of the default model with the paper's weights gives it
    k = design.lqr(design.RobotModel(), q=[50, 0.1, 500, 1], r=1.0).gains
    assert list(k) == pytest.approx(CORE["controller"]["gains"], abs=5e-5)


def test_the_default_weights_are_the_papers_and_every_design_starts_from_them() -> None:
    # paper-model.md: Q = diag(50, 0.1, 500, 1), R = 1 [paper]
    assert weights.PITCH_Q == (50.0, 0.1, 500.0, 1.0) and weights.PITCH_R == 1.0
    # a controller table without gains or q is designed with them: the paper's k
    sc = scenario.resolve({"controller": {"mode": "lqr"}}, "t.toml")
    assert sc.design["gains_from"] == "lqr(q=[50.0, 0.1, 500.0, 1.0], r=1.0)"
    assert sc.config["controller"]["gains"] == pytest.approx(CORE["controller"]["gains"], abs=5e-5)
    # the design commands default to the same pair
    ns = cli.build_parser().parse_args(["design", "lqr"])
    assert (tuple(ns.q), ns.r) == (weights.PITCH_Q, weights.PITCH_R)


def test_a_scenario_on_the_default_robot_resolves_to_the_core_defaults() -> None:
    # the Python view: a scenario that names nothing but the controller's gains
    sc = scenario.resolve({"controller": {"gains": CORE["controller"]["gains"]}}, "t.toml")
    cfg = sc.config
    assert cfg["drive"] == CORE["drive"]
    assert cfg["estimator"] == {
        **CORE["estimator"],
        "gyro_bias_rad_s": _robot()["imu"]["gyro_bias_rad_s"],
    }
    assert cfg["safety"] == CORE["safety"]
    assert cfg["model"] == CORE["model"]
    for k in ("mode", "s", "switching", "eps", "super_twisting"):
        assert cfg["controller"][k] == CORE["controller"][k], k


def test_defaults_sections_are_copies_and_unknown_sections_are_named() -> None:
    a = defaults.section("estimator")
    a["speed_cutoff_hz"] = -1.0
    assert defaults.section("estimator")["speed_cutoff_hz"] == CORE["estimator"]["speed_cutoff_hz"]
    with pytest.raises(KeyError, match="allowed: model, controller"):
        defaults.section("nope")


def test_twmr_run_flags_default_to_the_rust_host_options() -> None:
    from twmr import cli

    run = next(
        a.choices["run"]
        for a in cli.build_parser()._actions
        if getattr(a, "choices", None) and "run" in a.choices
    )
    got = {a.dest: a.default for a in run._actions}
    host = defaults.host_options()
    assert got["arm_limit_rad"] == host["arm_limit_rad"]
    assert got["link_timeout_ticks"] == host["link_timeout_ticks"]
    assert got["lockstep_resend_ms"] == pytest.approx(host["lockstep_resend_s"] * 1e3, rel=1e-15)


def test_exit_statuses_are_the_rust_hosts() -> None:
    from twmr import host

    # the documented contract (README, `twmr run --help`): 0 end, 1 fault, 3 link, 4 refused,
    # 130 interrupted
    assert (host.EXIT_OK, host.EXIT_FAULT, host.EXIT_LINK, host.EXIT_REFUSED) == (0, 1, 3, 4)
    assert host.EXIT_INTERRUPTED == 130 == host.EXIT_STATUS["sigterm"]
    assert set(host.EXIT_STATUS) == {
        "end",
        "sigint",
        "sigterm",
        "exception",
        "link_lost",
        "failsafe",
        "fault",
        "host_fault",
        "refused",
    }
