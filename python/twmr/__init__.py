"""twmr: a real-time controller host for two-wheeled self-balancing robots.

The integral sliding-mode controller (ISMC) with an LQR nominal law of Xu, Guo & Lee
(IEEE Trans. Ind. Electron. 61(7), 2014), in a ``no_std`` Rust core, with a software-in-the-loop
plant, gain design and tuning from Python, and a command-line tool.

Modules
-------
design
    LQR gains, switching gain from friction bounds, lean compensation (scipy).
scenario
    TOML scenarios and presets S1-S9.
sim
    ``run(scenario) -> Trace``: a whole closed loop in Rust.
plot
    Paper-style figures.
protocol
    The wire protocol's facts (bits, parameters and their ranges, faults, frame lengths), read
    from the Rust protocol crate; parameter value encoding with the firmware's range checks.
runtime
    The host side of the robot link: ``Host`` over serial, CAN or an in-process robot.
vrobot
    The virtual robot server (firmware + SIL plant on a pseudo-terminal).
runlog
    MCAP run logs (``docs/LOG_FORMAT.md``): read (also after a kill), summarise, plot, export.
tune
    Live gains of a running ``twmr run``: ``connect() -> TuneClient`` (``get``, ``set``,
    ``save``), the checks an update must pass, and ``twmr tune set|get|save``.
control_socket
    The running host's control socket (``docs/CONTROL_SOCKET.md``): a 0600 Unix socket of
    line-delimited JSON with a registry of operations.
link
    Transports: ptys, pyserial, an slcan adapter, python-can, link budgets, a ticker; the
    message links and the one place that opens a link to a robot (``link.messages``).
errors
    :class:`TwmrError`, the root of every twmr exception (also ``twmr.TwmrError``).
"""

from __future__ import annotations

from .errors import TwmrError

__version__ = "0.1.0"

__all__ = ["TwmrError", "__version__"]
