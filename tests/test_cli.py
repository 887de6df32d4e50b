"""The ``twmr`` command, exercised as a user would: in a subprocess, from a clean directory."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import distinct_colours
from twmr import cli, scenario

PRESETS = [p.name for p in scenario.list_presets()]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def twmr(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "twmr.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )


def test_scenarios_lists_every_paper_scenario(tmp_path: Path) -> None:
    out = twmr("scenarios", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    names = [line.split()[0] for line in out.stdout.splitlines()]
    for required in ["s1", "s2", "s3", "s4", "s4b", "s5", "s6", "s7", "s8", "s9"]:
        assert required in names


def _check_png(png: Path, tmp_path: Path) -> None:
    data = png.read_bytes()
    assert data.startswith(PNG_MAGIC)
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    # not a blank canvas: the plot has many distinct colours
    assert distinct_colours(img) > 20
    assert not list(tmp_path.glob("*.part*"))


def test_a_preset_runs_in_a_subprocess_and_writes_a_png(tmp_path: Path) -> None:
    """The README's first command, as a user types it (the other presets run in-process below:
    the same ``main``, without an interpreter and matplotlib started for each)."""
    png = tmp_path / "s1.png"
    out = twmr("sim", "s1", "--plot", str(png), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "result" in out.stdout
    _check_png(png, tmp_path)


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_runs_and_writes_a_png(
    name: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    png = tmp_path / f"{name}.png"
    assert cli.main(["sim", name, "--plot", str(png)]) == 0, capsys.readouterr().err
    assert "result" in capsys.readouterr().out
    _check_png(png, tmp_path)


def test_sim_csv_and_overrides(tmp_path: Path) -> None:
    csv = tmp_path / "s1.csv"
    out = twmr(
        "sim",
        "s1",
        "--controller",
        "ismc",
        "--set",
        "duration_s=2.0",
        "--csv",
        str(csv),
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    assert "controller ismc" in out.stdout
    import pandas as pd

    df = pd.read_csv(csv)
    assert len(df) == 2000
    assert df["time_s"].iloc[-1] == pytest.approx(1.999)
    assert {"x_m", "theta_rad", "u_nm", "sigma", "duty_left"} <= set(df.columns)


def test_design_lqr_prints_the_paper_gains(tmp_path: Path) -> None:
    out = twmr("design", "lqr", "--q", "50,0.1,500,1", "--r", "1", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "-7.0711, -9.6708, -27.0228, -2.8418" in out.stdout


@pytest.mark.parametrize(
    "args,expect",
    [
        (["sim", "nope"], "presets are"),
        (["sim", "s1", "--set", "plant.friction.stick_bnd=1"], "stick_bnd"),
        (["sim", "s1", "--set", "period_s=-1"], "period_s"),
        (["sim", "s1", "--set", "controller.switching=bang"], "controller.switching"),
        (["sim", "s1", "--set", "bogus=1"], "unknown top-level key"),
        (["design", "lqr", "--r", "0"], "r"),
    ],
)
def test_bad_input_is_refused_with_a_clear_message(
    args: list[str], expect: str, tmp_path: Path
) -> None:
    out = twmr(*args, cwd=tmp_path)
    assert out.returncode == 2
    assert expect in out.stderr
    assert "Traceback" not in out.stderr
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_run_against_the_in_process_virtual_robot(tmp_path: Path) -> None:
    rec = tmp_path / "host.npz"
    out = twmr("run", "s1", "--duration-s", "3", "--record", str(rec), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "connected: protocol 1" in out.stdout
    data = np.load(rec)
    assert len(data["u"]) == 3000
    # it balanced: the lean estimate settles near upright
    assert np.max(np.abs(data["estimate"][-500:, 2])) < 0.02


def test_run_with_a_missing_port_is_a_link_error(tmp_path: Path) -> None:
    out = twmr("run", "s1", "--serial", str(tmp_path / "ttyNOPE"), cwd=tmp_path)
    assert out.returncode == 3
    assert "cannot open serial port" in out.stderr
    assert "Traceback" not in out.stderr


def test_run_refuses_a_rate_the_link_cannot_carry(tmp_path: Path) -> None:
    out = twmr("run", "s1", "--serial", "/dev/null", "--baud", "115200", cwd=tmp_path)
    assert out.returncode == 2
    assert "115200" in out.stderr and "Hz" in out.stderr


def test_the_twmr_command_runs_blas_on_one_thread() -> None:
    """``twmr`` sets one BLAS thread before numpy loads (its matrices are tiny, and a spinning
    pool would take the real-time loop's core); without it numpy's OpenBLAS starts a pool.
    Threads counted in /proc after a matrix product, in fresh interpreters with the variables
    unset; a variable the user set is kept."""
    import os

    probe = (
        "import os, sys\n"
        "from twmr import cli\n"
        "if sys.argv[1] == 'twmr': cli.one_blas_thread()\n"
        "import numpy as np\n"
        "a = np.ones((400, 400)); a @ a\n"
        "print(len(os.listdir('/proc/self/task')), os.environ.get('OPENBLAS_NUM_THREADS'))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in cli.BLAS_THREAD_VARS}

    def threads(mode: str, **extra: str) -> tuple[int, str]:
        out = subprocess.run(
            [sys.executable, "-c", probe, mode],
            capture_output=True,
            text=True,
            env={**env, **extra},
            timeout=60,
            check=True,
        ).stdout.split()
        return int(out[0]), out[1]

    assert threads("twmr") == (1, "1")
    if (os.cpu_count() or 1) >= 2:
        assert threads("plain")[0] > 1  # the probe sees a pool where there is one
    assert threads("twmr", OPENBLAS_NUM_THREADS="2") == (2, "2")
