"""``twmr sim``, ``twmr scenarios`` and ``twmr design`` as a new user meets them: checks before
the work, Ctrl-C, long runs, the scenario's own figures, and the small things."""

from __future__ import annotations

import ast
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import twmr
from twmr import cli, scenario, sim
from twmr._tomllib import tomllib

ROOT = Path(__file__).resolve().parents[1]


def run_cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, list[str], list[str]]:
    """``twmr ARGS`` in-process: (exit status, stdout lines, stderr lines)."""
    status = cli.main(list(args))
    out, err = capsys.readouterr()
    return status, out.splitlines(), err.splitlines()


def refused(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    """Assert ``twmr ARGS`` is refused the way bad input is: exit 2, one line on stderr,
    nothing on stdout (so the run did not happen). Returns the message."""
    status, out, err = run_cli(capsys, *args)
    assert status == 2, (out, err)
    assert out == []
    assert len(err) == 1, err
    assert err[0].startswith("twmr: error: ")
    return err[0]


def files_in(d: Path) -> set[str]:
    return {str(p.relative_to(d)) for p in d.rglob("*")}


# ---- 1. checked before the work --------------------------------------------------------------


def test_an_unwritable_plot_is_refused_before_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    # the "directory" is a regular file: no one, root included, can create a file inside it
    msg = refused(capsys, "sim", "s1", "--plot", "afile/out.png")
    assert "--plot afile/out.png" in msg and "not writable" in msg
    assert files_in(tmp_path) == {"afile"}


def test_an_unwritable_csv_is_refused_before_the_plot_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    msg = refused(capsys, "sim", "s1", "--plot", "ok.png", "--csv", "afile/out.csv")
    assert "--csv afile/out.csv" in msg
    assert files_in(tmp_path) == {"afile"}  # no ok.png either


def test_a_directory_as_output_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "d").mkdir()
    msg = refused(capsys, "sim", "s1", "--csv", "d")
    assert "is a directory" in msg
    assert files_in(tmp_path) == {"d"}


def test_plot_and_csv_cannot_be_the_same_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    msg = refused(capsys, "sim", "s1", "--plot", "out.png", "--csv", "./out.png")
    assert "the same file" in msg
    assert files_in(tmp_path) == set()


def test_an_unknown_plot_extension_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    msg = refused(capsys, "sim", "s1", "--plot", "out.xyz")
    assert "'.xyz'" in msg and ".png, .svg, .pdf" in msg
    assert files_in(tmp_path) == set()


def test_the_plot_format_follows_the_extension(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    status, out, _ = run_cli(capsys, "sim", "s1", "--set", "duration_s=1", "--plot", "sub/out.svg")
    assert status == 0
    text = (tmp_path / "sub" / "out.svg").read_text()
    assert "<svg" in text[:1000]  # an SVG, not a PNG under an .svg name
    assert files_in(tmp_path) == {"sub", "sub/out.svg"}


def test_an_empty_scenario_file_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "empty.toml").write_text("# nothing yet\n")
    msg = refused(capsys, "sim", "empty.toml", "--csv", "out.csv")
    assert "empty.toml" in msg and "empty" in msg.split("empty.toml", 1)[1]
    assert files_in(tmp_path) == {"empty.toml"}


def test_a_directory_as_the_scenario_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "scen").mkdir()
    msg = refused(capsys, "sim", "scen")
    assert "scen: is a directory" in msg


# ---- 2. Ctrl-C -----------------------------------------------------------------------------


