#!/usr/bin/env python3
"""twmr processor-in-the-loop benchmark: the firmware's cost per tick on the emulated core.

    python benches/pil.py [--quick] [--out-dir DIR]

Runs the board port ``firmware-bridge/boards/qemu-m0`` (built by
``firmware-bridge/boards/build.sh``) under ``twmr pil`` with a QEMU TCG plugin
(``benches/qemu_m0_cycles.c``, compiled here with the system's C compiler) that counts, for
every call of ``Firmware::tick``, the instructions the emulated Cortex-M0 executed and an
estimate of the cycles a Cortex-M0+ (the RP2040's core) needs for them. Two lock-step runs:

- **relay**: ``twmr run s1`` against the PIL robot: armed, the MCU following the host's
  commands (and running its estimator, its limits and the protocol);
- **balance failsafe**: a scripted host arms the robot, then sends only heartbeats: after the
  watchdog the MCU runs the core's ``BalanceLoop`` itself (estimator, LQR, drive mapping in
  f64 soft float), brings the robot to rest and disarms.

Each tick is classed by the firmware's status bits in the plant's record. The budget is 25 %
of a 125 MHz RP2040 at 1 kHz: 31 250 cycles a tick, checked against the worst (largest)
tick of the worst mode. Instruction counts are exact and deterministic (lock-step); the cycle
figure is a model (the plugin's header says which), not a measurement.

Writes ``pil_results.json`` and ``PIL_RESULTS.md`` to ``--out-dir`` (default ``benches/``).
Exits 0 without figures (and says why) when QEMU, the ELF or a C compiler is missing.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import platform
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "python"))

from twmr import pil, protocol, scenario, vrobot  # noqa: E402

PLUGIN_SRC = Path(__file__).resolve().parent / "qemu_m0_cycles.c"
#: 25 % of a 125 MHz RP2040 at 1 kHz.
CLOCK_HZ = 125e6
TICK_HZ = 1000.0
BUDGET_CYCLES = 0.25 * CLOCK_HZ / TICK_HZ
MARKS = ("pil_tick_begin", "pil_tick_end")


def elf_functions(elf: bytes) -> list[tuple[int, int, str]]:
    """``(address, size, name)`` of every function symbol of a 32-bit little-endian ELF, sorted,
    the Thumb bit cleared (the address of the first instruction)."""
    (shoff,) = struct.unpack_from("<I", elf, 0x20)
    shentsize, shnum = struct.unpack_from("<HH", elf, 0x2E)
    heads = [struct.unpack_from("<IIIIIIIIII", elf, shoff + i * shentsize) for i in range(shnum)]
    out = []
    for h in heads:
        if h[1] != 2:  # SHT_SYMTAB
            continue
        strtab = heads[h[6]]
        strings = elf[strtab[4] : strtab[4] + strtab[5]]
        for off in range(h[4], h[4] + h[5], 16):
            name_off, value, size, info, _other, _shndx = struct.unpack_from("<IIIBBH", elf, off)
            if info & 0xF == 2:  # STT_FUNC
                name = strings[name_off : strings.index(b"\0", name_off)].decode()
                out.append((value & ~1, size, demangle(name)))
    return sorted(out)


def demangle(name: str) -> str:
    """A Rust symbol's identifiers joined by ``::`` (legacy ``_ZN..E`` and v0 ``_R..``
    manglings, read only far enough to find the identifiers, crate hashes skipped): enough
    to tell functions apart in the profile. Other names as they are."""
    if name.startswith("_ZN"):
        body, i = name[3:-1], 0
    elif name.startswith("_R"):
        body, i = name[2:], 0
    else:
        return name
    parts = []
    while i < len(body):
        c = body[i]
        if (c == "s" and body[i - 1 : i] in ("C", "M", "X", "Y")) or c == "B":
            i = body.index("_", i) + 1  # a disambiguator s<base62>_ or a back-reference B<base62>_
        elif c.isdigit():
            j = i
            while j < len(body) and body[j].isdigit():
                j += 1
            n = int(body[i:j])
            if name.startswith("_R") and body[j : j + 1] == "_":
                j += 1  # v0 separates an identifier that starts with _ or a digit by a _
            if n:
                parts.append(body[j : j + n])
            i = j + n
        else:
            i += 1
    if parts and len(parts[-1]) == 17 and parts[-1].startswith("h"):
        parts.pop()  # the legacy hash
    return "::".join(parts) or name


def marks_of(funcs: list[tuple[int, int, str]]) -> dict[str, int]:
    out = {name: addr for addr, _size, name in funcs if name in MARKS}
    missing = [n for n in MARKS if n not in out]
    if missing:
        raise SystemExit(f"the ELF has no symbol {', '.join(missing)}: rebuild it")
    return out


def profile(path: Path, funcs: list[tuple[int, int, str]], top: int = 12) -> list[list[Any]]:
    """The plugin's per-block counts summed by function: ``[name, share of the instructions
    in ticks]``, the largest ``top``."""
    import bisect

    starts = [f[0] for f in funcs]
    by: dict[str, int] = {}
    for line in path.read_text().splitlines():
        addr_s, n_s, execs_s = line.split()
        addr, n = int(addr_s, 16), int(n_s) * int(execs_s)
        k = bisect.bisect_right(starts, addr) - 1
        name = funcs[k][2] if k >= 0 and addr < funcs[k][0] + max(funcs[k][1], 1) else "?"
        by[name] = by.get(name, 0) + n
    total = sum(by.values()) or 1
    ranked = sorted(by.items(), key=lambda kv: -kv[1])[:top]
    return [[name, round(v / total, 4)] for name, v in ranked]


def build_plugin(tmp: Path) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise pil.PilError("no C compiler (cc) to build the QEMU plugin: apt-get install gcc")
    lib = tmp / "libm0cycles.so"
    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(lib), str(PLUGIN_SRC)], check=True)
    return lib


class PilServer:
    """``twmr pil`` in a subprocess with the counting plugin."""

    def __init__(self, tmp: Path, name: str, sets: list[str], plugin: str, tag: str) -> None:
        self.counts = tmp / f"{tag}.txt"
        self.profile = tmp / f"{tag}.profile"
        self.record = tmp / f"{tag}.npz"
        cmd = [sys.executable, "-m", "twmr.cli", "pil", name, *sets]
        cmd += ["--qemu-arg=-plugin"]
        cmd += [f"--qemu-arg={plugin},out={self.counts},profile={self.profile}"]
        cmd += ["--record", str(self.record)]
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True
        )
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline().split()
        if len(line) != 2:
            raise SystemExit(
                f"twmr pil did not start: {self.proc.stderr.read() if self.proc.stderr else ''}"
            )
        self.device = line[1]

    def stop(self) -> tuple[np.ndarray, dict[str, Any]]:
        """Per-tick ``(instructions, cycles)`` and the plant's record."""
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=60)
        rec = vrobot.read_record(self.record)
        rows = [ln.split() for ln in self.counts.read_text().splitlines() if ln.strip()]
        return np.asarray(rows, dtype=np.int64).reshape(-1, 2), rec


