"""The control socket of a running ``twmr run``: line-delimited JSON over a local Unix stream
socket that only its user can open (``docs/CONTROL_SOCKET.md``).

The server is polled from the host's loop at a tick boundary (:meth:`ControlServer.poll`). A
poll never blocks and its work is bounded: one ``epoll`` wait with a zero timeout, at most a
few new connections, one non-blocking read and one non-blocking write per client, and at most
:attr:`ControlServer.requests_per_poll` requests handled. A partial line waits in the
client's buffer for the rest. A client that sends garbage gets an error reply; one that sends
a line longer than :attr:`ControlServer.max_line_bytes`, or stops reading its replies, is
disconnected; none can block or crash the run. Several clients may be connected at once.

What the socket can do is a table of operations, ``op name -> handler``. The server itself
knows only ``ping``; the field host registers ``get``, ``set`` and ``save`` (live gains,
:mod:`twmr.tune`), and another feature registers its own with
:meth:`ControlServer.register` without touching this module.

The socket is created with ``umask 0o177``, so it is mode ``0600`` from the moment it exists
(there is no window before a ``chmod``), inside a directory that is the user's own (mode
``0700``). A path that holds a live socket (another run) is refused; a stale one (a run that
was killed) is removed. :meth:`ControlServer.close` removes it; the field host calls it on
every way out.
"""

from __future__ import annotations

import errno
import json
import os
import selectors
import socket
import stat
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import TwmrError

__all__ = [
    "Client",
    "ControlServer",
    "ControlSocketError",
    "Deferred",
    "Handler",
    "default_socket_path",
    "is_live",
    "live_sockets",
    "socket_dir",
]

#: The longest path a Unix socket address holds on Linux (``sun_path`` less its NUL) [bytes].
MAX_PATH_BYTES = 107


class ControlSocketError(TwmrError, ValueError):
    """The control socket cannot be created, found or reached: the message says which path and
    what to do."""


def socket_dir(create: bool = False) -> Path:
    """The directory of the control sockets of this user's runs: ``$XDG_RUNTIME_DIR/twmr``,
    or ``/tmp/twmr-<uid>`` where there is no runtime directory.

    Parameters
    ----------
    create : bool
        Create it (mode ``0700``) when it does not exist.

    Raises
    ------
    ControlSocketError
        When the directory exists but is not this user's own with mode ``0700`` (another user
        could then replace a socket in it).
    """
    runtime = os.environ.get("XDG_RUNTIME_DIR", "")
    base = Path(runtime) / "twmr" if runtime and Path(runtime).is_dir() else None
    d = base if base is not None else Path("/tmp") / f"twmr-{os.getuid()}"
    if create and not d.exists():
        old = os.umask(0o077)
        try:
            d.mkdir(mode=0o700, exist_ok=True)
        finally:
            os.umask(old)
    if d.exists():
        st = os.lstat(d)
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
            raise ControlSocketError(
                f"{d} is not a private directory of this user (owner uid {st.st_uid}, mode "
                f"{stat.S_IMODE(st.st_mode):04o}; want uid {os.getuid()}, mode 0700): remove "
                "it, or give --control-socket PATH in a directory of your own"
            )
    return d


def default_socket_path(run_name: str) -> Path:
    """``socket_dir() / f"{run_name}.sock"``, the directory created if need be."""
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in run_name) or "run"
    return socket_dir(create=True) / f"{safe}.sock"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process: alive
    return True


def sweep_stale_sockets(directory: str | Path) -> list[Path]:
    """Remove the sockets that runs killed with SIGKILL left in ``directory``.

    A socket is removed only when all three hold: its name ends in the pid of the run that
    made it (``S4b-1234.sock``: a run without ``--log`` names its socket so), that process is
    gone, and nothing accepts connections on the socket. A socket named after a log
    (``mylog.sock``) is left: a new run with that name replaces it anyway. A pid that was reused
    counts as alive, so a live run's socket is never touched.

    Parameters
    ----------
    directory : str or Path
        The socket directory (:func:`socket_dir`).

    Returns
    -------
    list of Path
        The sockets removed.
    """
    removed = []
    for p in sorted(Path(directory).glob("*-*.sock")):
        tail = p.stem.rsplit("-", 1)[1]
        if not tail.isdigit() or _pid_alive(int(tail)):
            continue
        try:
            if not stat.S_ISSOCK(os.lstat(p).st_mode) or is_live(p):
                continue
            p.unlink()
        except OSError:
            continue
        removed.append(p)
    return removed


