"""Robot hardware files: the schema every robot file is checked against, the commented template
``twmr init-robot`` writes, and the conservative text edit ``twmr calibrate --write`` makes.

A robot file is a TOML file of tables (``[motor]``, ``[encoder]``, ``[imu]``, ``[battery]``,
``[driver]``, and the optional ``[chassis]``, ``[drive_limits]``, ``[mcu]``: the MCU's
parameters, and ``[controller]``: gains tuned live on this robot, which ``twmr tune save`` writes
and every scenario that runs the robot uses), SI units throughout; the default robot is
``twmr/robots/default.toml``. The
same file describes the robot to the host (estimator, torque-to-duty mapping) and, in
simulation, the simulated robot. Errors name the file, the key and what is allowed.
"""

from __future__ import annotations

import datetime
import math
import re
import textwrap
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ._files import atomic_output
from ._tomllib import tomllib
from .errors import SourcedValueError

PACKAGE_DIR = Path(__file__).resolve().parent
ROBOT_DIR = PACKAGE_DIR / "robots"
#: The default robot: what a scenario without ``robot_file`` runs, and what ``twmr init-robot``
#: writes a commented copy of.
DEFAULT_ROBOT = ROBOT_DIR / "default.toml"

Value = int | float
#: A value a robot file may hold: a number, or a row of 4 (``[controller]``'s ``gains``, ``s``).
TomlValue = int | float | list[float]


class RobotFileError(SourcedValueError):
    """A robot file (or an override of one) could not be used (see
    :class:`twmr.errors.SourcedValueError`)."""


@dataclass(frozen=True)
class Key:
    """One key of the robot-file schema.

    Attributes
    ----------
    unit : str
        SI unit (``1`` for a ratio).
    what : str
        What the value is, and who uses it.
    allowed : str
        What is allowed, as the error message says it.
    check : callable
        True when a number is allowed.
    kind : {"float", "int", "sign", "vec4"}
        Floats accept TOML integers; ``int`` wants a whole number; ``sign`` is 1 or -1;
        ``vec4`` is an array of 4 finite numbers (``check`` is not used).
    default : int or float, optional
        For keys added after the first robot files: the value a file without it gets (today's
        behaviour). Keys without a default are required.
    calibrated : bool
        ``twmr calibrate`` measures it.
    """

    unit: str
    what: str
    allowed: str
    check: Callable[[float], bool]
    kind: str = "float"
    default: Value | None = None
    calibrated: bool = False


def _positive(v: float) -> bool:
    return v > 0.0


def _non_negative(v: float) -> bool:
    return v >= 0.0


def _any(v: float) -> bool:
    return True


def _sign(v: float) -> bool:
    return v in (1, -1)


POSITIVE = "a number > 0"
NON_NEGATIVE = "a number >= 0"
FINITE = "a finite number"
SIGN = "1 or -1"
MAX_PITCH_OFFSET_RAD = 0.5  # as ismc_sim::config::MAX_PITCH_OFFSET_RAD