def classify(counts: np.ndarray, rec: dict[str, Any]) -> dict[str, np.ndarray]:
    """The ticks of each mode, by the firmware's status after the tick (the plant's record has
    one row per tick the MCU ran, in order, as the plugin has one line per tick)."""
    n = min(len(counts), len(rec["status"]))
    st = rec["status"][:n]
    c = counts[:n]
    armed = (st & protocol.ARMED) != 0
    failsafe = (st & protocol.FAILSAFE_ACTIVE) != 0
    balancing = (st & protocol.FALLBACK_BALANCING) != 0
    return {
        "relay": c[armed & ~failsafe],
        "failsafe": c[balancing],
        "disarmed": c[~armed & ~failsafe],
    }


def summary(c: np.ndarray) -> dict[str, Any]:
    if len(c) == 0:
        return {"ticks": 0}
    out: dict[str, Any] = {"ticks": int(len(c))}
    for i, what in enumerate(("instructions", "cycles")):
        v = c[:, i]
        out[what] = {
            "median": float(np.median(v)),
            "p99": float(np.percentile(v, 99)),
            "max": int(v.max()),
            "min": int(v.min()),
        }
    return out


def run_relay(tmp: Path, plugin: str, seconds: float) -> tuple[dict[str, np.ndarray], Path]:
    server = PilServer(tmp, "s1", [], plugin, "relay")
    run = subprocess.run(
        [sys.executable, "-m", "twmr.cli", "run", "s1", "--serial", server.device]
        + ["--duration-s", str(seconds), "--no-log", "--lockstep-resend-ms", "1000"],
        capture_output=True,
        text=True,
        timeout=600,
        stdin=subprocess.DEVNULL,
    )
    counts, rec = server.stop()
    if run.returncode != 0:
        raise SystemExit(f"twmr run against the PIL robot failed: {run.stderr[-2000:]}")
    return classify(counts, rec), server.profile


def run_failsafe(tmp: Path, plugin: str, silent_ticks: int) -> tuple[dict[str, np.ndarray], Path]:
    upright = "plant.initial_state=[0.0, 0.0, 0.0, 0.0]"
    sc = scenario.robot_scenario(scenario.load("s1", [upright]))
    server = PilServer(tmp, "s1", ["--set", upright], plugin, "failsafe")
    pil.send_lockstep(
        server.device, pil.silent_host_frames(sc, armed_ticks=200, silent_ticks=silent_ticks)
    )
    counts, rec = server.stop()
    return classify(counts, rec), server.profile


