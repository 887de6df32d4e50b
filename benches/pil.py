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
#: Ticks per chunk of the callers profile (the plugin's ``chunk=``): a chunk counts for a mode
#: when all its ticks are of that mode.
CHUNK_TICKS = 50
#: Rows of each callers-profile table kept in pil_results.json.
CALLERS_ROWS = 20
#: Crates whose code the callers profile names (the rest is the runtime: soft float, 64-bit
#: helpers, memcpy, core's inlined helpers).
PROJECT_CRATES = ("ismc_core", "ismc_proto", "firmware_bridge", "twmr_qemu_m0", "libm", "cobs")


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


def strip_generics(name: str) -> str:
    """A demangled Rust path without its generic arguments and trait qualifications:
    ``<firmware_bridge::firmware::Firmware<..>>::sample::<..>`` ->
    ``firmware_bridge::firmware::Firmware::sample``."""
    out, depth, i = [], 0, 0
    if name.startswith("<"):
        # <Type as Trait>::rest: keep the type's path
        d = 0
        for j, c in enumerate(name):
            d += (c == "<") - (c == ">")
            if d == 0:
                inner = name[1:j].split(" as ")[0]
                return strip_generics(inner) + strip_generics(name[j + 1 :])
    while i < len(name):
        c = name[i]
        if c == "<":
            depth += 1
        elif c == ">":
            depth -= 1
        elif depth == 0:
            out.append(c)
        i += 1
    return "".join(out).replace("::::", "::").rstrip(":")


def symbolize(elf: Path, addrs: list[int]) -> dict[int, list[str]] | None:
    """Each address's inlined-function chain, innermost first, generic arguments stripped
    (binutils' ``addr2line -i`` on the ELF's debug info; llvm-symbolizer 14 and 22 are misled
    by the compiler_builtins unit, whose dropped functions' ranges start at 0 where this
    firmware's code is); None without addr2line."""
    exe = shutil.which("addr2line")
    if exe is None:
        return None
    res = subprocess.run(
        [exe, "-e", str(elf), "-i", "-f", "-C", "-a", *(f"{a:#x}" for a in addrs)],
        capture_output=True,
        text=True,
        check=True,
    )
    out: dict[int, list[str]] = {}
    cur: list[str] = []
    lines = res.stdout.splitlines()
    k = 0
    while k < len(lines):
        ln = lines[k]
        if ln.startswith("0x"):
            cur = out.setdefault(int(ln, 16), [])
            k += 1
            continue
        cur.append(strip_generics(ln))
        k += 2  # the function, then its file:line
    return out


def is_runtime(symbol: str) -> bool:
    """A function of the compiler's runtime (soft float, 64-bit helpers, memcpy, panics),
    m0-float's soft float (which replaces compiler-builtins' ``__aeabi_d*``) included."""
    return symbol.startswith(("__", "compiler_builtins::", "core::", "m0_float::", "$"))


def per_tick(
    t: dict[str, list[int]], calls: dict[str, dict[str, int]], ticks: int
) -> list[dict[str, Any]]:
    """Rows of a callers-profile table, per tick, the costliest first."""
    ranked = sorted(t.items(), key=lambda kv: -kv[1][1])
    return [
        {
            "name": k,
            "instructions": v[0] / ticks,
            "cycles": v[1] / ticks,
            "runtime_instructions": v[2] / ticks,
            "runtime_calls": {
                f: n / ticks for f, n in sorted(calls.get(k, {}).items(), key=lambda kv: -kv[1])
            },
        }
        for k, v in ranked
    ]


