"""The ``twmr`` command line: SIL runs, scenario presets, gain design, the robot link and run
logs."""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import weights
from ._files import check_writable_file

if TYPE_CHECKING:
    from . import design

if TYPE_CHECKING:
    from . import calibrate


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, e.g. 50,0.1,500,1; got {text!r}"
        ) from None


def _fmt_poles(poles: Sequence[complex], signed: bool = False) -> str:
    """Poles as ``a+bj`` to 4 digits, a real one as ``a``; ``signed`` writes ``+`` on a real part
    that is positive too (growth rates)."""
    re = "+.4g" if signed else ".4g"
    return ", ".join(
        f"{p.real:{re}}{p.imag:+.4g}j" if abs(p.imag) > 1e-12 else f"{p.real:{re}}" for p in poles
    )


def _sim_outputs(args: argparse.Namespace) -> tuple[Path | None, Path | None]:
    """``--plot`` and ``--csv`` checked before any work: the figure format, and that each path
    can be written (nothing is created)."""
    from . import plot

    plot_path = csv_path = None
    if args.plot:
        try:
            plot.output_format(args.plot)
        except ValueError as exc:
            raise ValueError(f"--plot {exc}") from None
        plot_path = Path(args.plot)
        check_writable_file(plot_path, "--plot")
    if args.csv:
        csv_path = Path(args.csv)
        check_writable_file(csv_path, "--csv")
    if plot_path and csv_path and plot_path.resolve() == csv_path.resolve():
        raise ValueError(f"--plot and --csv name the same file {plot_path}")
    return plot_path, csv_path


def _progress_bar(total: int, what: str, unit: str) -> Any:
    """A progress bar on a terminal's stderr, drawn only once the work has taken 2 s
    (``TWMR_PROGRESS_DELAY_S`` changes that, for tests); ``None`` when stderr is not a
    terminal (pipes and tests stay clean)."""
    import os

    if not sys.stderr.isatty():
        return None
    try:
        delay = float(os.environ.get("TWMR_PROGRESS_DELAY_S", "2"))
    except ValueError:
        delay = 2.0
    try:
        from tqdm import tqdm
    except ImportError:  # a dependency, but the run does not need it
        return None
    try:
        cols = os.get_terminal_size(sys.stderr.fileno()).columns
    except OSError:
        cols = 0
    # a terminal that reports no width (some ptys) would get an empty bar
    width: dict[str, Any] = {"dynamic_ncols": True} if cols > 0 else {"ncols": 80, "nrows": 24}
    return tqdm(
        total=total,
        desc=what,
        unit=unit,
        unit_scale=True,
        delay=delay,
        leave=False,
        file=sys.stderr,
        **width,
    )


def _with_bar(total: int, what: str, unit: str, work: Any) -> Any:
    """``work(progress)`` with a progress callback driving :func:`_progress_bar`."""
    bar = _progress_bar(total, what, unit)
    if bar is None:
        return work(None)

    def progress(done: int, _total: int) -> None:
        bar.update(done - bar.n)

    try:
        return work(progress)
    finally:
        bar.close()


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def cmd_sim(args: argparse.Namespace) -> int:
    import math
    import shlex

    from . import plot, scenario, sim

    # ---- everything that can be checked is checked before the run
    plot_path, csv_path = _sim_outputs(args)
    every = int(args.every)
    if every < 1:
        raise ValueError(f"--every {every}: must be an integer >= 1 (keep one tick in N)")
    overrides = _overrides(args)
    sc = scenario.load(args.scenario, overrides)
    if args.controller:
        from . import controllers

        sc = controllers.select(args.controller, sc)
    if args.setpoints:
        from . import setpoints

        sc = sc.with_setpoints(setpoints.load(args.setpoints))
    # the bar's total only: Rust counts the ticks (it rounds half away from zero)
    expected = math.floor(float(sc.config["duration_s"]) / sc.period_s + 0.5)
    trace = _with_bar(
        expected, f"{sc.name} run", "tick", lambda cb: sim.run(sc, every=every, progress=cb)
    )
    m = trace.metrics()
    out = sys.stdout
    print(f"scenario   {sc.name}: {sc.description}", file=out)
    print(f"source     {sc.source}", file=out)
    d = sc.design
    ctrl = sc.config["controller"]
    if ctrl["mode"] == "smc":
        g = ctrl["smc"]
        print(
            f"controller smc  surface c = {[round(v, 4) for v in g['surface']]}"
            f"  eta = {g['eta']:.4g}  kappa = {g['kappa']:.4g}  phi = {g['boundary_layer']:.4g}",
            file=out,
        )
        print(
            "           closed-loop poles inside the boundary layer (designer's model): "
            f"{_fmt_poles(d['smc_poles'])}",
            file=out,
        )
    elif ctrl["mode"] == "fuzzy":
        g = ctrl["fuzzy"]
        print(
            f"controller fuzzy PD (a stand-in for the paper's FTPC): theta scale "
            f"{g['theta_scale_rad']:.4g} rad, rate scale {g['rate_scale_radps']:.4g} rad/s,"
            f" U = {g['torque_scale_nm']:.4g} N m, k_x = {g['position_gain']:.4g},"
            f" k_v = {g['velocity_gain']:.4g}",
            file=out,
        )
    else:
        print(f"controller {ctrl['mode']}  gains k = {[round(k, 4) for k in d['gains']]}", file=out)
        print(
            f"           closed-loop poles (designer's model): {_fmt_poles(d['poles'])}", file=out
        )
        if not d["hurwitz"]:
            print(
                "           note: these gains do not stabilise the nominal linear model", file=out
            )
    if ctrl["mode"] == "ismc":
        r = d["rho"]
        print(
            f"           rho = {r['rho0']:.4g} + {r['rho_x2']:.4g}|xdot| + {r['rho_x4']:.4g}|thd|"
            f"  s = {ctrl['s']}  switching = {ctrl['switching']}",
            file=out,
        )
        if d.get("rho_terms_replaced"):
            given = ", ".join(d["rho_terms_replaced"])
            print(
                f"           ({given} from [controller.rho], the rest from the friction bounds "
                "of [controller.rho_bound])",
                file=out,
            )
    if "gamma_c_nm" in d:
        print(
            f"           theta_e = {d['theta_e_rad']:.4f} rad ({d['theta_e_from']})"
            f" -> gamma_c = {d['gamma_c_nm']:.4f} N m",
            file=out,
        )
    yaw = sc.config["yaw"]
    if yaw["enabled"]:
        print(
            f"heading    yaw k = {[round(k, 4) for k in yaw['gains']]}"
            f" ({d.get('yaw_gains_from', 'file')}), poles {_fmt_poles(d['yaw_poles'])}",
            file=out,
        )
    script = sc.config.get("setpoints") or []
    if script:
        print(
            f"setpoints  {len(script)} rows, {script[0]['t_s']:g}-{script[-1]['t_s']:g} s "
            f"(deadman {sc.config['reference']['limits']['deadman_s']:g} s after the last)",
            file=out,
        )
    kept = "" if every == 1 else f" (kept every {_ordinal(every)}: {len(trace.time)})"
    print(
        f"result     {trace.n_ticks} ticks of {sc.period_s * 1e3:g} ms{kept}; "
        f"max|u| = {m['max_abs_u_nm']:.3f} N m, max|theta| = {m['max_abs_theta_rad']:.4f} rad",
        file=out,
    )
    print(
        f"           final x = {m['final_x_m']:.4f} m (error {m['final_position_error_m']:+.4f} m),"
        f" final theta = {m['final_theta_rad']:+.4f} rad",
        file=out,
    )
    if ctrl["mode"] in ("ismc", "smc"):
        print(
            f"           chattering: u total variation {m['u_total_variation_nm']:.1f} N m, "
            f"u1 switching {m['switching_frequency_hz']:.0f} Hz",
            file=out,
        )
    if yaw["enabled"] or script:
        xy = trace.world_xy[-1]
        print(
            f"           final heading = {math.degrees(trace.heading[-1, 0]):+.2f} deg "
            f"(reference {math.degrees(trace.heading_ref[-1, 0]):+.2f}), world X, Y = "
            f"{xy[0]:+.4f}, {xy[1]:+.4f} m; yaw yielded on "
            f"{int(trace.yaw_limited.sum())} kept ticks",
            file=out,
        )
    if trace.fallen_at_s is not None:
        print(f"           FELL at t = {trace.fallen_at_s:.3f} s", file=out)
    if int(trace.faults[-1]):
        print(f"           faults latched: 0x{int(trace.faults[-1]):04x}", file=out)
    for i, f in enumerate(sim.figures(trace)):
        print(f"{'figures' if i == 0 else '':<10} {f.text()}", file=out)
    if every > 1 and sc.figures:
        print(f"           (figures from the kept ticks, every {_ordinal(every)})", file=out)
    if sc.paper.get("reports"):
        print(f"paper      {sc.paper['reports']}", file=out)
    if sc.paper.get("compare_with_other_controller"):
        other = "lqr" if ctrl["mode"] == "ismc" else "ismc"
        cmd = ["twmr", "sim", args.scenario]
        for item in args.set or []:
            cmd += ["--set", item]
        cmd += ["--controller", other]
        print(f"compare    {shlex.join(cmd)}   (this run: {ctrl['mode']})", file=out)
    if plot_path is not None:
        plot_path.parent.mkdir(parents=True, exist_ok=True)
        print(f"plot       {plot.save(trace, plot_path)}", file=out)
    if csv_path is not None:
        csv_path.parent.mkdir(parents=True, exist_ok=True)
        p = _with_bar(
            len(trace.time), f"{csv_path.name}", "row", lambda cb: trace.to_csv(csv_path, cb)
        )
        print(f"csv        {p}", file=out)
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from . import compare, controllers, plot, scenario

    # ---- everything that can be checked is checked before the runs
    names = controllers.parse_names(args.controllers)
    if not (math.isfinite(args.band_m) and args.band_m > 0):
        raise ValueError(f"--band-m {args.band_m}: must be a finite number > 0 [m]")
    sc = scenario.load(args.scenario, _overrides(args))
    plot_path = Path(args.plot or f"compare-{sc.name.lower()}.png")
    try:
        plot.output_format(plot_path)
    except ValueError as exc:
        raise ValueError(f"--plot {exc}") from None
    check_writable_file(plot_path, "--plot")
    json_path = Path(args.json) if args.json else None
    if json_path is not None:
        check_writable_file(json_path, "--json")
    for n in names:
        controllers.select(n, sc)  # every controller resolves, or the error comes now
    search = None if args.no_push else compare.PushSearch(bisections=args.push_bisections)
    out = sys.stdout
    print(f"scenario   {sc.name}: {sc.description}", file=out)
    print(f"source     {sc.source}", file=out)
    rows, traces = compare.compare(sc, names, band_m=args.band_m, push_search=search)
    for line in compare.table(rows):
        print(line, file=out)
    print(
        f"settle: last exit of |x - x_d| from {args.band_m:g} m; ss_err: mean |x - x_d| over the "
        "last 2 s; TV(u), du_sw: chattering index (total variation of u per second, sign "
        "changes of du per second)"
        + ("" if search is None else "; max_push: largest push impulse recovered (bisection)"),
        file=out,
    )
    for sentence in compare.same_torques(traces, sc):
        print(f"note       {sentence}", file=out)
    plot_path.parent.mkdir(parents=True, exist_ok=True)
    title = f"{sc.name}: {', '.join(names)}"
    print(f"plot       {compare.save_overlay(traces, plot_path, title)}", file=out)
    if json_path is not None:
        from ._files import atomic_output

        json_path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(json_path) as tmp:
            tmp.write_text(compare.rows_json(rows))
        print(f"json       {json_path}", file=out)
    return 0


