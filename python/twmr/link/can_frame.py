"""A raw CAN frame, independent of python-can, shared by the slcan server and :class:`CanLink`."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CAN_FD_LENGTHS", "CanFrame", "fd_dlc_to_len", "fd_len_to_dlc"]

#: Payload lengths [bytes] that a CAN FD DLC code 0..15 stands for.
CAN_FD_LENGTHS: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

_MAX_STD_ID = 0x7FF
_MAX_EXT_ID = 0x1FFF_FFFF


def fd_dlc_to_len(dlc: int) -> int:
    """Payload length [bytes] of a CAN FD DLC code (0..15)."""
    if not 0 <= dlc <= 15:
        raise ValueError(f"CAN FD DLC must be 0..15, got {dlc}")
    return CAN_FD_LENGTHS[dlc]


def fd_len_to_dlc(length: int) -> int:
    """DLC code of a CAN FD payload length; the length must be one FD allows exactly."""
    try:
        return CAN_FD_LENGTHS.index(length)
    except ValueError:
        raise ValueError(
            f"{length} bytes is not a CAN FD payload length (one of {CAN_FD_LENGTHS})"
        ) from None


@dataclass(frozen=True)
class CanFrame:
    """One CAN data frame as it is on the bus (no timestamp, no remote frames).

    Parameters
    ----------
    arbitration_id : int
        Identifier: 0..0x7FF for a standard (11-bit) id, 0..0x1FFFFFFF for an extended one.
    data : bytes
        Payload: 0..8 bytes for a classic frame; for CAN FD one of :data:`CAN_FD_LENGTHS`.
        A ``bytearray`` or other buffer is converted to ``bytes``.
    is_extended : bool
        29-bit identifier.
    is_fd : bool
        CAN FD frame.
    bitrate_switch : bool
        CAN FD frame whose data phase runs at the data bit rate (BRS); only with ``is_fd``.

    Raises
    ------
    ValueError
        If the id does not fit the id kind or the payload length does not fit the frame kind.
    """

    arbitration_id: int
    data: bytes = b""
    is_extended: bool = False
    is_fd: bool = False
    bitrate_switch: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.data, bytes):
            object.__setattr__(self, "data", bytes(self.data))
        limit = _MAX_EXT_ID if self.is_extended else _MAX_STD_ID
        if not 0 <= self.arbitration_id <= limit:
            kind = "extended (29-bit)" if self.is_extended else "standard (11-bit)"
            raise ValueError(
                f"CAN id 0x{self.arbitration_id:X} does not fit a {kind} id (max 0x{limit:X})"
            )
        n = len(self.data)
        if self.is_fd:
            fd_len_to_dlc(n)
        else:
            if n > 8:
                raise ValueError(f"a classic CAN frame carries at most 8 bytes, got {n}")
            if self.bitrate_switch:
                raise ValueError("bitrate_switch is only allowed on CAN FD frames")

    @property
    def dlc(self) -> int:
        """The DLC code on the wire (equal to the length for classic frames)."""
        return fd_len_to_dlc(len(self.data)) if self.is_fd else len(self.data)
