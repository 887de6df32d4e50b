"""Scenario files: a bad file gets an error naming the file, the key and what is allowed."""

from __future__ import annotations

from pathlib import Path

import pytest
from twmr import design, scenario, sim
from twmr.scenario import ScenarioError


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "mine.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text,key,allowed",
    [
        ("duration_s = 1.0\nwat = 3\n", "wat", "allowed"),
        ("[plant.friction]\nground_coulomb_n = -1.0\n", "plant.friction.ground_coulomb_n", ">= 0"),
        ("[plant]\ninitial_state = [0, 0, 0.1]\n", "plant.initial_state", "4 numbers"),
        ("[model]\nbody_mass_kg = 0\n", "model", "> 0"),
        ("[controller]\nmode = 'pid'\n", "controller.mode", '"lqr", "ismc", "smc", "fuzzy"'),
        ("[controller]\ngains = [1, 2, 3, 4]\nq = [1, 1, 1, 1]\n", "controller", "not both"),
        ("[controller]\nq = [1, 1, 1]\n", "controller.q", "q"),
        ("[controller.rho]\nrho0 = -1\n", "controller.rho0", ">= 0"),
        (
            "[controller.rho_bound]\njoint_coulomb = 0.3\n",
            "controller.rho_bound.joint_coulomb",
            "joint_coulomb_nm",
        ),
        ("period_s = 0.5\n", "period_s", "<= 0.1"),
        ("substeps = 0\n", "substeps", "1..=1000"),
        ("actuator = 'servo'\n", "actuator", "dc_motor"),
        ("[reference.profile]\nkind = 'warp'\n", "reference.profile", "ramp_hold"),
        (
            "[[plant.pushes]]\nkind = 'force'\ntime_s = 1\nforce_n = 1\nduration_s = 0\n",
            "plant.pushes[0].duration_s",
            "> 0",
        ),
        ("robot_file = 'nosuch'\n", "robot_file", "default"),
        ("[robot.motor]\ngear = 3\n", "robot.motor.gear", "gear_ratio"),
        ("[safety]\ntilt_limit_rad = 0\n", "safety.tilt_limit_rad", "> 0"),
    ],
)
def test_errors_name_file_key_and_allowed(tmp_path: Path, text: str, key: str, allowed: str):
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        scenario.load(p)
    msg = str(info.value)
    assert str(p) in msg
    assert key in msg
    assert allowed in msg


