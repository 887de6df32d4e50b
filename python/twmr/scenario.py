"""Scenario files: load a TOML scenario, apply ``--set`` overrides, do the design-time work
(LQR gains, switching gain from friction bounds, lean compensation) and hand the Rust SIL a
fully resolved, validated configuration.

A scenario is a TOML file (SI units everywhere). Presets S1-S9 ship inside the package; list
them with ``twmr scenarios``. Errors name the file, the key and what is allowed.
"""

from __future__ import annotations

import copy
import functools
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import defaults, design, robotfile, weights
from ._tomllib import tomllib
from .errors import SourcedValueError

PACKAGE_DIR = Path(__file__).resolve().parent
PRESET_DIR = PACKAGE_DIR / "scenarios"
#: Setpoint scripts shipped with twmr (``setpoints = "square"`` in a scenario).
SETPOINT_DIR = PACKAGE_DIR / "setpoint_scripts"
ROBOT_DIR = robotfile.ROBOT_DIR
#: Robot presets that were renamed: the old name, which a scenario is told about, -> the new.
RENAMED_ROBOTS = {"reference": robotfile.DEFAULT_ROBOT.stem}


class ScenarioError(SourcedValueError):
    """A scenario could not be used (see :class:`twmr.errors.SourcedValueError`)."""


TOP_KEYS = {
    "name": "short name",
    "description": "one line saying what the run shows",
    "paper": "table: what the paper reports for this scenario (text)",
    "duration_s": "simulated time [s]",
    "period_s": "control period [s]",
    "substeps": "RK4 substeps per control period",
    "seed": "noise seed (integer)",
    "delay_ticks": "sensor-to-actuator delay in whole ticks",
    "robot_file": "robot hardware file: a preset name in twmr/robots or a path",
    "robot": "table: overrides of the robot file",
    "actuator": '"ideal_torque" or "dc_motor"',
    "sensors": '"ideal" or "modelled"',
    "model": "table: the designer's model (physical parameters)",
    "plant": "table: the true robot",
    "controller": "table: the control law (lqr, ismc, smc or fuzzy) and its gains",
    "reference": "table: trajectory and lean feedforward",
    "safety": "table: tilt and saturation limits",
    "estimator": "table: overrides of the state estimator",
    "drive": "table: overrides of the torque-to-duty mapping",
    "figures": "list of the scenario's own figures that `twmr sim` prints",
    "setpoints": "a script of live velocity setpoints (twmr.setpoints): an array of tables "
    "[[setpoints]] of t_s, v_mps, omega_radps, or a shipped script's name or a .csv/.toml path",
}
#: The scenario's own figures ``twmr sim`` can print (computed by :func:`twmr.sim.figures`),
#: named in a scenario's top-level ``figures`` list.
FIGURES = {
    "travel_lean": "mean lean while travelling at the ramp's speed, with its closed form",
    "travel_lag": "mean x_d - x while travelling",
    "travel_error": "largest |x_d - x| while travelling",
    "equilibrium": "theta_e and e1 over the last 5 s, e1/theta_e and its closed form",
    "residual_error": "largest |x - x_d| over the last 5 s",
    "push": "largest |x - x_d| within 4 s of each push, and over the last 2 s",
    "stall": "where the robot came to rest, and its wheel speed over the last 5 s",
}
CONTROLLER_KEYS = {
    "mode",
    "gains",
    "q",
    "r",
    "s",
    "switching",
    "eps",
    "rho",
    "rho_bound",
    "super_twisting",
    "smc",
    "fuzzy",
    "yaw",
}
#: Keys of ``[controller.yaw]``, the heading loop (``docs/ALGORITHMS.md`` section 6): ``gains``
#: or the LQR weights ``q`` (2 numbers) and ``r`` (:func:`twmr.design.yaw_lqr` on the robot
#: file's ``[chassis]``); off unless ``enabled = true``.
YAW_KEYS = {"enabled", "gains", "q", "r", "feedforward", "heading_tau_s", "gyro_sign"}
#: The yaw LQR's default weights ``Q = diag(q)``, ``R`` (their home is :mod:`twmr.weights`).
YAW_Q_DEFAULT = weights.YAW_Q
YAW_R_DEFAULT = weights.YAW_R
MODES = ("lqr", "ismc", "smc", "fuzzy")
SWITCHING = ("sign", "sat", "tanh", "super_twisting")
#: Keys of ``[controller.smc]``: ``surface`` or ``surface_poles`` (designed with
#: :func:`twmr.design.smc_surface` for the designer's model), and the reaching law.
SMC_KEYS = {"surface", "surface_poles", "eta", "kappa", "boundary_layer"}
#: Keys of ``[controller.fuzzy]`` (the fuzzy PD stand-in for the paper's FTPC).
FUZZY_KEYS = {
    "theta_scale_rad",
    "rate_scale_radps",
    "torque_scale_nm",
    "position_gain",
    "velocity_gain",
}
#: The switching gain's terms, ``rho = rho0 + rho_x2 |xdot| + rho_x4 |thetadot|`` [N m].
RHO_TERMS = ("rho0", "rho_x2", "rho_x4")
RHO_BOUND_KEYS = {
    "joint_viscous_nms_per_rad",
    "joint_coulomb_nm",
    "margin_nm",
    "ground_viscous_ns_per_m",
    "ground_coulomb_n",
}
MODEL_KEYS = set(design.RobotModel.field_names())