SCHEMA: dict[str, dict[str, Key]] = {
    "motor": {
        "resistance_ohm": Key("ohm", "winding resistance R", POSITIVE, _positive),
        "torque_constant_nm_per_a": Key(
            "N m/A", "torque constant K_t at the motor shaft", POSITIVE, _positive
        ),
        "back_emf_v_s_per_rad": Key(
            "V s/rad", "back-EMF constant K_e at the motor shaft", NON_NEGATIVE, _non_negative
        ),
        "gear_ratio": Key("1", "gearbox ratio N: motor turns per wheel turn", POSITIVE, _positive),
        "gear_efficiency": Key(
            "1", "gearbox efficiency", "a number in (0, 1]", lambda v: 0.0 < v <= 1.0
        ),
        "rotor_inertia_kgm2": Key(
            "kg m^2", "inertia of one motor's rotor at the motor shaft", NON_NEGATIVE, _non_negative
        ),
        "sign_left": Key(
            "1",
            "+1 when a positive duty turns the left wheel forward, -1 when its motor is wired "
            "reversed; the torque-to-duty mapping applies it (twmr calibrate)",
            SIGN,
            _sign,
            kind="sign",
            default=1,
            calibrated=True,
        ),
        "sign_right": Key(
            "1",
            "the same for the right wheel (twmr calibrate)",
            SIGN,
            _sign,
            kind="sign",
            default=1,
            calibrated=True,
        ),
    },
    "encoder": {
        "counts_per_rev": Key(
            "counts/rev",
            "encoder counts per motor revolution, after quadrature decoding",
            POSITIVE,
            _positive,
        ),
        "sign_left": Key(
            "1",
            "+1 when the left encoder counts up as its wheel turns forward, -1 when it counts "
            "down; the estimator applies it (twmr calibrate)",
            SIGN,
            _sign,
            kind="sign",
            default=1,
            calibrated=True,
        ),
        "sign_right": Key(
            "1",
            "the same for the right encoder (twmr calibrate)",
            SIGN,
            _sign,
            kind="sign",
            default=1,
            calibrated=True,
        ),
    },
    "imu": {
        "gyro_noise_rad_s": Key(
            "rad/s",
            "gyro pitch-rate noise, standard deviation per sample",
            NON_NEGATIVE,
            _non_negative,
        ),
        "gyro_bias_rad_s": Key(
            "rad/s",
            "gyro pitch-rate zero offset: the estimator starts from it until the start-up "
            "calibration replaces it; the simulated gyro has it (twmr calibrate)",
            FINITE,
            _any,
            calibrated=True,
        ),
        "accel_noise_mps2": Key(
            "m/s^2",
            "accelerometer noise, standard deviation per sample and axis",
            NON_NEGATIVE,
            _non_negative,
        ),
        "height_m": Key("m", "IMU height above the wheel axle", FINITE, _any),
        "calibration_s": Key(
            "s",
            "time the robot is held still for the gyro-bias calibration window",
            NON_NEGATIVE,
            _non_negative,
        ),
        "gyro_z_bias_rad_s": Key(
            "rad/s",
            "gyro yaw-rate (vertical axis) zero offset: the heading estimator starts from it "
            "until the start-up calibration replaces it; the simulated gyro has it",
            FINITE,
            _any,
            default=0.0,
        ),
        "gyro_pitch_sign": Key(
            "1",
            "+1 when the MCU's gyro[1] (body y) reads positive as the body pitches further "
            "forward, -1 when it reads the pitch rate reversed; the estimator applies it, and "
            "twmr run checks it against the MCU's own description before arming",
            SIGN,
            _sign,
            kind="sign",
            default=1,
        ),
        "accel_pitch_offset_rad": Key(
            "rad",
            "pitch the accelerometer reads with the body level (the IMU's mounting offset): "
            "the estimator subtracts it; the simulated IMU is mounted so (twmr calibrate)",
            f"a number in [-{MAX_PITCH_OFFSET_RAD}, {MAX_PITCH_OFFSET_RAD}]",
            lambda v: abs(v) <= MAX_PITCH_OFFSET_RAD,
            default=0.0,
            calibrated=True,
        ),
    },
    "battery": {
        "voltage_v": Key("V", "nominal battery voltage", POSITIVE, _positive),
        "measurement_noise_v": Key(
            "V", "battery-monitor noise, standard deviation", NON_NEGATIVE, _non_negative
        ),
    },
    "driver": {
        "deadband_duty": Key(
            "1",
            "duty at or below which a motor does not turn (driver and static friction): the "
            "torque-to-duty mapping adds it; the simulated motors have it (twmr calibrate)",
            "a number in [0, 1), below driver.duty_max",
            lambda v: 0.0 <= v < 1.0,
            calibrated=True,
        ),
        "pwm_resolution_counts": Key(
            "counts",
            "PWM timer counts at full duty",
            "a whole number >= 1",
            lambda v: v >= 1,
            kind="int",
        ),
        "duty_max": Key("1", "largest duty commanded", "a number in (0, 1]", lambda v: 0 < v <= 1),
    },
}


def _mcu_keys() -> dict[str, Key]:
    """The optional ``[mcu]`` table: the MCU's parameters, with the firmware's own ranges (from
    ``ismc_proto::ParamId::range`` through :mod:`twmr.protocol`). ``failsafe_mode`` is the
    mode's number (0 coast, 1 brake, 2 balance)."""
    from . import protocol

    keys: dict[str, Key] = {}
    for name, info in protocol.PARAMS.items():
        if info.read_only:
            continue  # the MCU reports it; a robot file does not set it

        def ok(v: float, info: protocol.ParamInfo = info) -> bool:
            above = v > info.min if info.min_exclusive else v >= info.min
            return above and v <= info.max and (info.kind == "f32" or float(v).is_integer())

        what = f"MCU parameter: {info.description}; twmr run sets it before arming"
        if name == "failsafe_mode":
            what += " (" + ", ".join(f"{v} {k}" for k, v in protocol.FAILSAFE_MODES.items()) + ")"
        keys[name] = Key(
            info.unit or "1",
            what,
            info.allowed(),
            ok,
            kind="int" if info.kind == "u32" else "float",
        )
    return keys


