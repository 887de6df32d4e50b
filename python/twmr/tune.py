"""Live gains: change ``k``, ``s``, ``rho`` or ``eps`` of a running ``twmr run`` over its
control socket, from Python or the command line (``docs/CONTROL_SOCKET.md``,
``docs/TUNING.md``).

Client side::

    from twmr import tune
    with tune.connect() as t:              # the one running run (or path=..., run=NAME)
        print(t.get()["gains"])
        tick = t.set(k=[-7.5, -10.0, -28.0, -2.9], rho=0.5)   # in force from this tick
        t.save()                           # into the run's robot file, [controller]

and ``twmr tune set k=-7.5,-10,-28,-2.9 rho=0.5``, ``twmr tune get``, ``twmr tune save``.

Server side, :class:`LiveGains` gives a :class:`twmr.host.FieldHost` the ``get``, ``set`` and
``save`` operations of its :class:`twmr.control_socket.ControlServer`. An update is checked
in full before anything changes: its values (here and in the Rust session), the nominal loop
with a new ``k`` (:class:`StabilityCheck`, the math of :mod:`twmr.design`) and the robot file's
limits; then the session puts all its fields in force between two ticks and logs it on the
run log's ``/gains`` channel. A refused update changes nothing and is logged too.
"""

from __future__ import annotations

import datetime
import json
import math
import socket
import sys
import time
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import design
from .control_socket import (
    Client,
    ControlServer,
    ControlSocketError,
    Deferred,
    live_sockets,
    socket_dir,
)
from .errors import TwmrError

if TYPE_CHECKING:
    from .host import FieldHost

__all__ = [
    "GAIN_FIELDS",
    "LiveGains",
    "StabilityCheck",
    "TuneClient",
    "TuneError",
    "TuneRefused",
    "connect",
    "parse_update",
]

#: The fields a live update may set (``rho`` is accepted as another name of ``rho0``).
GAIN_FIELDS: tuple[str, ...] = ("k", "s", "rho0", "rho_x2", "rho_x4", "eps")
_ROWS = ("k", "s")
_ALIASES = {"rho": "rho0"}
#: The robot file's ``[controller]`` key of each field.
ROBOT_FILE_KEY = {f: ("gains" if f == "k" else f) for f in GAIN_FIELDS}


class TuneError(TwmrError, ValueError):
    """A live update that is malformed (an unknown field, a row that is not 4 numbers)."""