def is_live(path: str | Path) -> bool:
    """True when a server accepts connections on the socket at ``path``."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(0.5)
    try:
        s.connect(str(path))
    except OSError:
        return False
    finally:
        s.close()
    return True


def live_sockets(directory: str | Path | None = None) -> list[Path]:
    """The live control sockets in ``directory`` (default :func:`socket_dir`), sorted."""
    d = Path(directory) if directory is not None else socket_dir()
    if not d.is_dir():
        return []
    out = []
    for p in sorted(d.glob("*.sock")):
        try:
            if stat.S_ISSOCK(os.lstat(p).st_mode) and is_live(p):
                out.append(p)
        except OSError:
            continue
    return out


@dataclass
class Client:
    """One connected client.

    Attributes
    ----------
    name : str
        Who it is, from the kernel (``SO_PEERCRED``): ``"pid 1234"``.
    pid : int
        Its process id (0 when unknown).
    """

    name: str
    pid: int
    sock: socket.socket = field(repr=False)
    inbox: bytearray = field(default_factory=bytearray, repr=False)
    outbox: bytearray = field(default_factory=bytearray, repr=False)
    waiting: Deferred | None = field(default=None, repr=False)
    closing: bool = False
    dropped: bool = False


class Deferred:
    """A reply that comes later (for example once an update has taken effect at a tick).

    A handler returns one; the owner calls :meth:`resolve` (or :meth:`fail`) when the answer
    is known, and the server sends it at its next poll. The client's further requests wait
    until then, so replies keep the order of the requests.
    """

    def __init__(self) -> None:
        self.reply: dict[str, Any] | None = None
        #: The request's ``id``, echoed in the reply.
        self.request_id: Any = None

    def resolve(self, reply: dict[str, Any]) -> None:
        """Answer with ``{"ok": True, **reply}`` (``reply`` may set ``ok`` itself)."""
        if self.reply is None:
            self.reply = {"ok": True, **reply}

    def fail(self, reason: str, **extra: Any) -> None:
        """Answer with ``{"ok": False, "error": reason, **extra}``."""
        if self.reply is None:
            self.reply = {"ok": False, "error": reason, **extra}


#: A handler: ``(request, client) -> reply`` (a dict, sent as ``{"ok": True, **reply}`` unless
#: it sets ``ok``) or a :class:`Deferred`. A :class:`twmr.TwmrError` or ``ValueError`` it
#: raises is the reply ``{"ok": False, "error": str(exc)}``.
Handler = Callable[[dict[str, Any], Client], "dict[str, Any] | Deferred"]


class ControlServer:
    """The control socket's server (see the module docs).

    Parameters
    ----------
    path : str or Path
        Where to create the socket. Its directory must exist.
    on_error : callable, optional
        ``(sentence)`` for a handler that failed with an unexpected exception (the client
        gets an error reply; the run goes on).

    Raises
    ------
    ControlSocketError
        The path is too long, its directory does not exist, it holds something that is not
        a socket, or another run's live socket.
    """

    #: The most clients connected at once; more are told so and disconnected.
    max_clients = 16
    #: The longest request line [bytes].
    max_line_bytes = 65536
    #: The most reply bytes waiting for a client that does not read [bytes].
    max_outbox_bytes = 1 << 20
    #: Requests handled per poll, over all clients.
    requests_per_poll = 8
    #: New connections accepted per poll.
    accepts_per_poll = 4

    def __init__(self, path: str | Path, on_error: Callable[[str], None] | None = None) -> None:
        self.path = Path(path)
        self.on_error = on_error
        raw = os.fsencode(str(self.path))
        if len(raw) > MAX_PATH_BYTES:
            raise ControlSocketError(
                f"control socket path {self.path} is {len(raw)} bytes, over the "
                f"{MAX_PATH_BYTES} a Unix socket allows: give a shorter --control-socket PATH"
            )
        if not self.path.parent.is_dir():
            raise ControlSocketError(
                f"cannot create the control socket {self.path}: directory {self.path.parent} "
                "does not exist"
            )
        self._remove_stale()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)  # the socket is 0600 from the moment it exists
        try:
            sock.bind(str(self.path))
        except OSError as e:
            sock.close()
            raise ControlSocketError(
                f"cannot create the control socket {self.path}: {e.strerror}"
            ) from None
        finally:
            os.umask(old)
        st = os.lstat(self.path)
        self._inode = (st.st_dev, st.st_ino)
        if stat.S_IMODE(st.st_mode) & 0o177:
            # a file system that ignores the umask: do not serve a socket others can open
            sock.close()
            self._unlink()
            raise ControlSocketError(
                f"the control socket {self.path} came out mode "
                f"{stat.S_IMODE(st.st_mode):04o}, not 0600: put it on another file system"
            )
        sock.listen(8)
        sock.setblocking(False)
        self._sock: socket.socket | None = sock
        self._sel = selectors.DefaultSelector()
        self._sel.register(sock, selectors.EVENT_READ, None)
        self._clients: dict[int, Client] = {}
        self._ops: dict[str, Handler] = {"ping": self._ping}
        #: Requests handled so far.
        self.handled = 0

    # ---------------------------------------------------------------- set-up

    def _remove_stale(self) -> None:
        try:
            st = os.lstat(self.path)
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise ControlSocketError(
                f"{self.path} exists and is not a socket: remove it, or give another "
                "--control-socket PATH"
            )
        if is_live(self.path):
            raise ControlSocketError(
                f"the control socket {self.path} is live: another twmr run is using it; stop "
                "that run, or give --control-socket PATH (or --no-control-socket)"
            )
        os.unlink(self.path)  # stale: left by a run that was killed

    def register(self, op: str, handler: Handler, replace: bool = False) -> None:
        """Add the operation ``op``: requests ``{"op": op, ...}`` go to ``handler``.

        Parameters
        ----------
        op : str
            Its name (letters, digits and ``_``).
        handler : Handler
            ``(request, client) -> dict | Deferred``.
        replace : bool
            Allow replacing an operation registered before.

        Raises
        ------
        ValueError
            For a bad name, or a name taken (unless ``replace``).
        """
        if not op or not all(c.isalnum() or c == "_" for c in op):
            raise ValueError(f"op name {op!r}: use letters, digits and _")
        if op in self._ops and not replace:
            raise ValueError(f"op {op!r} is registered already")
        self._ops[op] = handler

    @property
    def ops(self) -> list[str]:
        """The registered operations, sorted."""
        return sorted(self._ops)

    def _ping(self, _req: dict[str, Any], _client: Client) -> dict[str, Any]:
        return {"pong": True, "ops": self.ops}

    # ---------------------------------------------------------------- the poll

    def poll(self) -> int:
        """Serve what is ready without blocking; returns the requests handled."""
        if self._sock is None:
            return 0
        try:
            ready = self._sel.select(timeout=0)
        except OSError:
            return 0
        budget = self.requests_per_poll
        for key, _ev in ready:
            if key.data is None:
                self._accept()
            else:
                c = self._clients.get(key.fd)
                if c is not None and len(c.inbox) <= 4 * self.max_line_bytes:
                    # (a client far ahead of us is not read: the kernel's buffer fills and
                    # its writes wait, which is the back-pressure it asked for)
                    self._read(c)
        handled = 0
        for c in list(self._clients.values()):
            if c.waiting is not None and c.waiting.reply is not None:
                self._send(c, c.waiting.reply, c.waiting.request_id)
                c.waiting = None
            while budget > 0 and c.waiting is None and not c.dropped:
                line = self._next_line(c)
                if line is None:
                    break
                budget -= 1
                handled += 1
                self._dispatch(c, line)
            self._flush(c)
        self.handled += handled
        return handled

    def _accept(self) -> None:
        assert self._sock is not None
        for _ in range(self.accepts_per_poll):
            try:
                conn, _addr = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            conn.setblocking(False)
            pid, uid = self._peer(conn)
            if uid != os.getuid() or len(self._clients) >= self.max_clients:
                why = (
                    "only the user who started the run may use its control socket"
                    if uid != os.getuid()
                    else f"too many clients (at most {self.max_clients})"
                )
                try:
                    conn.send(json.dumps({"ok": False, "error": why}).encode() + b"\n")
                except OSError:
                    pass
                conn.close()
                continue
            c = Client(name=f"pid {pid}" if pid else "unknown peer", pid=pid, sock=conn)
            self._clients[conn.fileno()] = c
            self._sel.register(conn, selectors.EVENT_READ, c)

    @staticmethod
    def _peer(conn: socket.socket) -> tuple[int, int]:
        try:
            raw = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
            pid, uid, _gid = struct.unpack("3i", raw)
            return int(pid), int(uid)
        except (OSError, AttributeError):
            return 0, os.getuid()

    def _read(self, c: Client) -> None:
        try:
            data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(c)
            return
        if not data:
            c.closing = True  # the client closed its side: answer what it sent, then drop it
            self._sel.unregister(c.sock)
            if not c.inbox.strip() and c.waiting is None:
                self._drop(c)
            return
        c.inbox += data
        first = c.inbox.find(b"\n")
        if (first if first >= 0 else len(c.inbox)) > self.max_line_bytes:
            self._send(
                c,
                {
                    "ok": False,
                    "error": f"request line longer than {self.max_line_bytes} bytes; closing",
                },
            )
            c.inbox.clear()
            self._flush(c)
            self._drop(c)

    def _next_line(self, c: Client) -> bytes | None:
        i = c.inbox.find(b"\n")
        if i < 0:
            if c.closing and c.inbox.strip():
                line = bytes(c.inbox)  # the last request, sent without its newline
                c.inbox.clear()
                return line
            return None
        line = bytes(c.inbox[:i])
        del c.inbox[: i + 1]
        return line

    def _dispatch(self, c: Client, line: bytes) -> None:
        text = line.decode("utf-8", errors="replace").strip()
        if not text:
            return
        try:
            req = json.loads(text)
        except ValueError as e:
            self._send(c, {"ok": False, "error": f"not a JSON object: {e}"})
            return
        if not isinstance(req, dict):
            self._send(c, {"ok": False, "error": "a request is a JSON object with an op"})
            return
        rid = req.get("id")
        op = req.get("op")
        handler = self._ops.get(op) if isinstance(op, str) else None
        if handler is None:
            self._send(
                c,
                {"ok": False, "error": f"unknown op {op!r}; allowed: {', '.join(self.ops)}"},
                rid,
            )
            return
        req["_raw"] = text
        try:
            out = handler(req, c)
        except (TwmrError, ValueError) as e:
            self._send(c, {"ok": False, "error": str(e)}, rid)
            return
        except Exception as e:  # noqa: BLE001 - a client must never crash the run
            why = f"internal error in op {op!r}: {type(e).__name__}: {e}"
            if self.on_error is not None:
                self.on_error(why)
            self._send(c, {"ok": False, "error": why}, rid)
            return
        if isinstance(out, Deferred):
            out.request_id = rid
            if out.reply is not None:
                self._send(c, out.reply, rid)
            else:
                c.waiting = out
            return
        self._send(c, {"ok": True, **out}, rid)

    def _send(self, c: Client, reply: dict[str, Any], rid: Any = None) -> None:
        if rid is not None:
            reply = {**reply, "id": rid}
        try:
            data = json.dumps(reply, allow_nan=False).encode()
        except ValueError:
            data = json.dumps({**reply, "error": "reply held a non-finite number"}).encode()
        if c.dropped:
            return
        c.outbox += data + b"\n"
        if len(c.outbox) > self.max_outbox_bytes:
            self._drop(c)  # it does not read its replies

    def _flush(self, c: Client) -> None:
        if c.dropped:
            return
        if c.outbox:
            try:
                n = c.sock.send(c.outbox)
                del c.outbox[:n]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                self._drop(c)
                return
        if c.closing and not c.outbox and c.waiting is None and b"\n" not in c.inbox:
            self._drop(c)

    def _drop(self, c: Client) -> None:
        if c.dropped:
            return
        c.dropped = True
        try:
            self._sel.unregister(c.sock)
        except (KeyError, ValueError):
            pass
        self._clients.pop(c.sock.fileno(), None)
        c.sock.close()

    # ---------------------------------------------------------------- the end

    @property
    def clients(self) -> int:
        """Clients connected now."""
        return len(self._clients)

    def _unlink(self) -> None:
        try:
            st = os.lstat(self.path)
            if (st.st_dev, st.st_ino) == getattr(self, "_inode", None):
                os.unlink(self.path)
        except OSError as e:
            if e.errno != errno.ENOENT:
                raise

    def unlink_now(self) -> None:
        """Remove the socket file at once, best effort (a forced exit that skips
        :meth:`close`). Never raises."""
        try:
            self._unlink()
        except OSError:
            pass

    def close(self) -> None:
        """Answer nothing more, disconnect every client and remove the socket file (only if
        it is still this server's). Idempotent; never raises."""
        if self._sock is None:
            return
        for c in list(self._clients.values()):
            if c.waiting is not None and c.waiting.reply is not None:
                self._send(c, c.waiting.reply, c.waiting.request_id)
            try:
                c.sock.setblocking(True)
                c.sock.settimeout(0.05)
                if c.outbox:
                    c.sock.send(c.outbox)
            except OSError:
                pass
            self._drop(c)
        try:
            self._sel.close()
        except OSError:
            pass
        self._sock.close()
        self._sock = None
        self.unlink_now()

    def __enter__(self) -> ControlServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
