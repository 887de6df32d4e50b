"""Seeded fault injection for tests: a byte transport or a CAN bus that drops, duplicates,
corrupts and delays frames, reproducibly.

:class:`FaultyTransport` wraps anything with the byte-transport interface of
:class:`~twmr.link.serial_link.SerialLink` (``write``, ``read_available``, ``read``,
``close``); :class:`FaultyCanBus` wraps anything with the interface of
:class:`~twmr.link.can_link.CanLink` (``send_frame``, ``recv``, ``close``). Both take a
:class:`FaultSpec`, usually from its text form (the syntax a ``twmr run --inject SPEC`` test
option takes)::

    FaultSpec.parse("ber=1e-2,drop=0.05,dup=0.01,delay_ms=2,jitter_ms=1,seed=7")

Faults act on whole frames. On a byte stream a frame is everything up to and including a 0x00
delimiter of the *original* stream (firmware-bridge/PROTOCOL.md, section 2); the stream is
framed first and corrupted afterwards, so a corrupted byte can also hit the delimiter (two
frames merge) or turn a data byte into 0x00 (a frame splits), as on a real noisy line.

Per frame, in this order and each with its own draw from the direction's generator: it is
dropped (``frame_drop_rate``); otherwise it is delivered twice (``duplicate_rate``); it is held
back for ``delay_s`` plus a uniform ``[0, jitter_s]`` [s], never overtaking an earlier frame;
each delivered copy then has every byte corrupted with probability ``byte_error_rate``
independently (XOR with a uniformly drawn non-zero mask). A draw is made only for a fault whose
rate (or jitter) is non-zero, so a zero :class:`FaultSpec` is an exact pass-through.

Each direction has its own :class:`random.Random`, seeded ``2 * seed`` for ``"rx"`` and
``2 * seed + 1`` for ``"tx"``: the faults of a run depend only on the seed and on the frames
that go through, not on how the bytes were chunked into calls, nor on the other direction.

No threads: frames held back are released by the next call that finds them due, whichever it
is (``write``/``read``/``read_available``, ``send_frame``/``recv``, or :meth:`poll`). A
delayed tx frame therefore goes out late by up to the time to the caller's next call; a caller
that only writes rarely should call :meth:`FaultyTransport.poll` in its loop. An rx frame's
delay counts from when the injector takes its bytes from the inner transport (on any of those
calls). Time is ``time.monotonic`` unless a ``clock`` is given (tests pass a simulated one).
"""

from __future__ import annotations

import copy
import math
import random
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

from .can_frame import CanFrame
from .closing import Closing

__all__ = [
    "ByteTransport",
    "CanBus",
    "FaultSpec",
    "FaultStats",
    "FaultyCanBus",
    "FaultyTransport",
    "SerialFaultStats",
]

DIRECTIONS: tuple[str, ...] = ("rx", "tx")

#: Keys of :meth:`FaultSpec.parse` and the :class:`FaultSpec` field each one sets.
_SPEC_KEYS: dict[str, str] = {
    "ber": "byte_error_rate",
    "drop": "frame_drop_rate",
    "dup": "duplicate_rate",
    "delay_ms": "delay_s",
    "jitter_ms": "jitter_s",
    "seed": "seed",
}

#: How many times one call reads the inner transport's pending bytes before it moves on.
_MAX_PULLS = 64

_T = TypeVar("_T")