def callers_profile(
    path: Path, elf: Path, funcs: list[tuple[int, int, str]], mode_of_tick: np.ndarray
) -> dict[str, Any]:
    """The plugin's callers profile (``callers=``) per mode: for the chunks all of whose ticks
    are of one mode, per tick, the instructions and cycles by phase of ``Firmware::tick`` (the
    function ``tick`` called, as inlined) and by owner (the innermost project function, its
    runtime calls included), and the runtime calls each owner makes (soft-float operations,
    64-bit helpers) per tick."""
    import bisect

    starts = [f[0] for f in funcs]

    def func_of(addr: int) -> tuple[int, str]:
        k = bisect.bisect_right(starts, addr) - 1
        if k >= 0 and addr < funcs[k][0] + max(funcs[k][1], 1):
            return funcs[k][0], funcs[k][2]
        return -1, "?"

    rows = []
    for line in path.read_text().splitlines():
        f = line.split()
        chunk, block = int(f[0]), int(f[1], 16)
        insns, cyc, execs, taken = (int(v) for v in f[2:6])
        rets = [int(v, 16) for v in f[6:] if int(v, 16)]
        rows.append((chunk, block, insns * execs, cyc * execs + taken, execs, rets))
    # a chunk's mode, or None when its ticks are of more than one mode
    n_chunks = (len(mode_of_tick) + CHUNK_TICKS - 1) // CHUNK_TICKS
    chunk_mode: list[str | None] = []
    for k in range(n_chunks):
        modes = set(mode_of_tick[k * CHUNK_TICKS : (k + 1) * CHUNK_TICKS].tolist())
        full = (k + 1) * CHUNK_TICKS <= len(mode_of_tick)
        chunk_mode.append(modes.pop() if len(modes) == 1 and full else None)
    # the address each row is charged to: the block itself, or the innermost call site (a
    # return address - 2, inside the BL or BLX) in project code when the block is the runtime's
    sites: set[int] = set()
    for _c, block, _i, _cy, _e, rets in rows:
        sites.add(block)
        sites.update(r - 2 for r in rets)
    chains = symbolize(elf, sorted(sites))
    if chains is None:
        return {"skipped": "no addr2line (binutils) to read the ELF's debug info"}

    def frames(block: int, rets: list[int]) -> list[str]:
        out = list(chains.get(block, []))
        for r in rets:
            out += chains.get(r - 2, [])
        return out

    def project(name: str) -> bool:
        return name.startswith(PROJECT_CRATES)

    def phase_of(fr: list[str]) -> str:
        tick = "firmware_bridge::firmware::Firmware::tick"
        if tick in fr:
            i = fr.index(tick)
            inner = [x for x in fr[:i] if x.startswith("firmware_bridge::firmware::Firmware::")]
            return inner[-1] if inner else tick + " (own code)"
        return next((x for x in fr if project(x)), fr[0] if fr else "?")

    res: dict[str, Any] = {"chunk_ticks": CHUNK_TICKS}
    for mode in ("relay", "failsafe", "disarmed"):
        ticks = sum(CHUNK_TICKS for m in chunk_mode if m == mode)
        if ticks == 0:
            continue
        by_phase: dict[str, list[int]] = {}
        by_owner: dict[str, list[int]] = {}
        calls: dict[str, dict[str, int]] = {}
        # per runtime routine called from project code: [calls, instructions, cycles], its
        # callees (soft float's 64-bit helpers) included
        routines: dict[str, list[int]] = {}
        for chunk, block, ins, cyc, execs, rets in rows:
            if chunk >= len(chunk_mode) or chunk_mode[chunk] != mode:
                continue
            fr = frames(block, rets)
            owner = next((x for x in fr if project(x)), func_of(block)[1])
            phase = phase_of(fr)
            for table, key in ((by_phase, phase), (by_owner, owner)):
                acc = table.setdefault(key, [0, 0, 0])
                acc[0] += ins
                acc[1] += cyc
                if is_runtime(func_of(block)[1]):
                    acc[2] += ins
            # a call from project code into the runtime: the runtime function's first block,
            # its return address in a project function
            start, name = func_of(block)
            if block == start and is_runtime(name) and rets and not is_runtime(func_of(rets[0])[1]):
                per = calls.setdefault(owner, {})
                per[name] = per.get(name, 0) + execs
                routines.setdefault(name, [0, 0, 0])[0] += execs
            # the runtime routine this block runs in, as project code called it: the
            # outermost of the runtime functions on the stack before the first project one
            chain = [func_of(block)[1]] + [func_of(r - 2)[1] for r in rets]
            if is_runtime(chain[0]):
                entry = chain[0]
                for f in chain[1:]:
                    if not is_runtime(f):
                        break
                    entry = f
                acc = routines.setdefault(entry, [0, 0, 0])
                acc[1] += ins
                acc[2] += cyc

        res[mode] = {
            "ticks": ticks,
            "by_phase": per_tick(by_phase, calls, ticks),
            "by_owner": per_tick(by_owner, calls, ticks),
        }
        res[mode]["routines"] = [
            {
                "name": k,
                "calls_per_tick": v[0] / ticks,
                "cycles_per_tick": v[2] / ticks,
                "instructions_per_call": v[1] / v[0] if v[0] else None,
                "cycles_per_call": v[2] / v[0] if v[0] else None,
            }
            for k, v in sorted(routines.items(), key=lambda kv: -kv[1][2])
        ]
        # runtime calls by phase as well
        res[mode]["by_phase"] = [
            {k: v for k, v in row.items() if k != "runtime_calls"} for row in res[mode]["by_phase"]
        ]
    return res


def short(name: str) -> str:
    """A function's path without its crate's module path: ``Estimator::update``."""
    parts = name.split("::")
    for i, p in enumerate(parts):
        if p[:1].isupper():
            return "::".join(parts[i:])
    return "::".join(parts[-2:])


