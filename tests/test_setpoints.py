"""Setpoint scripts (``twmr.setpoints``), their place in scenarios and ``twmr sim --setpoints``:
every refusal happens before a run, names the file, the row and what is allowed."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from twmr import scenario, setpoints, sim

HEADER = "t_s,v_mps,omega_radps\n"


def _rows(*rows: tuple[float, float, float]) -> str:
    """A ``--set setpoints=...`` override (TOML inline tables)."""
    return (
        "setpoints=["
        + ", ".join(f"{{t_s={t!r}, v_mps={v!r}, omega_radps={w!r}}}" for t, v, w in rows)
        + "]"
    )


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_csv_and_toml_read_the_same_script(tmp_path: Path) -> None:
    csv = _write(
        tmp_path / "a.csv", "# a comment\n" + "omega_radps,t_s,v_mps\n0,0.5,0.1\n\n0.3,2,0\n"
    )
    toml = _write(
        tmp_path / "a.toml",
        "[[setpoints]]\nt_s = 0.5\nv_mps = 0.1\nomega_radps = 0\n"
        "[[setpoints]]\nt_s = 2\nv_mps = 0\nomega_radps = 0.3\n",
    )
    a, b = setpoints.load(csv), setpoints.load(toml)
    for s in (a, b):
        assert s.t_s.tolist() == [0.5, 2.0]
        assert s.v_mps.tolist() == [0.1, 0.0]
        assert s.omega_radps.tolist() == [0.0, 0.3]
        assert s.end_s == 2.0 and len(s) == 2
        with pytest.raises(ValueError):
            s.t_s[0] = 1.0  # read-only
    assert (
        a.rows()
        == b.rows()
        == [
            {"t_s": 0.5, "v_mps": 0.1, "omega_radps": 0.0},
            {"t_s": 2.0, "v_mps": 0.0, "omega_radps": 0.3},
        ]
    )


def test_value_at_holds_each_row_until_the_next_and_gives_the_last_only_at_its_time() -> None:
    s = setpoints.from_rows(
        [
            {"t_s": 1.0, "v_mps": 0.2, "omega_radps": 0.0},
            {"t_s": 3.0, "v_mps": 0.0, "omega_radps": 0.5},
        ]
    )
    assert s.value_at(0.999) is None
    assert s.value_at(1.0) == (0.2, 0.0)
    assert s.value_at(2.999) == (0.2, 0.0)
    assert s.value_at(3.0) == (0.0, 0.5)
    assert s.value_at(3.001) is None  # the script ended: the deadman takes over


@pytest.mark.parametrize(
    ("text", "where", "what"),
    [
        (HEADER + "1,0.1,0\n0.5,0,0\n", "line 3: t_s", "increase strictly"),
        (HEADER + "1,0.1,0\n1,0,0\n", "line 3: t_s", "increase strictly"),
        (HEADER + "-1,0.1,0\n", "line 2: t_s", ">= 0"),
        (HEADER + "1,nan,0\n", "line 2: v_mps", "finite"),
        (HEADER + "1,0,inf\n", "line 2: omega_radps", "finite"),
        (HEADER + "1,fast,0\n", "line 2: v_mps", "finite"),
        (HEADER + "1,0\n", "line 2", "has 2 values"),
        ("t_s,v_mps,omega\n1,0,0\n", "column 'omega'", "unknown column"),
        ("t_s,v_mps\n1,0\n", "header", "must name each of"),
        ("t_s,v_mps,omega_radps,t_s\n1,0,0,1\n", "header", "must name each of"),
        ("", "", "empty"),
    ],
)
def test_bad_csv_scripts_are_refused_naming_the_line(
    tmp_path: Path, text: str, where: str, what: str
) -> None:
    path = _write(tmp_path / "s.csv", text)
    with pytest.raises(setpoints.SetpointError, match=what) as err:
        setpoints.load(path)
    assert err.value.source == str(path)
    assert err.value.key == where


@pytest.mark.parametrize(
    ("text", "where", "what"),
    [
        (
            "[[setpoints]]\nt_s = 1\nv_mps = 0\nomega_radps = 0\nspeed = 1\n",
            "setpoints[0].speed",
            "unknown key",
        ),
        ("[[setpoints]]\nt_s = 1\nv_mps = 0\n", "setpoints[0].omega_radps", "missing"),
        ("[[setpoints]]\nt_s = 1\nv_mps = true\nomega_radps = 0\n", "setpoints[0].v_mps", "finite"),
        ("setpoints = 3\n", "setpoints", "array of tables"),
        ("rows = []\n", "rows", "unknown key"),
        ("x = \n", "", "not valid TOML"),
    ],
)
def test_bad_toml_scripts_are_refused_naming_the_row(
    tmp_path: Path, text: str, where: str, what: str
) -> None:
    with pytest.raises(setpoints.SetpointError, match=what) as err:
        setpoints.load(_write(tmp_path / "s.toml", text))
    assert err.value.key == where


def test_files_that_are_not_scripts_are_refused(tmp_path: Path) -> None:
    with pytest.raises(setpoints.SetpointError, match="unknown format"):
        setpoints.load(_write(tmp_path / "s.txt", HEADER))
    with pytest.raises(setpoints.SetpointError, match="directory"):
        setpoints.load(tmp_path)
    with pytest.raises(setpoints.SetpointError, match="cannot read"):
        setpoints.load(tmp_path / "missing.csv")


def test_limits_come_from_the_robot_file_and_a_script_beyond_them_is_refused() -> None:
    sc = scenario.load("square")
    lim = sc.config["reference"]["limits"]
    assert lim["max_speed_mps"] == 0.5 and lim["deadman_s"] == 0.5  # robots/default.toml
    fast = setpoints.from_rows([{"t_s": 0.0, "v_mps": 0.6, "omega_radps": 0.0}], "f.csv")
    with pytest.raises(setpoints.SetpointError, match=r"within \+-0.5 m/s") as err:
        fast.check_for(sc.config)
    assert err.value.key == "setpoints[0]: v_mps"
    spin = setpoints.from_rows([{"t_s": 0.0, "v_mps": 0.0, "omega_radps": -2.5}])
    with pytest.raises(setpoints.SetpointError, match="max_yaw_rate_radps"):
        spin.check_for(sc.config)
    # a robot file allowing more accepts it
    faster = sc.with_overrides(["robot.drive_limits.max_speed_mps=0.7"])
    assert faster.with_setpoints(fast).config["setpoints"][0]["v_mps"] == 0.6
    # without the yaw loop any yaw rate is refused
    turn = setpoints.from_rows([{"t_s": 0.0, "v_mps": 0.0, "omega_radps": 0.1}], "t.csv")
    with pytest.raises(scenario.ScenarioError, match="yaw loop is off") as err2:
        scenario.load("s1").with_setpoints(turn)
    assert err2.value.source == "t.csv"


def test_scenario_setpoints_inline_by_name_or_path(tmp_path: Path) -> None:
    shipped = setpoints.load(scenario.SETPOINT_DIR / "square.csv")
    assert scenario.load("square").config["setpoints"] == shipped.rows()
    # the script's geometry: 4 sides of 0.2 m/s x 5 s and 4 turns of pi/2
    dt = np.diff(shipped.t_s)
    assert float(np.sum(shipped.v_mps[:-1] * dt)) == pytest.approx(4.0, abs=1e-12)
    assert float(np.sum(shipped.omega_radps[:-1] * dt)) == pytest.approx(2 * math.pi, abs=1e-12)
    inline = tmp_path / "inline.toml"
    inline.write_text(
        "controller = { yaw = { enabled = true } }\n"
        "[[setpoints]]\nt_s = 0.5\nv_mps = 0.1\nomega_radps = 0.2\n"
    )
    assert scenario.load(inline).config["setpoints"] == [
        {"t_s": 0.5, "v_mps": 0.1, "omega_radps": 0.2}
    ]
    _write(tmp_path / "mine.csv", HEADER + "0.5,0.1,0\n")
    by_path = tmp_path / "by_path.toml"
    by_path.write_text('setpoints = "mine.csv"\n')
    assert scenario.load(by_path).config["setpoints"][0]["v_mps"] == 0.1
    with pytest.raises(scenario.ScenarioError, match="shipped scripts: square"):
        scenario.load("s1", ['setpoints="nope"'])
    with pytest.raises(scenario.ScenarioError, match=r"robot.drive_limits"):
        scenario.load("s1", ["reference.limits.max_speed_mps=1.0"])
    with pytest.raises(scenario.ScenarioError, match="increase strictly") as err:
        scenario.load(
            "s1",
            [_rows((1.0, 0.0, 0.0), (1.0, 0.0, 0.0))],
        )
    assert err.value.key == "setpoints[1].t_s"


def test_a_script_drives_the_sil_as_its_rows_say() -> None:
    """0.3 m/s from 1 s to 3 s, then 0: the speed reference is the shaped 0.3 m/s, and the
    distance is 0.3 x 2 s (the ramps cancel); the robot gets there (the paper LQR's slow pair
    overshoots the stop and settles in about 10 s)."""
    tr = sim.run(
        "s1",
        [
            "plant.initial_state=[0, 0, 0, 0]",
            "duration_s=15",
            _rows((1.0, 0.3, 0.0), (3.0, 0.0, 0.0)),
        ],
    )
    assert np.all(tr.v_ref[tr.time < 1.0] == 0.0)
    assert tr.v_ref[int(2.5 / 0.001)] == 0.3
    assert tr.x_ref[-1, 0] == pytest.approx(0.6, abs=1e-9)
    assert tr.x[-1] == pytest.approx(0.6, abs=0.02)


def _twmr(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "twmr.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
    )


def test_twmr_sim_setpoints(tmp_path: Path) -> None:
    good = _write(tmp_path / "go.csv", HEADER + "1,0.2,0\n3,0,0.3\n5,0,0\n")
    out = _twmr("sim", "square", "--setpoints", str(good), "--set", "duration_s=6", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "setpoints  3 rows, 1-5 s" in out.stdout
    assert "final heading" in out.stdout
    bad = _write(tmp_path / "bad.csv", HEADER + "1,0.2,0\n0.5,0,0\n")
    csv_out = tmp_path / "never.csv"
    out = _twmr("sim", "square", "--setpoints", str(bad), "--csv", str(csv_out), cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        f"twmr: error: {bad}: line 3: t_s: times must increase strictly, got 0.5 after 1.0"
    ]
    assert not csv_out.exists()