def test_ctrl_c_stops_a_long_sim_at_once(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "twmr.cli", "sim", "s1", "--set", "duration_s=2000"]
        + ["--csv", "out.csv"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        # a shell's background job ignores SIGINT, and Python would then keep ignoring it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    # the signal goes in once the run is simulating (its CSV is being streamed), however long
    # the interpreter took to start on a loaded machine
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob("out.csv*")) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    time.sleep(0.3)
    assert proc.poll() is None, "the run ended before the signal: make it longer"
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    # "at once": within a few seconds on a loaded VM (well under 0.1 s on a quiet one), where
    # finishing the 2000 s run takes about a minute (a 500 MB CSV)
    try:
        out, err = proc.communicate(timeout=5.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail("still running 5 s after SIGINT")
    assert time.monotonic() - sent < 5.0
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "panic" not in err
    assert err.strip().splitlines() == ["twmr: interrupted"]
    assert list(tmp_path.iterdir()) == []  # no out.csv, no out.csv.part


# ---- 3. long runs: progress bar, --every, streamed CSV --------------------------------------


def test_every_keeps_a_tenth_of_the_rows_with_the_full_runs_values(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    args = ("sim", "s3", "--set", "duration_s=3")
    status, full_out, _ = run_cli(capsys, *args, "--csv", "full.csv")
    assert status == 0
    status, tenth_out, _ = run_cli(capsys, *args, "--csv", "tenth.csv", "--every", "10")
    assert status == 0
    full = pd.read_csv(tmp_path / "full.csv")
    tenth = pd.read_csv(tmp_path / "tenth.csv")
    assert len(full) == 3000 and len(tenth) == 300
    # the full run is the oracle: ticks 0, 10, 20, ... bit for bit
    pd.testing.assert_frame_equal(tenth, full.iloc[::10].reset_index(drop=True), check_exact=True)

    # the printed metrics cover every tick either way
    def metric_lines(lines: list[str]) -> list[str]:
        picked = [ln for ln in lines if "max|u|" in ln or "final x" in ln or "chattering" in ln]
        return [re.sub(r" \(kept every [^)]*\)", "", ln) for ln in picked]

    assert metric_lines(tenth_out) == metric_lines(full_out)
    assert "result     3000 ticks of 1 ms (kept every 10th: 300);" in "\n".join(tenth_out)


def test_a_large_every_keeps_the_figures_quiet(capsys: pytest.CaptureFixture[str]) -> None:
    # one kept tick (t = 0): S5's last-5-s window holds no kept tick, and nothing breaks
    status, out, err = run_cli(capsys, "sim", "s5", "--set", "duration_s=10", "--every", "10000")
    assert status == 0 and err == []
    text = "\n".join(out)
    assert "result     10000 ticks of 1 ms (kept every 10000th: 1);" in text
    assert not [ln for ln in out if ln.startswith("figures")]
    assert "nan" not in text


def test_every_must_be_positive(capsys: pytest.CaptureFixture[str]) -> None:
    msg = refused(capsys, "sim", "s1", "--every", "0")
    assert "--every 0" in msg


def _sim_on_a_terminal(
    tmp_path: Path, *args: str, delay_s: str, cols: int = 100
) -> tuple[int, str]:
    """Run ``twmr sim ARGS`` with stderr on a pseudo-terminal ``cols`` wide (0: one that
    reports no size); returns (status, stderr)."""
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    if cols:
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, cols, 0, 0))
    env = dict(os.environ, TWMR_PROGRESS_DELAY_S=delay_s)
    proc = subprocess.Popen(
        [sys.executable, "-m", "twmr.cli", "sim", *args],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=slave,
        stdin=subprocess.DEVNULL,
        env=env,
    )
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    return proc.wait(timeout=120), b"".join(chunks).decode(errors="replace")


