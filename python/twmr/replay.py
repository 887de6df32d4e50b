"""``twmr replay``: a ``twmr run`` log's recorded inputs back through the host loop.

The replay engine is Rust (``ismc_host::replay``, bound as :func:`twmr._core.host_replay`): a
new host session, built from the scenario and the host options the log recorded, is fed every
recorded sensor message and every other received message at its recorded receive time, as
they were read. It recomputes the calibration window, the gyro bias, the arming tick, the
phases and every ``/control`` row; this module compares them with the recorded rows, bit for
bit.

A what-if (``--set KEY=VALUE`` or ``--controller NAME``) re-runs the same recorded inputs
under another scenario. It is open loop: the sensors are the recorded ones, not a plant that
reacts to the other commands, so it shows what the other gains would have commanded on the
same data, not how the robot would have moved.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import _core
from ._files import check_writable_file
from .errors import TwmrError
from .runlog import RunLog, _columns, read_log, where_loop_ran

__all__ = [
    "COMPARED",
    "Difference",
    "ReplayError",
    "ReplayResult",
    "WhatIf",
    "compare_rows",
    "plot_what_if",
    "replay_log",
    "what_if",
]

#: The ``/control`` fields compared, bit for bit (every field the session computes).
COMPARED: tuple[str, ...] = (
    "tick",
    "t_s",
    "phase",
    "estimate",
    "x_ref",
    "gamma_c_nm",
    "u0_nm",
    "u1_nm",
    "u_nm",
    "sigma",
    "duty_cmd",
    "duty",
    "flags",
    "cmd_tick",
    "host_faults",
    "saturated",
    # the heading loop's figures (rows carry them with the yaw loop on)
    "heading_rad",
    "yaw_rate_radps",
    "heading_ref_rad",
    "v_ref_mps",
    "omega_ref_radps",
    "yaw_nm",
    "yaw_demand_nm",
    "yaw_limited",
)

#: ``twmr`` metadata keys a replay needs; logs written before they were recorded are refused.
REQUIRED_METADATA: tuple[str, ...] = ("scenario_json", "host_options")


class ReplayError(TwmrError, ValueError):
    """A log that cannot be replayed (not a ``twmr run`` log, or it lacks what the replay
    needs), or a what-if that cannot run on it."""


@dataclass(frozen=True)
class Difference:
    """One tick where the replayed ``/control`` row differs from the recorded one.

    Attributes
    ----------
    row : int
        Index of the row in ``/control`` (0 = the first sensor message).
    tick : int
        The recorded MCU tick.
    fields : dict
        ``{field: (recorded, replayed)}`` of every differing field.
    """

    row: int
    tick: int
    fields: dict[str, tuple[Any, Any]]


@dataclass
class ReplayResult:
    """What a replay found.

    Attributes
    ----------
    path : Path
        The log.
    ticks : int
        ``/control`` rows compared.
    differences : list of Difference
        Every row that differs (empty when bit-exact).
    recorded, replayed : dict of ndarray
        The recorded and the replayed ``/control`` columns (the replayed cut to the recorded
        length).
    period_s : float
        Control period [s].
    begin_tick, stop_tick : int or None
        Where the caller's ``begin`` and stop request were placed (from the recorded phases).
    recovered : bool
        The log was cut (a killed host): replayed up to the cut.
    recovery_note : str
        What the reader found at the cut.
    unmatched_sensors : int
        Sensor messages at the cut without a recorded ``/control`` row (replayed, not
        compared).
    events : list of (int, str)
        The replayed session's events ``(level, sentence)``.
    """

    path: Path
    ticks: int
    differences: list[Difference]
    recorded: dict[str, np.ndarray]
    replayed: dict[str, np.ndarray]
    period_s: float
    begin_tick: int | None = None
    stop_tick: int | None = None
    recovered: bool = False
    recovery_note: str = ""
    unmatched_sensors: int = 0
    events: list[tuple[int, str]] = field(default_factory=list)

    @property
    def bit_exact(self) -> bool:
        """Every compared row equals the recorded one, bit for bit."""
        return not self.differences and self.ticks > 0


def _same(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise bit-for-bit equality of two columns (NaN equals NaN; -0.0 is not 0.0)."""
    if a.shape != b.shape:
        return np.zeros(len(a), dtype=bool)
    if a.dtype.kind == "f" or b.dtype.kind == "f":
        x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
        eq = (x == y) & (np.signbit(x) == np.signbit(y))
        eq |= np.isnan(x) & np.isnan(y)
    else:
        eq = np.asarray(a == b)
    return eq.reshape(len(a), -1).all(axis=1) if eq.ndim > 1 else eq


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [_plain(e) for e in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def compare_rows(
    recorded: dict[str, np.ndarray], replayed: dict[str, np.ndarray]
) -> list[Difference]:
    """Every row where a field of :data:`COMPARED` differs, bit for bit.

    Parameters
    ----------
    recorded, replayed : dict of ndarray
        ``/control`` columns of the same length.

    Returns
    -------
    list of Difference
    """
    n = len(recorded.get("tick", ()))
    bad: dict[int, dict[str, tuple[Any, Any]]] = {}
    for name in COMPARED:
        if name not in recorded:
            continue
        a = recorded[name]
        b = replayed.get(name)
        ok = np.zeros(n, dtype=bool) if b is None else _same(a, b)
        for k in np.flatnonzero(~ok):
            rec = _plain(a[k])
            rep = None if b is None else _plain(b[k])
            bad.setdefault(int(k), {})[name] = (rec, rep)
    ticks = recorded["tick"] if n else np.zeros(0, dtype=np.int64)
    return [Difference(k, int(ticks[k]), bad[k]) for k in sorted(bad)]


def _metadata(log: RunLog) -> dict[str, str]:
    if log.kind == "unknown" and log.recovered:
        raise ReplayError(
            f"{log.path}: nothing to replay: the log was cut before its first message "
            f"({log.recovery_note})"
        )
    if log.kind != "host":
        what = "a virtual robot's record" if log.kind == "vrobot" else "no twmr channels"
        raise ReplayError(f"{log.path}: not a `twmr run` log ({what}): nothing to replay")
    meta = log.metadata.get("twmr")
    if meta is None:
        raise ReplayError(
            f"{log.path}: cannot replay: the log has no `twmr` metadata record (the scenario "
            "and the host options the run used)"
        )
    missing = [k for k in REQUIRED_METADATA if not meta.get(k)]
    if missing:
        raise ReplayError(
            f"{log.path}: cannot replay: the log's `twmr` metadata lacks "
            f"{', '.join(missing)} (written by twmr {meta.get('twmr_version', '?')}, before "
            "`twmr run` recorded it); record the run again with this twmr"
        )
    if "/sensor" not in log.log_time_ns or not len(log.log_time_ns["/sensor"]):
        raise ReplayError(f"{log.path}: cannot replay: the log has no /sensor messages")
    return meta


def _inputs(log: RunLog) -> tuple[int, list[tuple[int, dict[str, Any], str | None]], int]:
    """``(start_ns, inputs, unmatched)``: the session's recorded inputs in file order."""
    s = log.sensor
    n = len(log.log_time_ns["/sensor"])
    phases = log.control.get("phase")
    n_ctrl = 0 if phases is None else len(phases)
    need = ("tick", "timestamp_us", "encoders", "gyro", "accel", "battery_mv", "status", "faults")
    lacking = [k for k in need if k not in s]
    if lacking:
        raise ReplayError(f"{log.path}: cannot replay: /sensor lacks {', '.join(lacking)}")
    cmd_age = s.get("cmd_age", np.full(n, 255))
    refused = s.get("refused_cmds", np.zeros(n, dtype=np.int64))
    items: list[tuple[int, int, dict[str, Any], str | None]] = []
    t_sensor = log.log_time_ns["/sensor"]
    o_sensor = log.file_order["/sensor"]
    for k in range(n):
        msg = {
            "type": "sensor",
            "tick": int(s["tick"][k]),
            "timestamp_us": int(s["timestamp_us"][k]),
            "encoders": [int(v) for v in s["encoders"][k]],
            "gyro": [float(v) for v in s["gyro"][k]],
            "accel": [float(v) for v in s["accel"][k]],
            "battery_mv": int(s["battery_mv"][k]),
            "status": int(s["status"][k]),
            "faults": int(s["faults"][k]),
            "cmd_age": int(cmd_age[k]),
            "refused_cmds": int(refused[k]),
        }
        phase = str(phases[k]) if phases is not None and k < n_ctrl else None
        items.append((int(o_sensor[k]), int(t_sensor[k]), msg, phase))
    start_ns: int | None = None
    o_msgs = log.file_order.get("/messages", np.zeros(0, dtype=np.int64))
    for k, m in enumerate(log.messages):
        body = m.get("message")
        if not isinstance(body, dict):
            continue
        if m.get("direction") == "tx" and body.get("type") == "hello" and start_ns is None:
            start_ns = int(m["log_time_ns"])
        if m.get("direction") == "rx" and body.get("type") in {
            "hello_ack",
            "describe",
            "param_value",
            "fault",
            "heartbeat",
        }:
            items.append((int(o_msgs[k]), int(m["log_time_ns"]), body, None))
    # live gain updates the run applied, in the read whose sensor they entered
    o_gains = log.file_order.get("/gains", np.zeros(0, dtype=np.int64))
    for k, g in enumerate(log.gains):
        if g.get("status") == "applied" and isinstance(g.get("set"), dict):
            update = {"type": "gains", "set": g["set"]}
            items.append((int(o_gains[k]), int(g["log_time_ns"]), update, None))
    # live setpoints the caller gave (``/setpoint``): inputs too, where they stand in the file
    sp = log.setpoint
    if "v_mps" in sp:
        o_sp = log.file_order["/setpoint"]
        t_sp = log.log_time_ns["/setpoint"]
        for k in range(len(t_sp)):
            body = {
                "type": "setpoint",
                "v_mps": float(sp["v_mps"][k]),
                "omega_radps": float(sp["omega_radps"][k]),
            }
            items.append((int(o_sp[k]), int(t_sp[k]), body, None))
    items.sort(key=lambda it: it[0])
    if start_ns is None:
        start_ns = items[0][1]
    return start_ns, [(t, msg, p) for _, t, msg, p in items], max(0, n - n_ctrl)


def _run(log: RunLog, scenario_json: str, options_json: str) -> dict[str, Any]:
    start_ns, inputs, unmatched = _inputs(log)
    try:
        out: dict[str, Any] = _core.host_replay(scenario_json, options_json, start_ns, inputs)
    except ValueError as e:
        raise ReplayError(f"{log.path}: cannot replay: {e}") from None
    rows = json.loads(out["rows"])
    out["columns"] = _columns(rows)
    out["unmatched"] = unmatched
    return out


def _cut(cols: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    return {k: v[:n] for k, v in cols.items()}


def replay_log(log: str | Path | RunLog) -> ReplayResult:
    """Replay a ``twmr run`` log through the host loop and compare every ``/control`` row.

    Parameters
    ----------
    log : str, Path or RunLog
        The log (a cut one is replayed up to the cut).

    Returns
    -------
    ReplayResult

    Raises
    ------
    ReplayError
        Not a run log, or it lacks what a replay needs (named).
    """
    lg = log if isinstance(log, RunLog) else read_log(log)
    meta = _metadata(lg)
    out = _run(lg, meta["scenario_json"], meta["host_options"])
    rec = lg.control
    n = len(rec.get("tick", ()))
    rep = out["columns"]
    n_rep = len(rep.get("tick", ()))
    if n_rep < n:
        raise ReplayError(
            f"{lg.path}: the replay computed {n_rep} rows for {n} recorded /control rows"
        )
    diffs = compare_rows(rec, _cut(rep, n))
    return ReplayResult(
        path=lg.path,
        ticks=n,
        differences=diffs,
        recorded=rec,
        replayed=_cut(rep, n),
        period_s=float(json.loads(meta["scenario_json"])["period_s"]),
        begin_tick=out["begin_tick"],
        stop_tick=out["stop_tick"],
        recovered=lg.recovered,
        recovery_note=lg.recovery_note,
        unmatched_sensors=int(out["unmatched"]),
        events=[(int(a), str(b)) for a, b in out["events"]],
    )


@dataclass
class WhatIf:
    """A what-if replay: the recorded inputs under another scenario (open loop).

    Attributes
    ----------
    path : Path
        The log.
    changes : list of str
        The ``--set`` overrides and the controller, as given.
    recorded, what_if : dict of ndarray
        ``/control`` columns: as recorded, and as the changed session computed them.
    period_s : float
        Control period [s].
    figures : dict
        Comparison figures (see :meth:`summary`).
    """

    path: Path
    changes: list[str]
    recorded: dict[str, np.ndarray]
    what_if: dict[str, np.ndarray]
    period_s: float
    figures: dict[str, float]

    def time_s(self) -> np.ndarray:
        """MCU time since the first sensor message [s]."""
        t = np.asarray(self.recorded["tick"], dtype=np.float64)
        return (t - t[0]) * self.period_s if len(t) else t


def _figures(
    rec: dict[str, np.ndarray], alt: dict[str, np.ndarray], period_s: float
) -> dict[str, float]:
    """Comparison figures over the ticks both ran armed."""
    armed = (rec["phase"] == "armed") & (alt["phase"] == "armed")
    u_r = np.asarray(rec["u_nm"], np.float64)
    u_w = np.asarray(alt["u_nm"], np.float64)
    t = np.asarray(rec["tick"], np.float64)
    t = (t - t[0]) * period_s
    du = np.abs(u_w - u_r)

    def tv(u: np.ndarray) -> float:
        return float(np.sum(np.abs(np.diff(u)))) if len(u) > 1 else 0.0

    d_r = np.abs(np.asarray(rec["duty"], np.float64)).max(axis=1)
    d_w = np.abs(np.asarray(alt["duty"], np.float64)).max(axis=1)
    a = armed
    return {
        "armed_ticks_both": float(np.sum(a)),
        "max_abs_delta_u_nm": float(du[a].max()) if a.any() else 0.0,
        "rms_delta_u_nm": float(np.sqrt(np.mean(du[a] ** 2))) if a.any() else 0.0,
        "itae_delta_u_nm_s2": float(np.sum(t[a] * du[a]) * period_s),
        "int_u2_recorded_n2m2s": float(np.sum(u_r[a] ** 2) * period_s),
        "int_u2_what_if_n2m2s": float(np.sum(u_w[a] ** 2) * period_s),
        "tv_u_recorded_nm": tv(u_r[a]),
        "tv_u_what_if_nm": tv(u_w[a]),
        "max_abs_duty_recorded": float(d_r[a].max()) if a.any() else 0.0,
        "max_abs_duty_what_if": float(d_w[a].max()) if a.any() else 0.0,
        "what_if_host_fault_ticks": float(np.sum(np.asarray(alt["host_faults"]) != 0)),
    }


def what_if(
    log: str | Path | RunLog, overrides: Sequence[str] = (), controller: str | None = None
) -> WhatIf:
    """Re-run a log's recorded inputs under other gains or another controller (open loop).

    Parameters
    ----------
    log : str, Path or RunLog
        A ``twmr run`` log with ``scenario_raw`` and ``scenario_source`` metadata.
    overrides : sequence of str
        ``KEY=VALUE`` scenario overrides (as ``--set``), applied to the recorded scenario.
    controller : str or None
        A name of :data:`twmr.controllers.CONTROLLERS`, applied after the overrides.

    Returns
    -------
    WhatIf

    Raises
    ------
    ReplayError
        The log lacks the recorded scenario, or the change alters the control period.
    """
    from . import controllers, scenario

    if not overrides and controller is None:
        raise ReplayError("a what-if needs --set KEY=VALUE or --controller NAME")
    if controller is not None and controller not in controllers.CONTROLLERS:
        raise ReplayError(
            f"--controller {controller!r}: allowed are {', '.join(controllers.CONTROLLERS)}"
        )
    lg = log if isinstance(log, RunLog) else read_log(log)
    meta = _metadata(lg)
    missing = [k for k in ("scenario_raw", "scenario_source") if not meta.get(k)]
    if missing:
        raise ReplayError(
            f"{lg.path}: cannot run a what-if: the log's `twmr` metadata lacks "
            f"{', '.join(missing)} (the scenario before resolution); record the run again"
        )
    raw = json.loads(meta["scenario_raw"])
    base = scenario.robot_scenario(scenario.resolve(raw, meta["scenario_source"]))
    if json.loads(base.to_json()) != json.loads(meta["scenario_json"]):
        raise ReplayError(
            f"{lg.path}: the recorded scenario no longer resolves to what ran (its robot file "
            "or twmr's defaults changed): a what-if would differ for that reason too"
        )
    sc = base.with_overrides(list(overrides))
    if controller is not None:
        sc = controllers.select(controller, sc)
    sc = scenario.robot_scenario(sc)
    if not math.isclose(sc.period_s, base.period_s, rel_tol=0, abs_tol=0):
        raise ReplayError(
            f"the what-if changes period_s from {base.period_s} to {sc.period_s} s: the "
            "recorded sensors ran at the recorded period; keep period_s"
        )
    out = _run(lg, sc.to_json(), meta["host_options"])
    rec = lg.control
    n = len(rec.get("tick", ()))
    alt = _cut(out["columns"], n)
    changes = list(overrides) + ([f"controller={controller}"] if controller else [])
    return WhatIf(
        path=lg.path,
        changes=changes,
        recorded=rec,
        what_if=alt,
        period_s=base.period_s,
        figures=_figures(rec, alt, base.period_s),
    )


def plot_what_if(w: WhatIf, path: str | Path) -> Path:
    """The recorded and the what-if ``u``, duty (left wheel) and ``sigma`` against MCU time.

    Parameters
    ----------
    w : WhatIf
        The what-if.
    path : str or Path
        Output file: ``.png``, ``.svg`` or ``.pdf``.

    Returns
    -------
    Path
        The file written.
    """
    from . import plot

    fmt = plot.output_format(path)
    return plot.write_figure(_what_if_figure(w), path, fmt)


def _what_if_figure(w: WhatIf) -> Any:
    from . import plot

    t = w.time_s()
    fig, axes = plot.new_figure(3, 7)
    rec, new = w.recorded, w.what_if
    # u and sigma only where each loop ran; the duty is what was sent, 0 included
    panels = (
        ("u [N m]", where_loop_ran(rec, "u_nm"), where_loop_ran(new, "u_nm")),
        (
            "duty left",
            np.asarray(rec["duty"], float)[:, 0],
            np.asarray(new["duty"], float)[:, 0],
        ),
        ("sigma", where_loop_ran(rec, "sigma"), where_loop_ran(new, "sigma")),
    )
    for ax, (label, a, b) in zip(axes, panels, strict=True):
        plot.line(ax, t, a, lw=0.8, label="recorded")
        plot.line(ax, t, b, lw=0.8, ls="--", label="what-if")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("MCU time since the first sensor message [s]")
    plot.suptitle(fig, f"twmr replay what-if ({', '.join(w.changes)}): {w.path.name}")
    return fig


# ---------------------------------------------------------------- the command line


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)
    return json.dumps(v)


def add_parser(sub: Any) -> None:
    """Register ``twmr replay`` on the CLI's subparsers."""
    p = sub.add_parser(
        "replay",
        help="run a `twmr run` log's sensors back through the host loop: bit-exact, or a what-if",
    )
    p.add_argument("file", help="a `twmr run` log (.mcap); a cut one replays up to the cut")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="what-if: a scenario override on the recorded scenario (repeatable)",
    )
    p.add_argument(
        "--controller",
        choices=["lqr", "ismc", "sta", "smc", "fuzzy"],  # twmr.controllers.CONTROLLERS
        help="what-if: another controller on the recorded inputs",
    )
    p.add_argument(
        "-o",
        "--output",
        "--plot",
        dest="output",
        metavar="OUT.png",
        help="what-if figure (default: LOG-whatif.png beside the log); --plot as in twmr sim",
    )
    p.add_argument(
        "--show", type=int, default=10, metavar="N", help="differing ticks to print (default 10)"
    )
    p.set_defaults(func=cmd_replay)