class TuneRefused(TuneError):
    """The running controller refused a request; :attr:`reason` is the server's sentence."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def parse_update(fields: Mapping[str, Any]) -> dict[str, Any]:
    """The canonical update of a request's gain fields: ``k``, ``s`` (4 numbers each),
    ``rho0`` (or ``rho``), ``rho_x2``, ``rho_x4``, ``eps`` (numbers).

    Raises
    ------
    TuneError
        For an unknown field, a wrong type or shape, or a value that is not finite, naming it.
    """
    out: dict[str, Any] = {}
    for key, value in fields.items():
        name = _ALIASES.get(key, key)
        if name not in GAIN_FIELDS:
            raise TuneError(
                f"unknown gain {key!r}; allowed: {', '.join(GAIN_FIELDS)} (rho is rho0)"
            )
        if name in out:
            raise TuneError(f"{name} given twice (rho is another name of rho0)")
        if name in _ROWS:
            ok = (
                isinstance(value, list | tuple)
                and len(value) == 4
                and all(not isinstance(v, bool) and isinstance(v, int | float) for v in value)
            )
            if not ok:
                raise TuneError(f"{name} must be a list of 4 numbers, got {value!r}")
            row = [float(v) for v in value]
            for i, v in enumerate(row):
                if not math.isfinite(v):
                    raise TuneError(f"{name}[{i}] must be a finite number, got {v}")
            out[name] = row
        else:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TuneError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(float(value)):
                raise TuneError(f"{name} must be a finite number, got {float(value)}")
            out[name] = float(value)
    if not out:
        raise TuneError(f"nothing to change: give one of {', '.join(GAIN_FIELDS)}")
    return out


class StabilityCheck:
    """Whether the nominal loop is stable under a gain row ``k``, computed cheaply enough to
    run between two ticks (the discretisation is done once, here).

    Both conditions must hold (the math of :func:`twmr.design.check_hurwitz` and
    :func:`twmr.design.sampled_loop_radius`):

    - the continuous closed loop ``A0 - g0 k^T`` has every eigenvalue in the open left half
      plane;
    - the sampled loop at the control period with ``delay_ticks`` ticks of delay has spectral
      radius < 1. The field host answers the sensor of tick ``n`` with a command the MCU
      applies at tick ``n + 1``, so the delay is at least one tick
      (``max(1, scenario delay_ticks)``).

    Parameters
    ----------
    model : twmr.design.RobotModel
        The designer's model (the scenario's ``[model]``).
    period_s : float
        Control period [s].
    delay_ticks : int
        The scenario's sensor-to-actuator delay [ticks].
    """

    def __init__(self, model: design.RobotModel, period_s: float, delay_ticks: int) -> None:
        self.model = model
        self.period_s = float(period_s)
        self.delay_ticks = max(1, int(delay_ticks))
        a0, g0 = design.linearize(model)
        self.phi, self.gamma = design.discretize(a0, g0, self.period_s)

    def radius(self, k: Sequence[float]) -> float:
        """Spectral radius of the sampled, delayed loop [dimensionless]."""
        big = design.sampled_loop_matrix(self.phi, self.gamma, k, self.delay_ticks)
        return float(np.max(np.abs(np.linalg.eigvals(big))))

    def refusal(self, k: Sequence[float]) -> str | None:
        """Why ``k`` is refused (a sentence with the poles or the radius), or None."""
        try:
            design.check_hurwitz(self.model, k)
        except design.UnstableGainsError as e:
            return f"the nominal loop would be unstable: {e}"
        r = self.radius(k)
        if not r < 1.0:
            return (
                f"the nominal loop would be unstable: gains {list(map(float, k))} give the "
                f"sampled loop (T = {self.period_s:g} s, {self.delay_ticks} tick of delay) a "
                f"spectral radius of {r:.6f}, not below 1"
            )
        return None


class LiveGains:
    """The live-gain operations (``get``, ``set``, ``save``) of a running field host.

    Parameters
    ----------
    host : twmr.host.FieldHost
        The running host: its session, scenario and clock.
    """

    #: Updates that may wait for their turn (over all clients).
    max_queued = 32

    def __init__(self, host: FieldHost) -> None:
        from . import scenario as scenario_mod

        self.host = host
        sc = host.scenario
        model = design.RobotModel(**sc.config["model"])
        self.check = StabilityCheck(model, sc.period_s, int(sc.config.get("delay_ticks", 0)))
        self.robot_file = scenario_mod.robot_path(sc.raw, sc.source).resolve()
        self._queue: deque[tuple[dict[str, Any], str, str, Deferred]] = deque()
        self._waiting: dict[int, tuple[Deferred, list[str]]] = {}
        #: Fields changed by the updates applied so far (what ``save`` writes).
        self.applied_fields: set[str] = set()
        #: ``(tick, sentence)`` of the last update applied.
        self.last_applied: tuple[int, str] | None = None

    def register(self, server: ControlServer) -> None:
        """Register ``get``, ``set`` and ``save`` on ``server``."""
        server.register("get", self.op_get)
        server.register("set", self.op_set)
        server.register("save", self.op_save)

    # ---------------------------------------------------------------- ops

    def _state(self) -> dict[str, Any]:
        s = self.host.session
        state: dict[str, Any] = json.loads(s.controller_state())
        return state

    def op_get(self, _req: dict[str, Any], _client: Client) -> dict[str, Any]:
        """``get``: the gains in force, the law, the limits and where the run is."""
        s = self.host.session
        st = self._state()
        snap = s.snapshot()
        return {
            "scenario": self.host.scenario.name,
            "phase": s.phase,
            "tick": int(snap["tick"]),
            "armed_ticks": int(s.armed_ticks),
            "mode": st["mode"],
            "switching": st["switching"],
            "gains": st["gains"],
            "limits": {
                "rho0_max_nm": st["rho0_max_nm"],
                "period_s": self.check.period_s,
                "delay_ticks": self.check.delay_ticks,
            },
            "pending": st["pending"],
            "queued": len(self._queue),
            "robot_file": str(self.robot_file),
            "applied_fields": sorted(self.applied_fields),
        }

    def op_set(self, req: dict[str, Any], client: Client) -> dict[str, Any] | Deferred:
        """``set``: check and stage an update; the reply comes once it is in force (its tick)
        or refused."""
        raw = str(req.get("_raw", ""))
        fields = {k: v for k, v in req.items() if k not in ("op", "id", "_raw")}
        s = self.host.session
        try:
            update = parse_update(fields)
        except TuneError as e:
            gid = s.refuse_gains(raw, client.name, str(e), time.monotonic_ns())
            return {"ok": False, "error": str(e), "gain_id": gid}
        if len(self._queue) >= self.max_queued:
            why = f"{self.max_queued} updates are waiting already; try again"
            gid = s.refuse_gains(raw, client.name, why, time.monotonic_ns())
            return {"ok": False, "error": why, "gain_id": gid}
        d = Deferred()
        self._queue.append((update, raw, client.name, d))
        self.pump()
        return d

    def pump(self) -> None:
        """Stage the next waiting update when none is waiting for its tick."""
        s = self.host.session
        while self._queue and not self._waiting:
            update, raw, who, d = self._queue.popleft()
            now = time.monotonic_ns()
            why = self.check.refusal(update["k"]) if "k" in update else None
            if why is not None:
                d.fail(why, gain_id=s.refuse_gains(raw, who, why, now))
                continue
            gid, why = s.stage_gains(json.dumps(update), raw, who, now)
            if why is not None:
                d.fail(why, gain_id=gid)
                continue
            self._waiting[int(gid)] = (d, sorted(update))

    def on_results(self, results: Sequence[Mapping[str, Any]]) -> None:
        """The session's outcomes (``take_gain_results``): answer the waiting clients."""
        for r in results:
            item = self._waiting.pop(int(r["id"]), None)
            if r["applied"]:
                fields = item[1] if item is not None else []
                self.applied_fields.update(fields)
                self.last_applied = (int(r["tick"]), f"gains updated at tick {r['tick']}")
            if item is None:
                continue
            d = item[0]
            if r["applied"]:
                d.resolve(
                    {
                        "gain_id": int(r["id"]),
                        "tick": int(r["tick"]),
                        "staged_tick": r["staged_tick"],
                        "gains": r["gains"],
                    }
                )
            else:
                d.fail(str(r["reason"]), gain_id=int(r["id"]))
        self.pump()

    def shutdown(self, reason: str) -> None:
        """Refuse every update still queued or waiting (the run ended)."""
        for d, _fields in self._waiting.values():
            d.fail(reason)
        self._waiting.clear()
        while self._queue:
            self._queue.popleft()[3].fail(reason)

    def op_save(self, req: dict[str, Any], _client: Client) -> dict[str, Any]:
        """``save``: write the fields changed live into a robot file's ``[controller]`` table
        (``path``, absolute, or the run's robot file), atomically, the rest of the file kept."""
        from . import robotfile

        if not self.applied_fields:
            raise TuneError(
                "nothing to save: no live update has been applied in this run (the robot "
                "file already holds what runs, or the scenario does)"
            )
        path = req.get("path")
        if path is None:
            target = self.robot_file
        else:
            if not isinstance(path, str) or not Path(path).is_absolute():
                raise TuneError(f"path must be an absolute path (a string), got {path!r}")
            target = Path(path)
        if target.resolve().is_relative_to(robotfile.ROBOT_DIR.resolve()):
            raise TuneError(
                f"{target} is a robot file shipped with twmr, not yours to change: save to "
                "your own file (twmr tune save --to my_robot.toml, created from the run's), "
                "then run with --robot my_robot.toml"
            )
        gains = self._state()["gains"]
        updates = {("controller", ROBOT_FILE_KEY[f]): gains[f] for f in sorted(self.applied_fields)}
        note = f"tuned live by twmr run on {datetime.date.today().isoformat()}"
        try:
            changes = robotfile.write_values(
                target, updates, create_from=self.robot_file, note=note
            )
        except (OSError, ValueError) as e:
            why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            raise TuneError(f"cannot save to {target}: {why}; nothing was written") from None
        return {
            "path": str(target),
            "changes": [c.describe() for c in changes],
            "saved": {ROBOT_FILE_KEY[f]: gains[f] for f in sorted(self.applied_fields)},
        }


