"""One home for where the robot is: ``twmr.link.messages`` reads the link arguments, checks
them, and opens the message link or the field-host port every command uses."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from twmr import cli, host, scenario
from twmr.link import LinkError, open_pty
from twmr.link.faults import FaultSpec, FaultyTransport
from twmr.link.messages import (
    InProcessLink,
    LinkArgs,
    SerialMessageLink,
    open_link,
    open_port,
)


@pytest.fixture(scope="module")
def sc() -> scenario.Scenario:
    return scenario.robot_scenario(scenario.load("s1"))


def test_link_args_of_every_command_come_from_one_place() -> None:
    """Left out, an option has the one default LinkArgs holds, whichever command reads it."""
    parser = cli.build_parser()
    for argv in (["run", "s1"], ["calibrate", "s1"], ["robot", "params"]):
        where = LinkArgs.from_args(parser.parse_args(argv))
        assert where == LinkArgs()
        assert (where.kind, where.device) == ("in-process", "in-process")
    where = LinkArgs.from_args(
        parser.parse_args(["run", "s1", "--slcan", "/dev/x", "--can-base-id", "0x200", "--fd"])
    )
    assert where == LinkArgs(slcan="/dev/x", can_base_id=0x200, fd=True)
    assert (where.kind, where.device) == ("slcan", "/dev/x")
    where = LinkArgs.from_args(parser.parse_args(["calibrate", "s1", "--serial", "/dev/y"]))
    assert (where.kind, where.device, where.baud) == ("serial", "/dev/y", 921_600)
    with pytest.raises(ValueError, match="not both"):
        LinkArgs(serial="/dev/y", slcan="/dev/x")


@pytest.mark.parametrize(
    "link",
    [
        ["--slcan", "/dev/null", "--can-base-id", "0x105"],
        ["--slcan", "/dev/null", "--can-bitrate", "125000"],
        ["--serial", "/dev/null", "--baud", "115200"],
    ],
)
def test_run_and_calibrate_refuse_bad_link_arguments_alike(
    link: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same check, so the same one-line refusal, exit 2, before a byte goes out."""
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        errors = []
        for command in (["run", "s1", "--no-log"], ["calibrate", "s1", "--steps", "imu"]):
            assert cli.main([*command, *link]) == 2
            errors.append(capsys.readouterr().err)
    finally:
        os.chdir(cwd)
    assert errors[0] == errors[1]
    assert errors[0].startswith("twmr: error: ") and len(errors[0].splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_without_a_device_both_open_an_in_process_robot(sc: scenario.Scenario) -> None:
    with open_port(LinkArgs(), sc) as opened:
        assert isinstance(opened.link, host.InProcessPort)
        assert opened.link.robot is opened.robot and opened.robot is not None
        assert (opened.kind, opened.device, opened.lock) == ("in-process", "in-process", None)
    with open_link(LinkArgs(), sc, on_stand=True) as link:
        assert isinstance(link.link, InProcessLink)
        assert link.link.robot is link.robot and link.lock is None


def test_a_device_is_locked_until_its_link_is_closed(sc: scenario.Scenario) -> None:
    with open_pty() as pty:
        where = LinkArgs(serial=pty.device)
        with open_link(where, sc) as opened:
            assert isinstance(opened.link, SerialMessageLink)
            assert opened.lock is not None and (opened.kind, opened.device) == (
                "serial",
                pty.device,
            )
            with pytest.raises(host.PortBusyError, match=f"by process {os.getpid()}"):
                open_port(where, sc)
        with open_port(where, sc) as port:  # released: it opens again
            assert isinstance(port.link, host.SerialPort) and port.injector is None


def test_a_fault_injector_sits_between_the_port_and_the_device(sc: scenario.Scenario) -> None:
    with (
        open_pty() as pty,
        open_port(LinkArgs(serial=pty.device), sc, FaultSpec.parse("drop=0.5,seed=3")) as opened,
    ):
        assert isinstance(opened.injector, FaultyTransport)
        assert isinstance(opened.link, host.SerialPort)
        assert opened.link.transport is opened.injector


@pytest.mark.parametrize("kind", ["serial", "slcan"])
def test_a_device_that_does_not_open_leaves_no_lock(
    kind: str, sc: scenario.Scenario, tmp_path: Path
) -> None:
    """A plain file can be locked but is no serial port or CAN adapter: the open fails with
    a LinkError, and the lock taken first is released."""
    device = tmp_path / "not-a-tty"
    device.write_text("")
    where = LinkArgs(**{kind: str(device)})
    for opener in (open_link, open_port):
        with pytest.raises(LinkError, match="cannot open"):
            opener(where, sc)
        host.PortLock(str(device)).release()  # not busy


def test_the_lock_holder_is_found_from_its_open_files_too() -> None:
    """The fallback behind ``/proc/locks``: of two other processes with the pty open, the one
    holding the flock is named, and the one that only has it open is not."""
    with open_pty() as pty:
        holder_code = (
            "import fcntl, os, sys, time\n"
            f"fd = os.open({pty.device!r}, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)\n"
            "if sys.argv[1] == 'lock':\n"
            "    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)\n"
            "print('ready', flush=True)\n"
            "time.sleep(60)\n"
        )
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", holder_code, what], stdout=subprocess.PIPE, text=True
            )
            for what in ("open", "lock")
        ]
        try:
            for p in procs:
                assert p.stdout is not None and p.stdout.readline() == "ready\n"
            st = os.stat(pty.device)
            assert host._flock_holder_by_fdinfo(st.st_dev, st.st_ino) == procs[1].pid
            with pytest.raises(host.PortBusyError, match=f"by process {procs[1].pid}"):
                host.PortLock(pty.device)
            procs[1].kill()
            procs[1].wait()
            assert host._flock_holder_by_fdinfo(st.st_dev, st.st_ino) is None
        finally:
            for p in procs:
                p.kill()
                p.wait()