def cmd_replay(args: Any) -> int:
    """``twmr replay``: 0 bit-exact (or a what-if written), 1 when the replay differs."""
    from . import plot

    if args.show < 0:
        raise ValueError(f"--show {args.show}: must be >= 0")
    path = Path(args.file)
    if not path.is_file():
        raise ReplayError(f"{path}: no such log file")
    if args.set or args.controller:
        out = Path(args.output) if args.output else path.with_name(path.stem + "-whatif.png")
        plot.output_format(out)
        check_writable_file(out, "--plot")
        w = what_if(path, args.set or [], args.controller)
        f = w.figures
        print(f"what-if    {', '.join(w.changes)} on {path} (open loop: the recorded sensors)")
        print(f"ticks      {len(w.recorded['tick'])} ({int(f['armed_ticks_both'])} armed in both)")
        print(f"max |du|   {f['max_abs_delta_u_nm']:.6g} N m   rms {f['rms_delta_u_nm']:.6g} N m")
        print(f"ITAE |du|  {f['itae_delta_u_nm_s2']:.6g} N m s^2")
        print(
            f"int u^2    recorded {f['int_u2_recorded_n2m2s']:.6g}  what-if "
            f"{f['int_u2_what_if_n2m2s']:.6g} N^2 m^2 s"
        )
        print(
            f"TV(u)      recorded {f['tv_u_recorded_nm']:.6g}  what-if "
            f"{f['tv_u_what_if_nm']:.6g} N m"
        )
        print(
            f"max |duty| recorded {f['max_abs_duty_recorded']:.4f}  what-if "
            f"{f['max_abs_duty_what_if']:.4f}"
        )
        if f["what_if_host_fault_ticks"]:
            print(
                f"host fault {int(f['what_if_host_fault_ticks'])} what-if ticks with safety faults"
            )
        try:
            p = plot_what_if(w, out)
        except OSError as exc:
            raise ValueError(f"cannot write the figure {out}: {exc.strerror or exc}") from None
        print(f"plot       {p}")
        return 0
    r = replay_log(path)
    if r.recovered:
        print(f"note       the log was cut ({r.recovery_note}): replayed up to the cut")
    if r.unmatched_sensors:
        print(f"note       {r.unmatched_sensors} sensor message(s) at the cut have no /control row")
    if r.bit_exact:
        print(f"bit-exact: {r.ticks} ticks ({path})")
        return 0
    if r.ticks == 0:
        print(f"{path}: no /control rows to compare", file=sys.stderr)
        return 1
    print(
        f"differs: {len(r.differences)} of {r.ticks} ticks differ from the log "
        f"(first at tick {r.differences[0].tick}; each field: recorded -> replayed)",
        file=sys.stderr,
    )
    for d in r.differences[: args.show]:
        parts = "; ".join(f"{k} {_fmt(a)} -> {_fmt(b)}" for k, (a, b) in d.fields.items())
        print(f"  tick {d.tick} (row {d.row}): {parts}", file=sys.stderr)
    if len(r.differences) > args.show:
        print(f"  ... {len(r.differences) - args.show} more", file=sys.stderr)
    return 1