def _copy_preset(name: str, dest: Path, force: bool) -> None:
    """Write a preset's TOML to ``dest``: through a temporary file, then renamed (with
    ``force``) or hard-linked into place (without: an existing file is never replaced)."""
    import os

    from . import scenario

    src = scenario.PRESET_DIR / f"{name.lower()}.toml"
    if not src.is_file():
        names = ", ".join(p.name for p in scenario.list_presets())
        raise ValueError(f"--copy {name}: not a preset; presets are: {names}")
    check_writable_file(dest, "--copy")
    if dest.exists() and not force:
        raise ValueError(f"--copy {name} {dest}: the file exists; add --force to replace it")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f"{dest.name}.part")
    try:
        tmp.write_bytes(src.read_bytes())
        if force:
            tmp.replace(dest)
        else:
            try:
                os.link(tmp, dest)
            except FileExistsError:
                raise ValueError(
                    f"--copy {name} {dest}: the file exists; add --force to replace it"
                ) from None
    finally:
        tmp.unlink(missing_ok=True)


def cmd_scenarios(args: argparse.Namespace) -> int:
    from . import scenario

    if args.copy:
        name, dest = args.copy
        _copy_preset(name, Path(dest), args.force)
        print(f"copied     {name.lower()} to {dest}; run it with: twmr sim {dest}")
        return 0
    presets = scenario.list_presets()
    width = max(len(p.name) for p in presets)
    for p in presets:
        print(f"{p.name:<{width}}  {p.description}")
    return 0


def cmd_virtual_robot(args: argparse.Namespace) -> int:
    from . import scenario, vrobot

    sc = scenario.load(args.scenario, _overrides(args))
    if args.record:
        check_writable_file(Path(args.record), "--record")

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
        on_stand=bool(args.on_stand),
        can_fd=bool(args.fd),
        ticker=args.ticker,
        rt_priority=args.rt_priority,
        lock_memory=bool(args.lock_memory),
        describe=not args.no_describe,
        reset_at_s=args.reset_at_s,
    )
    print(f"stopped after {res.ticks} ticks ({res.reason})", flush=True)
    if res.ticker is not None and res.ticker_kind is not None:
        sched = None if res.runner is None else res.runner["sched"]
        meta = vrobot.ticker_meta(res.ticker_kind, res.ticker, sched)
        print(vrobot.ticker_line(meta), file=sys.stderr, flush=True)
    if res.record_path is not None:
        print(f"record {res.record_path}", flush=True)
    return 0


def cmd_pil(args: argparse.Namespace) -> int:
    """``twmr pil``: the firmware on an emulated Cortex-M0 (QEMU), its peripherals from the
    SIL plant (:mod:`twmr.pil`)."""
    from . import pil, scenario

    sc = scenario.load(args.scenario, _overrides(args))
    if args.record:
        check_writable_file(Path(args.record), "--record")
    try:
        res = pil.serve(
            sc,
            elf=args.elf,
            failsafe=args.failsafe,
            watchdog_ticks=args.watchdog_ticks,
            max_ticks=args.max_ticks,
            duration_s=args.duration_s,
            idle_timeout_s=args.idle_timeout_s,
            record_path=args.record,
            announce=lambda line: print(line, flush=True),
            qemu_args=args.qemu_arg,
        )
    except pil.PilError as e:
        print(f"twmr: error: {e}", file=sys.stderr)
        return 3
    if res.error:
        print(f"twmr: error: {res.error}", file=sys.stderr)
    print(f"stopped after {res.ticks} ticks ({res.reason})", flush=True)
    if res.record_path is not None:
        print(f"record {res.record_path}", flush=True)
    return 1 if res.error else 0


def _positive_seconds(text: str, flag: str) -> float:
    import math

    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{flag} {text!r}: expected a number of seconds") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{flag} {text}: must be a finite number of seconds > 0")
    return v


def _parse_params(items: Sequence[str]) -> list[tuple[str, float | int | str]]:
    """``NAME=VALUE`` pairs, checked before connecting."""
    from . import protocol, runtime

    out: list[tuple[str, float | int | str]] = []
    for item in items:
        if "=" not in item:
            raise ValueError(
                f"--param {item!r}: expected NAME=VALUE, e.g. --param watchdog_ticks=100; "
                f"names: {', '.join(protocol.PARAMS)}"
            )
        name, _, text = item.partition("=")
        name, text = name.strip(), text.strip()
        value: float | int | str = text
        try:
            value = float(text) if any(c in text for c in ".eE") else int(text)
        except ValueError:
            pass
        runtime.param_request(name, value)  # refuses unknown names, wrong kinds and ranges
        out.append((name, value))
    return out


def _write_npz_record(log_path: Path, out: Path) -> None:
    """The host's armed ticks (the older ``--record`` format) from the MCAP log."""
    import numpy as np

    from ._files import atomic_output
    from .runlog import read_log

    log = read_log(log_path)
    c, s = log.control, log.sensor
    armed = c["phase"] == "armed"
    status = dict(zip(s["tick"].tolist(), s["status"].tolist(), strict=True))
    ticks = c["tick"][armed]
    arrays = {
        "tick": ticks.astype(np.int64),
        "time_s": c["t_s"][armed],
        "estimate": c["estimate"][armed].reshape(-1, 4),
        "u": c["u_nm"][armed],
        "sigma": c["sigma"][armed],
        "duty": c["duty"][armed].reshape(-1, 2),
        "status": np.asarray([status[int(t)] for t in ticks], dtype=np.int64),
        "faults": c["host_faults"][armed].astype(np.int64),
    }
    with atomic_output(out) as tmp, tmp.open("wb") as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]


def host_defaults_ms(name: str) -> float:
    """A field-host option default (``ismc_host::HostOptions``) that is in seconds, in ms."""
    from . import defaults

    return float(defaults.host_options()[name]) * 1e3


def _warn(opened: Any) -> None:
    """Print the warning an opened link carries (a serial adapter's latency timer), if any."""
    if opened.warning:
        print(f"twmr: warning: {opened.warning}", file=sys.stderr)