@dataclass
class Scenario:
    """A resolved scenario, ready for the Rust SIL.

    Attributes
    ----------
    name : str
        Short name.
    description : str
        What the run shows.
    source : str
        File it came from.
    raw : dict
        The TOML content after overrides, before resolution.
    config : dict
        The resolved configuration (the Rust ``Scenario`` schema), JSON-serialisable.
    design : dict
        Design-time results: gains, closed-loop poles, switching gain, lean compensation.
    paper : dict
        What the paper reports for this scenario, if the file says.
    figures : list of str
        The scenario's own figures ``twmr sim`` prints (names from :data:`FIGURES`).
    """

    name: str
    description: str
    source: str
    raw: dict[str, Any]
    config: dict[str, Any]
    design: dict[str, Any] = field(default_factory=dict)
    paper: dict[str, Any] = field(default_factory=dict)
    mcu: dict[str, int | float] = field(default_factory=dict)
    """The robot file's ``[mcu]`` table: MCU parameters ``twmr run`` sets before arming."""
    figures: list[str] = field(default_factory=list)

    def to_json(self) -> str:
        """The resolved configuration as JSON (what ``twmr._core.simulate`` takes)."""
        return json.dumps(self.config)

    @property
    def period_s(self) -> float:
        """Control period [s]."""
        return float(self.config["period_s"])

    def with_setpoints(self, script: Any) -> Scenario:
        """A new scenario that plays the setpoint script ``script`` (a
        :class:`twmr.setpoints.Setpoints`, e.g. from ``twmr.setpoints.load``) instead of its
        own, checked against its limits and yaw loop (``twmr sim --setpoints FILE``).

        Raises
        ------
        ScenarioError
            When a row is beyond the robot's ``[drive_limits]`` or turns with the yaw loop off,
            naming the script's file and row.
        """
        from . import setpoints as _setpoints

        try:
            script.check_for(self.config)
        except _setpoints.SetpointError as exc:
            raise ScenarioError(exc.source, exc.key, exc.message) from None
        raw = copy.deepcopy(self.raw)
        raw["setpoints"] = script.rows()
        return resolve(raw, self.source)

    def with_overrides(self, overrides: Sequence[str]) -> Scenario:
        """A new scenario with ``key=value`` overrides applied to the raw TOML."""
        raw = copy.deepcopy(self.raw)
        for item in overrides:
            apply_override(raw, item)
        try:
            sc = resolve(raw, self.source)
        except ScenarioError as exc:
            raise _blame_override(exc, overrides) from None
        _refuse_shadowed_overrides(sc, overrides)
        return sc


@dataclass(frozen=True)
class PresetInfo:
    """A shipped scenario preset."""

    name: str
    description: str
    path: Path


def list_presets() -> list[PresetInfo]:
    """The scenario presets shipped with twmr, sorted by name."""
    out = []
    for path in sorted(PRESET_DIR.glob("*.toml")):
        with path.open("rb") as fh:
            data = tomllib.load(fh)
        out.append(PresetInfo(path.stem, str(data.get("description", "")), path))
    return out


def find(name_or_path: str | Path) -> Path:
    """Locate a scenario: a path to a TOML file, or a preset name (``s1``, ``S4b``...)."""
    p = Path(name_or_path)
    if p.is_dir():
        raise ScenarioError(
            str(p), "", "is a directory; give a scenario .toml file or a preset name"
        )
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ScenarioError(str(p), "", "no such scenario file")
        return p
    preset = PRESET_DIR / f"{str(name_or_path).lower()}.toml"
    if preset.is_file():
        return preset
    names = ", ".join(i.name for i in list_presets())
    raise ScenarioError(str(name_or_path), "", f"not a file and not a preset; presets are: {names}")


@functools.lru_cache(maxsize=64)
def _parse_toml(raw: bytes) -> dict[str, Any]:
    """``raw`` parsed as TOML, remembered by content (64 texts); never handed out itself."""
    return tomllib.loads(raw.decode("utf-8"))


