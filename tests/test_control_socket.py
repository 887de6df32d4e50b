"""The control socket's server on its own (``twmr.control_socket``), driven by real Unix-socket
clients in the test process: the mode of the file from its creation, stale and live sockets,
the op registry, and clients that misbehave (partial lines, garbage, a line too long, a client
that never reads, too many clients) against a server that must neither block nor fail.

Expectations come from the protocol as documented (``docs/CONTROL_SOCKET.md``) and from the
kernel (``stat``, ``SO_PEERCRED``), never from the server's own output.
"""

from __future__ import annotations

import json
import os
import socket
import stat
import time
from pathlib import Path
from typing import Any

import pytest
from twmr import tune
from twmr.control_socket import (
    ControlServer,
    ControlSocketError,
    Deferred,
    live_sockets,
    socket_dir,
    sweep_stale_sockets,
)

#: runs a robot against a real-time clock, or waits on one (the `realtime` marker, conftest.py)
pytestmark = pytest.mark.realtime


def _client(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(2.0)
    s.connect(str(path))
    return s


def _serve_until(server: ControlServer, sock: socket.socket, n_lines: int = 1) -> list[Any]:
    """Poll the server until ``n_lines`` reply lines arrived on ``sock``."""
    buf = b""
    sock.setblocking(False)
    deadline = time.monotonic() + 3.0
    while buf.count(b"\n") < n_lines and time.monotonic() < deadline:
        server.poll()
        try:
            buf += sock.recv(65536)
        except BlockingIOError:
            time.sleep(0.001)
    sock.setblocking(True)
    assert buf.count(b"\n") >= n_lines, buf
    return [json.loads(line) for line in buf.splitlines()]


def test_the_socket_is_0600_from_the_start_and_removed_by_close(tmp_path: Path) -> None:
    path = tmp_path / "run.sock"
    old = os.umask(0o022)  # a usual umask: the server must not depend on it
    try:
        server = ControlServer(path)
    finally:
        os.umask(old)
    st = os.lstat(path)
    assert stat.S_ISSOCK(st.st_mode)
    assert stat.S_IMODE(st.st_mode) == 0o600
    assert st.st_uid == os.getuid()
    assert os.umask(0o022) == 0o022  # the process umask was restored
    c = _client(path)
    c.sendall(b'{"op": "ping", "id": 7}\n')
    (reply,) = _serve_until(server, c)
    assert reply == {"ok": True, "pong": True, "ops": ["ping"], "id": 7}
    c.close()
    server.close()
    assert not path.exists()
    server.close()  # idempotent


def test_a_stale_socket_is_replaced_and_a_live_one_or_a_file_refused(tmp_path: Path) -> None:
    path = tmp_path / "run.sock"
    # a stale socket: bound by a process that died without removing it
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(path))
    dead.close()
    assert stat.S_ISSOCK(os.lstat(path).st_mode)
    first = ControlServer(path)
    with pytest.raises(ControlSocketError, match="is live: another twmr run is using it"):
        ControlServer(path)
    # the first server is undisturbed
    c = _client(path)
    c.sendall(b'{"op":"ping"}\n')
    assert _serve_until(first, c)[0]["ok"] is True
    c.close()
    first.close()
    other = tmp_path / "notes.txt"
    other.write_text("mine")
    with pytest.raises(ControlSocketError, match="exists and is not a socket"):
        ControlServer(other)
    assert other.read_text() == "mine"
    with pytest.raises(ControlSocketError, match="does not exist"):
        ControlServer(tmp_path / "no" / "run.sock")
    with pytest.raises(ControlSocketError, match="over the 107"):
        ControlServer(tmp_path / ("x" * 120 + ".sock"))