def _print_description(d: dict[str, Any] | None) -> None:
    """Print the MCU's description of itself (``twmr robot params``)."""
    if d is None:
        print("the MCU does not describe itself (it leaves the DESCRIBE capability clear)")
        return
    left, right = d["counts_per_wheel_rev"]
    print("the MCU describes itself:")
    print(f"  encoder counts per wheel turn  {left:.6g} (left), {right:.6g} (right)")
    print(f"  gear ratio                     {d['gear_ratio']:.6g} motor turns per wheel turn")
    sl, sr = d["encoder_sign"]
    print(f"  encoder signs                  {sl:+d} (left), {sr:+d} (right)")
    print(f"  pitch rate                     gyro[{d['pitch_axis']}], sign {d['pitch_sign']:+d}")


def cmd_robot_params(args: argparse.Namespace) -> int:
    """List the MCU's parameters: value, unit, allowed range and what each does."""
    from . import host, protocol, scenario
    from .link.messages import LinkArgs, open_port

    sc = scenario.robot_scenario(scenario.load(args.scenario, _overrides(args)))
    save = Path(args.save) if args.save else None
    if save is not None:
        check_writable_file(save, "--save")
        if not save.exists():
            raise ValueError(f"--save {save}: no such robot file (make one with twmr init-robot)")
    where = LinkArgs.from_args(args)
    with open_port(where, sc) as opened:
        _warn(opened)
        # reading parameters is not a control loop: a generous link timeout
        fh = host.FieldHost(
            sc,
            opened.link,
            {"link_timeout_ticks": 100},
            log_path=None,
            **where.host_can_options(),
        )
        values: dict[str, float | int | str] = {}
        try:
            if fh.connect() is None:
                res = fh.result()
                print(f"twmr: {res.message}", file=sys.stderr)
                return res.exit_status
            for name in protocol.PARAMS:
                values[name] = fh.get_param(name)
            described = fh.description()
        finally:
            res = fh.close("parameters read")
    width = max(len(n) for n in protocol.PARAMS)
    print(f"{'parameter':<{width}}  {'value':>10}  {'unit':<6}  {'allowed':<22}  meaning")
    for name, info in protocol.PARAMS.items():
        v = values[name]
        shown = f"{v:.6g}" if isinstance(v, float) else str(v)
        print(
            f"{name:<{width}}  {shown:>10}  {info.unit:<6}  {info.allowed():<22}  "
            f"{info.description}"
        )
    _print_description(described)
    if res.left_held:
        stopped = "nothing sent to the motors: the MCU's balance failsafe holds the robot"
    else:
        stopped = f"disarm {'confirmed' if res.disarm_confirmed else 'sent'}"
    print(f"twmr: read from {where.device}; {stopped}")
    if save is not None:
        from . import robotfile

        updates = {
            ("mcu", name): protocol.FAILSAFE_MODES[v] if isinstance(v, str) else v
            for name, v in values.items()
            if not protocol.PARAMS[name].read_only
        }
        changes = robotfile.write_values(save, updates)
        print(f"twmr: {save}: [mcu] {'updated' if changes else 'already up to date'}")
        for c in changes:
            print(f"  {c.describe()}")
    return 0


def _check_unstable_nominal(sc: Any, given: str, allow: bool) -> None:
    """Before a run, the scenario's state-feedback gains against the nominal linear model (as
    ``twmr sim`` checks them). Gains that leave it unstable are refused under ``lqr``, where
    nothing else holds the robot, unless ``allow`` (``--allow-unstable-gains``: the design
    model may be wrong, the robot may be held); under ``ismc`` only the switching term holds
    it, and a note says so. A live update to gains like these would be refused either way.
    ``given`` is the scenario as the user named it, for the command that says more.

    Raises
    ------
    ValueError
        ``lqr`` gains whose nominal closed loop has a pole with a real part >= 0 [1/s], and
        ``allow`` is false.
    """
    import shlex

    ctrl = sc.config["controller"]
    if ctrl["mode"] not in ("lqr", "ismc") or sc.design.get("hurwitz", True):
        return
    k = [round(k, 4) for k in ctrl["gains"]]
    poles = _fmt_poles(sc.design["poles"])
    more = f"twmr design margins {shlex.quote(given)} gives the growth rate"
    if ctrl["mode"] == "lqr" and not allow:
        raise ValueError(
            f"controller gains k = {k} do not stabilise the nominal linear model (closed-loop "
            f"poles {poles}), and under lqr nothing else holds the robot: not arming ({more}). "
            "Give gains that stabilise it (twmr design lqr, or controller.q and controller.r "
            "in place of controller.gains), run the ismc mode, or pass "
            "--allow-unstable-gains if the robot is held and you mean to try them"
        )
    # reached under ismc, or under lqr with --allow-unstable-gains
    held = (
        "the ISMC's switching term has to hold the robot"
        if ctrl["mode"] == "ismc"
        else "nothing else holds the robot under lqr (--allow-unstable-gains)"
    )
    print(
        f"twmr: note: gains k = {k} do not stabilise the nominal linear model (closed-loop "
        f"poles {poles}); {held} ({more})",
        flush=True,
    )


def cmd_run(args: argparse.Namespace) -> int:
    import os
    import tempfile
    import time as _time

    from . import host, scenario
    from .link.messages import LinkArgs, open_port

    # ---- everything that can be checked is checked before a byte goes out or a file is made
    teleop_fd = None
    if args.teleop:
        from .teleop import require_tty

        teleop_fd = require_tty()  # before anything: no terminal, no teleop
    sc = scenario.robot_scenario(scenario.load(args.scenario, _overrides(args)))
    _check_unstable_nominal(sc, args.scenario, args.allow_unstable_gains)
    drivers, driven = _drive_drivers(args, sc, teleop_fd)
    duration_s: float | None = (
        _positive_seconds(args.duration_s, "--duration-s")
        if args.duration_s is not None
        else None
        if driven
        else float(sc.config["duration_s"])
    )
    if args.link_timeout_ticks < 1:
        raise ValueError(f"--link-timeout-ticks {args.link_timeout_ticks}: must be >= 1")
    if not (args.arm_limit_rad > 0 and args.arm_limit_rad < 1.6):
        raise ValueError(f"--arm-limit-rad {args.arm_limit_rad}: must be in (0, 1.6) rad")
    # the robot file's [mcu] table first, then --param (which wins)
    params = [(k, v) for k, v in sc.mcu.items()] + _parse_params(args.param or [])
    where = LinkArgs.from_args(args)
    where.check(sc.period_s)
    log_path: Path | None = None
    if not args.no_log:
        if args.log:
            log_path = Path(args.log)
        else:
            stamp = _time.strftime("%Y%m%d-%H%M%S", _time.gmtime())
            log_path = Path("runs") / f"{sc.name}-{stamp}.mcap"
        check_writable_file(log_path, "--log")
    record = Path(args.record) if args.record else None
    if record is not None:
        check_writable_file(record, "--record")
    vrecord = Path(args.vrobot_record) if args.vrobot_record else None
    if vrecord is not None:
        if args.serial or args.slcan:
            raise ValueError(
                "--vrobot-record: only the in-process virtual robot (no --serial or --slcan) "
                "has a ground truth to record; a virtual robot on a pty records its own "
                "(twmr virtual-robot --record)"
            )
        check_writable_file(vrecord, "--vrobot-record")
    inject = None
    if args.inject:
        from .link.faults import FaultSpec

        inject = FaultSpec.parse(args.inject)
    if not (args.lockstep_resend_ms > 0 and args.lockstep_resend_ms < 1e4):
        raise ValueError(f"--lockstep-resend-ms {args.lockstep_resend_ms}: must be in (0, 10000)")
    hello_timeout_ms = host_defaults_ms("hello_timeout_s")
    if not (args.hello_retry_ms > 0 and args.hello_retry_ms < hello_timeout_ms):
        raise ValueError(
            f"--hello-retry-ms {args.hello_retry_ms}: must be in (0, {hello_timeout_ms:g}) "
            "(below the handshake's timeout)"
        )
    options = {
        "lockstep_resend_s": args.lockstep_resend_ms / 1e3,
        "hello_retry_s": args.hello_retry_ms / 1e3,
        # a driven run (keys, a gamepad) lasts until it is stopped unless --duration-s
        "run_ticks": 0 if duration_s is None else max(1, int(round(duration_s / sc.period_s))),
        "clear_faults": bool(args.clear_faults),
        "arm_limit_rad": args.arm_limit_rad,
        "link_timeout_ticks": args.link_timeout_ticks,
    }
    if args.foxglove is not None and not 0 <= args.foxglove <= 65535:
        raise ValueError(f"--foxglove {args.foxglove}: a TCP port is 0..65535")
    if args.control_socket and args.no_control_socket:
        raise ValueError("give --control-socket PATH or --no-control-socket, not both")
    # ---- connect
    live = None
    if args.foxglove is not None:
        from .live import FoxgloveStream

        try:
            live = FoxgloveStream(args.foxglove)
        except RuntimeError as e:
            raise ValueError(str(e)) from None
        print(f"twmr: foxglove ws://127.0.0.1:{live.port}", flush=True)
    # ---- the control socket (live gains): created now, so a live one of another run, a
    # path that holds something else, or a directory that is not ours is refused before a
    # byte goes to the robot; removed on every way out (the finally below)
    from .control_socket import (
        ControlServer,
        default_socket_path,
        is_live,
        socket_dir,
        sweep_stale_sockets,
    )

    control = None
    if not args.no_control_socket:
        if args.control_socket:
            sock_path = Path(args.control_socket)  # refused below if another run serves it
        else:
            # the sockets SIGKILLed runs left under their pid's name go first: no run reuses them
            sweep_stale_sockets(socket_dir(create=True))
            run_name = log_path.stem if log_path is not None else f"{sc.name}-{os.getpid()}"
            sock_path = default_socket_path(run_name)
            if is_live(sock_path):
                # another run logs under the same name elsewhere: this one gets its own
                sock_path = default_socket_path(f"{run_name}-{os.getpid()}")
        try:
            control = ControlServer(sock_path)
        except BaseException:
            for d in drivers:
                d.close()
            if live is not None:
                live.close()
            raise
        print(f"twmr: control socket {sock_path}", flush=True)
    # a person drives an in-process robot in real time; a script or a program runs lock-step
    paced = args.teleop or args.gamepad is not None
    try:
        with open_port(where, sc, inject, realtime=paced) as opened:
            _warn(opened)
            tmp_log = None
            if log_path is None and record is not None:
                tmp_log = Path(tempfile.mkdtemp()) / "run.mcap"
            if log_path is not None:
                log_path.parent.mkdir(parents=True, exist_ok=True)
            status = host.StatusLine(drive=bool(drivers))
            fh = host.FieldHost(
                sc,
                opened.link,
                options,
                control=control,
                log_path=log_path or tmp_log,
                metadata={
                    "link": opened.kind,
                    "device": opened.device,
                    "inject": args.inject or "",
                },
                status=status,
                live=live,
                drivers=drivers,
                **where.host_can_options(),
                test_raise_at_tick=args.test_raise_at_tick,
            )
            faulty = opened.injector
            if faulty is not None:

                def injected() -> dict[str, str]:
                    import dataclasses
                    import json as _json

                    st = {d: dataclasses.asdict(v) for d, v in faulty.stats.items()}
                    return {"inject_stats": _json.dumps(st)}

                fh.stop_metadata = injected
            try:
                for d in drivers:
                    start = getattr(d, "start", None)
                    if start is not None:
                        start()  # the teleop takes the terminal; every way out gives it back
                try:
                    if fh.connect() is not None:
                        for name, value in params:
                            got = fh.set_param(name, value)
                            print(f"twmr: param {name} = {got}", flush=True)
                except host.StopRequested:
                    pass  # run() carries out the safe stop and reports it
                res = fh.run()
            except ValueError as e:
                # a parameter the MCU refused: stop safely, then report it as bad input
                fh.close(f"stopped before arming: {e}")
                raise
            finally:
                fh._close_drivers()
            if vrecord is not None and opened.robot is not None:
                from .vrobot import write_record

                write_record(
                    opened.robot,
                    vrecord,
                    {
                        "scenario": sc.name,
                        "link": "in-process",
                        "mode": "realtime" if paced else "lockstep",
                        "failsafe": "balance",
                        "watchdog_ticks": 50,
                        "stopped_by": res.reason,
                    },
                )
    finally:
        for d in drivers:
            d.close()
        if live is not None:
            live.close()
        if control is not None:
            control.close()
    if record is not None:
        _write_npz_record(log_path or tmp_log, record)  # type: ignore[arg-type]
    try:
        _report_run(res, log_path, record, vrecord)
    except OSError:
        pass  # the terminal hung up: the run stopped safely and its log says how
    return res.exit_status


