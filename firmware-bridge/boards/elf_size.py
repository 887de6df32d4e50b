#!/usr/bin/env python3
"""Flash and RAM use of a firmware ELF, against the chip's memory from the board's memory.x.

    python3 elf_size.py FIRMWARE.elf memory.x

Flash is every allocated section stored in the image (``.vector_table``, ``.boot2``,
``.text``, ``.rodata``, ``.data``'s load image); RAM is every allocated section that takes
memory at run time (``.data``, ``.bss``, ``.uninit``) plus nothing for the stack, which
cortex-m-rt places at the top of RAM. Exits 1 when either exceeds the memory.x region.
"""

from __future__ import annotations

import re
import struct
import sys
from pathlib import Path

SHF_ALLOC = 0x2
SHT_NOBITS = 8
SHT_PROGBITS = 1


def sections(elf: bytes) -> list[tuple[str, int, int, int]]:
    """``(name, type, flags, size)`` of every section of a 32-bit little-endian ELF."""
    if elf[:4] != b"\x7fELF" or elf[4] != 1 or elf[5] != 1:
        raise SystemExit("not a 32-bit little-endian ELF")
    (shoff,) = struct.unpack_from("<I", elf, 0x20)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", elf, 0x2E)
    heads = [struct.unpack_from("<IIIIIIIIII", elf, shoff + i * shentsize) for i in range(shnum)]
    strtab = heads[shstrndx]
    names = elf[strtab[4] : strtab[4] + strtab[5]]

    def name(off: int) -> str:
        return names[off : names.index(b"\0", off)].decode()

    return [(name(h[0]), h[1], h[2], h[5]) for h in heads]


def regions(memory_x: str) -> dict[str, int]:
    """Region lengths [bytes] from a linker ``MEMORY`` block (``2048K - 0x100`` and the like)."""
    out = {}
    for m in re.finditer(r"(\w+)\s*:\s*ORIGIN\s*=\s*[^,]+,\s*LENGTH\s*=\s*([^\n]+)", memory_x):
        expr = m.group(2).strip().rstrip(";")
        expr = re.sub(r"(\d+)K", r"(\1*1024)", expr)
        expr = re.sub(r"(\d+)M", r"(\1*1024*1024)", expr)
        if not re.fullmatch(r"[0-9a-fA-Fx()*+\- ]+", expr):
            raise SystemExit(f"memory.x: cannot read LENGTH = {expr}")
        out[m.group(1)] = int(eval(expr))  # noqa: S307 - digits and arithmetic only, checked above
    return out


def main(argv: list[str]) -> int:
    elf_path, mem_path = Path(argv[1]), Path(argv[2])
    secs = [s for s in sections(elf_path.read_bytes()) if s[2] & SHF_ALLOC]
    flash = sum(size for _n, typ, _f, size in secs if typ != SHT_NOBITS)
    ram = sum(size for n, typ, _f, size in secs if n in (".data",) or typ == SHT_NOBITS)
    mem = regions(mem_path.read_text())
    flash_max = mem.get("FLASH", 0) + mem.get("BOOT2", 0)
    ram_max = mem.get("RAM", 0)
    print(
        f"{elf_path.name}: flash {flash} B of {flash_max} ({100 * flash / flash_max:.1f} %), "
        f"RAM {ram} B of {ram_max} ({100 * ram / ram_max:.1f} %) static, stack above"
    )
    for n, typ, _f, size in secs:
        print(f"  {n:<16} {size:>8} B{'  (RAM only)' if typ == SHT_NOBITS else ''}")
    if flash > flash_max or ram > ram_max:
        print(f"{elf_path.name}: does not fit the chip's memory", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
