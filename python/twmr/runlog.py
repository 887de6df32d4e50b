"""Run logs: the MCAP files of ``twmr run`` and of the virtual robot (``docs/LOG_FORMAT.md``).

:func:`read_log` reads a log into a :class:`RunLog`: the metadata records, and every channel
as numpy columns. It reads a complete file, and also a file whose writer was killed (no summary,
no footer, possibly a half-written last chunk). That file is read record by record up to the cut,
and ``RunLog.recovered`` and ``RunLog.recovery_note`` say what was lost.

- A complete chunk is read only if its CRC matches; a chunk that fails its CRC is skipped.
- The records of a chunk cut by the end of the file, or still open (a Rust writer leaves its
  placeholder header, with all-ones lengths), are read as far as they are complete. These
  records have no CRC to check them, and reading stops at the first one that is cut or invalid.

Channels
--------
``/sensor``, ``/control``, ``/timing``, ``/link`` and ``/truth`` become ``dict[str, ndarray]``
(``RunLog.sensor`` ...), one column per JSON field, one row per message in file order. The type
of a column follows the JSON values:

- booleans give ``bool``, integers ``int64``, numbers ``float64`` (a ``null`` is NaN), strings
  ``str``;
- equal-length arrays of numbers give 2-D columns (``sensor["gyro"]`` is (n, 3),
  ``control["estimate"]`` is (n, 4));
- anything else gives an object array.

``/messages`` becomes a list of ``{"log_time_ns", "direction", "message"}``, ``/events`` a
list of ``(time_ns, level, message)``, and ``/gains`` (live gain updates) a list of its
records, each with ``log_time_ns`` added. A channel of any other topic is kept in ``RunLog.raw``,
as a list of its decoded JSON values (or of the bytes, for another encoding). ``RunLog.log_time_ns``
and ``RunLog.publish_time_ns`` hold each topic's message times [ns].

CSV columns (:meth:`RunLog.to_csv`)
-----------------------------------
A host log has one row per tick. ``/sensor``, ``/control`` and ``/timing`` are joined on
``tick``; a tick counted twice (a restarted MCU) gives two rows, matched in order. Rows are in
the order of their ``log_time``. The columns are:

- ``tick``, ``log_time_ns`` (host receive time [ns since the Unix epoch]).
- From ``/sensor``: ``timestamp_us``, ``enc_left_counts``, ``enc_right_counts``,
  ``gyro_x_radps``, ``gyro_y_radps``, ``gyro_z_radps``, ``accel_x_mps2``, ``accel_y_mps2``,
  ``accel_z_mps2``, ``battery_mv``, ``status``, ``faults``, ``cmd_age``, ``refused_cmds``.
- From ``/control``: ``t_s``, ``phase``, ``x_m``, ``xdot_mps``, ``theta_rad``,
  ``thetadot_radps`` (the estimate), ``x_ref_m``, ``xdot_ref_mps``, ``theta_ref_rad``,
  ``thetadot_ref_radps``, ``gamma_c_nm``, ``u0_nm``, ``u1_nm``, ``u_nm``, ``sigma``,
  ``duty_cmd_left``, ``duty_cmd_right``, ``duty_left``, ``duty_right``, ``flags``, ``cmd_tick``,
  ``host_faults``, ``saturated``.
- From ``/timing``: ``rx_to_tx_us``, ``lateness_us``, ``answered``.

A virtual-robot record has one row per ``/truth`` message, with the columns ``tick``,
``time_s``, ``x_m``, ``xdot_mps``, ``theta_rad``, ``thetadot_radps``, ``duty_left``,
``duty_right``, ``status`` and ``faults``.

Fields a newer writer adds come after these columns, named after the field (``name_0``,
``name_1``... for arrays), with the channel name in front if the name is taken. Floats are
written with ``repr``, so they read back bit for bit. Booleans are written ``1`` or ``0``. An
empty cell means no value: a JSON ``null``, or no message of that channel for the tick.
"""

from __future__ import annotations

import csv
import functools
import json
import math
import re
import struct
import zlib
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import _core, protocol
from ._files import atomic_output
from .errors import TwmrError

__all__ = [
    "RunLog",
    "RunLogError",
    "read_log",
    "plot_log",
    "write_vrobot_log",
    "vrobot_record",
    "bit_names",
    "fault_names",
    "fault_description",
    "command_age_ticks",
    "STATUS_BITS",
    "FAULT_CODES",
    "HOST_FAULT_BITS",
    "NO_STOP_RECORD",
]

MAGIC = b"\x89MCAP0\r\n"
_OPEN = (1 << 64) - 1  # the length a Rust writer leaves in the header of a chunk it has not closed

# opcodes (MCAP specification)
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_METADATA, _DATA_END = 0x0C, 0x0F
_OPNAMES = {
    0x01: "Header",
    0x02: "Footer",
    0x03: "Schema",
    0x04: "Channel",
    0x05: "Message",
    0x06: "Chunk",
    0x07: "MessageIndex",
    0x08: "ChunkIndex",
    0x09: "Attachment",
    0x0A: "AttachmentIndex",
    0x0B: "Statistics",
    0x0C: "Metadata",
    0x0D: "MetadataIndex",
    0x0E: "SummaryOffset",
    0x0F: "DataEnd",
}

#: ``Sensor.status`` bits, from the protocol crate (:mod:`twmr.protocol`): bit -> name.
STATUS_BITS = {mask.bit_length() - 1: name for name, mask in protocol.STATUS.items()}
#: FaultCode, from the protocol crate: code -> name; ``Sensor.faults`` bit is ``code - 1``.
FAULT_CODES = {code: name for code, (name, _sentence) in protocol.FAULTS.items()}
#: Host safety bits (``ismc_core::safety::fault``): bit -> name.
HOST_FAULT_BITS = {bit: name for bit, (name, _sentence) in _core.CORE_FAULT_BITS.items()}
#: foxglove.Log levels.
LEVELS = {0: "unknown", 1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}
#: The stop reason of a log without a ``twmr.stop`` record.
NO_STOP_RECORD = "unknown (no stop record: the host did not finish)"

_COLUMN_TOPICS = {
    "/sensor": "sensor",
    "/control": "control",
    "/timing": "timing",
    "/link": "link",
    "/truth": "truth",
    "/setpoint": "setpoint",
}

# CSV names of the documented fields: field -> column names (one per element of an array)
_CSV_FIELDS: dict[str, dict[str, list[str]]] = {
    "sensor": {
        "timestamp_us": ["timestamp_us"],
        "encoders": ["enc_left_counts", "enc_right_counts"],
        "gyro": ["gyro_x_radps", "gyro_y_radps", "gyro_z_radps"],
        "accel": ["accel_x_mps2", "accel_y_mps2", "accel_z_mps2"],
        "battery_mv": ["battery_mv"],
        "status": ["status"],
        "faults": ["faults"],
        "cmd_age": ["cmd_age"],
        "refused_cmds": ["refused_cmds"],
    },
    "control": {
        "t_s": ["t_s"],
        "phase": ["phase"],
        "estimate": ["x_m", "xdot_mps", "theta_rad", "thetadot_radps"],
        "x_ref": ["x_ref_m", "xdot_ref_mps", "theta_ref_rad", "thetadot_ref_radps"],
        "gamma_c_nm": ["gamma_c_nm"],
        "u0_nm": ["u0_nm"],
        "u1_nm": ["u1_nm"],
        "u_nm": ["u_nm"],
        "sigma": ["sigma"],
        "duty_cmd": ["duty_cmd_left", "duty_cmd_right"],
        "duty": ["duty_left", "duty_right"],
        "flags": ["flags"],
        "cmd_tick": ["cmd_tick"],
        "host_faults": ["host_faults"],
        "saturated": ["saturated"],
    },
    "timing": {
        "rx_to_tx_us": ["rx_to_tx_us"],
        "lateness_us": ["lateness_us"],
        "answered": ["answered"],
    },
    "truth": {
        "time_s": ["time_s"],
        "state": ["x_m", "xdot_mps", "theta_rad", "thetadot_radps"],
        "duty": ["duty_left", "duty_right"],
        "status": ["status"],
        "faults": ["faults"],
        "yaw": ["psi_rad", "psidot_radps", "world_x_m", "world_y_m"],
    },
}