def test_not_toml(tmp_path: Path) -> None:
    p = write(tmp_path, "duration_s = = 1\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        scenario.load(p)


def test_a_minimal_file_gets_the_defaults(tmp_path: Path) -> None:
    p = write(tmp_path, "duration_s = 1.0\n[plant]\ninitial_state = [0, 0, 0.05, 0]\n")
    sc = scenario.load(p)
    # defaults: the paper's Q, R design and ISMC with s = [0, 0, 0, 1]
    assert sc.config["controller"]["mode"] == "ismc"
    assert sc.config["controller"]["s"] == [0.0, 0.0, 0.0, 1.0]
    tr = sim.run(sc)
    assert len(tr.time) == 1000


def test_overrides_parse_toml_values(tmp_path: Path) -> None:
    sc = scenario.load("s1", ["plant.initial_state=[0, 0, 0.05, 0]", "controller.mode=ismc"])
    assert sc.config["plant"]["initial_state"] == [0.0, 0.0, 0.05, 0.0]
    assert sc.config["controller"]["mode"] == "ismc"
    with pytest.raises(ScenarioError, match="key=value"):
        scenario.load("s1", ["duration_s"])


def test_user_robot_file(tmp_path: Path) -> None:
    robot = scenario.ROBOT_DIR.joinpath("default.toml").read_text()
    (tmp_path / "bot.toml").write_text(robot.replace("voltage_v = 11.1", "voltage_v = 7.4"))
    p = write(tmp_path, "robot_file = 'bot.toml'\nactuator = 'dc_motor'\nduration_s = 0.5\n")
    sc = scenario.load(p)
    assert sc.config["actuator"]["battery_v"] == 7.4


def test_numbers_cross_to_rust_bit_for_bit() -> None:
    """Gains designed in Python reach the Rust core unchanged (JSON float round trip)."""
    sc = scenario.load("s1")
    assert sc.config["controller"]["gains"] == sc.design["gains"]
    assert sc.config["drive"]["motor"]["back_emf_v_s_per_rad"] == 0.011575


def test_robot_scenario_gives_dc_motors_and_modelled_sensors() -> None:
    """A robot has no ideal actuator and no ideal sensors: the robot form of S1 (which has
    both) changes just those two, and a scenario that has neither is returned as it is."""
    s1 = scenario.load("s1")
    assert (s1.config["actuator"]["kind"], s1.config["sensors"]["kind"]) == (
        "ideal_torque",
        "ideal",
    )
    robot = scenario.robot_scenario(s1)
    assert (robot.config["actuator"]["kind"], robot.config["sensors"]["kind"]) == (
        "dc_motor",
        "modelled",
    )
    assert robot.design["gains"] == s1.design["gains"]
    assert scenario.robot_scenario(robot) is robot


def test_the_default_robot_is_default_and_reference_is_told_it_was_renamed(
    tmp_path: Path,
) -> None:
    """Without ``robot_file`` a scenario runs ``robots/default.toml``; a scenario or an
    override naming the old ``"reference"`` is refused with the new name."""
    sc = scenario.load(write(tmp_path, "duration_s = 0.5\n"))
    assert sc.config["estimator"]["gyro_bias_rad_s"] == 0.02  # robots/default.toml
    assert scenario.robot_path({}, "x") == scenario.ROBOT_DIR / "default.toml"
    named = scenario.load(write(tmp_path, "robot_file = 'default'\nduration_s = 0.5\n"))
    assert named.config == sc.config
    p = write(tmp_path, "robot_file = 'reference'\nduration_s = 0.5\n")
    with pytest.raises(ScenarioError, match="renamed to 'default'") as info:
        scenario.load(p)
    assert (info.value.source, info.value.key) == (str(p), "robot_file")
    with pytest.raises(ScenarioError, match="renamed to 'default'") as info:
        scenario.load("s1", [scenario.robot_override("reference")])
    assert "--set robot_file" in str(info.value)


def test_a_file_loaded_again_is_parsed_once_and_an_edit_is_seen(tmp_path: Path) -> None:
    """The parse of a scenario file is remembered by its content: loading it again gives the
    same scenario, a change to what one load returned does not reach the next, and an edit of
    the same length (the same size, perhaps the same mtime) is read as the new content."""
    path = tmp_path / "mine.toml"
    path.write_text("duration_s = 1.5\n")
    a = scenario.load(path)
    parsed = scenario._read_toml(path)
    parsed["duration_s"] = 99.0  # the caller's own copy: the next read does not see it
    assert scenario._read_toml(path) == {"duration_s": 1.5}
    b = scenario.load(path)
    assert b.config["duration_s"] == 1.5 and b.raw["duration_s"] == 1.5
    assert b.to_json() == a.to_json()
    path.write_text("duration_s = 2.5\n")
    c = scenario.load(path)
    assert c.config["duration_s"] == 2.5


def test_a_file_that_is_not_utf8_is_named_as_not_valid_toml(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes('description = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(ScenarioError) as e:
        scenario.load(path)
    assert str(path) in str(e.value) and "not valid TOML" in str(e.value)


@pytest.mark.parametrize("term", ["rho0", "rho_x2", "rho_x4"])
def test_a_rho_term_set_beside_the_friction_bound_replaces_only_that_term(term: str) -> None:
    """S7 designs rho from friction bounds ([controller.rho_bound]); ``--set
    controller.rho.<term>=...`` tunes that term, and the other two stay the bound's, which
    ``design.switching_gain`` on the preset's bounds gives independently."""
    nominal = scenario.load("s7")
    model = design.RobotModel.from_mapping(nominal.config["model"])
    bound = design.switching_gain(model, **nominal.raw["controller"]["rho_bound"])
    want = {"rho0": bound.rho0, "rho_x2": bound.rho_x2, "rho_x4": bound.rho_x4}
    assert nominal.config["controller"]["rho"] == want
    sc = scenario.load("s7", [f"controller.rho.{term}=0.75"])
    want[term] = 0.75
    assert sc.config["controller"]["rho"] == want
    assert sc.design["rho_terms_replaced"] == [term]
    # and it is the rho the run uses: the what-if changes the switching torque
    assert sim.run(sc).metrics() != sim.run(nominal).metrics()


def test_a_rho_table_beside_the_bound_is_still_checked(tmp_path: Path) -> None:
    text = (
        "[controller]\nmode = 'ismc'\n[controller.rho_bound]\njoint_coulomb_nm = 0.3\n"
        "[controller.rho]\nrho1 = 0.2\n"
    )
    with pytest.raises(ScenarioError) as exc:
        scenario.load(write(tmp_path, text))
    assert exc.value.key == "controller.rho.rho1" and "rho_x4" in str(exc.value)