def _read_toml(path: Path) -> dict[str, Any]:
    """The TOML file at ``path``, parsed (a fresh copy the caller may change).

    The file is read every time and its parse is remembered by content, so that a scenario
    and its robot file, loaded again and again (a notebook re-running, ``twmr compare``), are
    parsed once; an edited file is a new content, parsed anew.
    """
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(str(path), "", f"cannot read: {exc.strerror}") from None
    try:
        return copy.deepcopy(_parse_toml(raw))
    except UnicodeDecodeError as exc:
        raise ScenarioError(str(path), "", f"not valid TOML: not UTF-8 ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(path), "", f"not valid TOML: {exc}") from None


def load(name_or_path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Load, override and resolve a scenario.

    Parameters
    ----------
    name_or_path : str or Path
        A preset name (see :func:`list_presets`) or a TOML file.
    overrides : sequence of str
        ``key=value`` items, dotted keys into the TOML (``plant.slope_rad=0.1``); the value is
        read as a TOML value, or as a string if it is not one.

    Returns
    -------
    Scenario
        The resolved scenario.

    Raises
    ------
    ScenarioError
        Naming the file, the key and what is allowed.
    """
    path = find(name_or_path)
    raw = _read_toml(path)
    if not raw:
        raise ScenarioError(
            str(path),
            "",
            "the file is empty (no keys): nothing says which controller to run; "
            "start from a preset with `twmr scenarios --copy s1 FILE`",
        )
    for item in overrides:
        apply_override(raw, item)
    try:
        sc = resolve(raw, str(path))
    except ScenarioError as exc:
        raise _blame_override(exc, overrides) from None
    _refuse_shadowed_overrides(sc, overrides)
    return sc


def robot_scenario(scenario: Scenario) -> Scenario:
    """The scenario as a robot runs it: DC motors and modelled sensors.

    A virtual or real robot has no ideal-torque actuator and no ideal sensors, so ``twmr run``,
    ``twmr virtual-robot``, ``twmr calibrate`` and ``twmr robot params`` run this form.

    Parameters
    ----------
    scenario : Scenario
        Any resolved scenario.

    Returns
    -------
    Scenario
        ``scenario`` itself when it already has ``actuator = "dc_motor"`` and
        ``sensors = "modelled"``, else a copy with those overrides.
    """
    over = []
    if scenario.config["actuator"]["kind"] != "dc_motor":
        over.append("actuator=dc_motor")
    if scenario.config["sensors"]["kind"] != "modelled":
        over.append("sensors=modelled")
    return scenario.with_overrides(over) if over else scenario


def _override_key(item: str) -> str:
    return item.split("=", 1)[0].strip()


#: Which robot-file ``[controller]`` key (tuned live) a ``controller.*`` override would be
#: shadowed by.
_TUNED_BY = {
    "controller.gains": ("gains",),
    "controller.q": ("gains",),
    "controller.r": ("gains",),
    "controller.s": ("s",),
    "controller.eps": ("eps",),
    "controller.rho": RHO_TERMS,
    "controller.rho_bound": RHO_TERMS,
}


def _refuse_shadowed_overrides(sc: Scenario, overrides: Sequence[str]) -> None:
    """Refuse a ``--set controller.X=...`` that the robot file's tuned ``[controller]`` table
    would silently replace, naming the override that does work."""
    tuned = set(sc.design.get("tuned_keys", ()))
    if not tuned:
        return
    for item in overrides:
        key = _override_key(item)
        for prefix, keys in _TUNED_BY.items():
            if key == prefix or key.startswith(prefix + "."):
                hit = sorted(tuned.intersection(keys))
                if hit:
                    raise ScenarioError(
                        f"--set {item}",
                        "",
                        f"the robot file {sc.design['tuned_from']} sets {', '.join(hit)} in its "
                        "[controller] table (gains tuned live), which replace the scenario's; "
                        f"override them with --set robot.controller.{hit[0]}=...",
                    )


def _blame_override(exc: ScenarioError, overrides: Sequence[str]) -> ScenarioError:
    """The error re-addressed to the ``--set KEY=VALUE`` it came from (the last override whose
    key is the bad key, inside it or around it), or ``exc`` when no override touched it."""
    bad = exc.key
    for item in reversed(list(overrides)):
        key = _override_key(item)
        if not bad or not (
            bad == key or bad.startswith((key + ".", key + "[")) or key.startswith(bad + ".")
        ):
            continue
        message = exc.message
        text = item.split("=", 1)[1].strip() if "=" in item else ""
        value = parse_value(text)
        if (
            isinstance(value, str)
            and not text.startswith(('"', "'"))
            and "invalid type: string" in message
        ):
            message += (
                f"; the value was read as the string {value!r} (values are TOML: numbers, "
                'true/false, [arrays], "quoted strings")'
            )
        top = key.split(".", 1)[0]
        if top == key and top in TOP_KEYS:
            message += f"; {top} is the {TOP_KEYS[top]}"
        return ScenarioError(f"--set {item}", "" if bad == key else bad, message)
    return exc


def parse_value(text: str) -> Any:
    """Read an override value as TOML (numbers, booleans, arrays, strings in quotes) or a bare
    string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_override(raw: dict[str, Any], item: str) -> None:
    """Apply one ``dotted.key=value`` override to a raw scenario dict in place."""
    where = f"--set {item}"
    if "=" not in item:
        raise ScenarioError(where, "", "expected key=value, e.g. --set plant.slope_rad=0.1")
    key, text = item.split("=", 1)
    key = key.strip()
    parts = key.split(".")
    if not all(parts):
        raise ScenarioError(where, "", "empty component in the dotted key")
    if parts[0] not in TOP_KEYS:
        raise ScenarioError(
            where,
            "",
            f"unknown top-level key {parts[0]!r}; allowed: {', '.join(sorted(TOP_KEYS))}",
        )
    node = raw
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ScenarioError(where, "", f"{p} is not a table, so {key} cannot be set")
        node = nxt
    node[parts[-1]] = parse_value(text.strip())


def _table(raw: Mapping[str, Any], key: str, source: str) -> dict[str, Any]:
    v = raw.get(key, {})
    if not isinstance(v, dict):
        raise ScenarioError(source, key, "must be a table")
    return dict(v)


def _check_keys(d: Mapping[str, Any], allowed: set[str], source: str, prefix: str) -> None:
    for k in d:
        if k not in allowed:
            raise ScenarioError(
                source, f"{prefix}.{k}", f"unknown key; allowed: {', '.join(sorted(allowed))}"
            )


def _number(v: Any, source: str, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise ScenarioError(source, key, f"must be a finite number, got {v!r}")
    return float(v)


def _vec4(v: Any, source: str, key: str) -> list[float]:
    if not isinstance(v, list) or len(v) != 4:
        raise ScenarioError(source, key, f"must be an array of 4 numbers, got {v!r}")
    return [_number(x, source, f"{key}[{i}]") for i, x in enumerate(v)]


def _model(d: Mapping[str, Any], source: str, key: str) -> design.RobotModel:
    _check_keys(d, MODEL_KEYS, source, key)
    try:
        return design.RobotModel.from_mapping(d)
    except design.DesignError as exc:
        raise ScenarioError(source, key, str(exc)) from None


def setpoint_path(name: str, source: str) -> Path:
    """The setpoint script a scenario's ``setpoints = "..."`` names: a shipped script in
    ``twmr/setpoint_scripts`` (``"square"``), or a ``.csv``/``.toml`` path (relative to the
    scenario file when it is not found from the working directory).

    Raises
    ------
    ScenarioError
        When neither exists, naming the shipped scripts.
    """
    path = Path(name)
    if path.suffix.lower() in (".csv", ".toml"):
        if not path.is_absolute() and not path.exists():
            path = Path(source).parent / name
        if path.is_file():
            return path
    else:
        for ext in (".csv", ".toml"):
            shipped = SETPOINT_DIR / f"{name}{ext}"
            if shipped.is_file():
                return shipped
    names = ", ".join(sorted(p.stem for p in SETPOINT_DIR.glob("*.*")))
    raise ScenarioError(
        source,
        "setpoints",
        f"{name!r} not found; shipped scripts: {names}, or give a .csv/.toml path",
    )


def robot_override(name_or_path: str | Path) -> str:
    """The ``--set`` override that makes a scenario use a robot file (``twmr ... --robot FILE``).

    A ``.toml`` path is made absolute (relative to the working directory, where a command-line
    user means it); anything else names a preset in ``twmr/robots``.
    """
    return f"robot_file={json.dumps(robot_file_value(name_or_path))}"


def robot_file_value(name_or_path: str | Path) -> str:
    """The ``robot_file`` value ``twmr ... --robot FILE`` gives (:func:`robot_override`): a
    ``.toml`` path made absolute, or a preset name as it is."""
    text = str(name_or_path)
    if Path(text).suffix == ".toml":
        text = str(Path(text).absolute())
    return text


def robot_path(raw: Mapping[str, Any], source: str) -> Path:
    """The robot file a raw scenario names (``robot_file``; without it the default robot,
    ``twmr/robots/default.toml``).

    Raises
    ------
    ScenarioError
        For a name that is neither a preset nor a file, and for a preset that was renamed
        (:data:`RENAMED_ROBOTS`), naming the new name.
    """
    name = raw.get("robot_file", robotfile.DEFAULT_ROBOT.stem)
    if not isinstance(name, str):
        raise ScenarioError(source, "robot_file", "must be a preset name or a path")
    path = Path(name)
    if path.suffix != ".toml":
        if name in RENAMED_ROBOTS:
            new = RENAMED_ROBOTS[name]
            raise ScenarioError(
                source,
                "robot_file",
                f"the robot preset {name!r} was renamed to {new!r} (the default robot, "
                f"twmr/robots/{new}.toml): give {new!r}, or leave robot_file out for it",
            )
        path = ROBOT_DIR / f"{name}.toml"
    elif not path.is_absolute() and not path.exists():
        path = Path(source).parent / name
    if not path.is_file():
        presets = ", ".join(p.stem for p in ROBOT_DIR.glob("*.toml"))
        raise ScenarioError(
            source, "robot_file", f"{name!r} not found; presets: {presets}, or give a .toml path"
        )
    return path


def load_robot(raw: Mapping[str, Any], source: str) -> dict[str, Any]:
    """The robot hardware file named by ``robot_file`` (default ``default``), checked against
    the robot-file schema (:data:`twmr.robotfile.SCHEMA`), with the scenario's ``[robot]``
    overrides merged in and checked too.

    Raises
    ------
    ScenarioError
        For an unknown table or key, a wrong type or a value out of range, naming the robot file
        (or the scenario, for an override), the key and what is allowed.
    """
    path = robot_path(raw, source)
    robot = _read_toml(path)
    over = _table(raw, "robot", source)
    origin: dict[str, tuple[str, str]] = {}
    for section, values in over.items():
        if section not in robotfile.SCHEMA or not isinstance(values, dict):
            raise ScenarioError(
                source,
                f"robot.{section}",
                f"allowed sections: {', '.join(sorted(robotfile.SCHEMA))} (each a table)",
            )
        for k, v in values.items():
            if k not in robotfile.SCHEMA[section]:
                raise ScenarioError(
                    source,
                    f"robot.{section}.{k}",
                    f"unknown key; allowed: {robotfile.allowed_keys(section)}",
                )
            if not isinstance(robot.get(section), dict):
                robot[section] = {}
            robot[section][k] = v
            origin[f"{section}.{k}"] = (source, "robot.")
    try:
        checked: dict[str, Any] = robotfile.validate(robot, str(path), origin)
    except robotfile.RobotFileError as exc:
        raise ScenarioError(exc.source, exc.key, exc.message) from None
    checked["_path"] = str(path)
    return checked


def _motor(robot: Mapping[str, Any]) -> dict[str, float]:
    m = robot["motor"]
    return {
        k: float(m[k])
        for k in (
            "resistance_ohm",
            "torque_constant_nm_per_a",
            "back_emf_v_s_per_rad",
            "gear_ratio",
            "gear_efficiency",
        )
    }


def _controller(
    c: dict[str, Any],
    model: design.RobotModel,
    source: str,
    tuned: Mapping[str, Any] | None = None,
    tuned_from: str = "",
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The controller section; ``tuned`` is the robot file's ``[controller]`` table (gains
    tuned live on the robot, ``tuned_from`` that file), whose keys replace the scenario's."""
    _check_keys(c, CONTROLLER_KEYS, source, "controller")
    tuned = dict(tuned or {})
    info: dict[str, Any] = {}
    if tuned:
        info["tuned_from"] = tuned_from
        info["tuned_keys"] = sorted(tuned)
    core = defaults.section("controller")
    mode = c.get("mode", core["mode"])
    if mode not in MODES:
        allowed = ", ".join(f'"{m}"' for m in MODES)
        raise ScenarioError(source, "controller.mode", f"must be one of {allowed}, got {mode!r}")
    if "gains" in c and ("q" in c or "r" in c):
        raise ScenarioError(source, "controller", "give either gains or q and r, not both")
    if "gains" in tuned:
        gains = [float(v) for v in tuned["gains"]]
        info["gains_from"] = f"robot file {tuned_from} [controller]"
    elif "gains" in c:
        gains = _vec4(c["gains"], source, "controller.gains")
        info["gains_from"] = "file"
    else:
        q = c.get("q", list(weights.PITCH_Q))
        r = c.get("r", weights.PITCH_R)
        try:
            lq = design.lqr(model, q, r)
        except design.DesignError as exc:
            raise ScenarioError(source, "controller.q", str(exc)) from None
        gains = [float(v) for v in lq.gains]
        info["gains_from"] = f"lqr(q={q}, r={r})"
    info["gains"] = gains
    poles = design.closed_loop_poles(model, gains)
    info["poles"] = [complex(p) for p in poles]
    info["hurwitz"] = bool(all(p.real < 0 for p in poles))
    s = _vec4(c.get("s", core["s"]), source, "controller.s")
    if "s" in tuned:
        s = [float(v) for v in tuned["s"]]
    switching = c.get("switching", core["switching"])
    if switching not in SWITCHING:
        allowed = ", ".join(f'"{v}"' for v in SWITCHING)
        raise ScenarioError(
            source, "controller.switching", f"must be one of {allowed}, got {switching!r}"
        )
    st_in = c.get("super_twisting", {})
    if not isinstance(st_in, dict):
        raise ScenarioError(source, "controller.super_twisting", "must be a table")
    _check_keys(st_in, {"lambda", "alpha"}, source, "controller.super_twisting")
    st = {
        k: _number(
            st_in.get(k, core["super_twisting"][k]), source, f"controller.super_twisting.{k}"
        )
        for k in ("lambda", "alpha")
    }
    eps = _number(c.get("eps", core["eps"]), source, "controller.eps")
    if "eps" in tuned:
        eps = float(tuned["eps"])
    rho_in = c.get("rho", {})
    if not isinstance(rho_in, dict):
        raise ScenarioError(source, "controller.rho", "must be a table of rho0, rho_x2, rho_x4")
    _check_keys(rho_in, set(RHO_TERMS), source, "controller.rho")
    # each term: [controller.rho]'s where given, else the friction bound's, else 0 (so a --set
    # controller.rho.rho0=... tunes one term of a preset that designs rho from friction)
    base = dict.fromkeys(RHO_TERMS, 0.0)
    if "rho_bound" in c:
        b = c["rho_bound"]
        if not isinstance(b, dict):
            raise ScenarioError(source, "controller.rho_bound", "must be a table")
        _check_keys(b, RHO_BOUND_KEYS, source, "controller.rho_bound")
        try:
            sw = design.switching_gain(
                model,
                joint_viscous_nms_per_rad=b.get("joint_viscous_nms_per_rad", 0.0),
                joint_coulomb_nm=b.get("joint_coulomb_nm", 0.0),
                margin_nm=b.get("margin_nm", 0.1),
                ground_viscous_ns_per_m=b.get("ground_viscous_ns_per_m", 0.0),
                ground_coulomb_n=b.get("ground_coulomb_n", 0.0),
            )
        except design.DesignError as exc:
            raise ScenarioError(source, "controller.rho_bound", str(exc)) from None
        base = {"rho0": sw.rho0, "rho_x2": sw.rho_x2, "rho_x4": sw.rho_x4}
        if rho_in:
            info["rho_terms_replaced"] = [k for k in RHO_TERMS if k in rho_in]
    rho = {
        k: _number(rho_in[k], source, f"controller.rho.{k}") if k in rho_in else base[k]
        for k in RHO_TERMS
    }
    rho.update({k: float(tuned[k]) for k in RHO_TERMS if k in tuned})
    info["rho"] = rho
    smc, fuzzy = _smc_and_fuzzy(c, model, source, core, info)
    cfg = {
        "mode": mode,
        "gains": gains,
        "s": s,
        "rho": rho,
        "switching": switching,
        "eps": eps,
        "super_twisting": st,
        "smc": smc,
        "fuzzy": fuzzy,
    }
    return cfg, info


def _yaw(
    y: Any,
    model: design.RobotModel,
    chassis: Mapping[str, Any],
    robot: Mapping[str, Any],
    source: str,
    info: dict[str, Any],
) -> dict[str, Any]:
    """``[controller.yaw]`` resolved into the core's ``YawConfig``: the designer's yaw model from
    the robot file's ``[chassis]``, the gains given or designed by :func:`twmr.design.yaw_lqr`
    (weights ``q``, ``r``, default :data:`YAW_Q_DEFAULT`, :data:`YAW_R_DEFAULT`), the z-gyro
    bias from ``[imu]``; the filter settings the core's defaults."""
    if not isinstance(y, dict):
        raise ScenarioError(source, "controller.yaw", "must be a table")
    _check_keys(y, YAW_KEYS, source, "controller.yaw")
    core = defaults.section("yaw")
    enabled = y.get("enabled", core["enabled"])
    if not isinstance(enabled, bool):
        raise ScenarioError(
            source, "controller.yaw.enabled", f"must be true or false, got {enabled!r}"
        )
    feedforward = y.get("feedforward", core["feedforward"])
    if not isinstance(feedforward, bool):
        raise ScenarioError(
            source, "controller.yaw.feedforward", f"must be true or false, got {feedforward!r}"
        )
    yaw_model = design.YawModel(
        wheel_base_m=float(chassis["wheel_base_m"]),
        yaw_inertia_kgm2=float(chassis["yaw_inertia_kgm2"]),
        yaw_friction_nms_per_rad=float(chassis["yaw_friction_nms_per_rad"]),
        wheel_radius_m=model.wheel_radius_m,
    )
    if "gains" in y and ("q" in y or "r" in y):
        raise ScenarioError(source, "controller.yaw", "give either gains or q and r, not both")
    if "gains" in y:
        g = y["gains"]
        if not isinstance(g, list) or len(g) != 2:
            raise ScenarioError(
                source, "controller.yaw.gains", f"must be an array of 2 numbers, got {g!r}"
            )
        gains = [_number(v, source, f"controller.yaw.gains[{i}]") for i, v in enumerate(g)]
        info["yaw_gains_from"] = "file"
    else:
        q = y.get("q", list(YAW_Q_DEFAULT))
        r = y.get("r", YAW_R_DEFAULT)
        try:
            gains = [float(v) for v in design.yaw_lqr(yaw_model, q, r).gains]
        except design.DesignError as exc:
            raise ScenarioError(source, "controller.yaw.q", str(exc)) from None
        info["yaw_gains_from"] = f"yaw_lqr(q={q}, r={r})"
    info["yaw_gains"] = gains
    info["yaw_poles"] = [complex(p) for p in design.yaw_closed_loop_poles(yaw_model, gains)]
    out = {
        "enabled": enabled,
        "gains": gains,
        "wheel_base_m": yaw_model.wheel_base_m,
        "yaw_inertia_kgm2": yaw_model.yaw_inertia_kgm2,
        "yaw_friction_nms_per_rad": yaw_model.yaw_friction_nms_per_rad,
        "feedforward": feedforward,
        "heading_tau_s": _number(
            y.get("heading_tau_s", core["heading_tau_s"]), source, "controller.yaw.heading_tau_s"
        ),
        "gyro_sign": _number(
            y.get("gyro_sign", core["gyro_sign"]), source, "controller.yaw.gyro_sign"
        ),
        "gyro_bias_rad_s": float(robot["imu"]["gyro_z_bias_rad_s"]),
    }
    return out


def _smc_and_fuzzy(
    c: Mapping[str, Any],
    model: design.RobotModel,
    source: str,
    core: Mapping[str, Any],
    info: dict[str, Any],
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``[controller.smc]`` and ``[controller.fuzzy]`` resolved: core defaults for what is left
    out; the SMC surface from ``surface`` or designed from ``surface_poles`` (default
    :data:`twmr.design.SMC_SURFACE_POLES`) for the designer's model."""
    smc_in = c.get("smc", {})
    if not isinstance(smc_in, dict):
        raise ScenarioError(source, "controller.smc", "must be a table")
    _check_keys(smc_in, SMC_KEYS, source, "controller.smc")
    smc: dict[str, Any] = {
        k: _number(smc_in.get(k, core["smc"][k]), source, f"controller.smc.{k}")
        for k in ("eta", "kappa", "boundary_layer")
    }
    if "surface" in smc_in and "surface_poles" in smc_in:
        raise ScenarioError(
            source, "controller.smc", "give either surface or surface_poles, not both"
        )
    if "surface" in smc_in:
        smc["surface"] = _vec4(smc_in["surface"], source, "controller.smc.surface")
        info["smc_surface_from"] = "file"
    else:
        poles = smc_in.get("surface_poles", list(design.SMC_SURFACE_POLES))
        try:
            surface = design.smc_surface(model, poles)
        except design.DesignError as exc:
            raise ScenarioError(source, "controller.smc.surface_poles", str(exc)) from None
        smc["surface"] = [float(v) for v in surface]
        info["smc_surface_from"] = f"smc_surface(poles={design.poles_from_spec(poles, 3)})"
    if c.get("mode") == "smc":
        try:
            k_eq = design.smc_linear_gains(
                model, smc["surface"], smc["eta"], smc["kappa"], smc["boundary_layer"]
            )
        except design.DesignError as exc:
            raise ScenarioError(source, "controller.smc", str(exc)) from None
        info["smc_linear_gains"] = [float(v) for v in k_eq]
        info["smc_poles"] = [complex(p) for p in design.closed_loop_poles(model, k_eq)]
    fz_in = c.get("fuzzy", {})
    if not isinstance(fz_in, dict):
        raise ScenarioError(source, "controller.fuzzy", "must be a table")
    _check_keys(fz_in, FUZZY_KEYS, source, "controller.fuzzy")
    fuzzy = {
        k: _number(fz_in.get(k, core["fuzzy"][k]), source, f"controller.fuzzy.{k}")
        for k in sorted(FUZZY_KEYS)
    }
    return smc, fuzzy


def resolve(raw: dict[str, Any], source: str) -> Scenario:
    """Resolve a raw scenario dict into the Rust schema and validate it there.

    Parameters
    ----------
    raw : dict
        TOML content (after overrides).
    source : str
        File name, for error messages.

    Returns
    -------
    Scenario
        The resolved scenario.
    """
    from . import _core

    _check_keys(raw, set(TOP_KEYS), source, "")
    raw = copy.deepcopy(raw)
    model_tbl = _table(raw, "model", source)
    model = _model(model_tbl, source, "model")
    model_dict = {k: getattr(model, k) for k in MODEL_KEYS}
    robot = load_robot(raw, source)

    plant = _table(raw, "plant", source)
    # the simulated robot is wired as its robot file says, unless [plant] says otherwise
    plant.setdefault(
        "encoder_reversed", [robot["encoder"]["sign_left"] < 0, robot["encoder"]["sign_right"] < 0]
    )
    plant.setdefault(
        "motor_reversed", [robot["motor"]["sign_left"] < 0, robot["motor"]["sign_right"] < 0]
    )
    plant.setdefault("gyro_pitch_reversed", robot["imu"]["gyro_pitch_sign"] < 0)
    params = dict(model_dict)
    p_over = _table(plant, "params", source)
    _check_keys(p_over, MODEL_KEYS, source, "plant.params")
    params.update(p_over)
    plant["params"] = params
    backlash = dict(plant.get("backlash", {}))
    if "motor_inertia_kgm2" not in backlash:
        n = float(robot["motor"]["gear_ratio"])
        backlash["motor_inertia_kgm2"] = 2.0 * float(robot["motor"]["rotor_inertia_kgm2"]) * n * n
    plant["backlash"] = backlash
    if "initial_state" in plant:
        plant["initial_state"] = _vec4(plant["initial_state"], source, "plant.initial_state")

    controller_tbl = _table(raw, "controller", source)
    yaw_tbl = controller_tbl.pop("yaw", {})
    controller, info = _controller(
        controller_tbl,
        model,
        source,
        tuned=robot.get("controller"),
        tuned_from=str(robot["_path"]),
    )
    chassis = robot["chassis"]
    for k in ("wheel_base_m", "yaw_inertia_kgm2", "yaw_friction_nms_per_rad"):
        plant.setdefault(k, float(chassis[k]))
    yaw = _yaw(yaw_tbl, model, chassis, robot, source, info)

    actuator_kind = raw.get("actuator", "ideal_torque")
    drv = robot["driver"]
    if actuator_kind == "ideal_torque":
        actuator: dict[str, Any] = {"kind": "ideal_torque"}
    elif actuator_kind == "dc_motor":
        actuator = {
            "kind": "dc_motor",
            "motor": _motor(robot),
            "deadband_duty": float(drv["deadband_duty"]),
            "battery_v": float(robot["battery"]["voltage_v"]),
            "pwm_resolution_counts": int(drv["pwm_resolution_counts"]),
        }
    else:
        raise ScenarioError(
            source, "actuator", f'must be "ideal_torque" or "dc_motor", got {actuator_kind!r}'
        )
    sensors_kind = raw.get("sensors", "ideal")
    imu = robot["imu"]
    if sensors_kind == "ideal":
        sensors: dict[str, Any] = {"kind": "ideal"}
    elif sensors_kind == "modelled":
        sensors = {
            "kind": "modelled",
            "encoder_counts_per_rev": float(robot["encoder"]["counts_per_rev"]),
            "gyro_bias_rad_s": float(imu["gyro_bias_rad_s"]),
            "gyro_noise_rad_s": float(imu["gyro_noise_rad_s"]),
            "accel_noise_mps2": float(imu["accel_noise_mps2"]),
            "imu_height_m": float(imu["height_m"]),
            "battery_noise_v": float(robot["battery"]["measurement_noise_v"]),
            "calibration_s": float(imu["calibration_s"]),
            "accel_pitch_offset_rad": float(imu["accel_pitch_offset_rad"]),
            "gyro_z_bias_rad_s": float(imu["gyro_z_bias_rad_s"]),
        }
    else:
        raise ScenarioError(
            source, "sensors", f'must be "ideal" or "modelled", got {sensors_kind!r}'
        )
    core_drive = defaults.section("drive")
    drive = {
        "motor": _motor(robot),
        "duty_max": float(drv["duty_max"]),
        "deadband_duty": float(drv["deadband_duty"]),
        "pwm_resolution_counts": int(drv["pwm_resolution_counts"]),
        "battery_compensation": core_drive["battery_compensation"],
        "nominal_battery_v": float(robot["battery"]["voltage_v"]),
        "back_emf_compensation": core_drive["back_emf_compensation"],
        "motor_sign": [float(robot["motor"]["sign_left"]), float(robot["motor"]["sign_right"])],
    }
    d_over = _table(raw, "drive", source)
    _check_keys(d_over, set(drive), source, "drive")
    drive.update(d_over)
    # the filter settings are the core's defaults (their one home); the rest is the robot's
    core_est = defaults.section("estimator")
    estimator = {
        "wheel_radius_m": model.wheel_radius_m,
        "gear_ratio": float(robot["motor"]["gear_ratio"]),
        "encoder_counts_per_rev": float(robot["encoder"]["counts_per_rev"]),
        "encoder_sign": [
            float(robot["encoder"]["sign_left"]),
            float(robot["encoder"]["sign_right"]),
        ],
        "gyro_sign": float(imu["gyro_pitch_sign"]),
        # the start value; the start-up calibration replaces it
        "gyro_bias_rad_s": float(imu["gyro_bias_rad_s"]),
        "complementary_tau_s": core_est["complementary_tau_s"],
        "speed_cutoff_hz": core_est["speed_cutoff_hz"],
        "accel_cutoff_hz": core_est["accel_cutoff_hz"],
        "accel_pitch_offset_rad": float(imu["accel_pitch_offset_rad"]),
    }
    e_over = _table(raw, "estimator", source)
    _check_keys(e_over, set(estimator), source, "estimator")
    estimator.update(e_over)

    reference = _table(raw, "reference", source)
    if "limits" in reference:
        raise ScenarioError(
            source,
            "reference.limits",
            "the setpoint limits are the robot file's [drive_limits]; override them with "
            "[robot.drive_limits] in the scenario",
        )
    reference["limits"] = {k: float(v) for k, v in robot["drive_limits"].items()}
    ff = reference.get("feedforward", {"kind": "none"})
    if isinstance(ff, dict) and ff.get("kind") == "equilibrium":
        _check_keys(ff, {"kind", "theta_e_rad"}, source, "reference.feedforward")
        theta_e = ff.get("theta_e_rad", "auto")
        info["theta_e_from"] = "file"
        if theta_e == "auto":
            info["theta_e_from"] = "a first run with gamma_c = 0"
            theta_e = None
        else:
            theta_e = _number(theta_e, source, "reference.feedforward.theta_e_rad")
        reference["feedforward"] = {"kind": "equilibrium_pending", "theta_e_rad": theta_e}

    config: dict[str, Any] = {
        "name": str(raw.get("name", Path(source).stem)),
        "model": model_dict,
        "plant": plant,
        "controller": controller,
        "reference": reference,
        "drive": drive,
        "actuator": actuator,
        "sensors": sensors,
        "estimator": estimator,
        "safety": _table(raw, "safety", source),
        "yaw": yaw,
    }
    script = None
    if "setpoints" in raw:
        from . import setpoints as _setpoints

        try:
            spec = raw["setpoints"]
            if isinstance(spec, str):
                script = _setpoints.load(setpoint_path(spec, source))
            else:
                script = _setpoints.from_rows(spec, source)
        except _setpoints.SetpointError as exc:
            raise ScenarioError(exc.source, exc.key, exc.message) from None
        config["setpoints"] = script.rows()
    for k in ("duration_s", "period_s", "substeps", "seed", "delay_ticks"):
        if k in raw:
            config[k] = raw[k]

    pending = reference.get("feedforward", {})
    if isinstance(pending, dict) and pending.get("kind") == "equilibrium_pending":
        theta_e = pending["theta_e_rad"]
        if theta_e is None:
            first = copy.deepcopy(config)
            first["reference"]["feedforward"] = {"kind": "none"}
            theta_e = measure_equilibrium_lean(_validated(first, source, _core))
        gamma_c = design.gamma_c_equilibrium(model, controller["gains"], theta_e)
        info["theta_e_rad"] = float(theta_e)
        info["gamma_c_nm"] = float(gamma_c)
        reference["feedforward"] = {"kind": "constant", "theta_r_rad": 0.0, "gamma_c_nm": gamma_c}

    if script is not None:
        from . import setpoints as _setpoints

        try:
            script.check_limits(
                float(reference["limits"]["max_speed_mps"]),
                float(reference["limits"]["max_yaw_rate_radps"]),
                bool(yaw["enabled"]),
            )
        except _setpoints.SetpointError as exc:
            raise ScenarioError(exc.source, exc.key, exc.message) from None
    config = _validated(config, source, _core)
    figures = raw.get("figures", [])
    if not isinstance(figures, list) or not all(isinstance(f, str) for f in figures):
        raise ScenarioError(source, "figures", f"must be a list of names, got {figures!r}")
    for f in figures:
        if f not in FIGURES:
            raise ScenarioError(
                source, "figures", f"unknown figure {f!r}; allowed: {', '.join(FIGURES)}"
            )
    paper = raw.get("paper", {})
    return Scenario(
        name=str(config["name"]),
        description=str(raw.get("description", "")),
        source=source,
        raw=raw,
        config=config,
        design=info,
        paper=paper if isinstance(paper, dict) else {"reports": str(paper)},
        mcu=dict(robot.get("mcu", {})),
        figures=list(figures),
    )


def _validated(config: dict[str, Any], source: str, core: Any) -> dict[str, Any]:
    try:
        return json.loads(core.normalize_scenario(json.dumps(config)))
    except core.ConfigError as exc:
        key, message = exc.args
        # the position is in the JSON built here from the file, not in anything the user wrote
        message = re.sub(r" at line \d+ column \d+$", "", str(message))
        raise ScenarioError(source, key, message) from None


def measure_equilibrium_lean(config: Mapping[str, Any], tail_fraction: float = 0.2) -> float:
    """Run a resolved configuration and return the mean lean over its last part [rad].

    This is the "measured equilibrium lean" theta_e of docs/MODEL.md section 7, taken from the
    simulated run rather than the robot.
    """
    from . import _core

    out = _core.simulate(json.dumps(config))
    theta = out["states"][:, 2]
    n = max(1, int(len(theta) * tail_fraction))
    return float(theta[-n:].mean())
