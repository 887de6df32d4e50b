"""The benchmark commands still run end to end (quick mode) and write their results. Timings
are not asserted here: they belong to the benchmarks, which report them against targets."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# link.py's Rust benches are the same `ismc-bench` binaries run.py builds and runs; the test
# runs them once (in run.py), and link.py with --smoke (its shortest runs, one short slcan
# run): the command's whole path still runs, in a third of the time
EXTRA = {"run.py": [], "link.py": ["--smoke", "--no-rust", "--slcan-runs", "1", "--slcan-s", "1"]}


def _run(script: str, out: Path) -> Path:
    """``benches/SCRIPT --quick`` into ``out``; returns ``out``."""
    done = subprocess.run(
        [sys.executable, str(ROOT / "benches" / script), "--quick", "--out-dir", str(out)]
        + EXTRA[script],
        capture_output=True,
        text=True,
        timeout=900,
        stdin=subprocess.DEVNULL,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return out


@pytest.fixture(scope="module")
def run_py_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """run.py run once; it runs benches/pil.py, which needs the MCU firmware build: under
    scripts/test.sh its background build is waited for first."""
    from vr_helpers import wait_for_firmware_build

    wait_for_firmware_build()
    return _run("run.py", tmp_path_factory.mktemp("run_py"))


@pytest.mark.parametrize(
    "script,results",
    [
        # run.py needs the firmware: it runs after the other tests (conftest.py)
        pytest.param("run.py", "results.json", marks=pytest.mark.firmware),
        # link.py drives real-time links (a 1 kHz slcan run that must end without the failsafe)
        pytest.param("link.py", "link_results.json", marks=pytest.mark.realtime),
    ],
)
def test_benchmark_command_runs_and_writes_results(
    script: str, results: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    out = request.getfixturevalue("run_py_out") if script == "run.py" else _run(script, tmp_path)
    data = json.loads((out / results).read_text())
    table = data["table"]
    assert len(table) >= 10
    # run.py writes rows as dicts, link.py as [figure, median, p99, unit, target, verdict]
    rows = [
        r
        if isinstance(r, dict)
        else {"median": r[1], "verdict": r[5], "figure": r[0], "unit": r[3]}
        for r in table
    ]
    measured = 0
    for row in rows:
        try:
            median = float(str(row["median"]).replace(",", ""))
        except ValueError:
            continue
        # every reported figure is a real measurement; times and rates are positive, while
        # counts of ticks (how late a command was) and growths per 1e5 ticks (missed ticks, RSS
        # growth) may be 0 or negative, and a lateness is >= 0: against the running minimum of
        # the arrival offsets (link.py's "lateness vs the stepping MCU clock") its median is
        # exactly 0 whenever most offsets are their own minimum, as when the VM steps the
        # virtual robot's clock often
        assert math.isfinite(median), row
        unit = str(row.get("unit", ""))
        if "lateness" in str(row.get("figure", "")):
            assert median >= 0, row
        elif unit != "ticks" and "per 1e5 ticks" not in unit:
            assert median > 0, row
        measured += 1
    assert measured >= 10
    assert any(row.get("verdict") in ("PASS", "FAIL") for row in rows)


@pytest.mark.firmware
def test_pil_benchmark_counts_both_modes(run_py_out: Path) -> None:
    """``benches/pil.py`` (which ``run.py`` runs, into the same output directory) counts the
    firmware's instructions in relay ticks and in balance-failsafe ticks and rates the worst
    against the cycle budget; the counts themselves are figures for the benchmark, not
    asserted here."""
    from vr_helpers import require_pil

    require_pil()
    data = json.loads((run_py_out / "pil_results.json").read_text())
    assert "skipped" not in data, data.get("skipped")
    for mode in ("relay", "failsafe"):
        m = data["modes"][mode]
        assert m["ticks"] > 100, mode
        assert 0 < m["instructions"]["median"] <= m["instructions"]["max"]
        assert m["cycles"]["max"] >= m["instructions"]["max"]  # no instruction takes < 1 cycle
    verdicts = [r[5] for r in data["table"] if "cycles" in r[0]]
    assert len(verdicts) == 2 and set(verdicts) <= {"PASS", "FAIL"}
    assert "31,250" in (run_py_out / "PIL_RESULTS.md").read_text()