# -------------------------------------------------------------------- client


class TuneClient:
    """A connection to a running ``twmr run``'s control socket (see :func:`connect`).

    Parameters
    ----------
    path : str or Path
        The socket.
    timeout_s : float
        How long to wait for a reply [s] (an update's reply comes at its tick).
    """

    def __init__(self, path: str | Path, timeout_s: float = 5.0) -> None:
        self.path = Path(path)
        self.timeout_s = float(timeout_s)
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(self.timeout_s)
        try:
            s.connect(str(self.path))
        except OSError as e:
            s.close()
            raise ControlSocketError(
                f"cannot connect to {self.path}: {e.strerror} (is the run still running?)"
            ) from None
        self._sock = s
        self._buf = bytearray()
        self._seq = 0

    def request(self, op: str, **fields: Any) -> dict[str, Any]:
        """Send ``{"op": op, **fields}``; returns the reply.

        Raises
        ------
        TuneRefused
            When the reply says ``ok: false``, with the server's reason.
        ControlSocketError
            When the run does not answer within ``timeout_s`` or the connection breaks.
        """
        self._seq += 1
        msg = {"op": op, "id": self._seq, **fields}
        try:
            self._sock.sendall(json.dumps(msg).encode() + b"\n")
            while b"\n" not in self._buf:
                chunk = self._sock.recv(65536)
                if not chunk:
                    raise ControlSocketError(
                        f"the run closed its control socket {self.path} before answering "
                        f"{op} (did it end?)"
                    )
                self._buf += chunk
        except TimeoutError:
            raise ControlSocketError(
                f"no answer to {op} from {self.path} within {self.timeout_s} s"
            ) from None
        except OSError as e:
            raise ControlSocketError(f"control socket {self.path}: {e}") from None
        i = self._buf.index(b"\n")
        reply: dict[str, Any] = json.loads(bytes(self._buf[:i]))
        del self._buf[: i + 1]
        if not reply.get("ok"):
            raise TuneRefused(str(reply.get("error", "refused")))
        return reply

    def set_velocity(self, v_mps: float, omega_radps: float) -> dict[str, Any]:
        """Give the running robot a live velocity setpoint, as
        :meth:`twmr.host.FieldHost.set_velocity` does in the run's own process: forward speed
        ``v_mps`` [m/s] and yaw rate ``omega_radps`` [rad/s], shaped by the robot's limits and
        applied at the next armed tick. Repeat it (every 0.1 s is plenty): with no setpoint
        for the deadman time (0.5 s by default) the robot ramps to rest.

        Raises
        ------
        TuneRefused
            When the run refuses it (not a finite number, a turn with the yaw loop off, the
            robot not armed), with the reason.
        """
        return self.request("set_velocity", v_mps=v_mps, omega_radps=omega_radps)

    def ping(self) -> dict[str, Any]:
        """``ping``: the operations the run offers."""
        return self.request("ping")

    def get(self) -> dict[str, Any]:
        """The gains in force (``gains``: ``k``, ``s``, ``rho0``, ``rho_x2``, ``rho_x4``,
        ``eps``), the law (``mode``, ``switching``), ``limits`` (``rho0_max_nm``), ``phase``
        and ``tick``."""
        return self.request("get")

    def set(self, **gains: Any) -> int:
        """Change gains of the running controller, all together between two ticks.

        Parameters
        ----------
        **gains
            ``k`` (4 numbers [N m/m, N m s/m, N m/rad, N m s/rad]), ``s`` (4 numbers),
            ``rho`` or ``rho0`` [N m], ``rho_x2`` [N s], ``rho_x4`` [N m s/rad], ``eps``
            [sigma units].

        Returns
        -------
        int
            The first MCU tick computed with the new gains.

        Raises
        ------
        TuneRefused
            With the reason (unstable nominal loop, a value out of range or not finite, a
            robot-file limit, the robot not armed); nothing changed.
        TuneError
            For a field name that does not exist (before anything is sent).
        """
        for key in gains:
            if _ALIASES.get(key, key) not in GAIN_FIELDS:
                raise TuneError(
                    f"unknown gain {key!r}; allowed: {', '.join(GAIN_FIELDS)} (rho is rho0)"
                )
        plain: dict[str, Any] = {}
        for k, v in gains.items():
            if isinstance(v, tuple | list | np.ndarray):
                v = [float(x) if isinstance(x, int | float | np.number) else x for x in v]
            elif isinstance(v, np.number):
                v = float(v)
            plain[k] = v  # anything else goes as it is, for the run to refuse with its reason
        return int(self.request("set", **plain)["tick"])

    def save(self, path: str | Path | None = None) -> Path:
        """Write the gains changed live into the robot file's ``[controller]`` table
        (``path``, or the run's robot file), atomically; returns the file written."""
        fields = {} if path is None else {"path": str(Path(path).resolve())}
        return Path(self.request("save", **fields)["path"])

    def close(self) -> None:
        """Close the connection (the run goes on)."""
        self._sock.close()

    def __enter__(self) -> TuneClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def connect(
    path: str | Path | None = None, run: str | None = None, timeout_s: float = 5.0
) -> TuneClient:
    """Connect to a running ``twmr run``'s control socket.

    Parameters
    ----------
    path : str or Path, optional
        The socket (``twmr run --control-socket PATH``).
    run : str, optional
        The run's name: the socket ``<run>.sock`` in the user's socket directory
        (:func:`twmr.control_socket.socket_dir`); the name is the run log's file name
        without ``.mcap`` (``twmr run`` prints the socket it opened).
    timeout_s : float
        How long to wait for each reply [s].

    Returns
    -------
    TuneClient

    Raises
    ------
    ControlSocketError
        No socket there; with neither argument, no run or more than one running (naming
        them).
    """
    if path is not None and run is not None:
        raise ControlSocketError("give path or run, not both")
    if path is None:
        d = socket_dir()
        if run is not None:
            path = d / f"{run}.sock"
            if not path.exists():
                names = ", ".join(p.stem for p in live_sockets(d)) or "none"
                raise ControlSocketError(f"no run named {run!r} in {d} (running: {names})")
        else:
            found = live_sockets(d)
            if not found:
                raise ControlSocketError(
                    f"no running twmr run has a control socket in {d}: start one with twmr "
                    "run, or give the socket's path"
                )
            if len(found) > 1:
                names = ", ".join(p.stem for p in found)
                raise ControlSocketError(
                    f"{len(found)} runs are running ({names}): say which, with run=NAME "
                    "(--run NAME) or the socket's path"
                )
            path = found[0]
    return TuneClient(path, timeout_s)