@pytest.mark.parametrize("cols", [100, 0])
def test_a_progress_bar_on_a_terminal_only(tmp_path: Path, cols: int) -> None:
    args = ("s1", "--set", "duration_s=60", "--csv", "out.csv")
    status, err = _sim_on_a_terminal(tmp_path, *args, delay_s="0", cols=cols)
    assert status == 0
    assert "S1 run" in err and "tick" in err and "%" in err
    assert "out.csv" in err and "row" in err  # the CSV write has its own bar
    # on a pipe: nothing on stderr, whatever the delay
    out = subprocess.run(
        [sys.executable, "-m", "twmr.cli", "sim", *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=dict(os.environ, TWMR_PROGRESS_DELAY_S="0"),
        timeout=120,
    )
    assert out.returncode == 0 and out.stderr == ""


def test_no_bar_on_a_terminal_for_a_short_run(tmp_path: Path) -> None:
    status, err = _sim_on_a_terminal(tmp_path, "s1", "--set", "duration_s=1", delay_s="2")
    assert status == 0
    assert err == ""


# ---- 4. small things -----------------------------------------------------------------------


def test_version_is_the_packages(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert capsys.readouterr().out.strip() == f"twmr {project['version']}"
    assert twmr.__version__ == project["version"]


def test_the_python_floor_the_checkers_and_the_toml_reader_agree() -> None:
    """``requires-python`` admits 3.10, which has no ``tomllib``: ``tomli`` is a dependency
    exactly below 3.11, ruff and mypy check for the floor, and no module imports ``tomllib``
    other than through ``twmr._tomllib``, the one guarded import."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    project = config["project"]
    floor = re.fullmatch(r">=\s*3\.(\d+)", project["requires-python"])
    assert floor is not None, project["requires-python"]
    minor = int(floor.group(1))
    assert config["tool"]["ruff"]["target-version"] == f"py3{minor}"
    assert config["tool"]["mypy"]["python_version"] == f"3.{minor}"
    deps = {d.split(";")[0].split(">")[0].strip(): d for d in project["dependencies"]}
    if minor < 11:
        marker = deps["tomli"].split(";")[1].replace(" ", "").replace('"', "'")
        assert marker == "python_version<'3.11'"
    direct, shim = set(), set()
    for path in Path(twmr.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import) and "tomllib" in {a.name for a in node.names}:
                direct.add(path.name)
            elif isinstance(node, ast.ImportFrom) and node.module in ("tomllib", "_tomllib"):
                (direct if node.module == "tomllib" else shim).add(path.name)
    assert direct == {"_tomllib.py"}
    assert {"scenario.py", "robotfile.py"} <= shim


def test_scenarios_copy_writes_the_preset_and_never_clobbers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    preset = (scenario.PRESET_DIR / "s4.toml").read_bytes()
    status, out, _ = run_cli(capsys, "scenarios", "--copy", "S4", "my.toml")
    assert status == 0 and "twmr sim my.toml" in out[0]
    assert (tmp_path / "my.toml").read_bytes() == preset
    # an existing file is kept without --force
    (tmp_path / "my.toml").write_text("# mine\n")
    msg = refused(capsys, "scenarios", "--copy", "s4", "my.toml")
    assert "--force" in msg
    assert (tmp_path / "my.toml").read_text() == "# mine\n"
    status, _, _ = run_cli(capsys, "scenarios", "--copy", "s4", "my.toml", "--force")
    assert status == 0 and (tmp_path / "my.toml").read_bytes() == preset
    assert files_in(tmp_path) == {"my.toml"}  # no temporary file left
    # the copy runs as the preset does
    _, mine, _ = run_cli(capsys, "sim", "my.toml", "--set", "duration_s=2")
    _, theirs, _ = run_cli(capsys, "sim", "s4", "--set", "duration_s=2")
    assert [ln for ln in mine if not ln.startswith("source")] == [
        ln for ln in theirs if not ln.startswith("source")
    ]


def test_scenarios_copy_of_an_unknown_preset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    msg = refused(capsys, "scenarios", "--copy", "s99", "x.toml")
    assert "presets are: s1," in msg
    assert files_in(tmp_path) == set()


def test_s2_is_described_as_it_behaves(capsys: pytest.CaptureFixture[str]) -> None:
    # the README's table says what S2 gives
    row = next(
        ln for ln in (ROOT / "README.md").read_text().splitlines() if ln.startswith("| `s2`")
    )
    claim = "stalls 1.3 cm from the target inside the stiction dead band"
    assert claim in row
    _, out, _ = run_cli(capsys, "scenarios")
    s2 = next(ln for ln in out if ln.split()[0] == "s2")
    assert claim in s2 and "limit cycle" not in s2
    # and it does: the printed rest position is 1.3 cm
    _, out, _ = run_cli(capsys, "sim", "s2")
    x = float(re.search(r"stalled at x (\S+) m", "\n".join(out)).group(1))  # type: ignore[union-attr]
    assert abs(x - 0.013) < 0.0005


@pytest.mark.parametrize("mode,other", [("ismc", "lqr"), ("lqr", "ismc")])
def test_the_comparison_hint_names_the_other_controller(
    mode: str, other: str, capsys: pytest.CaptureFixture[str]
) -> None:
    _, out, _ = run_cli(capsys, "sim", "s6", "--set", "duration_s=1", "--controller", mode)
    text = "\n".join(out)
    assert f"controller {mode}" in text
    hint = [ln for ln in out if ln.startswith("compare")]
    assert hint == [
        f"compare    twmr sim s6 --set duration_s=1 --controller {other}   (this run: {mode})"
    ]
    assert f"with --controller {mode}" not in text


@pytest.mark.parametrize(
    "item,must",
    [
        ("duration_s=abc", ["invalid type: string", "simulated time"]),
        ("plant.friction.stick_bnd=1", ["unknown field", "stick_band"]),
        ("plant.initial_state=[0,0,0.1]", ["4 numbers"]),
        ("seed=1.5", ["expected u64", "noise seed"]),
        ("bogus=1", ["unknown top-level key 'bogus'", "duration_s"]),
    ],
)
def test_set_errors_name_the_override(
    item: str, must: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    msg = refused(capsys, "sim", "s1", "--set", item)
    assert msg.startswith(f"twmr: error: --set {item}: ")
    assert "s1.toml" not in msg
    assert not re.search(r"line \d+ column \d+", msg)
    for m in must:
        assert m in msg


def test_a_file_error_still_names_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("seed = 1.5\n")
    msg = refused(capsys, "sim", str(p), "--set", "duration_s=1")
    assert f"{p}: seed: invalid type" in msg
    assert "--set" not in msg and "column" not in msg


@pytest.mark.parametrize("form", [["--q", "-50,0.1,500,1"], ["--q=-50,0.1,500,1"]])
def test_design_q_may_start_with_a_minus(
    form: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    # argparse would take "-50,..." for an option; both forms reach the design, which refuses
    # a negative weight for what it is
    msg = refused(capsys, "design", "lqr", *form)
    assert "q must be positive semi-definite" in msg and "-50" in msg


def test_design_q_with_a_negative_zero_runs(capsys: pytest.CaptureFixture[str]) -> None:
    # a zero weight on xdot (not on x, which would leave the position undetectable)
    status, a, _ = run_cli(capsys, "design", "lqr", "--q", "50,-0.0,500,1", "--r", "1")
    assert status == 0
    _, b, _ = run_cli(capsys, "design", "lqr", "--q", "50,0,500,1", "--r", "1")
    assert a == b


# ---- 5. the scenario's own figures ----------------------------------------------------------


def test_s4_prints_the_travel_lean_the_closed_form_predicts(
    capsys: pytest.CaptureFixture[str],
) -> None:
    status, out, _ = run_cli(capsys, "sim", "s4")
    assert status == 0
    text = "\n".join(out)
    lean = float(re.search(r"travel lean (\S+) rad", text).group(1))  # type: ignore[union-attr]
    lag = float(re.search(r"travel lag (\S+) m", text).group(1))  # type: ignore[union-attr]
    # docs/MODEL.md section 7: theta_r = asin(r f_r / (m_p g l)), f_r = cg_v v + cg_c, with the
    # paper's r = 0.08 m, m_p = 1.6 kg, l = 0.13 m, g = 9.81 and S4's 0.1 m/s, 0.5 N s/m, 1 N
    closed = math.asin(0.08 * (0.5 * 0.1 + 1.0) / (1.6 * 9.81 * 0.13))
    # the README gives the lean as 0.041 rad: three decimals
    assert abs(lean - closed) < 0.0005
    assert f"closed form asin(r f_r / (m_p g l)) = {closed:.4g}" in text
    assert lag > 0.05  # a lag exists while travelling (the README: 0.151 m)


def test_s5_prints_the_ratio_and_its_closed_form(capsys: pytest.CaptureFixture[str]) -> None:
    _, out, _ = run_cli(capsys, "sim", "s5")
    text = "\n".join(out)
    theta_e = float(re.search(r"theta_e (\S+) rad", text).group(1))  # type: ignore[union-attr]
    e1 = float(re.search(r"\be1 (\S+) m", text).group(1))  # type: ignore[union-attr]
    ratio = float(re.search(r"e1/theta_e (\S+) m/rad", text).group(1))  # type: ignore[union-attr]
    assert ratio == pytest.approx(e1 / theta_e, rel=2e-3)  # 4 significant digits each
    # the README: closed form -3.648
    assert "closed form (A43/B4 - k3) / k1 = -3.648" in text
    assert abs(ratio - -3.648) < 0.01 * 3.648


def test_s7_prints_the_push_displacement(capsys: pytest.CaptureFixture[str]) -> None:
    _, out, _ = run_cli(capsys, "sim", "s7")
    text = "\n".join(out)
    pushed = float(re.search(r"pushed (\S+) m", text).group(1))  # type: ignore[union-attr]
    tr = sim.run("s7")
    during = tr.window(18.0, 22.0)
    assert pushed == pytest.approx(float(np.max(np.abs(tr.x[during]))), rel=5e-4)
    assert pushed > 0.05


def test_every_figure_name_has_an_implementation_and_bad_names_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert set(sim._FIGURE_FUNCS) == set(scenario.FIGURES)
    msg = refused(capsys, "sim", "s1", "--set", 'figures=["lean"]')
    assert "unknown figure 'lean'" in msg and "travel_lean" in msg