@dataclass(frozen=True)
class FaultSpec:
    """What :class:`FaultyTransport` and :class:`FaultyCanBus` do to frames.

    Parameters
    ----------
    byte_error_rate : float
        Probability [0, 1] that one byte of a delivered frame is corrupted (XOR with a random
        non-zero mask), independently per byte, delimiter included.
    frame_drop_rate : float
        Probability [0, 1] that a whole frame is dropped.
    duplicate_rate : float
        Probability [0, 1] that a frame not dropped is delivered twice, back to back.
    delay_s : float
        Time [s] every frame is held back, >= 0.
    jitter_s : float
        Extra hold time [s] drawn uniformly from ``[0, jitter_s]`` per frame, >= 0. Frames keep
        their order: one never leaves before the frame ahead of it.
    seed : int
        Seed of the per-direction generators (see the module docs).

    Raises
    ------
    ValueError
        If a rate is outside [0, 1] or a time is negative or not finite; the message names
        the field, the value and the allowed range.
    """

    byte_error_rate: float = 0.0
    frame_drop_rate: float = 0.0
    duplicate_rate: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("byte_error_rate", "frame_drop_rate", "duplicate_rate"):
            value = getattr(self, name)
            _check_real(name, value)
            if not 0.0 <= value <= 1.0:  # also refuses NaN
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        for name in ("delay_s", "jitter_s"):
            value = getattr(self, name)
            _check_real(name, value)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite time >= 0 s, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")

    @property
    def is_null(self) -> bool:
        """Whether this spec changes nothing (every rate and time is zero)."""
        return (
            self.byte_error_rate == 0.0
            and self.frame_drop_rate == 0.0
            and self.duplicate_rate == 0.0
            and self.delay_s == 0.0
            and self.jitter_s == 0.0
        )

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """Parse the text form: ``"ber=1e-2,drop=0.05,dup=0.01,delay_ms=2,jitter_ms=1,seed=7"``.

        Parameters
        ----------
        text : str
            Comma-separated ``key=value`` items, any subset in any order, each key at most
            once; blanks around items, keys and values are ignored; ``""`` is the zero spec.
            Keys: ``ber`` (byte error rate), ``drop`` (frame drop rate), ``dup`` (duplicate
            rate), ``delay_ms`` and ``jitter_ms`` [ms], ``seed`` (integer).

        Returns
        -------
        FaultSpec

        Raises
        ------
        ValueError
            Naming the text and the problem: an item without ``=``, an unknown key (with the
            allowed keys), a repeated key, a value that is not a number (an integer for
            ``seed``), or a value out of range.
        """
        allowed = ", ".join(_SPEC_KEYS)
        values: dict[str, Any] = {}
        seen: set[str] = set()
        if text.strip():
            for item in text.split(","):
                key, sep, raw = item.partition("=")
                key, raw = key.strip(), raw.strip()
                if not sep:
                    raise ValueError(
                        f"fault spec {text!r}: item {item.strip()!r} is not key=value "
                        f"(keys: {allowed})"
                    )
                if key not in _SPEC_KEYS:
                    raise ValueError(
                        f"fault spec {text!r}: unknown key {key!r}; allowed keys: {allowed}"
                    )
                if key in seen:
                    raise ValueError(f"fault spec {text!r}: key {key!r} given twice")
                seen.add(key)
                try:
                    number: float | int = int(raw) if key == "seed" else float(raw)
                except ValueError:
                    kind = "an integer" if key == "seed" else "a number"
                    raise ValueError(f"fault spec {text!r}: {key}={raw!r} is not {kind}") from None
                if key.endswith("_ms"):
                    number = number / 1000.0
                values[_SPEC_KEYS[key]] = number
        try:
            return cls(**values)
        except ValueError as e:
            raise ValueError(f"fault spec {text!r}: {e}") from None


