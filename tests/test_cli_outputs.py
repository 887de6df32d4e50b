"""Every output path a command takes is checked before the work starts: a path that cannot
be written (here: one inside a regular file, which no user, root included, can create) is
refused with exit 2, the flag and the path named, and the work never runs."""

from __future__ import annotations

from pathlib import Path

import pytest
from twmr import cli, montecarlo, optimize, pil, replay, sim, vrobot


@pytest.fixture
def blocked(tmp_path: Path) -> Path:
    """A directory name that is a regular file: nothing can be written under it."""
    p = tmp_path / "afile"
    p.write_text("not a directory")
    return p


def _no_work(*_a: object, **_k: object) -> None:
    raise AssertionError("the work ran although an output path cannot be written")


@pytest.fixture
def s7_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("log") / "s7.mcap"
    assert cli.main(["run", "s7", "--duration-s", "0.2", "--log", str(path)]) == 0
    return path


CASES = [
    (["sim", "s1", "--plot", "{b}/x.png"], "--plot", sim, "run"),
    (["sim", "s1", "--csv", "{b}/x.csv"], "--csv", sim, "run"),
    (["compare", "s1", "--plot", "{b}/x.png"], "--plot", sim, "run"),
    (["compare", "s1", "--json", "{b}/x.json"], "--json", sim, "run"),
    (["montecarlo", "s1", "--out", "{b}/mc"], "--out", montecarlo, "run"),
    (["tune", "optimize", "s1", "--out", "{b}/tune"], "--out", optimize, "optimize"),
    (["virtual-robot", "s1", "--record", "{b}/r.mcap"], "--record", vrobot, "serve"),
    (["pil", "s1", "--record", "{b}/r.npz"], "--record", pil, "serve"),
    (["scenarios", "--copy", "s1", "{b}/s.toml"], "--copy", None, None),
    (["run", "s1", "--log", "{b}/x.mcap"], "--log", None, None),
    (["run", "s1", "--record", "{b}/x.npz"], "--record", None, None),
    (["run", "s1", "--vrobot-record", "{b}/x.mcap"], "--vrobot-record", None, None),
    (["calibrate", "s1", "--write", "{b}/robot.toml"], "--write", None, None),
    (["robot", "params", "s1", "--save", "{b}/robot.toml"], "--save", None, None),
]


@pytest.mark.parametrize(("argv", "flag", "module", "work"), CASES, ids=lambda v: str(v))
def test_an_unwritable_output_is_refused_before_the_work(
    argv: list[str],
    flag: str,
    module: object,
    work: str | None,
    blocked: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    if module is not None and work is not None:
        monkeypatch.setattr(module, work, _no_work)
    args = [a.format(b=blocked) for a in argv]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"twmr: error: {flag} {blocked}/"), err
    assert "it is a file" in err, err


def test_replay_and_log_outputs_are_checked_before_the_work(
    s7_log: Path, blocked: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(replay, "what_if", _no_work)
    argv = ["replay", str(s7_log), "--set", "controller.eps=0.1", "--plot", f"{blocked}/w.png"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"twmr: error: --plot {blocked}/") and "it is a file" in err, err
    for argv in (
        ["log", "plot", str(s7_log), "--plot", f"{blocked}/p.png"],
        ["log", "export", str(s7_log), "--csv", f"{blocked}/p.csv"],
    ):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert "it is a file" in err and str(blocked) in err, err


@pytest.mark.parametrize(
    ("argv", "module", "work"),
    [(["montecarlo", "s1"], montecarlo, "run"), (["tune", "optimize", "s1"], optimize, "optimize")],
)
def test_an_output_directory_that_is_a_file_is_refused(
    argv: list[str],
    module: object,
    work: str,
    blocked: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(module, work, _no_work)
    assert cli.main([*argv, "--out", str(blocked)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"twmr: error: --out {blocked}: is a file; give a directory"), err


def test_twmr_run_notes_gains_that_do_not_stabilise_the_nominal_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """S7 runs the paper's experimental gains, whose nominal loop is unstable (oracle: the
    eigenvalues of A - G k^T, computed here); ``twmr run`` says so before it connects, naming
    the poles, and S1's LQR gains get no such note."""
    import numpy as np
    from twmr import design

    a0, g0 = design.linearize(design.RobotModel())
    poles = np.linalg.eigvals(a0 - np.outer(g0, [-10.0, -0.5, -35.0, -3.0]))
    assert max(poles.real) > 0
    assert cli.main(["run", "s7", "--duration-s", "0.05", "--no-log"]) == 0
    out = capsys.readouterr().out
    first = out.splitlines()[0]
    assert first.startswith("twmr: note: gains k = [-10.0, -0.5, -35.0, -3.0] do not stabilise")
    assert f"{max(poles.real):.4g}" in first and "switching term" in first
    assert "twmr design margins s7" in first
    assert cli.main(["run", "s1", "--duration-s", "0.05", "--no-log"]) == 0
    assert "do not stabilise" not in capsys.readouterr().out


def test_twmr_run_refuses_lqr_gains_that_do_not_stabilise_the_nominal_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Under ``lqr`` nothing but the gains holds the robot: S7's paper gains (unstable on the
    nominal model, oracle: the eigenvalues of A - G k^T) are refused with exit 2 before the
    robot is reached or a log is made, and ``--allow-unstable-gains`` runs them with the
    note. S1's LQR gains under ``lqr`` are not refused."""
    import numpy as np
    from twmr import design

    a0, g0 = design.linearize(design.RobotModel())
    poles = np.linalg.eigvals(a0 - np.outer(g0, [-10.0, -0.5, -35.0, -3.0]))
    growth = f"{max(poles.real):.4g}"
    log = tmp_path / "s7-lqr.mcap"
    lqr = ["--set", "controller.mode=lqr", "--duration-s", "0.05"]
    assert cli.main(["run", "s7", *lqr, "--log", str(log)]) == 2
    cap = capsys.readouterr()
    assert cap.err.startswith("twmr: error: controller gains k = [-10.0, -0.5, -35.0, -3.0]")
    assert growth in cap.err and "not arming" in cap.err and "--allow-unstable-gains" in cap.err
    assert "twmr: connected" not in cap.out and not log.exists()
    assert cli.main(["run", "s7", *lqr, "--log", str(log), "--allow-unstable-gains"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("twmr: note: gains k = [-10.0, -0.5, -35.0, -3.0]")
    assert "nothing else holds the robot under lqr" in out and log.exists()
    assert cli.main(["run", "s1", *lqr, "--no-log"]) == 0
    assert "do not stabilise" not in capsys.readouterr().out