def _report_run(res: Any, log_path: Path | None, record: Path | None, vrecord: Any) -> None:
    """The closing lines of ``twmr run``."""
    print(
        f"twmr: stopped: {res.reason} ({res.message}); exit {res.exit_status}",
        file=sys.stdout if res.exit_status == 0 else sys.stderr,
        flush=True,
    )
    s = res.stats
    print(
        f"twmr: {res.armed_ticks} armed ticks, {s['sensors']} sensor messages, "
        f"{s['missed_ticks']} missed, {s['crc_errors'] + s['framing_errors']} link errors, "
        f"{s['resent_commands']} resent",
        flush=True,
    )
    if log_path is not None:
        print(f"twmr: log {log_path}", flush=True)
    if record is not None:
        print(f"twmr: record {record}", flush=True)
    if vrecord is not None:
        print(f"twmr: virtual robot record {vrecord}", flush=True)


def _drive_drivers(
    args: argparse.Namespace, sc: Any, teleop_fd: int | None
) -> tuple[list[Any], bool]:
    """The live setpoint drivers ``--teleop``, ``--gamepad`` or ``--setpoints`` ask for, made
    (and so checked: the gamepad opened, the script read) before anything is connected.
    Returns ``(drivers, driven by a person)``."""
    import math

    if not (math.isfinite(args.teleop_idle_s) and args.teleop_idle_s >= 0):
        raise ValueError(
            f"--teleop-idle-s {args.teleop_idle_s}: must be a finite number of seconds >= 0 "
            "(0: off)"
        )
    from . import drive, setpoints

    limits = drive.drive_limits(sc.config)
    if (args.teleop or args.gamepad is not None) and not limits.yaw_enabled:
        print(
            "twmr: note: the scenario's yaw loop is off, so the robot drives straight only "
            "(turn it on with --set controller.yaw.enabled=true)",
            file=sys.stderr,
        )
    if args.teleop:
        from . import teleop

        assert teleop_fd is not None
        settings = teleop.TeleopSettings(
            idle_s=args.teleop_idle_s,
            v_max_mps=limits.max_speed_mps,
            omega_max_radps=limits.max_yaw_rate_radps,
        )
        return [teleop.KeyboardTeleop(settings, teleop_fd)], True
    if args.gamepad is not None:
        from . import gamepad

        settings_g = gamepad.GamepadSettings(
            v_max_mps=limits.max_speed_mps, omega_max_radps=limits.max_yaw_rate_radps
        )
        dev = gamepad.open_gamepad(args.gamepad or None, settings_g)
        return [gamepad.GamepadDriver(dev, settings_g)], True
    if args.setpoints:
        script = setpoints.load(args.setpoints).check_for(sc.config)
        return [drive.ScriptDriver(script)], False
    rows = sc.config.get("setpoints") or []
    if rows:
        # the scenario's own [[setpoints]], played as twmr sim plays them
        script = setpoints.from_rows(rows, sc.source).check_for(sc.config)
        return [drive.ScriptDriver(script)], False
    return [], False


def _check_output(path: str, what: str) -> Path:
    """Like :func:`_check_writable`, but the directory must exist already (``twmr log`` writes
    into an existing directory only)."""
    p = Path(path)
    if not p.is_dir() and not p.parent.is_dir():
        why = "it is a file" if p.parent.exists() else "it does not exist"
        raise ValueError(f"cannot write the {what} {p}: the directory {p.parent}: {why}")
    check_writable_file(p, f"the {what}")
    return p


def _stats(s: dict | None) -> str:
    if not s:
        return "no data"
    return f"p50 {s['p50']:.1f} us, p99 {s['p99']:.1f} us, max {s['max']:.1f} us ({s['n']} ticks)"


