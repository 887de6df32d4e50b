"""The wire protocol's facts, typed, for Python hosts.

Everything here is read from :mod:`twmr._core`, which exports it from its one home in the Rust
crate ``ismc-proto`` (``crates/ismc-proto/src/facts.rs``): the names and masks of the status,
command-flag and capability bits, the parameters with their ids, kinds, units and allowed
ranges, fault codes and their sentences, failsafe modes, parameter statuses, and frame lengths
on the wire. No number is copied by hand, so a Python host cannot drift from the firmware; the
specification is ``firmware-bridge/PROTOCOL.md``.

>>> from twmr import protocol
>>> protocol.encode_param_value("failsafe_mode", "brake") == protocol.FAILSAFE_MODES["brake"]
True
>>> raw = protocol.encode_param_value("tilt_limit_rad", 0.5)
>>> protocol.decode_param_value("tilt_limit_rad", raw)
0.5
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, Final, Literal, cast

from . import _core

PROTOCOL_VERSION: Final[int] = _core.PROTOCOL_VERSION
"""Protocol version carried in the handshake."""
SCHEMA_HASH: Final[int] = _core.SCHEMA_HASH
"""FNV-1a 32 of the schema string; peers with another hash refuse each other."""

STATUS: Final[dict[str, int]] = dict(_core.STATUS_BITS)
"""``Sensor.status`` bits: name -> mask, in bit order."""
FLAGS: Final[dict[str, int]] = dict(_core.CMD_FLAG_BITS)
"""``Command.flags`` bits: name -> mask, in bit order."""
CAPS: Final[dict[str, int]] = dict(_core.CAPABILITY_BITS)
"""``HelloAck.capabilities`` bits: name -> mask, in bit order."""

# The bits a host tests by name (KeyError at import if the Rust side renamed one).
ARMED: Final[int] = STATUS["ARMED"]
HANDSHAKE_DONE: Final[int] = STATUS["HANDSHAKE_DONE"]
FAILSAFE_ACTIVE: Final[int] = STATUS["FAILSAFE_ACTIVE"]
FALLBACK_BALANCING: Final[int] = STATUS["FALLBACK_BALANCING"]
CALIBRATING: Final[int] = STATUS["CALIBRATING"]
FAULT_LATCHED: Final[int] = STATUS["FAULT_LATCHED"]
DUTY_CLAMPED: Final[int] = STATUS["DUTY_CLAMPED"]
FLAG_ARM: Final[int] = FLAGS["ARM"]
FLAG_CLEAR_FAULTS: Final[int] = FLAGS["CLEAR_FAULTS"]
FLAG_BRAKE: Final[int] = FLAGS["BRAKE"]
FLAG_CALIBRATE: Final[int] = FLAGS["CALIBRATE"]
CAP_LOCKSTEP: Final[int] = CAPS["LOCKSTEP"]

MESSAGE_TYPES: Final[dict[str, int]] = dict(_core.MESSAGE_TYPES)
"""Message type name (a message dict's ``"type"``) -> type id."""
FRAME_LEN: Final[dict[str, int]] = dict(_core.FRAME_LEN)
"""Message type name -> bytes of its serial frame on the wire, delimiter included."""
SENSOR_FRAME_LEN: Final[int] = _core.SENSOR_FRAME_LEN
"""Bytes of a serial Sensor frame (the largest frame)."""
COMMAND_FRAME_LEN: Final[int] = _core.COMMAND_FRAME_LEN
"""Bytes of a serial Command frame."""
MAX_FRAME_LEN: Final[int] = _core.MAX_FRAME_LEN
"""Bytes of the largest serial frame."""
NO_COMMAND: Final[int] = _core.NO_COMMAND
"""``Sensor.cmd_age`` when no fresh command was applied on the tick (255)."""

DEFAULT_CAN_BASE: Final[int] = _core.DEFAULT_CAN_BASE
"""Default CAN base id of node 0."""
CAN_IDS_PER_NODE: Final[int] = _core.CAN_IDS_PER_NODE
"""Standard ids a CAN node owns from its base; a base is a multiple of this."""
CAN_BASE_MAX: Final[int] = _core.CAN_BASE_MAX
"""Highest legal CAN base id."""
CAN_CYCLE: Final[dict[str, list[dict[str, Any]]]] = _core.CAN_CYCLE
"""The frames one control tick puts on the bus, by layout (``"classic"``, ``"fd"``); see
:data:`twmr._core.CAN_CYCLE`. The CAN budget (:func:`twmr.link.can_bits_per_tick`) reads it."""
CAN_MAX_BUS_LOAD: Final[float] = _core.CAN_MAX_BUS_LOAD
"""The CAN bus load a tick rate may use at most (0..1)."""

FAILSAFE_MODES: Final[dict[str, int]] = dict(_core.FAILSAFE_MODES)
"""Failsafe mode name -> value of the ``failsafe_mode`` parameter."""
PARAM_STATUS: Final[dict[int, str]] = dict(_core.PARAM_STATUS)
"""``ParamValue.status`` value -> what it means (0 is ``"ok"``)."""
FAULTS: Final[dict[int, tuple[str, str]]] = {
    code: (name, sentence) for code, (name, _bit, sentence) in _core.FAULT_CODES.items()
}
"""Fault code -> ``(name, sentence)``."""
FAULT_BITS: Final[dict[int, int]] = {code: bit for code, (_n, bit, _s) in _core.FAULT_CODES.items()}
"""Fault code -> its bit in ``Sensor.faults``."""

ParamKind = Literal["u32", "f32"]


def _num(v: float) -> str:
    return f"{v:g}"


@dataclass(frozen=True)
class ParamInfo:
    """One MCU parameter as the protocol defines it.

    Values travel as a raw ``u32``: a ``u32`` parameter as the integer, an ``f32`` one as its
    IEEE-754 single-precision bits. Allowed are ``min <= value <= max`` (``min < value`` when
    ``min_exclusive``); an ``f32`` value is checked after rounding to ``f32``, as it arrives.
    """

    name: str
    id: int
    kind: ParamKind
    min: float
    max: float
    min_exclusive: bool
    unit: str
    description: str
    read_only: bool = False
    """The MCU reports it but refuses a set (``ParamStatus`` ``ReadOnly``)."""

    def allowed(self) -> str:
        """The allowed values in words, e.g. ``"1 ..= 60000 ticks"``, ``"> 0 and <= 1"``,
        ``"read-only"``."""
        if self.read_only:
            return "read-only"
        unit = f" {self.unit}" if self.unit else ""
        if self.name == "failsafe_mode":
            names = ", ".join(FAILSAFE_MODES)
            return f"{names} (or {_num(self.min)} ..= {_num(self.max)})"
        if self.min_exclusive:
            return f"> {_num(self.min)} and <= {_num(self.max)}{unit}"
        return f"{_num(self.min)} ..= {_num(self.max)}{unit}"


PARAMS: Final[dict[str, ParamInfo]] = {
    name: ParamInfo(
        name=name,
        id=int(p["id"]),
        kind=cast(ParamKind, p["kind"]),
        min=float(p["min"]),
        max=float(p["max"]),
        min_exclusive=bool(p["min_exclusive"]),
        unit=str(p["unit"]),
        description=str(p["description"]),
        read_only=bool(p["read_only"]),
    )
    for name, p in _core.PARAMS.items()
}
"""Parameter name -> :class:`ParamInfo`, in id order."""
PARAM_NAMES: Final[dict[int, str]] = {p.id: name for name, p in PARAMS.items()}
"""Parameter id -> name."""


def param_info(name: str) -> ParamInfo:
    """The parameter called ``name``; ``ValueError`` naming the known ones otherwise."""
    try:
        return PARAMS[name]
    except KeyError:
        raise ValueError(f"unknown parameter {name!r}; allowed: {', '.join(PARAMS)}") from None


def _f32_bits(x: float) -> int:
    return int(struct.unpack("<I", struct.pack("<f", x))[0])


def _f32_from_bits(raw: int) -> float:
    return float(struct.unpack("<f", struct.pack("<I", raw & 0xFFFF_FFFF))[0])


def encode_param_value(name: str, value: float | int | str) -> int:
    """The raw wire value of parameter ``name`` set to ``value``, range-checked as the firmware
    checks it (the same Rust function, :func:`twmr._core.param_accepts`).

    ``failsafe_mode`` takes a mode name (``"coast"``, ``"brake"``, ``"balance"``) or its value.

    Raises
    ------
    ValueError
        Unknown parameter, a read-only one, a value of the wrong kind, or out of range; the
        message names the parameter, the value and the allowed range.
    """
    p = param_info(name)
    if p.read_only:
        raise ValueError(
            f"{name} is read-only: the MCU reports it ({p.description}), no host sets it"
        )
    if isinstance(value, str):
        if name != "failsafe_mode":
            raise ValueError(f"{name} = {value!r}: must be a number, allowed {p.allowed()}")
        if value not in FAILSAFE_MODES:
            raise ValueError(f"{name} = {value!r}: allowed {p.allowed()}")
        value = FAILSAFE_MODES[value]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} = {value!r}: must be a number, allowed {p.allowed()}")
    if p.kind == "u32":
        if isinstance(value, float) and not value.is_integer():
            raise ValueError(f"{name} = {value!r}: must be a whole number, allowed {p.allowed()}")
        raw = int(value)
        ok = 0 <= raw <= 0xFFFF_FFFF and _core.param_accepts(p.id, raw)
    else:
        x = float(value)
        try:
            raw = _f32_bits(x)
        except OverflowError:  # beyond the f32 range
            raw, ok = 0, False
        else:
            ok = math.isfinite(x) and _core.param_accepts(p.id, raw)
    if not ok:
        raise ValueError(f"{name} = {value!r} is out of range: allowed {p.allowed()}")
    return raw