# -------------------------------------------------------------------- command line


def _numbers(text: str, name: str) -> list[float]:
    body = text.strip().removeprefix("[").removesuffix("]")
    try:
        return [float(v) for v in body.split(",")]
    except ValueError:
        raise TuneError(f"{name}={text}: expected comma-separated numbers") from None


def parse_assignments(items: Sequence[str]) -> dict[str, Any]:
    """``["k=-7,-9.6,-27,-2.8", "rho=0.5"]`` as the fields of :meth:`TuneClient.set`
    (``k`` and ``s`` comma-separated rows of 4, the others single numbers).

    Raises
    ------
    TuneError
        For an item without ``=``, an unknown name or a value that is not a number.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise TuneError(f"{item!r}: expected NAME=VALUE, e.g. k=-7,-9.6,-27,-2.8 or rho=0.5")
        name = _ALIASES.get(key, key)
        if name not in GAIN_FIELDS:
            raise TuneError(f"unknown gain {key!r}; allowed: {', '.join(GAIN_FIELDS)} (rho)")
        if name in _ROWS:
            row = _numbers(text, key)
            if len(row) != 4:
                raise TuneError(f"{key}={text}: give 4 numbers, got {len(row)}")
            out[key] = row
        else:
            try:
                out[key] = float(text)
            except ValueError:
                raise TuneError(f"{key}={text}: expected a number") from None
    if not out:
        raise TuneError(f"give at least one NAME=VALUE ({', '.join(GAIN_FIELDS)})")
    return out


def _client(args: Any) -> TuneClient:
    return connect(path=args.socket, run=args.run, timeout_s=args.timeout_s)


def _row(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"


def _print_gains(reply: Mapping[str, Any]) -> None:
    g = reply["gains"]
    lim = reply["limits"]
    print(f"run        {reply['scenario']} (phase {reply['phase']}, tick {reply['tick']})")
    print(f"law        {reply['mode']}, switching {reply['switching']}")
    print(f"k          {_row(g['k'])}")
    print(f"s          {_row(g['s'])}")
    print(f"rho0       {g['rho0']:.6g} N m (below {lim['rho0_max_nm']:.4g}, the stall torque)")
    print(f"rho_x2     {g['rho_x2']:.6g} N s")
    print(f"rho_x4     {g['rho_x4']:.6g} N m s/rad")
    print(f"eps        {g['eps']:.6g}")
    print(f"robot file {reply['robot_file']}")


def _run_client(args: Any, work: Any) -> int:
    try:
        with _client(args) as c:
            return int(work(c))
    except TuneRefused as e:
        print(f"twmr: refused: {e.reason}", file=sys.stderr)
        return 1
    except ControlSocketError as e:
        print(f"twmr: control socket: {e}", file=sys.stderr)
        return 3


def cmd_tune_set(args: Any) -> int:
    """``twmr tune set NAME=VALUE ...``: 0 applied (prints the tick), 1 refused (prints the
    reason), 2 bad input, 3 no run to talk to."""
    fields = parse_assignments(args.assignments)

    def work(c: TuneClient) -> int:
        reply = c.request("set", **fields)
        print(
            f"twmr: gains applied at tick {reply['tick']} (update {reply['gain_id']}): "
            + ", ".join(f"{k}={v}" for k, v in fields.items())
        )
        return 0

    return _run_client(args, work)


def cmd_tune_get(args: Any) -> int:
    """``twmr tune get``: the gains in force and the limits."""

    def work(c: TuneClient) -> int:
        reply = c.get()
        if args.json:
            print(json.dumps(reply, indent=2))
        else:
            _print_gains(reply)
        return 0

    return _run_client(args, work)


def cmd_tune_save(args: Any) -> int:
    """``twmr tune save [--to PATH]``: write the gains changed live into the robot file."""

    def work(c: TuneClient) -> int:
        fields = {} if args.to is None else {"path": str(Path(args.to).resolve())}
        reply = c.request("save", **fields)
        changes = "; ".join(reply["changes"]) or "no value changed"
        print(f"twmr: saved to {reply['path']}: {changes}")
        return 0

    return _run_client(args, work)


def add_live_parsers(tsub: Any) -> None:
    """Register ``twmr tune set``, ``get`` and ``save`` on the ``tune`` subparsers."""

    def common(p: Any) -> None:
        p.add_argument(
            "--socket",
            metavar="PATH",
            help="the run's control socket (default: the one running run's, in "
            "$XDG_RUNTIME_DIR/twmr or /tmp/twmr-UID)",
        )
        p.add_argument("--run", metavar="NAME", help="the run's name (its log name)")
        p.add_argument("--timeout-s", type=float, default=5.0, help="reply timeout [s] (default 5)")

    s = tsub.add_parser(
        "set",
        help="change gains of a running twmr run, between two ticks",
        description="Change k, s, rho (rho0, rho_x2, rho_x4) or eps of the controller a "
        "running `twmr run` runs, all together between two ticks. Refused, with the reason "
        "and nothing changed, when a value is out of range, the nominal loop would be "
        "unstable, or a limit of the robot file would be broken.",
    )
    s.add_argument(
        "assignments",
        nargs="+",
        metavar="NAME=VALUE",
        help="k=K1,K2,K3,K4  s=S1,S2,S3,S4  rho=RHO0 (or rho0=)  rho_x2=  rho_x4=  eps=",
    )
    common(s)
    s.set_defaults(func=cmd_tune_set)
    g = tsub.add_parser("get", help="the gains of a running twmr run, and their limits")
    g.add_argument("--json", action="store_true", help="print the reply as JSON")
    common(g)
    g.set_defaults(func=cmd_tune_get)
    v = tsub.add_parser(
        "save", help="write the gains changed live into the robot file ([controller])"
    )
    v.add_argument(
        "--to", metavar="PATH", help="this robot file (created from the run's if it is new)"
    )
    common(v)
    v.set_defaults(func=cmd_tune_save)