def _gain_value(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"
    return f"{v:.6g}" if isinstance(v, int | float) else str(v)


def _print_gain_updates(updates: Sequence[dict]) -> None:
    """The live gain updates of a run (``/gains``), one line each."""
    if not updates:
        print("gains      no live update")
        return
    applied = sum(u["status"] == "applied" for u in updates)
    refused = len(updates) - applied
    print(f"gains      {len(updates)} live updates: {applied} applied, {refused} refused")
    for u in updates:
        at = "" if u["time_s"] is None else f" at {u['time_s']:.3f} s"
        if u["status"] == "applied":
            what = "; ".join(
                f"{k} {_gain_value(a)} -> {_gain_value(b)}" for k, (a, b) in u["changes"].items()
            )
            print(f"  {u['id']:>3} applied at tick {u['tick']}{at} ({u['client']}): {what}")
        else:
            print(f"  {u['id']:>3} refused{at} ({u['client']}): {u['reason']}")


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
        if info.get("ticker"):
            from .vrobot import ticker_line

            print(f"ticker     {ticker_line(info).removeprefix('ticker: ')}")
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
        span = f"{info['duration_s']:.3f} s on the host's clock"
        if info.get("mcu_duration_s") is not None:
            span = f"{info['mcu_duration_s']:.3f} s of the MCU's clock ({span})"
        print(
            f"ticks      {info['ticks']} sensor messages over {span}{period};"
            f" {info['armed_ticks']} armed"
        )
        st = info["stop"]
        line = st["reason"]
        if st["exit_status"] is not None:
            line += f", exit status {st['exit_status']}"
        if st["message"]:
            line += f": {st['message']}"
        if st.get("left_held"):
            line += " (no disarm sent: left to the MCU's balance failsafe)"
        elif st["disarm_confirmed"] is not None:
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
        _print_gain_updates(info.get("gain_updates") or [])
    ev = ", ".join(f"{n} {lv}" for lv, n in info["events"].items()) or "none"
    print(f"events     {ev}")
    if info["recovered"]:
        if info["end_s"] is None:
            end = "before its first message"
        else:
            end = f"at {info['end_s']:.3f} s"
            last = info.get("last_tick")
            end += "" if last is None else f", tick {last}"
        print(f"recovered: the log ends {end} (no footer: the host did not finish writing)")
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


def _overrides(args: argparse.Namespace) -> list[str]:
    """The scenario overrides of a command: ``--robot FILE`` as the ``robot_file`` override,
    then every ``--set`` (so a ``--set robot_file=...`` wins)."""
    from . import scenario

    robot = getattr(args, "robot", None)
    if not robot:
        return list(args.set or [])
    # a robot file that is not there is named as the user gave it (--robot FILE), not as the
    # override it becomes
    scenario.robot_path({"robot_file": scenario.robot_file_value(robot)}, f"--robot {robot}")
    return [scenario.robot_override(robot), *(args.set or [])]


def cmd_init_robot(args: argparse.Namespace) -> int:
    from . import robotfile

    path = Path(args.file)
    if path.exists() and not args.force:
        raise ValueError(f"{path} exists; give --force to overwrite it")
    check_writable_file(path, "init-robot")
    robotfile.write_template(path, force=True)
    print(f"twmr: wrote {path}: the default robot, every key commented; edit it, then use it")
    print(f"      with --robot {path} (twmr sim, twmr run, twmr calibrate)")
    return 0


CALIBRATE_EPILOG = """\
steps (--steps, in this order):
  imu        the robot still and its body level (upright), e.g. on a stand: gyro bias and
             the accelerometer's level offset over the MCU's calibration window
  direction  the wheels lifted (on a stand): each wheel spun briefly at --spin-duty; you are
             asked which way it turned (or give --wheels-turned); the motor and encoder signs
  deadband   the wheels lifted: the duty ramped per wheel and direction until the encoder
             moves; the mean of the four is the deadband
Without --serial or --slcan the in-process virtual robot is calibrated, on its stand (its
ground truth answers the direction question).

exit status:
  0    calibrated (and written with --write)
  1    the robot faulted, went to failsafe, or refused to arm or calibrate
  2    bad input, found before connecting
  3    link or connection
  4    a check refused the result (the robot moved or was not level, a wheel did not
       turn as it should), or the robot file disagrees with the MCU's description of
       itself (checked first, as twmr run does); nothing is written
  130  interrupted (Ctrl-C or SIGTERM)
Every exit sends a disarm and waits for the MCU to confirm it.
"""


def _calibration_settings(args: argparse.Namespace) -> calibrate.Settings:
    from . import calibrate

    steps = tuple(s.strip() for s in args.steps.split(",") if s.strip())
    st = calibrate.Settings(
        steps=steps,
        still_rate_std_rad_s=args.still_rate_std,
        still_counts=args.still_counts,
        level_limit_rad=args.level_limit_rad,
        spin_duty=args.spin_duty,
        spin_s=args.spin_s,
        move_counts=args.move_counts,
        ramp_step=args.ramp_step,
        ramp_dwell_s=args.ramp_dwell_s,
        ramp_max=args.ramp_max,
        clear_faults=bool(args.clear_faults),
    )
    st.check()
    return st


def cmd_calibrate(args: argparse.Namespace) -> int:
    import signal

    from . import calibrate, robotfile, scenario
    from .link import LinkError
    from .link.messages import LinkArgs, open_link

    # ---- everything that can be checked is checked before a byte goes out
    settings = _calibration_settings(args)
    sc = scenario.robot_scenario(scenario.load(args.scenario, _overrides(args)))
    robot_path = scenario.robot_path(sc.raw, sc.source)
    shown = robotfile.read(robot_path)
    write = Path(args.write) if args.write else None
    existed = write is not None and write.exists()
    if write is not None:
        check_writable_file(write, "--write")
        if write.exists():
            shown = robotfile.read(write)
    where = LinkArgs.from_args(args)
    in_process = where.kind == "in-process"
    observer: calibrate.Observer | None = None
    if args.wheels_turned:
        observer = calibrate.FixedObserver([t.strip() for t in args.wheels_turned.split(",")])
    where.check(sc.period_s)
    if observer is None and "direction" in settings.steps and not in_process:
        if not sys.stdin.isatty():
            raise ValueError(
                "the direction step needs to know which way each wheel turned: run it on a "
                "terminal to be asked, give --wheels-turned LEFT,RIGHT (forward|backward|still "
                "each), or leave the step out with --steps"
            )
        observer = calibrate.PromptObserver()

    # ---- connect
    def on_term(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_term)
    status = 0
    error: BaseException | None = None
    cal_host: calibrate.CalibrationHost | None = None
    cal = calibrate.Calibration()
    try:
        with open_link(where, sc, on_stand=True) as opened:
            _warn(opened)
            if observer is None and opened.robot is not None:
                observer = calibrate.TruthObserver(opened.robot)
            cal_host = calibrate.CalibrationHost(
                sc, opened.link, settings, log=lambda line: print(f"twmr: {line}", flush=True)
            )
            print(
                f"twmr: calibrating over {where.device} ({', '.join(settings.steps)})", flush=True
            )
            cal = cal_host.run_steps(observer)
    except calibrate.CalibrationRefused as e:
        error, status = e, 4
        print(f"twmr: refused: {e}; nothing written", file=sys.stderr)
    except calibrate.RobotFault as e:
        error, status = e, 1
        print(f"twmr: robot fault: {e}; nothing written", file=sys.stderr)
    except LinkError as e:
        error, status = e, 3
        print(f"twmr: link error: {e}", file=sys.stderr)
    except KeyboardInterrupt as e:
        error, status = e, 130
        print("twmr: interrupted; nothing written", file=sys.stderr)
    finally:
        signal.signal(signal.SIGTERM, old_term)
    if cal_host is not None and cal_host.hello_ack is not None:
        problem = cal_host.stop_problem
        if problem is None:
            print("twmr: disarmed", flush=True)
        elif problem is not error:
            print(f"twmr: warning: {problem}", file=sys.stderr)
        if status != 0:
            cal = cal_host.result
    if cal.imu or cal.direction or cal.deadband:
        print(calibrate.format_table(cal, shown), flush=True)
        if cal.deadband:
            print(
                "twmr: the deadband is the mean of the four ramps, each the first ramp step at "
                f"which the wheel had moved {settings.move_counts} counts: an upper estimate by "
                f"up to about one step ({settings.ramp_step})",
                flush=True,
            )
    if status != 0:
        return status
    if write is not None:
        changes = robotfile.write_values(write, cal.values(), create_from=robot_path)
        made = "updated" if existed else f"created from {robot_path}"
        if changes:
            print(f"twmr: {write} {made}:", flush=True)
            for c in changes:
                print(f"  {c.describe()}", flush=True)
        else:
            print(f"twmr: {write} already has these values; unchanged", flush=True)
    return 0


def _model(items: Sequence[str] | None) -> design.RobotModel:
    from . import design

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
    from . import design

    model = _model(args.model)
    res = design.lqr(model, args.q, args.r)
    print(f"k     = [{', '.join(f'{k:.4f}' for k in res.gains)}]   (u = -k^T x)")
    print(f"poles = {_fmt_poles(list(res.poles))}")
    return 0


def _pole_list(text: str) -> list[complex]:
    """``-1,-2,-0.8+0.77j,-0.8-0.77j``: real or complex poles, comma-separated."""
    try:
        return [complex(v.strip().replace(" ", "")) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated poles, e.g. -1,-2,-0.8+0.77j,-0.8-0.77j; got {text!r}"
        ) from None


def cmd_design_dlqr(args: argparse.Namespace) -> int:
    from . import design

    model = _model(args.model)
    res = design.dlqr(model, args.q, args.r, args.period_s)
    print(f"k     = [{', '.join(f'{k:.4f}' for k in res.gains)}]   (u_k = -k^T x_k)")
    print(f"poles = {_fmt_poles(list(res.poles))}   (z-plane, T = {res.period_s:g} s)")
    return 0


def cmd_design_place(args: argparse.Namespace) -> int:
    from . import design

    model = _model(args.model)
    k = design.place(model, args.poles)
    print(f"k     = [{', '.join(f'{v:.4f}' for v in k)}]   (u = -k^T x)")
    print(f"poles = {_fmt_poles(list(design.closed_loop_poles(model, k)))}")
    return 0


#: The design commands' default loop period (1 kHz); their Q and R are :mod:`twmr.weights`'s.
DESIGN_DEFAULT_PERIOD_S = 0.001


def _margins_loop(args: argparse.Namespace) -> tuple[design.RobotModel, list[float], float, str]:
    """The loop ``twmr design margins`` analyses: ``(model, k, period [s], what it is)``, from
    a scenario (its controller's gains, period and design model, with ``--robot`` and
    ``--set``) or from ``--gains``/``--q``/``--r``/``--period-s``/``--model``, not both."""
    from . import design, scenario

    loop_flags = [
        flag
        for flag, value in (
            ("--gains", args.gains),
            ("--q", args.q),
            ("--r", args.r),
            ("--period-s", args.period_s),
            ("--model", args.model),
        )
        if value is not None
    ]
    if args.scenario is None:
        if args.robot or args.set:
            raise design.DesignError(
                "--robot and --set change a scenario: give one first, "
                "e.g. twmr design margins s1 --robot my_robot.toml"
            )
        model = _model(args.model)
        q = args.q if args.q is not None else list(weights.PITCH_Q)
        r = args.r if args.r is not None else weights.PITCH_R
        gains = args.gains if args.gains is not None else list(design.lqr(model, q, r).gains)
        if len(gains) != 4:
            raise design.DesignError(f"--gains must give 4 numbers, got {len(gains)}")
        period = args.period_s if args.period_s is not None else DESIGN_DEFAULT_PERIOD_S
        return model, list(gains), period, "given" if args.gains is not None else "LQR of Q, R"
    if loop_flags:
        raise design.DesignError(
            f"give a scenario or {', '.join(loop_flags)}, not both: {args.scenario} sets the "
            "gains, the period and the model (change them with --set, e.g. "
            "--set controller.gains=[...])"
        )
    sc = scenario.load(args.scenario, _overrides(args))
    c = sc.config
    mode = c["controller"]["mode"]
    if mode not in ("lqr", "ismc"):
        raise design.DesignError(
            f"{sc.name}'s controller is {mode!r}: the margins are of the nominal state feedback "
            "u0 = -k^T x of the lqr and ismc modes, which this controller does not run "
            "(choose one with --set controller.mode=lqr or ismc)"
        )
    model = design.RobotModel.from_mapping(c["model"])
    return model, list(c["controller"]["gains"]), float(c["period_s"]), f"{sc.name} ({mode})"


def cmd_design_margins(args: argparse.Namespace) -> int:
    from . import design

    model, gains, period_s, source = _margins_loop(args)
    mg = design.margins(model, gains, period_s)
    print(
        f"k             = [{', '.join(f'{v:.4f}' for v in gains)}]   T = {mg.period_s:g} s"
        f"   ({source}; the design model)"
    )
    if not mg.stable:
        rates = _fmt_poles(mg.unstable_poles_s, signed=True)
        growth = max(z.real for z in mg.unstable_poles_s)
        doubling = f", doubling every {math.log(2.0) / growth:.3g} s" if growth > 0 else ""
        raise design.DesignError(
            f"the nominal closed loop of these gains ({source}) is unstable on the design model: "
            f"largest |z| = {mg.closed_loop_radius:.8f} (poles s = {rates} 1/s{doubling}), so "
            "it has no margins; choose gains whose nominal loop is stable (twmr design lqr, "
            "dlqr or place)"
        )
    gms = ", ".join(
        f"{g:.4g} ({20 * math.log10(g):+.1f} dB) at {w:.4g} rad/s"
        for g, w in zip(mg.gain_margins, mg.phase_crossovers_radps, strict=True)
    )
    print(f"gain margin   = {mg.gain_margin:.4g}   (every phase crossover: {gms or 'none'})")
    low, high = mg.stable_gain_range
    print(
        f"gain range    = stable from {low:.4g}x to "
        f"{'any gain' if math.isinf(high) else f'{high:.4g}x'} the designed gains"
        f"{' (a lower margin: the pendulum is open-loop unstable)' if low > 0 else ''}"
    )
    print(f"phase margin  = {mg.phase_margin_deg:.2f} deg at {mg.gain_crossover_radps:.4g} rad/s")
    print(
        f"delay margin  = {mg.delay_margin_s * 1e3:.3f} ms = {mg.delay_margin_ticks} ticks"
        " of extra delay at the plant input"
    )
    return 0


def cmd_design_rho(args: argparse.Namespace) -> int:
    from . import design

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


RUN_EPILOG = """\
exit status:
  0    ran to the end, armed throughout
  1    the robot faulted or went to failsafe (or the host's safety checks did)
  2    bad input, found before connecting
  3    link or connection (no answer, another protocol, a busy port, link lost)
  4    refused before arming: a start check failed (the reason is printed)
  130  interrupted (Ctrl-C or SIGTERM), after the safe stop
Every exit sends an explicit disarm and waits for the MCU to confirm it. A second
Ctrl-C forces the exit.
"""


STEPS = ("imu", "direction", "deadband")  # as twmr.calibrate.STEPS (not imported at start-up)


def _add_link_args(p: argparse.ArgumentParser) -> None:
    """Where the robot is: ``--serial DEV`` or ``--slcan DEV`` (else an in-process virtual
    robot), with the link's rates and the CAN node's base id. An option left out is ``None``:
    :class:`twmr.link.messages.LinkArgs` has the defaults."""
    where = p.add_mutually_exclusive_group()
    where.add_argument("--serial", metavar="DEV", help="serial device (/dev/ttyACM0, /dev/pts/N)")
    where.add_argument("--slcan", metavar="DEV", help="slcan adapter device (python-can)")
    p.add_argument("--baud", type=int, help="serial line rate [Bd]")
    p.add_argument("--can-bitrate", type=int, help="[bit/s]")
    p.add_argument("--can-base-id", type=lambda s: int(s, 0), help="the CAN node's base id")
    p.add_argument(
        "--slcan-reader",
        choices=["fast", "stock"],
        help="slcan: 'fast' reads the adapter in bulk (twmr.link.slcan_fast, the default); "
        "'stock' uses python-can's own slcan interface",
    )


def build_parser() -> argparse.ArgumentParser:
    from . import __version__, defaults

    host_defaults = defaults.host_options()

    p = argparse.ArgumentParser(
        prog="twmr", description="ISMC/LQR controller host for two-wheeled balancing robots"
    )
    p.add_argument("--version", action="version", version=f"twmr {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("sim", help="run a software-in-the-loop scenario")
    s.add_argument("scenario", help="preset name (see `twmr scenarios`) or a TOML file")
    s.add_argument(
        "--controller",
        choices=["lqr", "ismc", "sta", "smc", "fuzzy"],  # twmr.controllers.CONTROLLERS
        help="run this law instead of the scenario's: lqr, ismc, sta (ISMC with super-twisting"
        " switching), smc (conventional sliding mode), fuzzy (fuzzy PD, a stand-in for the "
        "paper's FTPC)",
    )
    s.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. --set plant.slope_rad=0.1 (repeatable)",
    )
    s.add_argument(
        "--robot", metavar="FILE", help="robot hardware file (same as --set robot_file=FILE)"
    )
    s.add_argument(
        "--plot", metavar="OUT.png", help="write a paper-style figure (.png, .svg or .pdf)"
    )
    s.add_argument("--csv", metavar="OUT.csv", help="write every kept tick as CSV")
    s.add_argument(
        "--setpoints",
        metavar="FILE",
        help="play this velocity-setpoint script instead of the scenario's: CSV with the header "
        "t_s,v_mps,omega_radps, or TOML [[setpoints]] (twmr.setpoints); checked before the run",
    )
    s.add_argument(
        "--every",
        type=int,
        default=1,
        metavar="N",
        help="keep one tick in N in the trace, CSV and plot (saves memory on long runs); the "
        "printed metrics still cover every tick, the scenario's figures the kept ticks",
    )
    s.set_defaults(func=cmd_sim)

    cp = sub.add_parser(
        "compare", help="one scenario under several controllers: a metrics row each, overlay plot"
    )
    cp.add_argument("scenario", help="preset name (see `twmr scenarios`) or a TOML file")
    cp.add_argument(
        "--controllers",
        default="lqr,ismc,sta,smc,fuzzy",
        help="comma-separated, from: lqr, ismc, sta, smc, fuzzy (default: all)",
    )
    cp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    cp.add_argument("--robot", metavar="FILE", help="robot hardware file")
    cp.add_argument("--plot", metavar="OUT.png", help="overlay plot (default compare-NAME.png)")
    cp.add_argument("--json", metavar="OUT.json", help="also write the rows as JSON")
    cp.add_argument("--band-m", type=float, default=0.01, help="settling band on |x - x_d| [m]")
    cp.add_argument("--no-push", action="store_true", help="skip the largest-push search (faster)")
    cp.add_argument(
        "--push-bisections", type=int, default=8, help="bisection steps of the push search"
    )
    cp.set_defaults(func=cmd_compare)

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
    v.add_argument(
        "--fd", action="store_true", help="slcan: CAN FD layout (the sensor in one FD frame)"
    )
    v.add_argument("--max-ticks", type=int)
    v.add_argument("--duration-s", type=float, help="stop after this much robot time [s]")
    v.add_argument("--idle-timeout-s", type=float, default=10.0, help="lockstep: stop when idle")
    v.add_argument(
        "--ticker",
        choices=["rust", "python"],
        default="rust",
        help="realtime: the Rust runner thread (default) or the older Python loop",
    )
    v.add_argument(
        "--rt-priority",
        type=int,
        metavar="N",
        help="realtime, Rust ticker: try SCHED_FIFO priority N (1-99) for its thread; falls "
        "back to normal scheduling when refused",
    )
    v.add_argument(
        "--lock-memory",
        action="store_true",
        help="realtime, Rust ticker: try mlockall for the run (a killed "
        "server then takes longer to close its pty)",
    )
    v.add_argument(
        "--record",
        metavar="OUT.mcap|OUT.npz",
        help="write ground truth and events here (.mcap: the run-log format; else numpy .npz)",
    )
    v.add_argument("--robot", metavar="FILE", help="robot hardware file")
    v.add_argument(
        "--on-stand",
        action="store_true",
        help="the robot on a stand: body held upright, wheels free (for twmr calibrate)",
    )
    v.add_argument(
        "--no-describe",
        action="store_true",
        help="behave as a board that leaves the DESCRIBE capability clear (nothing to "
        "describe): a host cannot check its robot file against it",
    )
    v.add_argument(
        "--reset-at-s",
        type=float,
        metavar="S",
        help="test aid: the MCU resets at robot time S [s] (a brown-out): its firmware starts "
        "again as at power-on while the robot keeps moving",
    )
    v.set_defaults(func=cmd_virtual_robot)

    pl = sub.add_parser(
        "pil",
        help="processor in the loop: the firmware on an emulated Cortex-M0 (QEMU), "
        "the plant in this process",
    )
    pl.add_argument("scenario", help="preset name or TOML file (run with DC motors, real sensors)")
    pl.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    pl.add_argument("--robot", metavar="FILE", help="robot hardware file")
    pl.add_argument("--elf", help="the firmware (default: build.sh's output, or $TWMR_PIL_ELF)")
    pl.add_argument("--failsafe", choices=["coast", "brake", "balance"], default="balance")
    pl.add_argument("--watchdog-ticks", type=int, default=50)
    pl.add_argument("--max-ticks", type=int)
    pl.add_argument("--duration-s", type=float, help="stop after this much robot time [s]")
    pl.add_argument("--idle-timeout-s", type=float, default=10.0, help="stop when idle [s]")
    pl.add_argument(
        "--record",
        metavar="OUT.mcap|OUT.npz",
        help="write ground truth and events here (.mcap: the run-log format; else numpy .npz)",
    )
    pl.add_argument(
        "--qemu-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="one more QEMU argument, repeatable; attach values that start with '-' with '=' "
        "(--qemu-arg=-plugin: benches/pil.py adds its instruction counter so)",
    )
    pl.set_defaults(func=cmd_pil)

    r = sub.add_parser(
        "run",
        help="run the host balance loop against a robot",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=RUN_EPILOG,
    )
    r.add_argument("scenario", help="preset name or TOML file: the controller and the robot model")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    r.add_argument(
        "--robot", metavar="FILE", help="robot hardware file (same as --set robot_file=FILE)"
    )
    _add_link_args(r)
    r.add_argument("--fd", action="store_true", help="CAN FD layout (the sensor in one frame)")
    r.add_argument("--can-data-bitrate", type=int, help="CAN FD data phase [bit/s]")
    r.add_argument(
        "--duration-s",
        metavar="SECONDS",
        help="armed run time [s] (default: the scenario's duration_s)",
    )
    r.add_argument(
        "--param",
        action="append",
        metavar="NAME=VALUE",
        help="set an MCU parameter before arming: tick_rate_hz, watchdog_ticks, "
        "tilt_limit_rad, duty_max, failsafe_mode (coast|brake|balance)",
    )
    r.add_argument(
        "--clear-faults",
        action="store_true",
        help="clear faults the MCU latched in an earlier run (after checking the robot)",
    )
    r.add_argument(
        "--allow-unstable-gains",
        action="store_true",
        help="arm lqr gains that do not stabilise the nominal linear model (refused otherwise)",
    )
    r.add_argument(
        "--arm-limit-rad",
        type=float,
        default=host_defaults["arm_limit_rad"],
        help="largest start lean that arms [rad] (default %(default)s)",
    )
    r.add_argument(
        "--link-timeout-ticks",
        type=int,
        default=host_defaults["link_timeout_ticks"],
        help="tick periods of silence after which the link counts as lost",
    )
    r.add_argument("--log", metavar="OUT.mcap", help="the run log (default runs/NAME-TIME.mcap)")
    r.add_argument("--no-log", action="store_true", help="do not write the MCAP log")
    r.add_argument("--record", metavar="OUT.npz", help="also write the armed ticks as .npz")
    r.add_argument(
        "--inject",
        metavar="SPEC",
        help="test aid: inject link faults on the host side, e.g. ber=1e-2,drop=0.05,seed=1 "
        "(keys ber, drop, dup, delay_ms, jitter_ms, seed)",
    )
    r.add_argument(
        "--lockstep-resend-ms",
        type=float,
        default=host_defaults["lockstep_resend_s"] * 1e3,
        help="lock-step robots: resend the last command after this silence [ms]",
    )
    r.add_argument(
        "--hello-retry-ms",
        type=float,
        default=host_defaults["hello_retry_s"] * 1e3,
        help="resend the handshake's hello after this silence [ms] (default %(default)g); "
        "raise it for a robot that boots slowly, e.g. an emulated MCU: a lock-step robot "
        "ticks once for every frame, hellos included",
    )
    r.add_argument(
        "--foxglove",
        nargs="?",
        const=8765,
        type=int,
        metavar="PORT",
        help="stream the log's channels live to Foxglove on ws://127.0.0.1:PORT (default 8765)",
    )
    r.add_argument(
        "--control-socket",
        metavar="PATH",
        help="the run's control socket for live gains (twmr tune set/get/save), mode 0600 "
        "(default $XDG_RUNTIME_DIR/twmr/NAME.sock, or /tmp/twmr-UID/NAME.sock; NAME is the "
        "log's name)",
    )
    r.add_argument(
        "--no-control-socket", action="store_true", help="no control socket (no live gains)"
    )
    drive = r.add_mutually_exclusive_group()
    drive.add_argument(
        "--teleop",
        action="store_true",
        help="drive with the terminal's keys: Up/w faster, Down/s slower or back, Left/a and "
        "Right/d turn, space stop, q end the run (see README, 'Driving the robot'); the run "
        "lasts until q or Ctrl-C unless --duration-s",
    )
    drive.add_argument(
        "--gamepad",
        nargs="?",
        const="",
        metavar="DEVICE",
        help="drive with a joystick (python-evdev, Linux: pip install 'twmr[gamepad]'): left "
        "stick speed and turn, A/cross stop; DEVICE /dev/input/eventN (default: the first "
        "gamepad found)",
    )
    drive.add_argument(
        "--setpoints",
        metavar="FILE",
        help="drive by a timed (v, omega) script (.csv or .toml; twmr.setpoints), its times "
        "counted from arming",
    )
    r.add_argument(
        "--teleop-idle-s",
        type=float,
        default=5.0,
        metavar="SECONDS",
        help="--teleop: no key for this long sets the setpoint to zero (default %(default)g; "
        "0 off)",
    )
    r.add_argument(
        "--vrobot-record",
        metavar="OUT.mcap",
        help="in-process virtual robot only: also write its ground truth (the plant's state "
        "and world pose) as a virtual-robot record (.mcap or .npz)",
    )
    r.add_argument("--test-raise-at-tick", type=int, help=argparse.SUPPRESS)
    r.set_defaults(func=cmd_run)

    lg = sub.add_parser("log", help="summarise, plot or export a run log (MCAP)")
    lsub = lg.add_subparsers(dest="what", required=True)
    li = lsub.add_parser("info", help="what happened in the run: ticks, faults, stop, timing")
    li.add_argument("file", help="a run log (.mcap), also a virtual robot's record")
    li.add_argument("--json", action="store_true", help="print the summary as JSON")
    li.set_defaults(func=cmd_log_info)
    lp = lsub.add_parser("plot", help="state, torque, sliding variable and loop timing figure")
    lp.add_argument("file", help="a run log (.mcap)")
    lp.add_argument(
        "-o",
        "--output",
        "--plot",
        dest="output",
        required=True,
        metavar="OUT.png",
        help=".png, .svg or .pdf (--plot as in twmr sim)",
    )
    lp.set_defaults(func=cmd_log_plot)
    le = lsub.add_parser("export", help="one CSV row per tick")
    le.add_argument("file", help="a run log (.mcap)")
    le.add_argument("--csv", required=True, metavar="OUT.csv", help="output file")
    le.set_defaults(func=cmd_log_export)

    rb = sub.add_parser("robot", help="the robot's MCU: parameters")
    rbsub = rb.add_subparsers(dest="what", required=True)
    rp = rbsub.add_parser("params", help="list the MCU's parameters with values and ranges")
    rp.add_argument(
        "scenario", nargs="?", default="s1", help="scenario for the link's tick rate (default s1)"
    )
    rp.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    rp.add_argument("--robot", metavar="FILE", help="robot hardware file")
    rp.add_argument(
        "--save", metavar="ROBOT.toml", help="write the values into this robot file's [mcu] table"
    )
    _add_link_args(rp)
    rp.set_defaults(func=cmd_robot_params)
    ir = sub.add_parser(
        "init-robot", help="write a commented robot hardware file to start your robot's from"
    )
    ir.add_argument("file", help="the robot file to write (.toml)")
    ir.add_argument("--force", action="store_true", help="overwrite an existing file")
    ir.set_defaults(func=cmd_init_robot)

    c = sub.add_parser(
        "calibrate",
        help="measure gyro bias, accelerometer offset, motor/encoder signs and deadband",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=CALIBRATE_EPILOG,
    )
    c.add_argument("scenario", help="preset name or TOML file: the robot's configuration")
    c.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    c.add_argument("--robot", metavar="FILE", help="robot hardware file of the robot")
    c.add_argument(
        "--write",
        metavar="FILE",
        help="write the results into this robot file (created from the robot file if absent)",
    )
    _add_link_args(c)
    c.add_argument(
        "--steps", default=",".join(STEPS), help="comma-separated, of: " + ", ".join(STEPS)
    )
    c.add_argument(
        "--wheels-turned",
        metavar="LEFT,RIGHT",
        help="which way each wheel turned in the direction step (forward|backward|still), "
        "instead of being asked",
    )
    c.add_argument(
        "--clear-faults", action="store_true", help="clear faults the MCU latched before"
    )
    c.add_argument(
        "--still-rate-std",
        type=float,
        default=0.01,
        help="largest pitch-rate std of a still robot [rad/s]",
    )
    c.add_argument(
        "--still-counts", type=int, default=20, help="largest encoder travel when still [counts]"
    )
    c.add_argument(
        "--level-limit-rad", type=float, default=0.2, help="largest pitch taken as level [rad]"
    )
    c.add_argument("--spin-duty", type=float, default=0.2, help="duty of the direction spin")
    c.add_argument("--spin-s", type=float, default=0.3, help="length of the spin [s]")
    c.add_argument("--move-counts", type=int, default=3, help="encoder counts that count as moving")
    c.add_argument("--ramp-step", type=float, default=0.005, help="deadband ramp duty step")
    c.add_argument("--ramp-dwell-s", type=float, default=0.2, help="time per ramp step [s]")
    c.add_argument("--ramp-max", type=float, default=0.5, help="highest duty of the ramp")
    c.set_defaults(func=cmd_calibrate)

    s = sub.add_parser("scenarios", help="list the shipped scenario presets, or copy one")
    s.add_argument(
        "--copy",
        nargs=2,
        metavar=("PRESET", "FILE"),
        help="write the preset's TOML to FILE, to start your own scenario from it",
    )
    s.add_argument("--force", action="store_true", help="with --copy: replace an existing FILE")
    s.set_defaults(func=cmd_scenarios)

    d = sub.add_parser("design", help="gain design")
    dsub = d.add_subparsers(dest="what", required=True)
    lq = dsub.add_parser("lqr", help="continuous-time LQR gains for the model")
    lq.add_argument(
        "--q",
        type=_floats,
        default=list(weights.PITCH_Q),
        help="diag(Q), comma-separated (a leading minus works: --q -1,0,0,0)",
    )
    lq.add_argument("--r", type=float, default=weights.PITCH_R, help="R (> 0)")
    lq.add_argument("--model", action="append", metavar="KEY=VALUE", help="model parameter")
    lq.set_defaults(func=cmd_design_lqr)
    dl = dsub.add_parser("dlqr", help="discrete-time LQR gains at the loop rate")
    dl.add_argument("--q", type=_floats, default=list(weights.PITCH_Q), help="diag(Q)")
    dl.add_argument("--r", type=float, default=weights.PITCH_R, help="R (> 0)")
    dl.add_argument(
        "--period-s", type=float, default=DESIGN_DEFAULT_PERIOD_S, help="loop period T [s]"
    )
    dl.add_argument("--model", action="append", metavar="KEY=VALUE", help="model parameter")
    dl.set_defaults(func=cmd_design_dlqr)
    pp = dsub.add_parser("place", help="state-feedback gains placing the closed-loop poles")
    pp.add_argument(
        "--poles",
        type=_pole_list,
        required=True,
        help="four poles [1/s], comma-separated, e.g. -1,-2,-0.8+0.77j,-0.8-0.77j",
    )
    pp.add_argument("--model", action="append", metavar="KEY=VALUE", help="model parameter")
    pp.set_defaults(func=cmd_design_place)
    mg = dsub.add_parser(
        "margins", help="gain, phase and delay margins of the sampled loop (broken at the input)"
    )
    mg.add_argument(
        "scenario",
        nargs="?",
        metavar="SCENARIO",
        help="a preset or a scenario TOML: the margins of its controller's gains at its period, "
        "on its design model (with --robot FILE and --set); without it, the loop of the "
        "options below",
    )
    mg.add_argument("--robot", metavar="FILE", help="with SCENARIO: robot hardware file")
    mg.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="with SCENARIO: override a key"
    )
    mg.add_argument("--gains", type=_floats, help="k (default: the LQR of --q, --r)")
    mg.add_argument("--q", type=_floats, help="diag(Q) (default 50,0.1,500,1)")
    mg.add_argument("--r", type=float, help="R (> 0; default 1)")
    mg.add_argument("--period-s", type=float, help="loop period T [s] (default 0.001)")
    mg.add_argument("--model", action="append", metavar="KEY=VALUE", help="model parameter")
    mg.set_defaults(func=cmd_design_margins)
    rh = dsub.add_parser("rho", help="ISMC switching gain from friction bounds")
    rh.add_argument("--joint-viscous", type=float, default=0.2, help="[N m s/rad]")
    rh.add_argument("--joint-coulomb", type=float, default=0.3, help="[N m]")
    rh.add_argument("--ground-viscous", type=float, default=0.0, help="[N s/m]")
    rh.add_argument("--ground-coulomb", type=float, default=0.0, help="[N]")
    rh.add_argument("--margin", type=float, default=0.1, help="[N m]")
    rh.add_argument("--model", action="append", metavar="KEY=VALUE", help="model parameter")
    rh.set_defaults(func=cmd_design_rho)

    from . import montecarlo

    montecarlo.add_parser(sub)
    from . import optimize

    optimize.add_parser(sub)

    from . import replay

    replay.add_parser(sub)
    return p


