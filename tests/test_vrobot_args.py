"""``twmr virtual-robot`` refuses bad numbers up front, with the flag, the value and the
allowed range from the protocol (exit 2, no traceback), and accepts the range's ends."""

from __future__ import annotations

import pytest
from twmr import cli, protocol, scenario, vrobot

WD = protocol.PARAMS["watchdog_ticks"]


@pytest.mark.parametrize(
    ("flag", "value", "expect"),
    [
        ("--watchdog-ticks", "-5", f"= -5: must be a whole number within {WD.allowed()}"),
        ("--watchdog-ticks", "0", f"= 0: must be a whole number within {WD.allowed()}"),
        (
            "--watchdog-ticks",
            str(int(WD.max) + 1),
            f"= {int(WD.max) + 1}: must be a whole number within {WD.allowed()}",
        ),
        ("--can-base-id", "0x105", "= 0x105: must be a multiple of 0x10 from 0x0 to 0x7f0"),
        ("--can-base-id", "0x800", "= 0x800: must be a multiple of 0x10 from 0x0 to 0x7f0"),
        ("--can-base-id", "-16", "= -16: must be a whole number that is a multiple of 0x10"),
        ("--max-ticks", "0", "= 0: must be a whole number >= 1"),
        ("--max-ticks", "-3", "= -3: must be a whole number >= 1"),
        ("--duration-s", "0", "= 0.0: must be a finite number > 0"),
        ("--duration-s", "nan", "= nan: must be a finite number > 0"),
        ("--duration-s", "inf", "= inf: must be a finite number > 0"),
        ("--idle-timeout-s", "-1", "= -1.0: must be a finite number > 0"),
        ("--reset-at-s", "0", "= 0.0: must be a finite number > 0"),
        ("--reset-at-s", "-2", "= -2.0: must be a finite number > 0"),
        ("--reset-at-s", "inf", "= inf: must be a finite number > 0"),
    ],
)
def test_bad_numbers_exit_2_naming_flag_value_and_range(
    flag: str, value: str, expect: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["virtual-robot", "s1", flag, value]) == 2
    out = capsys.readouterr()
    assert out.out == "", "nothing was served"
    assert "Traceback" not in out.err
    name = flag[2:].replace("-", "_")
    assert out.err.startswith(f"twmr: error: {name} ({flag}) {expect}"), out.err


def test_the_ends_of_the_ranges_are_served() -> None:
    sc = scenario.load("s1")
    lines: list[str] = []
    for wd, base in [(int(WD.min), 0), (int(WD.max), protocol.CAN_BASE_MAX)]:
        res = vrobot.serve(
            sc,
            link="slcan",
            watchdog_ticks=wd,
            can_base_id=base,
            idle_timeout_s=0.05,
            announce=lines.append,
        )
        assert res.reason == "idle"
    assert [line.split()[0] for line in lines] == ["slcan", "slcan"]
    # Whole floats are whole numbers.
    assert vrobot.check_serve_args(50.0, 0x100, 10.0, 1, 2) == (50, 0x100, 10, 1.0, 2.0)
    with pytest.raises(ValueError, match=r"watchdog_ticks \(--watchdog-ticks\) = 2\.5"):
        vrobot.check_serve_args(2.5, 0x100, None, None, 1.0)
    with pytest.raises(ValueError, match="must be a whole number"):
        vrobot.check_serve_args(True, 0x100, None, None, 1.0)