def decode_param_value(name: str, raw: int) -> int | float | str:
    """The value of parameter ``name`` from its raw wire value: a float for ``f32``
    parameters, a mode name for ``failsafe_mode`` (the number if it is not a known mode), an
    int otherwise."""
    p = param_info(name)
    if p.kind == "f32":
        return _f32_from_bits(int(raw))
    if name == "failsafe_mode":
        by_value = {v: k for k, v in FAILSAFE_MODES.items()}
        return by_value.get(int(raw), int(raw))
    return int(raw)


def _set_bits(bits: int) -> list[int]:
    return [1 << k for k in range(max(int(bits), 0).bit_length()) if bits >> k & 1]


def describe_faults(bits: int) -> list[str]:
    """One sentence per fault latched in ``bits`` (``Sensor.faults``), in code order."""
    by_bit = {FAULT_BITS[code]: sentence for code, (_name, sentence) in FAULTS.items()}
    return [
        by_bit.get(b, f"Unknown fault bit {b.bit_length() - 1} (0x{b:04x}).")
        for b in _set_bits(bits)
    ]


def describe_status(bits: int) -> list[str]:
    """The names of the bits set in ``bits`` (``Sensor.status``), in bit order; an unknown bit
    is shown as ``"bit <n>"``."""
    by_bit = {mask: name for name, mask in STATUS.items()}
    return [by_bit.get(b, f"bit {b.bit_length() - 1}") for b in _set_bits(bits)]


