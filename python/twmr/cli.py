"""The ``twmr`` command line: SIL runs, scenario presets, gain design, the robot link and run
logs."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from . import design


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, e.g. 50,0.1,500,1; got {text!r}"
        ) from None


def _fmt_poles(poles: Sequence[complex]) -> str:
    return ", ".join(f"{p.real:.4g}{p.imag:+.4g}j" if p.imag else f"{p.real:.4g}" for p in poles)


def cmd_sim(args: argparse.Namespace) -> int:
    from . import plot, scenario, sim

    overrides = list(args.set or [])
    if args.controller:
        overrides.append(f"controller.mode={args.controller}")
    sc = scenario.load(args.scenario, overrides)
    trace = sim.run(sc)
    m = trace.metrics()
    out = sys.stdout
    print(f"scenario   {sc.name}: {sc.description}", file=out)
    print(f"source     {sc.source}", file=out)
    d = sc.design
    ctrl = sc.config["controller"]
    print(f"controller {ctrl['mode']}  gains k = {[round(k, 4) for k in d['gains']]}", file=out)
    print(f"           closed-loop poles (designer's model): {_fmt_poles(d['poles'])}", file=out)
    if not d["hurwitz"]:
        print("           note: these gains do not stabilise the nominal linear model", file=out)
    if ctrl["mode"] == "ismc":
        r = d["rho"]
        print(
            f"           rho = {r['rho0']:.4g} + {r['rho_x2']:.4g}|xdot| + {r['rho_x4']:.4g}|thd|"
            f"  s = {ctrl['s']}  switching = {ctrl['switching']}",
            file=out,
        )
    if "gamma_c_nm" in d:
        print(
            f"           theta_e = {d['theta_e_rad']:.4f} rad ({d['theta_e_from']})"
            f" -> gamma_c = {d['gamma_c_nm']:.4f} N m",
            file=out,
        )
    print(
        f"result     {len(trace.time)} ticks of {sc.period_s * 1e3:g} ms; "
        f"max|u| = {m['max_abs_u_nm']:.3f} N m, max|theta| = {m['max_abs_theta_rad']:.4f} rad",
        file=out,
    )
    print(
        f"           final x = {m['final_x_m']:.4f} m (error {m['final_position_error_m']:+.4f} m),"
        f" final theta = {m['final_theta_rad']:+.4f} rad",
        file=out,
    )
    if ctrl["mode"] == "ismc":
        print(
            f"           chattering: u total variation {m['u_total_variation_nm']:.1f} N m, "
            f"u1 switching {m['switching_frequency_hz']:.0f} Hz",
            file=out,
        )
    if trace.fallen_at_s is not None:
        print(f"           FELL at t = {trace.fallen_at_s:.3f} s", file=out)
    if int(trace.faults[-1]):
        print(f"           faults latched: 0x{int(trace.faults[-1]):04x}", file=out)
    if sc.paper.get("reports"):
        print(f"paper      {sc.paper['reports']}", file=out)
    if args.plot:
        p = plot.save(trace, args.plot)
        print(f"plot       {p}", file=out)
    if args.csv:
        p = trace.to_csv(args.csv)
        print(f"csv        {p}", file=out)
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    from . import scenario

    presets = scenario.list_presets()
    width = max(len(p.name) for p in presets)
    for p in presets:
        print(f"{p.name:<{width}}  {p.description}")
    return 0


def cmd_virtual_robot(args: argparse.Namespace) -> int:
    from . import scenario, vrobot

    sc = scenario.load(args.scenario, list(args.set or []))

    def announce(line: str) -> None:
        print(line, flush=True)

    res = vrobot.serve(
        sc,
        link=args.link,
        mode=args.mode,
        failsafe=args.failsafe,
        watchdog_ticks=args.watchdog_ticks,
        can_base_id=args.can_base_id,
        max_ticks=args.max_ticks,
        duration_s=args.duration_s,
        idle_timeout_s=args.idle_timeout_s,
        record_path=args.record,
        announce=announce,
    )
    print(f"stopped after {res.ticks} ticks ({res.reason})", flush=True)
    if res.record_path is not None:
        print(f"record {res.record_path}", flush=True)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    import numpy as np

    from . import _core, runtime, scenario
    from .link import CanLink, SerialLink, check_rate

    sc = runtime.robot_scenario(scenario.load(args.scenario, list(args.set or [])))
    link: runtime.MessageLink
    if args.serial:
        per_tick = 56 + 15  # sensor frame + command frame [bytes], PROTOCOL.md section 2
        check_rate(args.baud, per_tick, 1.0 / sc.period_s)
        port = SerialLink(args.serial, baudrate=args.baud, timeout_s=0.001)
        if port.latency_warning:
            print(f"twmr: warning: {port.latency_warning}", file=sys.stderr)
        link = runtime.SerialMessageLink(port)
    elif args.slcan:
        bus = CanLink(args.slcan, interface="slcan", bitrate=args.can_bitrate, sleep_after_open=0)
        link = runtime.CanMessageLink(bus, base_id=args.can_base_id)
    else:
        robot = _core.VirtualRobot(sc.to_json())
        link = runtime.LoopbackLink(robot)
    host = runtime.Host(sc, link)
    with link:
        ack = host.handshake()
        print(
            f"connected: protocol {ack['protocol_version']}, MCU tick rate "
            f"{ack['tick_rate_hz']} Hz, capabilities 0x{ack['capabilities']:x}",
            flush=True,
        )
        for item in args.param or []:
            name, _, text = item.partition("=")
            value: float | int | str = text
            try:
                value = float(text) if "." in text else int(text)
            except ValueError:
                pass
            got = host.set_param(name.strip(), value)
            print(f"param {name.strip()} = {got}", flush=True)
        rec = host.run(int(round(args.duration_s / sc.period_s)))
    arrays = rec.arrays()
    if len(arrays["u"]):
        print(
            f"ran {len(arrays['u'])} ticks; max|u| = {np.max(np.abs(arrays['u'])):.3f} N m, "
            f"final estimate x = {arrays['estimate'][-1, 0]:+.4f} m, "
            f"theta = {arrays['estimate'][-1, 2]:+.4f} rad",
            flush=True,
        )
    for m in rec.messages:
        if m["type"] == "fault":
            print(f"fault at tick {m['tick']}: {m['description']}", flush=True)
    if args.record:
        from ._files import atomic_output

        path = Path(args.record)
        with atomic_output(path) as tmp, tmp.open("wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        print(f"record {path}", flush=True)
    return 0


def _check_output(path: str, what: str) -> Path:
    """Refuse an output path that cannot be written, before any work is done."""
    import tempfile

    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{p}: is a directory; give a file name for the {what}")
    parent = p.parent
    if not parent.is_dir():
        raise ValueError(f"cannot write the {what} {p}: directory {parent} does not exist")
    try:
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as exc:
        raise ValueError(
            f"cannot write the {what} {p}: {exc.strerror or exc} in {parent}"
        ) from None
    return p


def _stats(s: dict | None) -> str:
    if not s:
        return "no data"
    return f"p50 {s['p50']:.1f} us, p99 {s['p99']:.1f} us, max {s['max']:.1f} us ({s['n']} ticks)"


def _print_log_info(info: dict) -> None:
    from .runlog import HOST_FAULT_BITS, STATUS_BITS, bit_names

    print(f"log        {info['path']} ({info['size_bytes']} bytes)")
    if info["kind"] == "vrobot":
        period = info["period_s"]
        print(
            f"robot      virtual robot {info['scenario']}, {info['link']}, {info['mode']}, "
            f"failsafe {info['failsafe']}, watchdog {info['watchdog_ticks']} ticks; "
            f"stopped by {info['stopped_by']}"
        )
        dur = "" if info["duration_s"] is None else f" ({info['duration_s']:.3f} s"
        dur += "" if period is None else f" at {period * 1e3:g} ms)"
        print(f"ticks      {info['ticks']}{dur}")
        for key, label in (("released_at", "released"), ("fallen_at", "fallen")):
            v = info[key]
            print(f"{label:<10} {'never' if v is None else f'at tick {v}'}")
        if info["faults"]:
            for i, f in enumerate(info["faults"]):
                head = "faults" if i == 0 else ""
                print(f"{head:<10} {f['name']} (code {f['code']}): {f['description']}")
        else:
            print("faults     none")
        for i, c in enumerate(info["status_changes"]):
            head = "status" if i == 0 else ""
            faults = "|".join(c["fault_names"]) or "none"
            print(
                f"{head:<10} tick {c['tick']}: status 0x{c['status']:04x} ({c['status_names']}), "
                f"faults 0x{c['faults']:04x} ({faults})"
            )
    else:
        where = " ".join(str(v) for v in (info["link"], info["device"]) if v)
        print(
            f"host       twmr {info['twmr_version'] or '?'}, protocol {info['protocol_version']}"
            f", link {where or '?'}, started {info['started_utc'] or '?'}"
        )
        if info["scenario"]:
            print(f"scenario   {info['scenario']}")
        period = "" if info["period_s"] is None else f", period {info['period_s'] * 1e3:g} ms"
        print(
            f"ticks      {info['ticks']} sensor messages over {info['duration_s']:.3f} s{period};"
            f" {info['armed_ticks']} armed"
        )
        st = info["stop"]
        line = st["reason"]
        if st["exit_status"] is not None:
            line += f", exit status {st['exit_status']}"
        if st["message"]:
            line += f": {st['message']}"
        if st["disarm_confirmed"] is not None:
            line += f" (disarm confirmed: {'yes' if st['disarm_confirmed'] else 'no'})"
        print(f"stop       {line}")
        for i, f in enumerate(info["faults"]):
            head = "faults" if i == 0 else ""
            at = "" if f["time_s"] is None else f" (t = {f['time_s']:.3f} s)"
            print(f"{head:<10} tick {f['tick']}{at}: {f['name']}: {f['description']}")
        mcu = "|".join(info["mcu_fault_names"]) or "none"
        host = bit_names(info["host_fault_bits"], HOST_FAULT_BITS)
        print(
            f"{'faults' if not info['faults'] else '':<10} MCU fault bits seen "
            f"0x{info['mcu_fault_bits']:04x} ({mcu}); host fault bits "
            f"0x{info['host_fault_bits']:04x} ({host})"
        )
        print(
            f"status     bits seen 0x{info['status_bits_seen']:04x} "
            f"({bit_names(info['status_bits_seen'], STATUS_BITS)})"
        )
        if info["link_stats"] is None:
            print("link       no /link record")
        else:
            ls = info["link_stats"]
            print(
                f"link       missed ticks {info['missed_ticks']}, late ticks {info['late_ticks']}"
                f", decoder errors {info['decoder_errors']}, resent commands "
                f"{ls.get('resent_commands')}; {ls.get('rx_bytes')} bytes in, "
                f"{ls.get('tx_bytes')} out"
            )
        print(f"loop       rx_to_tx {_stats(info['rx_to_tx_us'])}")
        print(f"           lateness {_stats(info['lateness_us'])}")
    ev = ", ".join(f"{n} {lv}" for lv, n in info["events"].items()) or "none"
    print(f"events     {ev}")
    if info["recovered"]:
        end = "?" if info["end_s"] is None else f"{info['end_s']:.3f} s"
        last = info.get("last_tick")
        end += "" if last is None else f", tick {last}"
        print(f"recovered: the log ends at {end} (no footer: the host did not finish writing)")
        print(f"           {info['recovery_note']}")
    for w in info["warnings"]:
        print(f"warning    {w}")


def cmd_log_info(args: argparse.Namespace) -> int:
    import json

    from . import runlog

    info = runlog.read_log(args.file).info()
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        _print_log_info(info)
    return 0


def cmd_log_plot(args: argparse.Namespace) -> int:
    from . import plot, runlog

    plot.output_format(args.output)
    out = _check_output(args.output, "figure")
    log = runlog.read_log(args.file)
    try:
        p = runlog.plot_log(log, out)
    except OSError as exc:
        raise ValueError(f"cannot write the figure {out}: {exc.strerror or exc}") from None
    print(f"plot       {p}")
    return 0


def cmd_log_export(args: argparse.Namespace) -> int:
    from . import runlog

    out = _check_output(args.csv, "CSV file")
    log = runlog.read_log(args.file)
    try:
        p = log.to_csv(out)
    except OSError as exc:
        raise ValueError(f"cannot write the CSV file {out}: {exc.strerror or exc}") from None
    print(f"csv        {p}")
    return 0


def _model(items: Sequence[str] | None) -> design.RobotModel:
    values: dict[str, float] = {}
    for item in items or []:
        if "=" not in item:
            raise design.DesignError(f"--model expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        try:
            values[k.strip()] = float(v)
        except ValueError:
            raise design.DesignError(f"--model {k}: expected a number, got {v!r}") from None
    return design.RobotModel.from_mapping(values)


def cmd_design_lqr(args: argparse.Namespace) -> int:
    model = _model(args.model)
    res = design.lqr(model, args.q, args.r)
    print(f"k     = [{', '.join(f'{k:.4f}' for k in res.gains)}]   (u = -k^T x)")
    print(f"poles = {_fmt_poles(list(res.poles))}")
    return 0


def cmd_design_rho(args: argparse.Namespace) -> int:
    model = _model(args.model)
    sw = design.switching_gain(
        model,
        joint_viscous_nms_per_rad=args.joint_viscous,
        joint_coulomb_nm=args.joint_coulomb,
        margin_nm=args.margin,
        ground_viscous_ns_per_m=args.ground_viscous,
        ground_coulomb_n=args.ground_coulomb,
    )
    print(f"rho = {sw.rho0:.4f} + {sw.rho_x2:.4f}|xdot| + {sw.rho_x4:.4f}|thetadot|   [N m]")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="twmr", description="ISMC/LQR controller host for two-wheeled balancing robots"
    )
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("sim", help="run a software-in-the-loop scenario")
    s.add_argument("scenario", help="preset name (see `twmr scenarios`) or a TOML file")
    s.add_argument("--controller", choices=["lqr", "ismc"], help="override controller.mode")
    s.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. --set plant.slope_rad=0.1 (repeatable)",
    )
    s.add_argument("--plot", metavar="OUT.png", help="write a paper-style figure")
    s.add_argument("--csv", metavar="OUT.csv", help="write every tick as CSV")
    s.set_defaults(func=cmd_sim)

    v = sub.add_parser(
        "virtual-robot",
        help="serve a virtual robot (firmware + SIL plant) on a pseudo-terminal",
    )
    v.add_argument("scenario", help="preset name or TOML file (run with DC motors, real sensors)")
    v.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    v.add_argument("--link", choices=["serial", "slcan"], default="serial")
    v.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    v.add_argument("--failsafe", choices=["coast", "brake", "balance"], default="balance")
    v.add_argument("--watchdog-ticks", type=int, default=50)
    v.add_argument("--can-base-id", type=lambda s: int(s, 0), default=0x100)
    v.add_argument("--max-ticks", type=int)
    v.add_argument("--duration-s", type=float, help="stop after this much robot time [s]")
    v.add_argument("--idle-timeout-s", type=float, default=10.0, help="lockstep: stop when idle")
    v.add_argument(
        "--record",
        metavar="OUT.mcap|OUT.npz",
        help="write ground truth and events here (.mcap: the run-log format; else numpy .npz)",
    )
    v.set_defaults(func=cmd_virtual_robot)

    r = sub.add_parser("run", help="run the host balance loop against a robot")
    r.add_argument("scenario", help="preset name or TOML file: the controller and the robot model")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    where = r.add_mutually_exclusive_group()
    where.add_argument("--serial", metavar="DEV", help="serial device (/dev/ttyACM0, /dev/pts/N)")
    where.add_argument("--slcan", metavar="DEV", help="slcan adapter device (python-can)")
    r.add_argument("--baud", type=int, default=921600)
    r.add_argument("--can-bitrate", type=int, default=1_000_000)
    r.add_argument("--can-base-id", type=lambda s: int(s, 0), default=0x100)
    r.add_argument("--duration-s", type=float, default=10.0, help="run time after arming [s]")
    r.add_argument(
        "--param",
        action="append",
        metavar="NAME=VALUE",
        help="set an MCU parameter before arming: tick_rate_hz, watchdog_ticks, "
        "tilt_limit_rad, duty_max, failsafe_mode (coast|brake|balance)",
    )
    r.add_argument("--record", metavar="OUT.npz", help="write what the host did")
    r.set_defaults(func=cmd_run)

    lg = sub.add_parser("log", help="summarise, plot or export a run log (MCAP)")
    lsub = lg.add_subparsers(dest="what", required=True)
    li = lsub.add_parser("info", help="what happened in the run: ticks, faults, stop, timing")
    li.add_argument("file", help="a run log (.mcap), also a virtual robot's record")
    li.add_argument("--json", action="store_true", help="print the summary as JSON")
    li.set_defaults(func=cmd_log_info)
    lp = lsub.add_parser("plot", help="state, torque, sliding variable and loop timing figure")
    lp.add_argument("file", help="a run log (.mcap)")
    lp.add_argument("-o", "--output", required=True, metavar="OUT.png", help=".png, .svg or .pdf")
    lp.set_defaults(func=cmd_log_plot)
    le = lsub.add_parser("export", help="one CSV row per tick")
    le.add_argument("file", help="a run log (.mcap)")
    le.add_argument("--csv", required=True, metavar="OUT.csv", help="output file")
    le.set_defaults(func=cmd_log_export)

    s = sub.add_parser("scenarios", help="list the shipped scenario presets")
    s.set_defaults(func=cmd_scenarios)

    d = sub.add_parser("design", help="gain design")
    dsub = d.add_subparsers(dest="what", required=True)
    lq = dsub.add_parser("lqr", help="continuous-time LQR gains for the model")
    lq.add_argument("--q", type=_floats, default=[50.0, 0.1, 500.0, 1.0], help="diag(Q)")
    lq.add_argument("--r", type=float, default=1.0, help="R (> 0)")
    lq.add_argument("--model", action="append", metavar="KEY=VALUE", help="model parameter")
    lq.set_defaults(func=cmd_design_lqr)
    rh = dsub.add_parser("rho", help="ISMC switching gain from friction bounds")
    rh.add_argument("--joint-viscous", type=float, default=0.2, help="[N m s/rad]")
    rh.add_argument("--joint-coulomb", type=float, default=0.3, help="[N m]")
    rh.add_argument("--ground-viscous", type=float, default=0.0, help="[N s/m]")
    rh.add_argument("--ground-coulomb", type=float, default=0.0, help="[N]")
    rh.add_argument("--margin", type=float, default=0.1, help="[N m]")
    rh.add_argument("--model", action="append", metavar="KEY=VALUE", help="model parameter")
    rh.set_defaults(func=cmd_design_rho)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``twmr`` command. Returns the exit status (2 for bad input)."""
    from .link import LinkError
    from .scenario import ScenarioError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ScenarioError, design.DesignError, ValueError) as exc:
        print(f"twmr: error: {exc}", file=sys.stderr)
        return 2
    except LinkError as exc:
        print(f"twmr: link error: {exc}", file=sys.stderr)
        return 3
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["main", "build_parser"]