# JSON Schemas of the virtual robot's record (LOG_FORMAT.md)
TRUTH_SCHEMA: dict[str, Any] = {
    "title": "twmr.Truth",
    "description": "The virtual robot's ground truth, one message per tick",
    "type": "object",
    "properties": {
        "tick": {"type": "integer", "description": "robot tick"},
        "time_s": {"type": "number", "description": "time since release [s]"},
        "state": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 4,
            "maxItems": 4,
            "description": "true plant state [x m, xdot m/s, theta rad, thetadot rad/s]",
        },
        "duty": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 2,
            "maxItems": 2,
            "description": "duty applied [left, right] (0 for coast and brake)",
        },
        "status": {"type": "integer", "description": "firmware status bits"},
        "faults": {"type": "integer", "description": "latched fault bits (code - 1)"},
        "yaw": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 4,
            "maxItems": 4,
            "description": "true heading and world position [psi rad, psidot rad/s, X m, Y m]",
        },
    },
}
LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of log message",
        },
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [
                {"title": "UNKNOWN", "const": 0},
                {"title": "DEBUG", "const": 1},
                {"title": "INFO", "const": 2},
                {"title": "WARNING", "const": 3},
                {"title": "ERROR", "const": 4},
                {"title": "FATAL", "const": 5},
            ],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
}


class RunLogError(TwmrError, ValueError):
    """A file is not a run log (not MCAP at all, or not readable); the message names it."""


# ---------------------------------------------------------------- names of bits


def bit_names(bits: int, names: Mapping[int, str]) -> str:
    """``"A|B"`` for the set bits of ``bits`` (``bitN`` for bits without a name), or ``"none"``.

    Parameters
    ----------
    bits : int
        Bit field.
    names : mapping
        Bit number -> name.
    """
    bits = int(bits)
    out = [names.get(i, f"bit{i}") for i in range(bits.bit_length()) if bits >> i & 1]
    return "|".join(out) if out else "none"


def fault_names(bits: int) -> list[str]:
    """Names of the fault codes whose bits (``code - 1``) are set in ``bits``."""
    bits = int(bits)
    return [
        FAULT_CODES.get(i + 1, f"code {i + 1}") for i in range(bits.bit_length()) if bits >> i & 1
    ]


def command_age_ticks(
    sensor_rows: Iterable[Mapping[str, Any]], armed_ticks: Iterable[int]
) -> list[float]:
    """How old the command in force at the MCU was on each armed tick [ticks].

    From the MCU's own report (``/sensor.cmd_age``, PROTOCOL.md section 9): on a tick that
    applied a command, its age; on a tick that applied none (``cmd_age`` 255), the age of the
    last one applied plus the ticks since. 0 means the command answered the previous tick's
    sensor, as in lock step.

    Parameters
    ----------
    sensor_rows : iterable of mapping
        The ``/sensor`` rows, in tick order (``tick``, ``cmd_age``).
    armed_ticks : iterable of int
        The ticks to report (those the host's ``/control`` shows armed).
    """
    armed = set(int(t) for t in armed_ticks)
    out: list[float] = []
    last: tuple[int, int] | None = None  # (tick applied, its age)
    for r in sensor_rows:
        tick, age = int(r["tick"]), int(r["cmd_age"])
        if age != protocol.NO_COMMAND:
            last = (tick, age)
        if tick in armed and last is not None:
            out.append(float(tick - last[0] + last[1]))
    return out


@functools.cache
def fault_description(code: int) -> str:
    """The firmware's sentence for a fault code (``FaultCode::description``, from the protocol
    crate), or ``""`` for a code the protocol does not know."""
    return protocol.FAULTS.get(int(code), ("", ""))[1]


# ---------------------------------------------------------------- the record scanner


@dataclass
class _Msg:
    topic: str
    log_time: int
    publish_time: int
    value: Any


@dataclass
class _Scan:
    """What a pass over the file's records found."""

    size: int
    schemas: dict[int, str] = field(default_factory=dict)
    channels: dict[int, tuple[str, str, int]] = field(default_factory=dict)
    messages: list[_Msg] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    data_end: bool = False
    footer: bool = False
    cut_at: int | None = None
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


_json_decode = json.JSONDecoder().decode


class _Invalid(TwmrError):
    """A record that cannot be parsed; the scanner (:func:`_scan`) catches it and reports it."""


def _stream(body: bytes) -> Any:
    from io import BytesIO

    from mcap.data_stream import ReadDataStream

    return ReadDataStream(BytesIO(body))


def _parse_top(op: int, body: bytes) -> Any:
    """Parse a complete record body with the ``mcap`` package's record classes."""
    from mcap import records

    cls: Any = {
        _SCHEMA: records.Schema,
        _CHANNEL: records.Channel,
        _CHUNK: records.Chunk,
        _METADATA: records.Metadata,
    }[op]
    try:
        return cls.read(_stream(body))
    except Exception as exc:  # the mcap readers raise struct.error, EndOfFile, UnicodeError...
        raise _Invalid(f"{type(exc).__name__}: {exc}") from None


