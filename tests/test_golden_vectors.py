"""The golden wire vectors come from an independent generator, not from our own encoder:
crates/ismc-proto/tests/oracle/golden_vectors.py computes every vector from the field values
(COBS, CRC-32C, CRC-16/CCITT-FALSE, CRC-8/AUTOSAR and FNV-1a written from their specs), and
golden_vectors.txt must be exactly its output."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import GOLDEN_VECTORS as VECTORS

ROOT = Path(__file__).resolve().parents[1]
ORACLE = VECTORS.parent / "oracle" / "golden_vectors.py"


def test_golden_vectors_file_is_the_independent_generators_output() -> None:
    # -I -S: no PYTHONPATH, no site-packages, so the generator can use nothing but the
    # standard library (in particular not twmr or its Rust extension).
    run = subprocess.run(
        [sys.executable, "-I", "-S", str(ORACLE)], capture_output=True, check=True, timeout=60
    )
    assert run.stdout == VECTORS.read_bytes()
    # the schema hash and the 26 vectors of PROTOCOL.md section 7, each once
    lines = run.stdout.decode().splitlines()
    names = [ln.split(" = ")[0] for ln in lines if not ln.startswith("#")]
    assert names[0] == "schema_hash"
    assert len(names) == len(set(names)) == 1 + 26


def test_protocol_md_shows_every_golden_vector() -> None:
    """PROTOCOL.md section 7 is what a firmware author in another language checks against: it
    must show the generator's bytes, not an older schema's."""
    doc = (ROOT / "firmware-bridge" / "PROTOCOL.md").read_text()
    section = doc.split("## 7. Worked examples", 1)[1].split("\n## 8.", 1)[0]
    shown = " ".join(section.split())  # a vector may wrap over indented lines
    for line in VECTORS.read_text().splitlines():
        if line.startswith("#"):
            continue
        name, hexstr = line.split(" = ")
        if name == "schema_hash":
            assert f"SCHEMA_HASH = 0x{int(hexstr, 16):08X}" in doc
            continue
        spaced = " ".join(hexstr[i : i + 2] for i in range(0, len(hexstr), 2))
        assert spaced in shown, name