def callers_markdown(cp: dict[str, Any], top: int = 14) -> list[str]:
    """The callers profile as Markdown tables (per mode: by phase, then by owner)."""
    if "skipped" in cp:
        return ["", f"Callers profile skipped: {cp['skipped']}."]
    out: list[str] = []
    labels = {"relay": "relay", "failsafe": "balance failsafe", "disarmed": "disarmed"}
    for mode, label in labels.items():
        m = cp.get(mode)
        if not m:
            continue
        out += [
            "",
            f"{label}, per tick, by what `Firmware::tick` was doing (mean over {m['ticks']} "
            f"ticks, in chunks of {cp['chunk_ticks']} ticks of this mode only):",
            "",
            "| phase | instructions | M0+ cycles | of which runtime (soft float, helpers) |",
            "|---|---:|---:|---:|",
        ]
        for r in m["by_phase"][:top]:
            out.append(
                f"| `{short(r['name'])}` | {r['instructions']:,.0f} | {r['cycles']:,.0f} | "
                f"{r['runtime_instructions']:,.0f} |"
            )
        out += [
            "",
            f"{label}, per tick, by the innermost project function (its runtime calls "
            "included), with the runtime calls it makes per tick:",
            "",
            "| function | instructions | M0+ cycles | runtime calls per tick |",
            "|---|---:|---:|---|",
        ]
        for r in m["by_owner"][:top]:
            rc = ", ".join(
                f"{k.removeprefix('__aeabi_')} {v:.1f}"
                for k, v in list(r["runtime_calls"].items())[:8]
            )
            out.append(
                f"| `{short(r['name'])}` | {r['instructions']:,.0f} | {r['cycles']:,.0f} | {rc} |"
            )
        out += [
            "",
            f"{label}, per tick, the runtime routines project code called (soft float, 64-bit "
            "and division helpers), each with what it calls:",
            "",
            "| routine | calls | M0+ cycles | cycles per call | instructions per call |",
            "|---|---:|---:|---:|---:|",
        ]
        for r in m["routines"][:top]:
            if r["cycles_per_call"] is None:
                continue
            out.append(
                f"| `{r['name']}` | {r['calls_per_tick']:.1f} | {r['cycles_per_tick']:,.0f} | "
                f"{r['cycles_per_call']:,.0f} | {r['instructions_per_call']:,.0f} |"
            )
    return out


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
        self.callers = tmp / f"{tag}.callers"
        self.record = tmp / f"{tag}.npz"
        cmd = [sys.executable, "-m", "twmr.cli", "pil", name, *sets]
        cmd += ["--qemu-arg=-plugin"]
        cmd += [
            f"--qemu-arg={plugin},out={self.counts},profile={self.profile},"
            f"callers={self.callers},chunk={CHUNK_TICKS}"
        ]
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


def mode_labels(counts: np.ndarray, rec: dict[str, Any]) -> np.ndarray:
    """Each tick's mode as :func:`classify` sees it (``"other"``: a failsafe that is not
    balancing, e.g. done), for the callers profile's chunks."""
    n = min(len(counts), len(rec["status"]))
    st = rec["status"][:n]
    armed = (st & protocol.ARMED) != 0
    failsafe = (st & protocol.FAILSAFE_ACTIVE) != 0
    balancing = (st & protocol.FALLBACK_BALANCING) != 0
    out = np.full(n, "other", dtype=object)
    out[armed & ~failsafe] = "relay"
    out[balancing] = "failsafe"
    out[~armed & ~failsafe] = "disarmed"
    return out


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


Run = tuple[dict[str, np.ndarray], Path, Path, np.ndarray]


def run_relay(tmp: Path, plugin: str, seconds: float) -> Run:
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
    return classify(counts, rec), server.profile, server.callers, mode_labels(counts, rec)


def run_failsafe(tmp: Path, plugin: str, silent_ticks: int) -> Run:
    upright = "plant.initial_state=[0.0, 0.0, 0.0, 0.0]"
    sc = scenario.robot_scenario(scenario.load("s1", [upright]))
    server = PilServer(tmp, "s1", ["--set", upright], plugin, "failsafe")
    pil.send_lockstep(
        server.device, pil.silent_host_frames(sc, armed_ticks=200, silent_ticks=silent_ticks)
    )
    counts, rec = server.stop()
    return classify(counts, rec), server.profile, server.callers, mode_labels(counts, rec)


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
    if "callers" in res:
        out += callers_markdown(res["callers"])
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
            relay, relay_prof, relay_callers, relay_modes = run_relay(tmp, plugin, seconds)
            print(f"balance failsafe: {silent} silent ticks ...", flush=True)
            fs, fs_prof, fs_callers, fs_modes = run_failsafe(tmp, plugin, silent)
            res["profile"] = {
                "relay_run": profile(relay_prof, funcs),
                "failsafe_run": profile(fs_prof, funcs),
            }
            print("callers profile ...", flush=True)
            # relay and disarmed from the relay run, the failsafe from the failsafe run
            cr = callers_profile(relay_callers, elf, funcs, relay_modes)
            cf = callers_profile(fs_callers, elf, funcs, fs_modes)
            for part in (cr, cf):
                for m in ("relay", "failsafe", "disarmed"):
                    for table in ("by_phase", "by_owner", "routines"):
                        if m in part:
                            part[m][table] = part[m][table][:CALLERS_ROWS]
            res["callers"] = {
                "chunk_ticks": CHUNK_TICKS,
                **{k: v for k, v in cr.items() if k in ("relay", "disarmed", "skipped")},
                **{k: v for k, v in cf.items() if k in ("failsafe", "skipped")},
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