def _stale_socket(path: Path) -> None:
    """A socket file that a process bound and left without listening (a SIGKILLed run's)."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.close()


def test_the_sweep_removes_only_stale_sockets_of_runs_that_are_gone(tmp_path: Path) -> None:
    import subprocess
    import sys

    gone = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        text=True,
        capture_output=True,
        check=True,
    )
    dead_pid = int(gone.stdout)
    dead = tmp_path / f"S4b-{dead_pid}.sock"  # its run was SIGKILLed
    _stale_socket(dead)
    mine = tmp_path / f"S4b-{os.getpid()}.sock"  # stale, but its pid is alive: kept
    _stale_socket(mine)
    named = tmp_path / "mylog.sock"  # named after a log: a new run of that name replaces it
    _stale_socket(named)
    not_a_socket = tmp_path / f"notes-{dead_pid}.sock"
    not_a_socket.write_text("mine")
    live_path = tmp_path / f"run-{dead_pid + 1}.sock"
    server = ControlServer(live_path)  # a live server, whatever its name's pid says
    try:
        assert sweep_stale_sockets(tmp_path) == [dead]
        assert not dead.exists()
        assert mine.exists() and named.exists() and live_path.exists()
        assert not_a_socket.read_text() == "mine"
        assert sweep_stale_sockets(tmp_path) == []
    finally:
        server.close()


def test_registered_ops_deferred_replies_and_bad_requests(tmp_path: Path) -> None:
    server = ControlServer(tmp_path / "s.sock")
    later: list[Deferred] = []
    seen: list[tuple[dict[str, Any], str]] = []

    def echo(req: dict[str, Any], client: Any) -> dict[str, Any]:
        seen.append((req, client.name))
        return {"echo": req.get("x")}

    def slow(_req: dict[str, Any], _client: Any) -> Deferred:
        d = Deferred()
        later.append(d)
        return d

    def broken(_req: dict[str, Any], _client: Any) -> dict[str, Any]:
        raise RuntimeError("boom")

    server.register("echo", echo)
    server.register("slow", slow)
    server.register("broken", broken)
    with pytest.raises(ValueError, match="registered already"):
        server.register("echo", echo)
    with pytest.raises(ValueError, match="op name"):
        server.register("bad name", echo)
    assert server.ops == ["broken", "echo", "ping", "slow"]
    c = _client(tmp_path / "s.sock")
    # a request split over two writes, then garbage, an array, an unknown op, a failing
    # handler: each gets its own reply, in order, and the server goes on
    c.sendall(b'{"op": "echo", "x": ')
    server.poll()
    c.sendall(b'41, "id": "a"}\nnot json\n[1, 2]\n{"op": "fly"}\n{"op": "broken"}\n')
    replies = _serve_until(server, c, 5)
    assert replies[0] == {"ok": True, "echo": 41, "id": "a"}
    assert replies[1]["ok"] is False and "not a JSON object" in replies[1]["error"]
    assert replies[2] == {"ok": False, "error": "a request is a JSON object with an op"}
    assert replies[3]["ok"] is False
    assert "unknown op 'fly'; allowed: broken, echo, ping, slow" in replies[3]["error"]
    assert replies[4]["ok"] is False and "RuntimeError: boom" in replies[4]["error"]
    # the peer is named by the kernel's credentials: this process
    assert seen[0][1] == f"pid {os.getpid()}"
    # a deferred reply holds back the same client's next request, so replies keep order
    c.sendall(b'{"op": "slow", "id": 1}\n{"op": "echo", "x": 2, "id": 2}\n')
    for _ in range(5):
        server.poll()
    assert len(later) == 1 and len(seen) == 1
    later[0].resolve({"tick": 99})
    replies = _serve_until(server, c, 2)
    assert replies == [{"ok": True, "tick": 99, "id": 1}, {"ok": True, "echo": 2, "id": 2}]
    c.close()
    server.close()


def test_misbehaving_clients_cannot_block_or_crash_the_server(tmp_path: Path) -> None:
    path = tmp_path / "s.sock"
    server = ControlServer(path)
    server.max_line_bytes = 1024
    server.max_outbox_bytes = 4096
    # a line longer than allowed: an error, then the connection is closed
    long = _client(path)
    long.sendall(b"x" * 3000)
    (reply,) = _serve_until(server, long)
    assert "longer than 1024 bytes" in reply["error"]
    server.poll()
    assert long.recv(100) == b""
    # a client that sends requests but never reads its replies is dropped once its replies
    # pass the bound; each poll stays quick meanwhile
    deaf = _client(path)
    deaf.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    deaf.sendall(b'{"op": "ping"}\n' * 2000)
    worst = 0.0
    for _ in range(600):
        t0 = time.perf_counter()
        server.poll()
        worst = max(worst, time.perf_counter() - t0)
        if server.clients == 0:
            break
    assert server.clients == 0
    assert worst < 0.5  # bounded work per poll (generous: the VM is shared)
    # the bound on requests per poll: 30 pings need at least 30 / requests_per_poll polls
    many = _client(path)
    many.sendall(b'{"op": "ping"}\n' * 30)
    time.sleep(0.05)
    counts = [server.poll() for _ in range(10)]
    assert max(counts) <= server.requests_per_poll and sum(counts) == 30
    many.close()
    # too many clients: the extra one is told so and closed, the others still served
    server.max_clients = 2
    a, b = _client(path), _client(path)
    server.poll()
    extra = _client(path)
    server.poll()
    assert "too many clients" in json.loads(extra.recv(1000))["error"]
    a.sendall(b'{"op": "ping"}\n')
    assert _serve_until(server, a)[0]["ok"] is True
    for s in (a, b, extra):
        s.close()
    server.close()


def test_finding_the_socket_of_the_one_running_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    runtime = tmp_path / "xdg"
    runtime.mkdir(mode=0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    d = socket_dir(create=True)
    assert d == runtime / "twmr"
    assert stat.S_IMODE(os.lstat(d).st_mode) == 0o700
    with pytest.raises(ControlSocketError, match="no running twmr run"):
        tune.connect()
    one = ControlServer(d / "s4b-1.sock")
    # a stale socket beside it does not count
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(d / "old.sock"))
    dead.close()
    assert live_sockets() == [d / "s4b-1.sock"]
    c = tune.connect(timeout_s=0.05)
    with pytest.raises(tune.ControlSocketError, match="no answer to ping"):
        c.ping()  # nobody polls the server: the client's timeout says so
    c.close()
    two = ControlServer(d / "s7-2.sock")
    with pytest.raises(ControlSocketError, match=r"2 runs are running \(s4b-1, s7-2\)"):
        tune.connect()
    with pytest.raises(ControlSocketError, match="no run named 'x'"):
        tune.connect(run="x")
    assert tune.connect(run="s7-2").path == d / "s7-2.sock"
    one.close()
    two.close()
    # a socket directory that others can enter is refused
    os.chmod(d, 0o755)
    with pytest.raises(ControlSocketError, match="not a private directory"):
        socket_dir()