__all__ = [
    "PROTOCOL_VERSION",
    "SCHEMA_HASH",
    "STATUS",
    "FLAGS",
    "CAPS",
    "ARMED",
    "HANDSHAKE_DONE",
    "FAILSAFE_ACTIVE",
    "FALLBACK_BALANCING",
    "CALIBRATING",
    "FAULT_LATCHED",
    "DUTY_CLAMPED",
    "FLAG_ARM",
    "FLAG_CLEAR_FAULTS",
    "FLAG_BRAKE",
    "FLAG_CALIBRATE",
    "CAP_LOCKSTEP",
    "MESSAGE_TYPES",
    "FRAME_LEN",
    "SENSOR_FRAME_LEN",
    "COMMAND_FRAME_LEN",
    "MAX_FRAME_LEN",
    "DEFAULT_CAN_BASE",
    "CAN_IDS_PER_NODE",
    "CAN_BASE_MAX",
    "CAN_CYCLE",
    "CAN_MAX_BUS_LOAD",
    "FAILSAFE_MODES",
    "PARAM_STATUS",
    "FAULTS",
    "FAULT_BITS",
    "ParamKind",
    "ParamInfo",
    "PARAMS",
    "PARAM_NAMES",
    "param_info",
    "encode_param_value",
    "decode_param_value",
    "describe_faults",
    "describe_status",
]
