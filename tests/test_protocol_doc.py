"""PROTOCOL.md states what the crate does: its schema string is ``ismc_proto::SCHEMA`` byte for
byte, and the serial budgets it (and the README) print are the closed forms of the frame
lengths the crate reports."""

from __future__ import annotations

import math
import re
from pathlib import Path

from twmr import _core, protocol

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = (ROOT / "firmware-bridge/PROTOCOL.md").read_text(encoding="utf-8")
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _schema_block() -> str:
    m = re.search(r"The schema string of this document.*?```text\n(.*?)\n```", PROTOCOL, re.S)
    assert m, "PROTOCOL.md section 1 has no schema block"
    return m.group(1)


def test_the_documented_schema_string_is_the_crates() -> None:
    assert _schema_block() == _core.SCHEMA
    # and it is what the hash in the document is the FNV-1a of
    h = 0x811C9DC5
    for b in _schema_block().encode():
        h = ((h ^ b) * 0x01000193) & 0xFFFFFFFF
    assert f"SCHEMA_HASH = 0x{h:08X}" in PROTOCOL
    assert h == _core.SCHEMA_HASH


def _rate(baud: int, bytes_per_tick: float) -> int:
    return math.floor(baud / (10 * bytes_per_tick))


def test_the_serial_budgets_in_protocol_md_and_the_readme_are_the_closed_forms() -> None:
    sensor, command, heartbeat = (protocol.FRAME_LEN[n] for n in ("sensor", "command", "heartbeat"))
    assert (sensor, command, heartbeat) == (56, 15, 16)  # the crate's lengths (section 2 table)
    loop = sensor + command + heartbeat / 100  # one period carries both, heartbeats 1 in 100
    fmt = "{:,}".format
    for baud in (115_200, 921_600):
        through = _rate(baud, sensor)
        assert fmt(through).replace(",", " ") in PROTOCOL, (baud, through)
    for baud, want in ((115_200, 161), (921_600, 1295), (2_000_000, 2810)):
        got = _rate(baud, loop)
        assert got == want, (baud, got)
        text = fmt(got).replace(",", " ")
        assert text in PROTOCOL and text in README, (baud, text)
    # the host's start-up check: 80 % of the Sensor + Command loop at 921 600 Bd
    accepted = f"{math.floor(0.8 * 921_600 / (10 * (sensor + command))):,}".replace(",", " ")
    assert accepted == "1 038"
    assert f"{accepted} Hz" in README and f"{accepted} Hz" in PROTOCOL
    from twmr.link.serial_link import LinkBudgetError, check_rate

    check_rate(921_600, sensor + command, 1038)
    try:
        check_rate(921_600, sensor + command, 1039)
    except LinkBudgetError as e:
        assert "highest tick rate that fits is 1038 Hz" in str(e)
    else:
        raise AssertionError("1039 Hz at 921 600 Bd was accepted")
