#!/usr/bin/env python3
"""Independent oracle for the golden vectors that depend on the schema hash.

Recomputes, in plain Python and without the Rust crate, the FNV-1a 32 of the SCHEMA string
(read from src/lib.rs), the serial Hello and HelloAck frames (payload, seq, CRC-32C LE, COBS,
0x00) and the CAN handshake frames. Run it after any SCHEMA change and paste its output into
golden_vectors.txt:

    python3 crates/ismc-proto/tests/oracle/schema_vectors.py
"""

from __future__ import annotations

import re
import struct
from pathlib import Path


def fnv1a32(data: bytes) -> int:
    h = 0x811C9DC5
    for b in data:
        h ^= b
        h = (h * 0x01000193) & 0xFFFFFFFF
    return h


def crc32c(data: bytes) -> int:
    crc = 0xFFFFFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0x82F63B78 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


def cobs(data: bytes) -> bytes:
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out += bytes([len(block) + 1]) + block
            block = bytearray()
        else:
            block.append(b)
            if len(block) == 254:
                out += bytes([255]) + block
                block = bytearray()
    out += bytes([len(block) + 1]) + block
    return bytes(out)


def frame(payload: bytes, seq: int) -> bytes:
    raw = payload + bytes([seq])
    raw += struct.pack("<I", crc32c(raw))
    return cobs(raw) + b"\x00"


def schema() -> str:
    src = (Path(__file__).resolve().parents[2] / "src" / "lib.rs").read_text()
    body = src.split("pub const SCHEMA: &str = concat!(", 1)[1].split(");", 1)[0]
    return "".join(re.findall(r'"((?:[^"\\]|\\.)*)"', body))


def main() -> None:
    h = fnv1a32(schema().encode())
    nonce = 0xDEADBEEF
    hello = struct.pack("<BHII", 0x01, 1, h, nonce)
    ack = struct.pack("<BHIHII", 0x02, 1, h, 1000, 0x0F, nonce)
    print(f"schema_hash = {h:08x}")
    print(f"frame.hello = {frame(hello, 0).hex()}")
    print(f"frame.hello_ack = {frame(ack, 0).hex()}")
    # CAN, node base 0x120: Hello with nonce 0xBEEF; HelloAck as two frames
    print(f"can.hello = {struct.pack('<HIH', 1, h, 0xBEEF).hex()}")
    print(f"can.hello_ack.a = {struct.pack('<HIH', 1, h, 1000).hex()}")
    print(f"can.hello_ack.b = {struct.pack('<II', 0x0F, 0xBEEF).hex()}")


if __name__ == "__main__":
    main()