SCHEMA["chassis"] = {
    "wheel_base_m": Key(
        "m",
        "distance between the wheels' contact points W: the heading from the encoder "
        "difference, the yaw model",
        POSITIVE,
        _positive,
        default=0.2,
    ),
    "yaw_inertia_kgm2": Key(
        "kg m^2",
        "yaw inertia J about the vertical axis through the axle centre, wheels included "
        "(the yaw model: J psidd = W/(2r) yaw_nm - c psid)",
        POSITIVE,
        _positive,
        default=0.03,
    ),
    "yaw_friction_nms_per_rad": Key(
        "N m s/rad",
        "viscous yaw friction c (tyre scrub) of the yaw model",
        NON_NEGATIVE,
        _non_negative,
        default=0.02,
    ),
}
SCHEMA["drive_limits"] = {
    "max_speed_mps": Key(
        "m/s", "largest speed a velocity setpoint may ask for", POSITIVE, _positive, default=0.5
    ),
    "max_accel_mps2": Key(
        "m/s^2", "largest acceleration of the shaped speed", POSITIVE, _positive, default=0.5
    ),
    "max_jerk_mps3": Key(
        "m/s^3", "largest jerk of the shaped speed", POSITIVE, _positive, default=2.0
    ),
    "max_yaw_rate_radps": Key(
        "rad/s",
        "largest yaw rate a velocity setpoint may ask for",
        POSITIVE,
        _positive,
        default=2.0,
    ),
    "max_yaw_accel_radps2": Key(
        "rad/s^2",
        "largest yaw acceleration of the shaped yaw rate",
        POSITIVE,
        _positive,
        default=4.0,
    ),
    "max_yaw_jerk_radps3": Key(
        "rad/s^3", "largest yaw jerk of the shaped yaw rate", POSITIVE, _positive, default=20.0
    ),
    "deadman_s": Key(
        "s",
        "time without a new velocity setpoint after which it ramps to (0, 0)",
        POSITIVE,
        _positive,
        default=0.5,
    ),
}
SCHEMA["mcu"] = _mcu_keys()

ROW4 = "an array of 4 finite numbers"
SCHEMA["controller"] = {
    "gains": Key(
        "N m/m, N m s/m, N m/rad, N m s/rad",
        "state-feedback row k of u0 = -k^T (x - x_r) + gamma_c, tuned on this robot (twmr tune "
        "save); it replaces the scenario's controller.gains or q and r",
        ROW4,
        _any,
        kind="vec4",
    ),
    "s": Key(
        "1",
        "ISMC sliding projection s, tuned on this robot; replaces the scenario's controller.s",
        ROW4,
        _any,
        kind="vec4",
    ),
    "rho0": Key(
        "N m",
        "ISMC switching gain, constant part; replaces the scenario's (rho or rho_bound)",
        NON_NEGATIVE,
        _non_negative,
    ),
    "rho_x2": Key("N s", "switching gain on |xdot|; as rho0", NON_NEGATIVE, _non_negative),
    "rho_x4": Key(
        "N m s/rad", "switching gain on |thetadot|; as rho0", NON_NEGATIVE, _non_negative
    ),
    "eps": Key(
        "sigma units",
        "boundary-layer width of sat/tanh switching; replaces the scenario's controller.eps",
        POSITIVE,
        _positive,
    ),
}
#: Tables a robot file may leave out (and whose keys are each optional).
OPTIONAL_SECTIONS = frozenset({"mcu", "controller"})
#: Tables a robot file may leave out, whose keys then all take their defaults.
DEFAULTED_SECTIONS = frozenset({"chassis", "drive_limits"})


def allowed_keys(section: str) -> str:
    """The keys of ``section``, comma-separated (for error messages)."""
    return ", ".join(sorted(SCHEMA[section]))


