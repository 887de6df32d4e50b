"""Pseudo-terminal pairs: a real byte path between processes without hardware.

The server side (a virtual robot, or :class:`~twmr.link.slcan_server.SlcanServer`) owns the
*master* fd; a client opens the *follower* device path (``/dev/pts/N``) like any serial port,
e.g. with :class:`~twmr.link.serial_link.SerialLink` or python-can's ``slcan`` interface.

Follower fd choice
------------------
:func:`open_pty` keeps the follower fd open in the server process by default
(``keep_follower_open=True``). While any follower fd is open:

* reading the master never fails with ``EIO`` when a client closes the device or has not
  opened it yet, so a server loop survives clients coming and going;
* the raw termios settings applied here persist (Linux resets a pty's termios on the *last*
  close of the follower), so bytes are never echoed back or CR/LF-translated before a client
  has configured the port itself.

The cost: bytes the server writes while no client is attached stay queued in the follower's
input and are read by the next client. Call :meth:`PtyPair.flush_follower_input` to drop
them (e.g. when a client is known to have left). With ``keep_follower_open=False`` the master
reads ``EIO`` while no client is attached; :meth:`PtyPair.read` reports that as no data and
sets :attr:`PtyPair.client_attached` to ``False``.
"""

from __future__ import annotations

import errno
import os
import select
import termios
import time
import tty

from .closing import Closing

__all__ = ["PtyPair", "open_pty"]


class PtyPair(Closing):
    """The master side of a pseudo-terminal, with the follower's device path.

    Use :func:`open_pty` to create one.

    Attributes
    ----------
    master_fd : int
        Non-blocking master fd (read what clients wrote; write what clients will read).
    follower_fd : int or None
        The follower fd kept open by the server, or ``None`` (see the module docs).
    device : str
        Path of the follower device, e.g. ``/dev/pts/7``, for the client to open.
    """

    def __init__(self, master_fd: int, follower_fd: int | None, device: str) -> None:
        self.master_fd = master_fd
        self.follower_fd = follower_fd
        self.device = device
        self.client_attached = True
        self._closed = False

    def fileno(self) -> int:
        """The master fd (so a ``PtyPair`` can be passed to ``select``)."""
        return self.master_fd

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def wait_readable(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s] for bytes from the client; ``True`` if the master is
        readable.

        Without a client attached (only with ``keep_follower_open=False``) the master is
        readable at once and :meth:`read` then returns ``b""``; in that case this sleeps for
        ``timeout_s`` before returning ``True``, so a polling loop does not spin.
        """
        r, _, _ = select.select([self.master_fd], [], [], max(0.0, timeout_s))
        if r and not self.client_attached:
            time.sleep(max(0.0, timeout_s))
        return bool(r)

    def read(self, max_bytes: int = 4096) -> bytes:
        """Read what the client has written so far, without blocking.

        Parameters
        ----------
        max_bytes : int
            At most this many bytes.

        Returns
        -------
        bytes
            Possibly empty: nothing pending, or no client attached (``EIO``).
        """
        try:
            data = os.read(self.master_fd, max_bytes)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno == errno.EIO:
                self.client_attached = False
                return b""
            raise
        self.client_attached = True
        return data

    def write(self, data: bytes, timeout_s: float = 1.0) -> int:
        """Write all of ``data`` for the client, waiting while the pty buffer is full.

        Parameters
        ----------
        data : bytes
            Bytes to send.
        timeout_s : float
            Give up after this long [s] if the client does not read.

        Returns
        -------
        int
            Bytes written (``len(data)`` unless the timeout expired or the pty reported
            ``EIO``, in which case the rest is dropped).
        """
        view = memoryview(data)
        done = 0
        deadline = time.monotonic() + timeout_s
        while done < len(view):
            try:
                done += os.write(self.master_fd, view[done:])
            except BlockingIOError:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                select.select([], [self.master_fd], [], min(left, 0.05))
            except OSError as e:
                if e.errno == errno.EIO:
                    break
                raise
        return done

    def flush_follower_input(self) -> None:
        """Drop bytes written by the server that no client has read yet (needs the follower
        fd kept open)."""
        if self.follower_fd is not None:
            termios.tcflush(self.follower_fd, termios.TCIFLUSH)

    def close(self) -> None:
        """Close both fds (idempotent). A client still attached then reads EOF/``EIO``."""
        if self._closed:
            return
        self._closed = True
        for fd in (self.follower_fd, self.master_fd):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass

    def __repr__(self) -> str:
        return f"PtyPair(device={self.device!r}, master_fd={self.master_fd})"


def open_pty(raw: bool = True, keep_follower_open: bool = True) -> PtyPair:
    """Open a pseudo-terminal pair for a byte link between processes.

    Parameters
    ----------
    raw : bool
        Put the follower in raw mode (``tty.setraw``: no echo, no line editing, no CR/LF
        translation, 8-bit clean). Needed for binary protocols; pyserial also sets raw mode
        when it opens the port, but this covers the time before a client opens it.
    keep_follower_open : bool
        Keep the follower fd open in this process (see the module docs for the trade-off).

    Returns
    -------
    PtyPair
        With a non-blocking :attr:`~PtyPair.master_fd` and the follower path in
        :attr:`~PtyPair.device`.
    """
    master_fd, follower_fd = os.openpty()
    try:
        if raw:
            tty.setraw(follower_fd, termios.TCSANOW)
        device = os.ttyname(follower_fd)
        os.set_blocking(master_fd, False)
    except BaseException:
        os.close(master_fd)
        os.close(follower_fd)
        raise
    if not keep_follower_open:
        os.close(follower_fd)
        return PtyPair(master_fd, None, device)
    return PtyPair(master_fd, follower_fd, device)