def rows_of(res: dict[str, Any]) -> list[list[str]]:
    rows = []
    for mode, label in (
        ("relay", "relay (armed, host commands)"),
        ("failsafe", "balance failsafe"),
    ):
        s = res["modes"][mode]
        if not s.get("ticks"):
            continue
        i, c = s["instructions"], s["cycles"]
        ratio = c["max"] / BUDGET_CYCLES
        rows.append(
            [
                f"{label}: instructions per tick ({s['ticks']} ticks)",
                f"{i['median']:,.0f}",
                f"{i['p99']:,.0f}",
                f"instructions (max {i['max']:,})",
                "reported",
                "",
            ]
        )
        rows.append(
            [
                f"{label}: M0+ cycles per tick (model)",
                f"{c['median']:,.0f}",
                f"{c['p99']:,.0f}",
                f"cycles (max {c['max']:,} = {c['max'] / CLOCK_HZ * 1e6:.0f} us at 125 MHz)",
                f"max <= {BUDGET_CYCLES:,.0f} (25 % at 1 kHz): {ratio:.2f} of it",
                "PASS" if ratio <= 1.0 else "FAIL",
            ]
        )
    d = res["modes"]["disarmed"]
    if d.get("ticks"):
        rows.append(
            [
                f"disarmed (handshake, calibration): instructions per tick ({d['ticks']} ticks)",
                f"{d['instructions']['median']:,.0f}",
                f"{d['instructions']['p99']:,.0f}",
                "instructions",
                "reported",
                "",
            ]
        )
    return rows


def markdown(res: dict[str, Any], rows: list[list[str]]) -> str:
    out = [
        "# twmr processor-in-the-loop benchmark results",
        "",
        f"Run {res['started']} on {res['machine']['platform']}, {res['qemu']}, "
        f"{'quick' if res['quick'] else 'full'} mode, {res['wall_s']:.0f} s. The firmware is "
        "the qemu-m0 board port (thumbv6m-none-eabi, release) on QEMU's Cortex-M0; per tick, "
        "the instructions from the entry of `pil_tick_begin` to the entry of `pil_tick_end` "
        "(`Firmware::tick` and its board reads), counted by `benches/qemu_m0_cycles.c`, and "
        "the Cortex-M0+ cycles the plugin's table gives for them (zero wait states, "
        "single-cycle multiplier; a model, not a measurement). Budget: 25 % of a 125 MHz "
        f"RP2040 at 1 kHz, {BUDGET_CYCLES:,.0f} cycles a tick, against the largest tick. See "
        '`benches/README.md`, "PIL benchmark".',
        "",
        "| figure | median | p99 | unit | target | |",
        "|---|---:|---:|---|---|---|",
    ]
    out += [f"| {' | '.join(r)} |" for r in rows]
    for run, label in (("relay_run", "the relay run"), ("failsafe_run", "the failsafe run")):
        out += ["", f"Where the instructions of {label}'s ticks go (share, largest first):", ""]
        out += [f"- {share * 100:.1f} % `{name}`" for name, share in res["profile"][run]]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--quick", action="store_true", help="shorter runs (about 15 s)")
    p.add_argument("--out-dir", type=Path, default=ROOT / "benches")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    res: dict[str, Any] = {
        "started": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "quick": args.quick,
        "machine": {"platform": platform.platform(), "python": platform.python_version()},
        "budget_cycles": BUDGET_CYCLES,
    }
    try:
        elf = pil.check_elf(None)
        qemu = pil.find_qemu()
        with tempfile.TemporaryDirectory(prefix="twmr-pil-bench-") as tmp_s:
            tmp = Path(tmp_s)
            lib = build_plugin(tmp)
            funcs = elf_functions(elf.read_bytes())
            marks = marks_of(funcs)
            plugin = f"{lib},begin={marks[MARKS[0]]:#x},end={marks[MARKS[1]]:#x}"
            res["qemu"] = subprocess.run(
                [qemu, "--version"], capture_output=True, text=True
            ).stdout.splitlines()[0]
            res["elf"] = str(elf)
            res["marks"] = {k: f"{v:#x}" for k, v in marks.items()}
            seconds, silent = (1.0, 800) if args.quick else (5.0, 1500)
            print(f"relay: twmr run s1 for {seconds:.0f} s against the PIL robot ...", flush=True)
            relay, relay_prof = run_relay(tmp, plugin, seconds)
            print(f"balance failsafe: {silent} silent ticks ...", flush=True)
            fs, fs_prof = run_failsafe(tmp, plugin, silent)
            res["profile"] = {
                "relay_run": profile(relay_prof, funcs),
                "failsafe_run": profile(fs_prof, funcs),
            }
    except pil.PilError as e:
        print(f"PIL benchmark skipped: {e}", flush=True)
        res["skipped"] = str(e)
        res["table"] = []
        args.out_dir.mkdir(parents=True, exist_ok=True)
        (args.out_dir / "pil_results.json").write_text(json.dumps(res, indent=2) + "\n")
        return 0
    disarmed = np.concatenate([relay["disarmed"], fs["disarmed"]])
    res["modes"] = {
        "relay": summary(relay["relay"]),
        "failsafe": summary(fs["failsafe"]),
        "disarmed": summary(disarmed),
    }
    res["wall_s"] = time.perf_counter() - t0
    rows = rows_of(res)
    res["table"] = rows
    for r in rows:
        print("  ".join(r))
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "pil_results.json").write_text(json.dumps(res, indent=2) + "\n")
    (args.out_dir / "PIL_RESULTS.md").write_text(markdown(res, rows))
    print(f"wrote {args.out_dir / 'pil_results.json'} and PIL_RESULTS.md ({res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