def _decode(scan: _Scan, channel_id: int, data: bytes) -> tuple[str, Any]:
    """``(topic, value)`` of a message: its JSON, or the bytes for another encoding."""
    ch = scan.channels.get(channel_id)
    if ch is None:
        raise _Invalid(f"a message on channel {channel_id}, which no Channel record defined")
    topic, encoding, _ = ch
    if encoding != "json":
        return topic, bytes(data)
    try:
        return topic, _json_decode(bytes(data).decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise _Invalid(f"a message on {topic} is not JSON ({exc})") from None


def _message(scan: _Scan, body: bytes) -> _Msg:
    if len(body) < 22:
        raise _Invalid(f"a Message record of {len(body)} bytes (at least 22)")
    channel_id, _seq, log_time, publish_time = struct.unpack_from("<HIQQ", body, 0)
    topic, value = _decode(scan, channel_id, body[22:])
    return _Msg(topic, log_time, publish_time, value)


def _add_schema(scan: _Scan, body: bytes) -> None:
    s = _parse_top(_SCHEMA, body)
    scan.schemas[int(s.id)] = str(s.name)


def _add_channel(scan: _Scan, body: bytes) -> None:
    c = _parse_top(_CHANNEL, body)
    scan.channels[int(c.id)] = (str(c.topic), str(c.message_encoding), int(c.schema_id))


def _chunk_records(scan: _Scan, data: bytes, strict: bool) -> tuple[int, str]:
    """Read the records in a chunk's (uncompressed) data.

    Returns the number of messages read, and why reading stopped before the end of ``data``
    (``""`` if it did not). With ``strict`` (a chunk whose CRC matched) an invalid record is a
    warning; otherwise it is where the readable part ends.
    """
    i, n, messages = 0, len(data), []
    stop = ""
    while i < n:
        if n - i < 9:
            stop = f"a record header cut after {n - i} of 9 bytes"
            break
        op, length = struct.unpack_from("<BQ", data, i)
        if op not in (_SCHEMA, _CHANNEL, _MESSAGE) and op < 0x80:
            stop = f"no record at offset {i} (opcode 0x{op:02x})"
            break
        if length > n - i - 9:
            stop = f"a {_OPNAMES.get(op, 'record')} cut after {n - i - 9} of {length} bytes"
            break
        body = data[i + 9 : i + 9 + length]
        try:
            if op == _SCHEMA:
                _add_schema(scan, body)
            elif op == _CHANNEL:
                _add_channel(scan, body)
            elif op == _MESSAGE:
                messages.append(_message(scan, body))
        except _Invalid as exc:
            stop = str(exc)
            break
        i += 9 + length
    if stop and strict:
        scan.warnings.append(f"a chunk whose CRC matched holds an invalid record: {stop}")
    scan.messages.extend(messages)
    return len(messages), stop


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    try:
        if compression == "zstd":
            import zstandard

            return bytes(zstandard.ZstdDecompressor().decompress(data, max_output_size=size))
        if compression == "lz4":
            import lz4.frame

            return bytes(lz4.frame.decompress(data))
    except ImportError:
        raise _Invalid(f"chunk compression {compression!r} needs a module not installed") from None
    except Exception as exc:
        raise _Invalid(f"the {compression} chunk does not decompress ({exc})") from None
    raise _Invalid(f"unknown chunk compression {compression!r}")


def _chunk(scan: _Scan, pos: int, body: bytes) -> None:
    c = _parse_top(_CHUNK, body)
    data = _decompress(str(c.compression), bytes(c.data), int(c.uncompressed_size))
    if c.uncompressed_crc != 0 and zlib.crc32(data) != c.uncompressed_crc:
        scan.notes.append(f"the Chunk record at byte {pos} fails its CRC and was skipped")
        return
    _chunk_records(scan, data, strict=True)


def _partial_chunk(scan: _Scan, pos: int, body: bytes, declared: int) -> None:
    """The chunk at ``pos`` is cut by the end of the file (``body`` is what there is of it)."""
    state = (
        "still open (its writer had not closed it)"
        if declared == _OPEN
        else f"cut after {len(body)} of {declared} bytes"
    )
    what = f"the file ends inside the Chunk record at byte {pos}, {state}"
    try:
        if len(body) < 32:
            raise _Invalid("its header is cut")
        (clen,) = struct.unpack_from("<I", body, 28)
        if clen > 64 or len(body) < 32 + clen + 8:
            raise _Invalid("its header is cut")
        compression = body[32 : 32 + clen].decode("utf-8")
        (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
        data = body[32 + clen + 8 :]
        if rlen != _OPEN:
            data = data[:rlen]
        if compression:
            raise _Invalid(f"it is {compression}-compressed, so its records cannot be read")
    except (_Invalid, UnicodeDecodeError) as exc:
        scan.notes.append(f"{what}; {exc}")
        return
    n, stop = _chunk_records(scan, data, strict=False)
    end = f", then {stop}" if stop else ""
    scan.notes.append(f"{what}; {n} complete messages were read from it (no CRC to check){end}")


def _scan(path: Path) -> _Scan:
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise RunLogError(f"{path}: cannot read the log: {exc.strerror or exc}") from None
    with fh:
        size = path.stat().st_size
        magic = fh.read(8)
        if magic != MAGIC:
            found = f"it starts with {magic[:8]!r}" if magic else "it is empty"
            raise RunLogError(
                f"{path}: not an MCAP file: {found}, not the MCAP magic {MAGIC!r} "
                "(a run log of `twmr run` or `twmr virtual-robot --record FILE.mcap`)"
            )
        scan = _Scan(size=size)
        pos = 8
        while not scan.footer:
            if pos >= size:
                scan.cut_at = pos
                scan.notes.append(f"the file ends after a complete record, at byte {pos}")
                break
            head = fh.read(9)
            if len(head) < 9:
                scan.cut_at = pos
                name = _OPNAMES.get(head[0], "next") if head else "next"
                scan.notes.append(
                    f"the file ends inside the header of the {name} record at byte {pos} "
                    f"({len(head)} of 9 bytes)"
                )
                break
            op, length = struct.unpack("<BQ", head)
            avail = size - pos - 9
            name = _OPNAMES.get(op, f"opcode 0x{op:02x}")
            if op == _CHUNK and (length == _OPEN or length > avail):
                _partial_chunk(scan, pos, fh.read(avail), length)
                scan.cut_at = pos
                break
            if op == 0 or (op > 0x0F and op < 0x80):
                scan.cut_at = pos
                scan.notes.append(f"byte {pos} holds no MCAP record (opcode 0x{op:02x})")
                break
            if length > avail:
                scan.cut_at = pos
                scan.notes.append(
                    f"the file ends inside the {name} record at byte {pos} "
                    f"({avail} of {length} bytes)"
                )
                break
            body = fh.read(length)
            try:
                if op == _SCHEMA:
                    _add_schema(scan, body)
                elif op == _CHANNEL:
                    _add_channel(scan, body)
                elif op == _MESSAGE:
                    scan.messages.append(_message(scan, body))
                elif op == _CHUNK:
                    _chunk(scan, pos, body)
                elif op == _METADATA:
                    m = _parse_top(_METADATA, body)
                    scan.metadata[str(m.name)] = {str(k): str(v) for k, v in m.metadata.items()}
                elif op == _DATA_END:
                    scan.data_end = True
                elif op == _FOOTER:
                    scan.footer = True
            except _Invalid as exc:
                scan.cut_at = pos
                scan.notes.append(f"the {name} record at byte {pos} is invalid: {exc}")
                break
            pos += 9 + length
    return scan


# ---------------------------------------------------------------- columns


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _objects(values: Sequence[Any]) -> np.ndarray:
    out = np.empty(len(values), dtype=object)
    out[:] = list(values)
    return out


_NONE = type(None)


def _column(values: Sequence[Any]) -> np.ndarray:
    """One numpy column from the JSON values of one field (``None`` where it is missing)."""
    types = set(map(type, values))
    missing = _NONE in types
    types.discard(_NONE)
    if not types:
        return _objects(values)
    if types == {bool}:
        return _objects(values) if missing else np.asarray(values, dtype=bool)
    if types <= {int, float}:
        if types == {int} and not missing:
            try:
                return np.asarray(values, dtype=np.int64)
            except OverflowError:
                pass
        if missing:
            values = [math.nan if v is None else v for v in values]
        return np.asarray(values, dtype=np.float64)
    if types == {str} and not missing:
        return np.asarray(values, dtype=str)
    if types == {list}:
        present = [v for v in values if v is not None]
        lengths = set(map(len, present))
        if len(lengths) == 1:
            width = lengths.pop()
            etypes = {type(e) for v in present for e in v}
            if etypes <= {int, float, _NONE}:
                rows = [[None] * width if v is None else v for v in values]
                if etypes == {int} and not missing:
                    try:
                        return np.asarray(rows, dtype=np.int64).reshape(len(rows), width)
                    except OverflowError:
                        pass
                if missing or _NONE in etypes:
                    rows = [[math.nan if e is None else e for e in r] for r in rows]
                return np.asarray(rows, dtype=np.float64).reshape(len(rows), width)
    return _objects(values)


def _columns(rows: Sequence[Any]) -> dict[str, np.ndarray]:
    keys: dict[str, None] = {}
    for r in rows:
        keys.update(dict.fromkeys(r))
    return {k: _column([r.get(k) for r in rows]) for k in keys}


def _percentiles(values: np.ndarray) -> dict[str, float] | None:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if not len(v):
        return None
    return {
        "p50": float(np.percentile(v, 50)),
        "p99": float(np.percentile(v, 99)),
        "max": float(np.max(v)),
        "n": len(v),
    }


#: The real-time ticker's numbers in a virtual robot's metadata (:func:`twmr.vrobot.ticker_meta`).
TICKER_META_NUMBERS = (
    "ticks_served",
    "ticks_missed",
    "missed_per_1e5",
    "lateness_p50_us",
    "lateness_p99_us",
    "lateness_max_us",
)


def _meta_value(text: str | None) -> Any:
    """A metadata value that holds a JSON literal (number, ``null``, ``true``...), parsed."""
    if text is None or text.strip().lower() in ("", "null", "none"):
        return None
    try:
        return json.loads(text)
    except ValueError:
        return text


def _plain(v: Any) -> Any:
    """A numpy scalar or array as a plain Python value."""
    return v.tolist() if isinstance(v, (np.generic, np.ndarray)) else v


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "" if math.isnan(v) else repr(float(v))
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


# ---------------------------------------------------------------- the log


@dataclass
class RunLog:
    """One run log, read by :func:`read_log`.

    Attributes
    ----------
    path : Path
        The file.
    size_bytes : int
        Its size [bytes].
    metadata : dict
        Metadata records by name (``"twmr"``, ``"twmr.stop"``, ``"twmr.vrobot"``), each a
        ``dict[str, str]``.
    topics : dict
        Schema name of each topic's channel.
    sensor, control, timing, link, truth, setpoint : dict of ndarray
        The columns of ``/sensor``, ``/control``, ``/timing``, ``/link``, ``/truth`` and
        ``/setpoint`` (``tick``, ``v_mps``, ``omega_radps``: the live setpoints given; empty
        when the log has no such channel); see the module docs.
    messages : list of dict
        ``/messages``: ``{"log_time_ns", "direction", "message"}``, ``message`` in the bindings'
        dict form.
    events : list of tuple
        ``/events``: ``(time_ns, level, message)``, level 1 debug ... 5 fatal.
    gains : list of dict
        ``/gains``: every live gain update, applied or refused (``id``, ``status``, ``tick``,
        ``staged_tick``, ``client``, ``request``, ``set``, ``old``, ``new``, ``reason``), with
        ``log_time_ns``.
    raw : dict
        Channels of other topics: the decoded JSON values (bytes for another encoding).
    log_time_ns, publish_time_ns : dict of ndarray
        Each topic's message times [ns], in file order.
    file_order : dict of ndarray
        Each topic's messages' positions among all the file's messages (0, 1, ...): the order
        the writer wrote them in, across topics (``twmr replay`` interleaves ``/sensor`` and
        ``/messages`` by it).
    recovered : bool
        The file has no footer, or a part of it could not be read: it was read record by
        record up to the cut.
    recovery_note : str
        What was cut or skipped (``""`` when not recovered).
    warnings : list of str
        Anything else read oddly (a message that is not JSON, a row that is not an object).
    """

    path: Path
    size_bytes: int = 0
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    topics: dict[str, str] = field(default_factory=dict)
    sensor: dict[str, np.ndarray] = field(default_factory=dict)
    control: dict[str, np.ndarray] = field(default_factory=dict)
    timing: dict[str, np.ndarray] = field(default_factory=dict)
    link: dict[str, np.ndarray] = field(default_factory=dict)
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    setpoint: dict[str, np.ndarray] = field(default_factory=dict)
    messages: list[dict[str, Any]] = field(default_factory=list)
    events: list[tuple[int, int, str]] = field(default_factory=list)
    gains: list[dict[str, Any]] = field(default_factory=list)
    raw: dict[str, list[Any]] = field(default_factory=dict)
    log_time_ns: dict[str, np.ndarray] = field(default_factory=dict)
    publish_time_ns: dict[str, np.ndarray] = field(default_factory=dict)
    file_order: dict[str, np.ndarray] = field(default_factory=dict)
    recovered: bool = False
    recovery_note: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def kind(self) -> str:
        """``"host"`` (a ``twmr run`` log), ``"vrobot"`` (a virtual robot's record) or
        ``"unknown"``."""
        if "twmr.vrobot" in self.metadata or (self.truth and not self.sensor):
            return "vrobot"
        if "twmr" in self.metadata or self.sensor or self.control:
            return "host"
        return "unknown"

    @property
    def period_s(self) -> float | None:
        """Control period [s] from the metadata, if recorded."""
        for name in ("twmr", "twmr.vrobot"):
            v = _meta_value(self.metadata.get(name, {}).get("period_s"))
            if _is_num(v):
                return float(v)
        return None

    def _t0_ns(self) -> int | None:
        for topic in ("/sensor", "/control", "/truth"):
            t = self.log_time_ns.get(topic)
            if t is not None and len(t):
                return int(t[0])
        times = [int(t[0]) for t in self.log_time_ns.values() if len(t)]
        return min(times) if times else None

    def _end_ns(self) -> int | None:
        times = [int(t.max()) for t in self.log_time_ns.values() if len(t)]
        return max(times) if times else None

    # ------------------------------------------------------------ info

    def info(self) -> dict[str, Any]:
        """A summary of the run (plain Python values, JSON-serialisable).

        Returns
        -------
        dict
            For a host log: ``kind``, ``path``, ``size_bytes``, the ``twmr`` metadata
            (``twmr_version``, ``link``, ``device``, ``started_utc``, ``scenario``, ``period_s``),
            ``ticks`` (sensor messages), ``first_tick``, ``last_tick``, ``duration_s`` (first to
            last sensor message on the host's clock [s]), ``mcu_duration_s`` (the same span
            by the MCU's ``timestamp_us`` [s]; robot time, which in lock step differs from the
            host's), ``armed_ticks`` (control rows in phase ``armed``),
            ``faults`` (the ``fault`` messages received: ``tick``, ``code``, ``name``,
            ``description``, ``time_s``), ``mcu_fault_bits``, ``mcu_fault_names``,
            ``status_bits_seen``, ``status_names_seen``, ``host_fault_bits``,
            ``host_fault_names`` (OR over the run), ``stop`` (``reason``, ``exit_status``,
            ``message``, ``disarm_confirmed``, ``left_held``; reason :data:`NO_STOP_RECORD`
            without a stop record), ``link_stats`` (the last ``/link`` record), ``missed_ticks``,
            ``late_ticks``, ``decoder_errors`` (CRC + framing + payload + overrun errors + CAN
            rejections), ``rx_to_tx_us`` and ``lateness_us`` (``p50``, ``p99``, ``max`` [us]
            by ``numpy.percentile``, and ``n``; ``rx_to_tx_us`` over answered ticks only),
            ``gain_updates`` (every live gain update: ``id``, ``status``, ``tick``,
            ``staged_tick``, ``time_s``, ``client``, ``changes`` (``{field: [old, new]}`` of
            the values that changed), ``reason``), ``events`` (count by level name),
            ``end_s`` (last message after the first [s]),
            ``recovered``, ``recovery_note``, ``warnings``.

            For a virtual-robot record: ``kind``, ``path``, ``size_bytes``, the ``twmr.vrobot``
            metadata (``scenario``, ``link``, ``mode``, ``failsafe``, ``watchdog_ticks``,
            ``stopped_by``, ``period_s``, ``released_at``, ``fallen_at``), ``ticks``,
            ``duration_s``, ``fault_bits``, ``faults`` (``code``, ``name``, ``description``),
            ``status_changes`` (``tick``, ``status``, ``status_names``, ``faults``,
            ``fault_names``), ``events``, ``end_s``, ``recovered``, ``recovery_note``,
            ``warnings``.
        """
        out: dict[str, Any] = {
            "kind": self.kind,
            "path": str(self.path),
            "size_bytes": self.size_bytes,
        }
        if self.kind == "vrobot":
            out.update(self._vrobot_info())
        else:
            out.update(self._host_info())
        t0, end = self._t0_ns(), self._end_ns()
        out["end_s"] = None if t0 is None or end is None else (end - t0) / 1e9
        out["events"] = dict(Counter(LEVELS.get(lv, f"level {lv}") for _, lv, _ in self.events))
        out["recovered"] = self.recovered
        out["recovery_note"] = self.recovery_note
        out["warnings"] = list(self.warnings)
        return out

    def _host_info(self) -> dict[str, Any]:
        meta = self.metadata.get("twmr", {})
        out: dict[str, Any] = {
            k: meta.get(k) for k in ("twmr_version", "protocol_version", "link", "device")
        }
        out["started_utc"] = meta.get("started_utc")
        scenario = None
        try:
            scenario = json.loads(meta["scenario_json"]).get("name")
        except (KeyError, ValueError, AttributeError):
            pass
        out["scenario"] = scenario
        out["period_s"] = self.period_s
        s, c = self.sensor, self.control
        ticks = s.get("tick", np.zeros(0, dtype=np.int64))
        out["ticks"] = len(ticks)
        out["first_tick"] = int(ticks[0]) if len(ticks) else None
        out["last_tick"] = int(ticks[-1]) if len(ticks) else None
        lt = self.log_time_ns.get("/sensor", np.zeros(0, dtype=np.int64))
        out["duration_s"] = (int(lt[-1]) - int(lt[0])) / 1e9 if len(lt) else 0.0
        stamps = s.get("timestamp_us")
        if stamps is not None and len(stamps):
            # the MCU's own clock (u32 microseconds, wrapping every 71.6 min)
            steps = np.mod(np.diff(stamps.astype(np.int64)), 1 << 32)
            out["mcu_duration_s"] = int(np.sum(steps)) / 1e6
        else:
            out["mcu_duration_s"] = None
        phase = c.get("phase")
        out["armed_ticks"] = int(np.sum(phase == "armed")) if phase is not None else 0
        t0 = self._t0_ns()
        faults = []
        for m in self.messages:
            msg = m.get("message")
            if m.get("direction") == "rx" and isinstance(msg, dict) and msg.get("type") == "fault":
                code = msg.get("code")
                faults.append(
                    {
                        "tick": msg.get("tick"),
                        "code": code,
                        "name": FAULT_CODES.get(code, f"code {code}")
                        if isinstance(code, int)
                        else None,
                        "description": msg.get("description", ""),
                        "time_s": None if t0 is None else (m["log_time_ns"] - t0) / 1e9,
                    }
                )
        out["faults"] = faults
        bits = {"mcu_fault_bits": (s, "faults"), "status_bits_seen": (s, "status")}
        bits["host_fault_bits"] = (c, "host_faults")
        for key, (chan, col) in bits.items():
            v = chan.get(col)
            out[key] = int(np.bitwise_or.reduce(v.astype(np.int64))) if v is not None else 0
        out["mcu_fault_names"] = fault_names(out["mcu_fault_bits"])
        out["status_names_seen"] = bit_names(out["status_bits_seen"], STATUS_BITS)
        out["host_fault_names"] = bit_names(out["host_fault_bits"], HOST_FAULT_BITS)
        stop = self.metadata.get("twmr.stop")
        if stop is None:
            out["stop"] = {
                "reason": NO_STOP_RECORD,
                "exit_status": None,
                "message": "",
                "disarm_confirmed": None,
                "left_held": None,
            }
        else:
            out["stop"] = {
                "reason": stop.get("reason", "unknown (the stop record has no reason)"),
                "exit_status": _meta_value(stop.get("exit_status")),
                "message": stop.get("message", ""),
                "disarm_confirmed": _meta_value(stop.get("disarm_confirmed")),
                "left_held": _meta_value(stop.get("left_held")),
            }
        last: dict[str, Any] | None = None
        if self.link and len(next(iter(self.link.values()))):
            last = {k: _plain(v[-1]) for k, v in self.link.items()}
        out["link_stats"] = last
        for key in ("missed_ticks", "late_ticks"):
            out[key] = None if last is None else last.get(key)
        if last is None:
            out["decoder_errors"] = None
        else:
            names = ("crc_errors", "framing_errors", "payload_errors", "overruns", "can_rejected")
            out["decoder_errors"] = sum(int(last.get(k) or 0) for k in names)
        t = self.timing
        rx = t.get("rx_to_tx_us")
        if rx is not None and "answered" in t and t["answered"].dtype == bool:
            rx = rx[t["answered"]]
        out["rx_to_tx_us"] = None if rx is None else _percentiles(rx)
        lat = t.get("lateness_us")
        out["lateness_us"] = None if lat is None else _percentiles(lat)
        out["gain_updates"] = [_gain_update(g, t0) for g in self.gains]
        return out

    def _vrobot_info(self) -> dict[str, Any]:
        meta = self.metadata.get("twmr.vrobot", {})
        out: dict[str, Any] = {
            k: meta.get(k) for k in ("scenario", "link", "mode", "failsafe", "stopped_by")
        }
        for k in ("watchdog_ticks", "released_at", "fallen_at"):
            out[k] = _meta_value(meta.get(k))
        # the real-time ticker's figures (None in lock step, and in records from before them)
        out["ticker"] = meta.get("ticker")
        out["ticker_sched"] = _meta_value(meta.get("ticker_sched"))
        for k in TICKER_META_NUMBERS:
            out[k] = _meta_value(meta.get(k))
        out["period_s"] = self.period_s
        tr = self.truth
        ticks = tr.get("tick", np.zeros(0, dtype=np.int64))
        out["ticks"] = len(ticks)
        p = self.period_s
        out["duration_s"] = None if p is None else len(ticks) * p
        fb = tr.get("faults")
        bits = int(np.bitwise_or.reduce(fb.astype(np.int64))) if fb is not None else 0
        out["fault_bits"] = bits
        codes = [i + 1 for i in range(bits.bit_length()) if bits >> i & 1]
        out["faults"] = [
            {
                "code": c,
                "name": FAULT_CODES.get(c, f"code {c}"),
                "description": fault_description(c),
            }
            for c in codes
        ]
        changes = []
        st = tr.get("status")
        if st is not None and fb is not None:
            st64, fb64 = st.astype(np.int64), fb.astype(np.int64)
            changed = np.ones(len(st64), dtype=bool)
            changed[1:] = (st64[1:] != st64[:-1]) | (fb64[1:] != fb64[:-1])
            for i in np.flatnonzero(changed):
                changes.append(
                    {
                        "tick": int(ticks[i]),
                        "status": int(st64[i]),
                        "status_names": bit_names(int(st64[i]), STATUS_BITS),
                        "faults": int(fb64[i]),
                        "fault_names": fault_names(int(fb64[i])),
                    }
                )
        out["status_changes"] = changes
        return out

    # ------------------------------------------------------------ CSV

    def _csv_layout(
        self, chan: str, cols: Mapping[str, np.ndarray], taken: set[str]
    ) -> list[tuple[str, int | None, str]]:
        """``(field, element index or None, column name)`` for every column of a channel."""
        known = _CSV_FIELDS[chan]
        order = [f for f in known if f in cols] + [f for f in cols if f not in known]
        out: list[tuple[str, int | None, str]] = []
        for f in order:
            if f == "tick":
                continue
            a = cols[f]
            width = a.shape[1] if a.ndim == 2 else None
            if f in known and len(known[f]) == (width or 1):
                names = known[f]
            else:
                names = [f] if width is None else [f"{f}_{i}" for i in range(width)]
                names = [f"{chan}_{n}" if n in taken else n for n in names]
            taken.update(names)
            if width is None:
                out.append((f, None, names[0]))
            else:
                out.extend((f, i, n) for i, n in enumerate(names))
        return out

    def to_csv(self, path: str | Path) -> Path:
        """Write one row per tick (see the module docs for the columns), atomically.

        Parameters
        ----------
        path : str or Path
            Output file.

        Returns
        -------
        Path
            The file written.

        Raises
        ------
        ValueError
            The log has no ``/sensor``, ``/control`` or ``/truth`` channel with a ``tick``.
        """
        if self.kind == "vrobot":
            parts = [("truth", "/truth", self.truth)]
        else:
            parts = [
                ("sensor", "/sensor", self.sensor),
                ("control", "/control", self.control),
                ("timing", "/timing", self.timing),
            ]
        parts = [p for p in parts if "tick" in p[2] and len(p[2]["tick"])]
        if not parts:
            raise ValueError(f"{self.path}: no per-tick channel (/sensor, /control, /truth)")
        # join on (tick, occurrence), rows ordered by log time
        keys: dict[tuple[int, int], int] = {}
        index: list[dict[tuple[int, int], int]] = []
        for _, topic, cols in parts:
            seen: Counter[int] = Counter()
            idx: dict[tuple[int, int], int] = {}
            times = self.log_time_ns.get(topic)
            for i, tick in enumerate(cols["tick"].tolist()):
                key = (tick, seen[tick])
                seen[tick] += 1
                idx[key] = i
                if key not in keys:
                    keys[key] = int(times[i]) if times is not None else 0
            index.append(idx)
        rows = sorted(keys, key=keys.__getitem__)
        taken = {"tick", "log_time_ns"}
        layouts = [self._csv_layout(chan, cols, taken) for chan, _, cols in parts]
        header = ["tick"] + (["log_time_ns"] if self.kind != "vrobot" else [])
        header += [name for layout in layouts for _, _, name in layout]
        lists = [{f: cols[f].tolist() for f in cols} for _, _, cols in parts]
        path = Path(path)
        with atomic_output(path) as tmp, tmp.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            for key in rows:
                row = [str(key[0])]
                if self.kind != "vrobot":
                    row.append(str(keys[key]))
                for idx, layout, values in zip(index, layouts, lists, strict=True):
                    at = idx.get(key)
                    for f, j, _ in layout:
                        if at is None:
                            row.append("")
                        else:
                            v = values[f][at]
                            row.append(_cell(v if j is None else v[j]))
                w.writerow(row)
        return path


# ---------------------------------------------------------------- reading


def _gain_update(g: Mapping[str, Any], t0: int | None) -> dict[str, Any]:
    """One ``/gains`` record as :meth:`RunLog.info` reports it."""
    old, new = g.get("old") or {}, g.get("new") or {}
    changes = {
        k: [old.get(k), new[k]]
        for k in ("k", "s", "rho0", "rho_x2", "rho_x4", "eps")
        if isinstance(new, dict) and k in new and new[k] != old.get(k)
    }
    lt = g.get("log_time_ns")
    return {
        "id": g.get("id"),
        "status": g.get("status"),
        "tick": g.get("tick"),
        "staged_tick": g.get("staged_tick"),
        "time_s": None if t0 is None or lt is None else (int(lt) - t0) / 1e9,
        "client": g.get("client", ""),
        "changes": changes,
        "reason": g.get("reason", ""),
    }


def read_log(path: str | Path) -> RunLog:
    """Read a run log (MCAP, ``docs/LOG_FORMAT.md``): complete, or cut by a killed writer.

    Parameters
    ----------
    path : str or Path
        A ``twmr run`` log or a virtual robot's ``.mcap`` record.

    Returns
    -------
    RunLog
        ``recovered`` is true when the file has no footer or a part of it could not be read;
        a cut tail never raises.

    Raises
    ------
    RunLogError
        The file cannot be opened, or is not MCAP at all.
    """
    path = Path(path)
    scan = _scan(path)
    log = RunLog(path=path, size_bytes=scan.size, metadata=scan.metadata)
    log.warnings.extend(scan.warnings)
    for _, (topic, _enc, schema_id) in sorted(scan.channels.items()):
        log.topics[topic] = scan.schemas.get(schema_id, "")
    by_topic: dict[str, list[_Msg]] = {}
    order: dict[str, list[int]] = {}
    for k, m in enumerate(scan.messages):
        by_topic.setdefault(m.topic, []).append(m)
        order.setdefault(m.topic, []).append(k)
    for topic, msgs in by_topic.items():
        log.file_order[topic] = np.asarray(order[topic], dtype=np.int64)
        log.log_time_ns[topic] = np.asarray([m.log_time for m in msgs], dtype=np.int64)
        log.publish_time_ns[topic] = np.asarray([m.publish_time for m in msgs], dtype=np.int64)
        if topic in _COLUMN_TOPICS:
            rows = [m.value for m in msgs if isinstance(m.value, dict)]
            if len(rows) < len(msgs):
                log.warnings.append(f"{len(msgs) - len(rows)} messages on {topic} are not objects")
                keep = [isinstance(m.value, dict) for m in msgs]
                log.file_order[topic] = log.file_order[topic][keep]
                log.log_time_ns[topic] = log.log_time_ns[topic][keep]
                log.publish_time_ns[topic] = log.publish_time_ns[topic][keep]
            setattr(log, _COLUMN_TOPICS[topic], _columns(rows))
        elif topic == "/messages":
            for m in msgs:
                v = m.value if isinstance(m.value, dict) else {}
                log.messages.append(
                    {
                        "log_time_ns": m.log_time,
                        "direction": v.get("direction"),
                        "message": v.get("message", m.value),
                    }
                )
        elif topic == "/gains":
            for m in msgs:
                if isinstance(m.value, dict):
                    log.gains.append({**m.value, "log_time_ns": m.log_time})
                else:
                    log.warnings.append("a /gains message is not an object")
        elif topic == "/events":
            for m in msgs:
                v = m.value if isinstance(m.value, dict) else {"message": str(m.value)}
                ts = v.get("timestamp")
                if isinstance(ts, dict) and _is_num(ts.get("sec")) and _is_num(ts.get("nsec")):
                    t_ns = int(ts["sec"]) * 1_000_000_000 + int(ts["nsec"])
                else:
                    t_ns = m.log_time
                level = v.get("level")
                lv = int(level) if isinstance(level, (int, float)) else 0
                log.events.append((t_ns, lv, str(v.get("message", ""))))
        else:
            log.raw[topic] = [m.value for m in msgs]
    notes = list(scan.notes)
    if not scan.footer:
        if scan.data_end:
            notes.append("all the data was read, but the summary after it is cut")
        notes.append("no footer: the writer did not finish the file")
    log.recovered = bool(notes)
    log.recovery_note = "; ".join(notes)
    return log


# ---------------------------------------------------------------- the virtual robot's record


def _json_or_null(values: Iterable[float]) -> list[float | None]:
    return [v if math.isfinite(v) else None for v in values]


def _meta_text(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v)


def write_vrobot_log(
    path: str | Path,
    truth: Mapping[str, Any],
    events: Sequence[Mapping[str, int]],
    meta: Mapping[str, Any],
) -> Path:
    """Write a virtual robot's record in the run-log format (``docs/LOG_FORMAT.md``), atomically.

    ``/truth`` has one ``twmr.Truth`` message per tick; ``/events`` has one ``foxglove.Log`` per
    status or fault change, ``"tick N: status 0x.... (NAMES), faults 0x.... (NAMES)"`` followed
    by the sentence of each fault that appeared. Message times are the robot's clock: ``tick *
    period_s`` [ns since the robot started]. Metadata ``twmr.vrobot`` holds ``meta``; values that
    are not strings are written as JSON (``50``, ``0.001``, ``null``).

    Parameters
    ----------
    path : str or Path
        Output file (``.mcap``).
    truth : mapping
        :meth:`twmr._core.VirtualRobot.truth`: ``tick``, ``time_s``, ``states`` (n, 4),
        ``duty`` (n, 2), ``status``, ``faults``, and ``yaw`` (n, 4: heading, yaw rate, world
        X, Y) when it has it.
    events : sequence of mapping
        :meth:`twmr._core.VirtualRobot.events`: ``tick``, ``status``, ``faults``.
    meta : mapping
        ``scenario``, ``link``, ``mode``, ``failsafe``, ``watchdog_ticks``, ``stopped_by``,
        ``released_at``, ``fallen_at``, ``period_s`` [s].

    Returns
    -------
    Path
        The file written.
    """
    from mcap.writer import CompressionType, Writer

    from . import __version__

    period_ns = round(float(meta["period_s"]) * 1e9)
    path = Path(path)
    with atomic_output(path) as tmp, tmp.open("wb") as fh:
        w = Writer(fh, compression=CompressionType.NONE)
        w.start(profile="", library=f"twmr {__version__}")
        w.add_metadata("twmr.vrobot", {str(k): _meta_text(v) for k, v in meta.items()})
        ids = {}
        for topic, schema in (("/truth", TRUTH_SCHEMA), ("/events", LOG_SCHEMA)):
            sid = w.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            ids[topic] = w.register_channel(topic, "json", sid)
        n = len(np.asarray(truth["tick"]))
        yaw = truth.get("yaw")
        columns = zip(
            np.asarray(truth["tick"]).tolist(),
            np.asarray(truth["time_s"], dtype=np.float64).tolist(),
            np.asarray(truth["states"], dtype=np.float64).reshape(-1, 4).tolist(),
            np.asarray(truth["duty"], dtype=np.float64).reshape(-1, 2).tolist(),
            np.asarray(truth["status"]).tolist(),
            np.asarray(truth["faults"]).tolist(),
            (
                np.asarray(yaw, dtype=np.float64).reshape(-1, 4).tolist()
                if yaw is not None
                else [None] * n
            ),
            strict=True,
        )
        evs = sorted(events, key=lambda e: int(e["tick"]))
        k, prev_faults = 0, 0
        for seq, (tick, time_s, state, duty, status, faults, pose) in enumerate(columns):
            t = tick * period_ns
            while k < len(evs) and int(evs[k]["tick"]) <= tick:
                prev_faults = _write_event(w, ids["/events"], evs[k], prev_faults, period_ns)
                k += 1
            row = {
                "tick": tick,
                "time_s": time_s if math.isfinite(time_s) else None,
                "state": _json_or_null(state),
                "duty": _json_or_null(duty),
                "status": status,
                "faults": faults,
            }
            if pose is not None:
                row["yaw"] = _json_or_null(pose)
            w.add_message(ids["/truth"], t, json.dumps(row).encode(), t, sequence=seq & 0xFFFFFFFF)
        for e in evs[k:]:
            prev_faults = _write_event(w, ids["/events"], e, prev_faults, period_ns)
        w.finish()
    return path


def _write_event(w: Any, channel: int, e: Mapping[str, int], prev: int, period_ns: int) -> int:
    tick, status, faults = int(e["tick"]), int(e["status"]), int(e["faults"])
    text = (
        f"tick {tick}: status 0x{status:04x} ({bit_names(status, STATUS_BITS)}), "
        f"faults 0x{faults:04x} ({'|'.join(fault_names(faults)) or 'none'})"
    )
    new = faults & ~prev
    sentences = [fault_description(i + 1) for i in range(new.bit_length()) if new >> i & 1]
    text += "".join(f"; {s}" for s in sentences if s)
    level = 4 if new else 3 if status & (1 << 2) else 2
    t = tick * period_ns
    msg = {
        "timestamp": {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000},
        "level": level,
        "message": text,
        "name": "twmr.vrobot",
        "file": "",
        "line": 0,
    }
    w.add_message(channel, t, json.dumps(msg).encode(), t)
    return faults


_EVENT = re.compile(r"^tick (\d+): status 0x([0-9a-fA-F]+) \(.*?\), faults 0x([0-9a-fA-F]+)")


def vrobot_record(log: RunLog) -> dict[str, Any]:
    """The dict of :func:`twmr.vrobot.read_record` from a virtual robot's MCAP record.

    Raises
    ------
    ValueError
        ``log`` is not a virtual robot's record.
    """
    if log.kind != "vrobot":
        raise ValueError(f"{log.path}: not a virtual robot's record (no twmr.vrobot metadata)")
    tr = log.truth
    n = len(tr.get("tick", ()))

    def col(name: str, dtype: Any, width: int | None = None) -> np.ndarray:
        shape = (n,) if width is None else (n, width)
        if name not in tr:
            return np.zeros(shape, dtype=dtype)
        return np.asarray(tr[name], dtype=dtype).reshape(shape)

    ev = [m.groups() for _, _, text in log.events if (m := _EVENT.match(text))]
    meta: dict[str, Any] = dict(log.metadata["twmr.vrobot"])
    for k in ("watchdog_ticks", "released_at", "fallen_at", "period_s", *TICKER_META_NUMBERS):
        if k in meta:
            meta[k] = _meta_value(meta[k])
    return {
        "tick": col("tick", np.uint64),
        "time_s": col("time_s", np.float64),
        "states": col("state", np.float64, 4),
        "duty": col("duty", np.float64, 2),
        "status": col("status", np.uint16),
        "faults": col("faults", np.uint16),
        "yaw": col("yaw", np.float64, 4),
        "event_tick": np.asarray([int(t) for t, _, _ in ev], dtype=np.int64),
        "event_status": np.asarray([int(s, 16) for _, s, _ in ev], dtype=np.int64),
        "event_faults": np.asarray([int(f, 16) for _, _, f in ev], dtype=np.int64),
        "meta": meta,
    }


# ---------------------------------------------------------------- plotting


#: The colour of the dashed lines that mark live gain updates in :func:`plot_log`.
GAINS_MARK_COLOR = "tab:purple"


def plot_log(log: RunLog, path: str | Path) -> Path:
    """The run's figure, written atomically: ``x`` and ``x_ref``, ``theta``, ``u`` / ``u0`` /
    ``u1``, ``sigma``, and the loop timing (``rx_to_tx`` and lateness [us]) against the time
    since the first sensor message [s]; the armed span is shaded, faults are red lines and
    live gain updates dashed purple lines at the first tick they ran, numbered. A
    virtual robot's record gives ``x``, ``theta``, duty and status against robot time.

    Parameters
    ----------
    log : RunLog
        The log.
    path : str or Path
        Output file; the format follows the extension: ``.png``, ``.svg`` or ``.pdf``.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ValueError
        Another extension, or a log with nothing to plot.
    """
    from . import plot

    fmt = plot.output_format(path)
    if log.kind == "vrobot":
        fig = _vrobot_figure(log)
    else:
        fig = _host_figure(log)
    return plot.write_figure(fig, path, fmt)


def _title(log: RunLog, what: str) -> str:
    text = f"{what}: {log.path.name}"
    if log.recovered:
        text += " (recovered: the log was cut)"
    return text


def loop_ran(control: Mapping[str, Any]) -> np.ndarray:
    """Per ``/control`` row: whether the host's loop ran that tick (phase ``armed``, or a
    command with ``ARM`` set: a takeover's first ticks). Other rows (connecting,
    calibrating, arming, a takeover's warm-up, stopping) carry zeros in place of the
    estimate, the reference and the torques.

    Parameters
    ----------
    control : mapping
        :attr:`RunLog.control`, with ``phase`` (and ``flags``).

    Returns
    -------
    numpy.ndarray of bool
    """
    phase = np.asarray(control.get("phase", ()))
    ran = phase == "armed"
    flags = control.get("flags")
    if flags is not None:
        ran = ran | ((np.asarray(flags, dtype=np.int64) & protocol.FLAG_ARM) != 0)
    return ran


def where_loop_ran(control: Mapping[str, Any], key: str) -> np.ndarray:
    """The ``/control`` column ``key`` as floats, NaN on the rows where the loop did not run
    (:func:`loop_ran`): what a figure draws, with gaps for the placeholder zeros.

    Parameters
    ----------
    control : mapping
        :attr:`RunLog.control` (or a replay's rows), with ``phase`` (and ``flags``).
    key : str
        The column (``u_nm``, ``estimate``, ...).

    Returns
    -------
    numpy.ndarray
        A copy, in the column's unit.
    """
    a = np.array(control[key], dtype=float)
    a[~loop_ran(control)] = np.nan
    return a


def _host_figure(log: RunLog) -> Any:
    from . import plot

    c = log.control
    need = ("estimate", "x_ref", "u_nm", "u0_nm", "sigma")
    if not all(k in c for k in need):
        missing = ", ".join(k for k in need if k not in c)
        raise ValueError(f"{log.path}: nothing to plot: /control lacks {missing}")
    t0 = log._t0_ns() or 0
    # the robot's clock (tick x period) where the log has it: right for a lock-step robot too,
    # whose ticks do not follow the host's wall clock
    period = log.period_s
    tick0 = int(c["tick"][0]) if "tick" in c and len(c["tick"]) else None

    def clock(ticks: Any, log_ns: Any) -> Any:
        if period is not None and tick0 is not None:
            return (np.asarray(ticks, dtype=float) - tick0) * period
        return (np.asarray(log_ns) - t0) / 1e9

    t = clock(c.get("tick"), log.log_time_ns["/control"])
    fig, axes = plot.new_figure(5, 11)
    est, ref = where_loop_ran(c, "estimate"), where_loop_ran(c, "x_ref")
    plot.state_panels(
        axes,
        t,
        x=est[:, 0],
        x_ref=ref[:, 0],
        theta=est[:, 2],
        theta_ref=ref[:, 2],
        u=where_loop_ran(c, "u_nm"),
        u0=where_loop_ran(c, "u0_nm"),
        sigma=where_loop_ran(c, "sigma"),
        u1=where_loop_ran(c, "u1_nm") if "u1_nm" in c else None,
    )
    ax = axes[4]
    tm = log.timing
    if "rx_to_tx_us" in tm or "lateness_us" in tm:
        tt = clock(tm.get("tick"), log.log_time_ns["/timing"])
        if "rx_to_tx_us" in tm:
            rx = np.asarray(tm["rx_to_tx_us"], dtype=float)
            if "answered" in tm and tm["answered"].dtype == bool:
                rx = np.where(tm["answered"], rx, np.nan)
            plot.line(ax, tt, rx, lw=0.6, label="rx_to_tx")
        if "lateness_us" in tm:
            plot.line(ax, tt, tm["lateness_us"], lw=0.6, label="lateness")
        ax.legend(loc="best", fontsize="small")
    else:
        ax.text(0.5, 0.5, "no /timing channel", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel("timing [us]")
    ax.set_xlabel(
        "MCU time since the first sensor message [s]"
        if period is not None and tick0 is not None
        else "time since the first sensor message [s]"
    )
    phase = c.get("phase")
    if phase is not None and np.any(phase == "armed"):
        armed = np.flatnonzero(phase == "armed")
        for a in axes:
            a.axvspan(t[armed[0]], t[armed[-1]], color="green", alpha=0.06, lw=0)
    for m in log.messages:
        msg = m.get("message")
        if isinstance(msg, dict) and msg.get("type") == "fault" and m.get("direction") == "rx":
            plot.mark_time(
                axes, clock([msg.get("tick", 0)], [m["log_time_ns"]])[0], color="red", lw=0.8
            )
    # live gain updates that took effect: a dashed line at the first tick that ran them,
    # numbered on the top panel as `twmr log info` numbers them
    for g in log.gains:
        if g.get("status") != "applied" or not isinstance(g.get("tick"), int):
            continue
        tg = float(clock([g["tick"]], [g["log_time_ns"]])[0])
        plot.mark_time(axes, tg, color=GAINS_MARK_COLOR, lw=0.8, ls="--")
        axes[0].annotate(
            f"gains #{g.get('id', '?')}",
            (tg, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(2, -2),
            textcoords="offset points",
            va="top",
            fontsize="x-small",
            color=GAINS_MARK_COLOR,
        )
    for a in axes:
        a.grid(True, alpha=0.3)
    info = log.metadata.get("twmr", {})
    what = "twmr run"
    try:
        what += f" {json.loads(info['scenario_json'])['name']}"
    except (KeyError, ValueError, TypeError):
        pass
    plot.suptitle(fig, _title(log, what))
    return fig


def _vrobot_figure(log: RunLog) -> Any:
    from . import plot

    tr = log.truth
    if "state" not in tr or "tick" not in tr:
        raise ValueError(f"{log.path}: nothing to plot: no /truth state")
    p = log.period_s or 1.0
    t = np.asarray(tr["tick"], dtype=float) * p
    st = np.asarray(tr["state"], dtype=float)
    fig, axes = plot.new_figure(4, 9)
    plot.line(axes[0], t, st[:, 0])
    axes[0].set_ylabel("x [m]")
    plot.line(axes[1], t, st[:, 2])
    axes[1].set_ylabel("theta [rad]")
    if "duty" in tr:
        duty = np.asarray(tr["duty"], dtype=float)
        plot.line(axes[2], t, duty[:, 0], lw=0.6, label="left")
        plot.line(axes[2], t, duty[:, 1], lw=0.6, label="right")
        axes[2].legend(loc="best", fontsize="small")
    axes[2].set_ylabel("duty")
    if "status" in tr:
        axes[3].step(t, tr["status"], where="post", lw=0.8, label="status")
    if "faults" in tr:
        axes[3].step(t, tr["faults"], where="post", lw=0.8, label="faults")
    axes[3].legend(loc="best", fontsize="small")
    axes[3].set_ylabel("bits")
    axes[3].set_xlabel("robot time [s]")
    meta = log.metadata.get("twmr.vrobot", {})
    for key, color in (("released_at", "green"), ("fallen_at", "red")):
        v = _meta_value(meta.get(key))
        if _is_num(v):
            plot.mark_time(axes, float(v) * p, color=color, lw=0.8)
    for a in axes:
        a.grid(True, alpha=0.3)
    plot.suptitle(fig, _title(log, f"virtual robot {meta.get('scenario', '')}"))
    return fig
