"""The MCU build's flash and RAM check (firmware-bridge/boards/elf_size.py), on a 32-bit ELF made
here with known section sizes, against memory.x regions written here."""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "firmware-bridge" / "boards" / "elf_size.py"

# (name, type, flags, size): PROGBITS = 1, NOBITS = 8, SHF_ALLOC = 2
SECTIONS = [
    (".vector_table", 1, 2, 192),
    (".text", 1, 6, 30_000),
    (".rodata", 1, 2, 1_000),
    (".data", 1, 3, 100),
    (".bss", 8, 3, 5_000),
    (".comment", 1, 0, 77),  # not allocated: neither flash nor RAM
]
FLASH_B = 192 + 30_000 + 1_000 + 100
RAM_B = 100 + 5_000


def make_elf(path: Path) -> None:
    names = b"\0" + b"".join(n.encode() + b"\0" for n, *_ in SECTIONS) + b".shstrtab\0"
    offs, pos = [], 1
    for n, *_ in SECTIONS:
        offs.append(pos)
        pos += len(n) + 1
    shstr_name = pos
    strtab_off = 52
    shoff = strtab_off + len(names)
    heads = [struct.pack("<10I", *([0] * 10))]  # the null section
    for (_n, typ, flags, size), off in zip(SECTIONS, offs, strict=True):
        heads.append(struct.pack("<10I", off, typ, flags, 0, 0, size, 0, 0, 4, 0))
    heads.append(struct.pack("<10I", shstr_name, 3, 0, 0, strtab_off, len(names), 0, 0, 1, 0))
    ident = b"\x7fELF" + bytes([1, 1, 1]) + bytes(9)
    header = ident + struct.pack(
        "<HHIIIIIHHHHHH", 2, 40, 1, 0, 0, shoff, 0, 52, 0, 0, 40, len(heads), len(heads) - 1
    )
    path.write_bytes(header + names + b"".join(heads))


def run(tmp: Path, flash: str, ram: str) -> subprocess.CompletedProcess[str]:
    make_elf(tmp / "fw.elf")
    (tmp / "memory.x").write_text(
        "MEMORY {\n"
        "    BOOT2 : ORIGIN = 0x10000000, LENGTH = 0x100\n"
        f"    FLASH : ORIGIN = 0x10000100, LENGTH = {flash}\n"
        f"    RAM   : ORIGIN = 0x20000000, LENGTH = {ram}\n"
        "}\n"
    )
    return subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp / "fw.elf"), str(tmp / "memory.x")],
        capture_output=True,
        text=True,
    )


def test_flash_and_ram_are_the_allocated_sections(tmp_path: Path) -> None:
    out = run(tmp_path, "2048K - 0x100", "256K")
    assert out.returncode == 0, out.stderr
    assert f"flash {FLASH_B} B of {2048 * 1024}" in out.stdout
    assert f"RAM {RAM_B} B of {256 * 1024}" in out.stdout


@pytest.mark.parametrize(
    "flash,ram", [(f"{FLASH_B - 256 - 1}", "256K"), ("2048K - 0x100", f"{RAM_B - 1}")]
)
def test_a_firmware_that_does_not_fit_fails(tmp_path: Path, flash: str, ram: str) -> None:
    out = run(tmp_path, flash, ram)
    assert out.returncode == 1
    assert "does not fit" in out.stderr


def test_exactly_full_fits(tmp_path: Path) -> None:
    assert run(tmp_path, f"{FLASH_B - 256}", f"{RAM_B}").returncode == 0