def check_value(section: str, key: str, value: Any, source: str, prefix: str = "") -> Value:
    """Check one value against the schema; returns it as a number.

    Raises
    ------
    RobotFileError
        For an unknown key, a wrong type or a value out of range, naming ``prefix`` +
        ``section.key`` and what is allowed.
    """
    name = f"{prefix}{section}.{key}"
    if section not in SCHEMA:
        raise RobotFileError(
            source, f"{prefix}{section}", f"unknown table; allowed: {', '.join(sorted(SCHEMA))}"
        )
    spec = SCHEMA[section].get(key)
    if spec is None:
        raise RobotFileError(source, name, f"unknown key; allowed: {allowed_keys(section)}")
    if spec.kind == "vec4":
        ok = (
            isinstance(value, list)
            and len(value) == 4
            and all(not isinstance(v, bool) and isinstance(v, int | float) for v in value)
            and all(math.isfinite(float(v)) for v in value)
        )
        if not ok:
            raise RobotFileError(source, name, f"must be {spec.allowed}, got {value!r}")
        return [float(v) for v in value]  # type: ignore[return-value]
    ok_type = not isinstance(value, bool) and isinstance(value, int | float)
    if spec.kind == "int":
        ok_type = ok_type and isinstance(value, int)
    if not ok_type or not math.isfinite(float(value)) or not spec.check(float(value)):
        raise RobotFileError(source, name, f"must be {spec.allowed}, got {value!r}")
    return value


def validate(
    robot: Mapping[str, Any], source: str, origin: Mapping[str, tuple[str, str]] | None = None
) -> dict[str, dict[str, Value]]:
    """Check a whole robot (as read from its file) and fill the defaults of optional keys.

    Parameters
    ----------
    robot : mapping
        ``{section: {key: value}}``.
    source : str
        The file, for error messages.
    origin : mapping, optional
        ``"section.key" -> (source, prefix)`` for values that came from elsewhere (a scenario's
        ``[robot]`` overrides), so an error names where the value was written.

    Returns
    -------
    dict
        A copy with every key of the schema present.
    """
    origin = origin or {}
    out: dict[str, dict[str, Value]] = {}
    for section, values in robot.items():
        if section not in SCHEMA:
            raise RobotFileError(
                source, section, f"unknown table; allowed: {', '.join(sorted(SCHEMA))}"
            )
        if not isinstance(values, dict):
            raise RobotFileError(source, section, "must be a table")
    for section, keys in SCHEMA.items():
        values = robot.get(section)
        if values is None and section in OPTIONAL_SECTIONS:
            continue
        if values is None and section in DEFAULTED_SECTIONS:
            values = {}
        if values is None:
            raise RobotFileError(source, f"[{section}]", f"missing; keys: {allowed_keys(section)}")
        sec: dict[str, Value] = {}
        for k, v in values.items():
            src, prefix = origin.get(f"{section}.{k}", (source, ""))
            sec[k] = check_value(section, k, v, src, prefix)
        for k, spec in keys.items():
            if k not in sec and section in OPTIONAL_SECTIONS:
                continue
            if k not in sec:
                if spec.default is None:
                    raise RobotFileError(
                        source, f"{section}.{k}", f"missing: {spec.what} [{spec.unit}]"
                    )
                sec[k] = spec.default
        out[section] = sec
    drv = out["driver"]
    if drv["deadband_duty"] >= drv["duty_max"]:
        src, prefix = origin.get("driver.deadband_duty", (source, ""))
        raise RobotFileError(
            src,
            f"{prefix}driver.deadband_duty",
            f"must be below driver.duty_max ({drv['duty_max']}), got {drv['deadband_duty']!r}",
        )
    return out