#: Options whose value is a list of numbers, which may start with a minus sign.
_NUMBER_LIST_OPTIONS = ("--q", "--gains", "--poles")
_NUMBER_LIST = re.compile(r"^-\.?\d[\d.,eEj+-]*$")


def _attach_negative_values(argv: Sequence[str]) -> list[str]:
    """``--q -50,0.1,500,1`` as ``--q=-50,0.1,500,1``: argparse reads a value that starts with
    ``-`` as an option unless it is attached with ``=``."""
    out: list[str] = []
    it = iter(argv)
    for tok in it:
        if tok == "--":
            out.append(tok)
            out.extend(it)
            break
        if tok in _NUMBER_LIST_OPTIONS:
            nxt = next(it, None)
            if nxt is not None and _NUMBER_LIST.match(nxt):
                out.append(f"{tok}={nxt}")
                continue
            out.append(tok)
            if nxt is not None:
                out.append(nxt)
            continue
        out.append(tok)
    return out


#: BLAS thread pools the ``twmr`` command runs with, unless the environment says otherwise:
#: its matrices are 4x4 and 5x5, and a pool's threads spin after each call, taking the core the
#: real-time loop (or the virtual robot beside it) needs on a 2-core robot computer.
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread() -> None:
    """Set :data:`BLAS_THREAD_VARS` to 1 where unset; effective only before numpy is imported
    in this process (``twmr`` imports it lazily, after this)."""
    import os

    for var in BLAS_THREAD_VARS:
        os.environ.setdefault(var, "1")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``twmr`` command. Returns the exit status (2 for bad input, 130 when
    interrupted)."""
    one_blas_thread()
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("twmr: interrupted", file=sys.stderr)
        return 130


def _main(argv: Sequence[str] | None) -> int:
    from . import design
    from .link import LinkError
    from .scenario import ScenarioError

    parser = build_parser()
    try:
        args = parser.parse_args(_attach_negative_values(sys.argv[1:] if argv is None else argv))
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