def _check_real(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")


@dataclass
class FaultStats:
    """What the injector did in one direction (counts since it was created).

    Attributes
    ----------
    frames : int
        Frames that entered the injector.
    dropped : int
        Frames dropped.
    duplicated : int
        Frames delivered twice.
    corrupted : int
        Delivered copies with at least one corrupted byte (a duplicate's two copies are
        corrupted independently and counted separately).
    bytes_corrupted : int
        Bytes corrupted, over all delivered copies.
    delayed : int
        Frames held back (released later than they arrived).
    """

    frames: int = 0
    dropped: int = 0
    duplicated: int = 0
    corrupted: int = 0
    bytes_corrupted: int = 0
    delayed: int = 0

    @property
    def delivered(self) -> int:
        """Copies delivered or still held back: ``frames - dropped + duplicated``."""
        return self.frames - self.dropped + self.duplicated


@dataclass
class SerialFaultStats(FaultStats):
    """:class:`FaultStats` of a byte stream, with the corruptions that change its framing.

    Attributes
    ----------
    delimiters_corrupted : int
        0x00 delimiters turned into another byte (the frame merges with the next one).
    delimiters_created : int
        Non-zero bytes turned into 0x00 (the frame splits).
    """

    delimiters_corrupted: int = 0
    delimiters_created: int = 0


class ByteTransport(Protocol):
    """The byte-transport interface of :class:`~twmr.link.serial_link.SerialLink`."""

    def write(self, data: bytes) -> None: ...
    def read_available(self, max_bytes: int = 4096) -> bytes: ...
    def read(self, n: int, timeout_s: float | None = None) -> bytes: ...
    def close(self) -> None: ...


class CanBus(Protocol):
    """The frame interface of :class:`~twmr.link.can_link.CanLink`."""

    def send_frame(self, frame: CanFrame) -> None: ...
    def recv(self, timeout_s: float | None = 0.0) -> CanFrame | None: ...
    def close(self) -> None: ...


def _directions(directions: Iterable[str] | str) -> frozenset[str]:
    dirs = (directions,) if isinstance(directions, str) else tuple(directions)
    for d in dirs:
        if d not in DIRECTIONS:
            raise ValueError(f"unknown direction {d!r}; allowed: 'rx', 'tx'")
    return frozenset(dirs)


@dataclass
class _Stage(Generic[_T]):
    """Drop, duplicate, delay and corrupt frames of one direction; hold them until due."""

    spec: FaultSpec
    rng: random.Random
    stats: FaultStats
    corrupt: Callable[[_T], _T | None]  # corrupted copy, or None if nothing was hit
    held: deque[tuple[float, _T]] = field(default_factory=deque)
    last_release: float = -math.inf

    def admit(self, item: _T, now: float) -> None:
        spec, rng, st = self.spec, self.rng, self.stats
        st.frames += 1
        if spec.frame_drop_rate > 0.0 and rng.random() < spec.frame_drop_rate:
            st.dropped += 1
            return
        copies = 1
        if spec.duplicate_rate > 0.0 and rng.random() < spec.duplicate_rate:
            st.duplicated += 1
            copies = 2
        hold = spec.delay_s
        if spec.jitter_s > 0.0:
            hold += rng.uniform(0.0, spec.jitter_s)
        release = max(now + hold, self.last_release)
        self.last_release = release
        if release > now:
            st.delayed += 1
        for _ in range(copies):
            out = item
            if spec.byte_error_rate > 0.0:
                hit = self.corrupt(item)
                if hit is not None:
                    st.corrupted += 1
                    out = hit
            self.held.append((release, out))

    def due(self, now: float) -> list[_T]:
        out: list[_T] = []
        while self.held and self.held[0][0] <= now:
            out.append(self.held.popleft()[1])
        return out

    def next_release(self) -> float | None:
        return self.held[0][0] if self.held else None


class _ByteStage:
    """A :class:`_Stage` over a byte stream: frames at the 0x00 delimiters, then faults."""

    def __init__(self, spec: FaultSpec, seed: int, max_frame_bytes: int) -> None:
        self.stats = SerialFaultStats()
        self.max_frame_bytes = max_frame_bytes
        self.buf = bytearray()
        self.stage: _Stage[bytes] = _Stage(spec, random.Random(seed), self.stats, self._corrupt)

    def _corrupt(self, frame: bytes) -> bytes | None:
        p, rng, st = self.stage.spec.byte_error_rate, self.stage.rng, self.stats
        out: bytearray | None = None
        for i in range(len(frame)):
            if rng.random() < p:
                if out is None:
                    out = bytearray(frame)
                before = out[i]
                out[i] ^= rng.randrange(1, 256)
                st.bytes_corrupted += 1
                if before == 0:
                    st.delimiters_corrupted += 1
                elif out[i] == 0:
                    st.delimiters_created += 1
        return None if out is None else bytes(out)

    def push(self, data: bytes, now: float) -> None:
        self.buf += data
        start = 0
        while True:
            end = self.buf.find(0, start)
            if end < 0:
                # a run without a delimiter goes on as one unit once it is too long
                if len(self.buf) - start < self.max_frame_bytes:
                    break
                end = start + self.max_frame_bytes - 1
            self.stage.admit(bytes(self.buf[start : end + 1]), now)
            start = end + 1
        del self.buf[:start]

    def due(self, now: float) -> bytes:
        return b"".join(self.stage.due(now))

    def clear(self) -> None:
        self.buf.clear()
        self.stage.held.clear()


class FaultyTransport(Closing):
    """A byte transport that injects seeded faults into the frames passing through.

    Parameters
    ----------
    transport : ByteTransport
        The transport wrapped (a :class:`~twmr.link.serial_link.SerialLink`, or any object
        with ``write``, ``read_available``, ``read`` and ``close``). It is closed with this
        one.
    spec : FaultSpec
        The faults (see the module docs).
    directions : iterable of str
        Where faults apply: ``"rx"`` (bytes read from ``transport``), ``"tx"`` (bytes
        written to it), or both. A direction not selected passes bytes straight through.
    clock : callable
        Time source [s] for the delays; ``time.monotonic`` by default.
    timeout_s : float
        Overall timeout [s] of :meth:`read` when it is called with ``timeout_s=None``.
    max_frame_bytes : int
        A run of this many bytes without a 0x00 is handled as one frame, so a peer that sends
        no delimiters is not held back forever (protocol frames are at most 56 bytes).

    Notes
    -----
    Bytes after the last 0x00 of a direction wait in the injector until their delimiter
    arrives (a partial frame is not a frame yet). :meth:`close` discards them, with any frame
    still held back, like bytes in flight on a pulled cable; call :meth:`poll` first to send
    the ones already due.
    """

    def __init__(
        self,
        transport: ByteTransport,
        spec: FaultSpec,
        directions: Iterable[str] | str = DIRECTIONS,
        *,
        clock: Callable[[], float] = time.monotonic,
        timeout_s: float = 0.01,
        max_frame_bytes: int = 1024,
    ) -> None:
        if max_frame_bytes < 1:
            raise ValueError(f"max_frame_bytes must be >= 1, got {max_frame_bytes}")
        dirs = _directions(directions)
        self.inner = transport
        self.spec = spec
        self.directions = tuple(d for d in DIRECTIONS if d in dirs)
        self.timeout_s = timeout_s
        self._clock = clock
        self._rx = _ByteStage(spec, 2 * spec.seed, max_frame_bytes) if "rx" in dirs else None
        self._tx = _ByteStage(spec, 2 * spec.seed + 1, max_frame_bytes) if "tx" in dirs else None
        self._ready = bytearray()  # rx bytes released to the caller, not read yet

    @property
    def stats(self) -> dict[str, SerialFaultStats]:
        """Counts per selected direction (``"rx"``, ``"tx"``): a snapshot, not live."""
        stages = {"rx": self._rx, "tx": self._tx}
        return {d: copy.copy(s.stats) for d, s in stages.items() if s is not None}

    @property
    def is_open(self) -> bool:
        """The inner transport's ``is_open`` (``AttributeError`` if it has none)."""
        return bool(getattr(self.inner, "is_open"))  # noqa: B009

    def _pump(self, now: float) -> None:
        """Read what the inner transport has, then release every frame that is due."""
        if self._tx is not None:
            out = self._tx.due(now)
            if out:
                self.inner.write(out)
        if self._rx is not None:
            for _ in range(_MAX_PULLS):
                data = self.inner.read_available()
                if not data:
                    break
                self._rx.push(data, now)
            self._ready += self._rx.due(now)

    def _next_release(self) -> float | None:
        times = [
            t
            for s in (self._rx, self._tx)
            if s is not None and (t := s.stage.next_release()) is not None
        ]
        return min(times) if times else None

    def poll(self) -> None:
        """Release the frames that are due, in both directions (with rx faults, first take in
        what the inner transport has received); for loops that call :meth:`write` rarely."""
        self._pump(self._clock())

    def write(self, data: bytes) -> None:
        """Write ``data``: at once without tx faults, else per frame as the spec says.

        Raises
        ------
        LinkError
            From a :class:`~twmr.link.serial_link.SerialLink` that fails (any other inner
            transport's errors pass through as they are).
        """
        now = self._clock()
        self._pump(now)
        if self._tx is None:
            self.inner.write(data)
            return
        self._tx.push(bytes(data), now)
        out = self._tx.due(now)
        if out:
            self.inner.write(out)

    def read_available(self, max_bytes: int = 4096) -> bytes:
        """Return the bytes released so far (at most ``max_bytes``) without waiting.

        Returns
        -------
        bytes
            Possibly empty.
        """
        self._pump(self._clock())
        if self._rx is None and not self._ready:
            return self.inner.read_available(max_bytes)
        out = bytes(self._ready[:max_bytes])
        del self._ready[:max_bytes]
        return out

    def read(self, n: int, timeout_s: float | None = None) -> bytes:
        """Read up to ``n`` bytes, waiting at most about ``timeout_s``.

        Parameters
        ----------
        n : int
            Bytes wanted.
        timeout_s : float or None
            Overall timeout [s]; ``None`` uses :attr:`timeout_s`. The wait is spent in the
            inner transport's ``read`` in slices that end when a held-back frame is due, so
            the resolution is the inner transport's (a :class:`SerialLink`'s ``timeout_s``).

        Returns
        -------
        bytes
            ``n`` bytes, or fewer if the timeout expired.
        """
        clock = self._clock
        deadline = clock() + (self.timeout_s if timeout_s is None else timeout_s)
        # without rx faults the inner transport is read at least once, as a SerialLink would be;
        # with them every pass of the loop has already taken what the inner transport had
        must_read = self._rx is None
        while True:
            now = clock()
            self._pump(now)
            left = deadline - now
            if len(self._ready) >= n or (left <= 0.0 and not must_read):
                break
            must_read = False
            wait = max(0.0, left)
            nxt = self._next_release()
            if nxt is not None:
                wait = min(wait, max(0.0, nxt - now))
            if self._rx is None:
                self._ready += self.inner.read(n - len(self._ready), wait)
            else:
                data = self.inner.read(1, wait)
                if data:
                    self._rx.push(data, clock())
        out = bytes(self._ready[:n])
        del self._ready[:n]
        return out

    def close(self) -> None:
        """Close the inner transport; frames still held back are lost (idempotent if the
        inner ``close`` is)."""
        for s in (self._rx, self._tx):
            if s is not None:
                s.clear()
        self._ready.clear()
        self.inner.close()

    def __repr__(self) -> str:
        return f"FaultyTransport({self.inner!r}, {self.spec!r}, directions={self.directions})"


def _corrupt_can(frame: CanFrame, rng: random.Random, p: float, stats: FaultStats) -> CanFrame:
    """``frame`` with each data byte and each byte of the id corrupted with probability ``p``;
    ``frame`` itself if nothing was hit."""
    id_bits = 29 if frame.is_extended else 11
    arb = frame.arbitration_id
    n_hit = 0
    for k in range((id_bits + 7) // 8):
        width = min(8, id_bits - 8 * k)  # bits of the id this byte holds
        if rng.random() < p:
            arb ^= rng.randrange(1, 1 << width) << (8 * k)
            n_hit += 1
    data: bytearray | None = None
    for i in range(len(frame.data)):
        if rng.random() < p:
            if data is None:
                data = bytearray(frame.data)
            data[i] ^= rng.randrange(1, 256)
            n_hit += 1
    if n_hit == 0:
        return frame
    stats.bytes_corrupted += n_hit
    return CanFrame(
        arb,
        frame.data if data is None else bytes(data),
        frame.is_extended,
        frame.is_fd,
        frame.bitrate_switch,
    )


class FaultyCanBus(Closing):
    """A CAN bus that injects seeded faults into the frames passing through.

    Parameters
    ----------
    bus : CanBus
        The bus wrapped (a :class:`~twmr.link.can_link.CanLink`, or any object with
        ``send_frame(CanFrame)``, ``recv(timeout_s) -> CanFrame | None`` and ``close``).
        It is closed with this one.
    spec : FaultSpec
        The faults (see the module docs). Corruption flips each data byte, and each byte of
        the identifier (2 for an 11-bit id, 4 for a 29-bit one, masks limited to the id's
        bits so the id stays valid), with probability ``byte_error_rate``; the length and the
        frame kind are kept. A real CAN controller would reject most such frames by their CRC,
        so this models corruption behind it (a gateway, a driver, a firmware bug).
    directions : iterable of str
        ``"rx"`` (frames from :meth:`recv`), ``"tx"`` (frames to :meth:`send_frame`), or both.
    clock : callable
        Time source [s] for the delays; ``time.monotonic`` by default.
    """

    def __init__(
        self,
        bus: CanBus,
        spec: FaultSpec,
        directions: Iterable[str] | str = DIRECTIONS,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        dirs = _directions(directions)
        self.inner = bus
        self.spec = spec
        self.directions = tuple(d for d in DIRECTIONS if d in dirs)
        self._clock = clock
        self._rx = self._stage(2 * spec.seed) if "rx" in dirs else None
        self._tx = self._stage(2 * spec.seed + 1) if "tx" in dirs else None
        self._ready: deque[CanFrame] = deque()

    def _stage(self, seed: int) -> _Stage[CanFrame]:
        rng, stats, p = random.Random(seed), FaultStats(), self.spec.byte_error_rate

        def corrupt(frame: CanFrame) -> CanFrame | None:
            out = _corrupt_can(frame, rng, p, stats)
            return None if out is frame else out

        return _Stage(self.spec, rng, stats, corrupt)

    @property
    def stats(self) -> dict[str, FaultStats]:
        """Counts per selected direction (``"rx"``, ``"tx"``): a snapshot, not live."""
        stages = {"rx": self._rx, "tx": self._tx}
        return {d: copy.copy(s.stats) for d, s in stages.items() if s is not None}

    def _pump(self, now: float) -> None:
        if self._tx is not None:
            for frame in self._tx.due(now):
                self.inner.send_frame(frame)
        if self._rx is not None:
            self._ready.extend(self._rx.due(now))

    def _next_release(self) -> float | None:
        times = [
            t for s in (self._rx, self._tx) if s is not None and (t := s.next_release()) is not None
        ]
        return min(times) if times else None

    def poll(self) -> None:
        """Release the frames that are due, in both directions."""
        self._pump(self._clock())

    def send_frame(self, frame: CanFrame) -> None:
        """Send ``frame``: at once without tx faults, else as the spec says."""
        now = self._clock()
        self._pump(now)
        if self._tx is None:
            self.inner.send_frame(frame)
            return
        self._tx.admit(frame, now)
        for out in self._tx.due(now):
            self.inner.send_frame(out)

    def recv(self, timeout_s: float | None = 0.0) -> CanFrame | None:
        """Receive one frame.

        Parameters
        ----------
        timeout_s : float or None
            Longest wait [s]; ``None`` waits forever, 0 polls. The wait is spent in the inner
            bus's ``recv``, in slices that end when a held-back frame is due.

        Returns
        -------
        CanFrame or None
            ``None`` when nothing was released in time.
        """
        clock = self._clock
        deadline = None if timeout_s is None else clock() + timeout_s
        rx = self._rx
        first = True
        while True:
            now = clock()
            self._pump(now)
            if self._ready:
                return self._ready.popleft()
            left = None if deadline is None else deadline - now
            if left is not None and left <= 0.0 and not first:
                return None
            first = False
            wait = None if left is None else max(0.0, left)
            nxt = self._next_release()
            if nxt is not None:
                until = max(0.0, nxt - now)
                wait = until if wait is None else min(wait, until)
            frame = self.inner.recv(wait)
            if frame is None:
                continue
            if rx is None:
                return frame
            # take what else is waiting too, so each frame's delay counts from its arrival
            pulls = 0
            while frame is not None:
                rx.admit(frame, clock())
                pulls += 1
                frame = self.inner.recv(0.0) if pulls < _MAX_PULLS else None

    def close(self) -> None:
        """Close the inner bus; frames still held back are lost."""
        for s in (self._rx, self._tx):
            if s is not None:
                s.held.clear()
        self._ready.clear()
        self.inner.close()

    def __repr__(self) -> str:
        return f"FaultyCanBus({self.inner!r}, {self.spec!r}, directions={self.directions})"