def read(path: str | Path) -> dict[str, dict[str, Value]]:
    """Read and validate a robot file; optional keys get their defaults.

    Raises
    ------
    RobotFileError
        Naming the file, the key and what is allowed (also for a file that is not TOML).
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise RobotFileError(str(path), "", f"not valid TOML: {exc}") from None
    except OSError as exc:
        raise RobotFileError(str(path), "", f"cannot read: {exc.strerror}") from None
    return validate(data, str(path))


# ---------------------------------------------------------------- the template

_HEADER_RE = re.compile(r"^\s*\[\s*([A-Za-z0-9_-]+)\s*\]\s*(?:#\s?(.*))?$")
_KEY_RE = re.compile(
    r"^(?P<indent>\s*)(?P<key>[A-Za-z0-9_-]+)(?P<eq>\s*=\s*)(?P<value>[^#\r\n]*?)"
    r"(?P<gap>\s*)(?P<comment>#.*?)?(?P<eol>\r?\n)?$"
)

TEMPLATE_HEADER = """\
# A twmr robot hardware file, written by `twmr init-robot` from the default robot
# (twmr/robots/default.toml). Every value is in SI units. Replace each value with your
# robot's and note its source after it; [assumed] marks a value that is not from a
# datasheet or a measurement.
#
#   twmr sim SCENARIO --robot THIS_FILE              simulate this robot
#   twmr run SCENARIO --robot THIS_FILE --serial DEV the host uses its motors, encoders, IMU
#   twmr calibrate SCENARIO --robot THIS_FILE --write THIS_FILE
#                                                    measures the keys marked (twmr calibrate)
#   twmr robot params --serial DEV --save THIS_FILE  adds an [mcu] table of the MCU's
#                                                    parameters, which twmr run sets on the MCU
#   twmr tune save (while twmr run runs)             adds a [controller] table of the gains
#                                                    tuned live; every scenario uses them
#
# An unknown key, a wrong type or a value out of range is refused, naming the key.
"""


def template_text(robot: str | Path = DEFAULT_ROBOT) -> str:
    """The commented robot-file template: every key of the robot file ``robot`` (by default
    the default robot) with its value and source as written there, preceded by a line saying
    what it is, its unit and what is allowed.

    The template loads back equal to ``robot`` (the values are copied as written).
    """
    lines = Path(robot).read_text().splitlines()
    out = [TEMPLATE_HEADER.rstrip("\n")]
    section = ""
    for line in lines:
        h = _HEADER_RE.match(line)
        if h:
            section = h.group(1)
            out.append("")
            out.append(f"[{section}]")
            if h.group(2):
                out.append(f"# {h.group(2).strip()}")
            continue
        m = _KEY_RE.match(line)
        if m and section:
            spec = SCHEMA.get(section, {}).get(m.group("key"))
            if spec is not None:
                out.append("")
                note = f"{spec.what} [{spec.unit}]; allowed: {spec.allowed}"
                out.extend(f"# {part}" for part in textwrap.wrap(note, width=94))
            comment = m.group("comment") or ""
            value = m.group("value").strip()
            text = f"{m.group('key')} = {value}"
            out.append(f"{text:<41} {comment}".rstrip() if comment else text)
    return "\n".join(out) + "\n"


def write_template(path: str | Path, force: bool = False) -> Path:
    """Write :func:`template_text` to ``path`` atomically.

    Raises
    ------
    FileExistsError
        When ``path`` exists and ``force`` is false.
    """
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists; give --force to overwrite it")
    with atomic_output(path) as tmp:
        tmp.write_text(template_text())
    return path


# ---------------------------------------------------------------- editing a file in place


def toml_literal(value: TomlValue) -> str:
    """A TOML literal for a number (an integer stays one; a float always reads back as a
    float, bit for bit) or an array of numbers."""
    if isinstance(value, bool):
        raise TypeError("booleans are not robot-file values")
    if isinstance(value, list):
        return "[" + ", ".join(repr(float(v)) for v in value) + "]"
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


@dataclass(frozen=True)
class Change:
    """One value written into a robot file."""

    key: str
    old: TomlValue | None
    new: TomlValue

    def describe(self) -> str:
        """``key old -> new`` (or ``key added = new``)."""
        if self.old is None:
            return f"{self.key} added = {toml_literal(self.new)}"
        try:
            old = toml_literal(self.old)
        except (TypeError, ValueError):
            old = repr(self.old)  # a value of another type, which the new one replaced
        return f"{self.key} {old} -> {toml_literal(self.new)}"


def _sections(lines: list[str]) -> dict[str, tuple[int, int]]:
    """``section -> (first line after the header, end)`` for simple ``[name]`` headers."""
    heads: list[tuple[int, str | None]] = []
    for i, line in enumerate(lines):
        if line.lstrip().startswith("["):
            h = _HEADER_RE.match(line.rstrip("\r\n"))
            heads.append((i, h.group(1) if h else None))
    out: dict[str, tuple[int, int]] = {}
    for j, (i, name) in enumerate(heads):
        end = heads[j + 1][0] if j + 1 < len(heads) else len(lines)
        if name is not None and name not in out:
            out[name] = (i + 1, end)
    return out


def set_values(
    text: str, updates: Mapping[tuple[str, str], TomlValue], note: str = ""
) -> tuple[str, list[Change]]:
    """Put ``updates`` into the TOML ``text`` of a robot file, touching only their lines.

    A key's value is replaced on its own line (the alignment and the comment after it kept,
    ``note`` appended to that comment); a missing key is added at the end of its table; a
    missing table is added at the end. Values equal to the file's are left alone.

    Returns
    -------
    text : str
        The new text.
    changes : list of Change
        What changed.

    Raises
    ------
    ValueError
        When the edit would not read back as exactly the old file with the new values (a
        layout this editor does not handle, such as a dotted key or an inline table).
    """
    before = tomllib.loads(text)
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines[-1] += "\n"
    changes: list[Change] = []
    appended: dict[str, list[str]] = {}
    for (section, key), value in updates.items():
        old = before.get(section, {}).get(key) if isinstance(before.get(section), dict) else None
        if old is not None and type(old) is type(value) and old == value:
            continue
        literal = toml_literal(value)
        spans = _sections(lines)
        span = spans.get(section)
        done = False
        if span is not None:
            last_key = span[0] - 1
            for i in range(*span):
                m = _KEY_RE.match(lines[i])
                if not m:
                    continue
                last_key = i
                if m.group("key") != key:
                    continue
                had = m.group("comment") or ""
                comment = had
                if note:
                    # keep the comment; replace the note of an earlier calibration or tuning
                    comment = re.sub(_NOTE_RE, "", had)
                    comment = f"{comment.rstrip()}; {note}" if comment.strip("# ") else f"# {note}"
                tail = ""
                if comment and had:
                    # keep the comment's column when the new value fits
                    width = len(m.group("value")) + len(m.group("gap"))
                    literal = literal.ljust(width) if len(literal) < width else literal + " "
                    tail = comment
                elif comment:
                    tail = f"  {comment}"
                eol = m.group("eol") or "\n"
                lines[i] = f"{m.group('indent')}{key}{m.group('eq')}{literal}{tail}{eol}"
                done = True
                break
            if not done:
                comment = f"  # {note}" if note else ""
                lines.insert(last_key + 1, f"{key} = {literal}{comment}\n")
                done = True
        if not done:
            comment = f"  # {note}" if note else ""
            appended.setdefault(section, []).append(f"{key} = {literal}{comment}\n")
        changes.append(Change(f"{section}.{key}", old, value))
    for section, new_lines in appended.items():
        lines.append(f"\n[{section}]\n")
        lines.extend(new_lines)
    new_text = "".join(lines)
    expected = {k: dict(v) if isinstance(v, dict) else v for k, v in before.items()}
    for (section, key), value in updates.items():
        expected.setdefault(section, {})[key] = value
    try:
        after = tomllib.loads(new_text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(
            f"the edited file would not be valid TOML ({exc}): edit it by hand"
        ) from None
    if after != expected:
        raise ValueError(
            "the edited file would not read back as the old one with the new values "
            "(a layout such as dotted keys or inline tables): edit it by hand"
        )
    return new_text, changes


#: The notes :func:`write_values` leaves after a value it wrote (the last one replaces them).
_NOTE_RE = r";? ?(measured by twmr calibrate|tuned live by twmr run) on [0-9-]+"


def write_values(
    path: str | Path,
    updates: Mapping[tuple[str, str], TomlValue],
    create_from: str | Path | None = None,
    note: str | None = None,
) -> list[Change]:
    """Write ``updates`` into the robot file ``path`` with :func:`set_values`, atomically, after
    checking that the result is a valid robot file.

    Parameters
    ----------
    path : path
        The robot file. If it does not exist it is created as a copy of ``create_from``.
    updates : mapping
        ``(section, key) -> value``.
    create_from : path, optional
        The robot file to start from when ``path`` does not exist.
    note : str, optional
        What to write after each changed value (default ``measured by twmr calibrate on
        DATE``).

    Returns
    -------
    list of Change
        What changed (empty when every value was already there; the file is then untouched).
    """
    path = Path(path)
    if path.exists():
        text = path.read_text()
    elif create_from is not None:
        text = Path(create_from).read_text()
    else:
        raise FileNotFoundError(f"{path} does not exist")
    if note is None:
        note = f"measured by twmr calibrate on {datetime.date.today().isoformat()}"
    new_text, changes = set_values(text, updates, note=note)
    validate(tomllib.loads(new_text), str(path))
    if changes or not path.exists():
        with atomic_output(path) as tmp:
            tmp.write_text(new_text)
    return changes
