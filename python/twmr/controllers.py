"""The controller family by name, as ``twmr sim --controller`` and ``twmr compare
--controllers`` select it.

======  ====================================================================================
name    what runs (``[controller]`` keys set over the scenario's own)
======  ====================================================================================
lqr     ``mode = "lqr"``: the nominal law alone
ismc    ``mode = "ismc"`` with the scenario's switching function, or ``sign`` when the
        scenario uses super-twisting (so that ``ismc`` and ``sta`` always differ)
sta     ``mode = "ismc"``, ``switching = "super_twisting"``
smc     ``mode = "smc"``: conventional sliding-mode control (docs/ALGORITHMS.md 3.1)
fuzzy   ``mode = "fuzzy"``: the fuzzy PD stand-in for the paper's FTPC (ALGORITHMS.md 3.2)
======  ====================================================================================

Gains not named by the scenario (``rho``, the SMC surface, the fuzzy scales) take their
defaults; a scenario without ``rho`` runs ``ismc`` with ``rho = 0``, which is the LQR law.
"""

from __future__ import annotations

from collections.abc import Sequence

from .errors import TwmrError
from .scenario import Scenario

__all__ = [
    "CONTROLLERS",
    "SWITCHING_VARIANTS",
    "ControllerNameError",
    "overrides_for",
    "lqr_law_reason",
    "parse_names",
    "select",
]

CONTROLLERS: tuple[str, ...] = ("lqr", "ismc", "sta", "smc", "fuzzy")
"""The names ``--controller`` and ``--controllers`` accept."""

SWITCHING_VARIANTS: dict[str, tuple[str, ...]] = {
    "ismc-sign": ("controller.mode=ismc", 'controller.switching="sign"'),
    "ismc-sat": ("controller.mode=ismc", 'controller.switching="sat"'),
    "ismc-tanh": ("controller.mode=ismc", 'controller.switching="tanh"'),
}
"""ISMC with a named switching function, beside the family (``twmr montecarlo`` takes them)."""


class ControllerNameError(TwmrError, ValueError):
    """A controller name that is not one of :data:`CONTROLLERS`."""


def parse_names(text: str | Sequence[str], option: str = "--controllers") -> list[str]:
    """Comma-separated controller names, checked, in order, duplicates refused.

    Raises
    ------
    ControllerNameError
        Naming the bad entry and the allowed names.
    """
    items = [t.strip() for t in text.split(",")] if isinstance(text, str) else list(text)
    allowed = ", ".join(CONTROLLERS)
    if not items or any(not t for t in items):
        raise ControllerNameError(f"{option}: give comma-separated names from: {allowed}")
    bad = [t for t in items if t not in CONTROLLERS]
    if bad:
        raise ControllerNameError(
            f"{option}: unknown controller {', '.join(map(repr, bad))}; allowed: {allowed}"
        )
    dup = sorted({t for t in items if items.count(t) > 1})
    if dup:
        raise ControllerNameError(f"{option}: {', '.join(dup)} named twice")
    return items


def overrides_for(name: str, scenario: Scenario) -> list[str]:
    """The ``--set`` overrides that make ``scenario`` run the controller ``name`` (one of
    :data:`CONTROLLERS` or :data:`SWITCHING_VARIANTS`)."""
    if name in SWITCHING_VARIANTS:
        return list(SWITCHING_VARIANTS[name])
    if name not in CONTROLLERS:
        raise ControllerNameError(f"unknown controller {name!r}; allowed: {', '.join(CONTROLLERS)}")
    if name == "sta":
        return ["controller.mode=ismc", 'controller.switching="super_twisting"']
    if name == "ismc":
        out = ["controller.mode=ismc"]
        if scenario.config["controller"]["switching"] == "super_twisting":
            out.append('controller.switching="sign"')
        return out
    return [f"controller.mode={name}"]


def select(name: str, scenario: Scenario) -> Scenario:
    """``scenario`` running the controller ``name`` (see the module's table)."""
    return scenario.with_overrides(overrides_for(name, scenario))


def lqr_law_reason(name: str, selected: Scenario) -> str | None:
    """Why the controller ``name``, in ``selected`` (a scenario :func:`select` returned), runs
    the LQR law after all, or None: ISMC with ``sign``, ``sat`` or ``tanh`` switching
    (``ismc``, ``ismc-sign``, ...) on a scenario that sets no switching gain (every ``rho``
    coefficient 0) is its nominal law. ``twmr compare`` and ``twmr montecarlo`` say so, so
    that an ``ismc`` row equal to the ``lqr`` row is not left unexplained."""
    ctl = selected.config["controller"]
    if ctl["mode"] != "ismc" or ctl["switching"] == "super_twisting":
        return None
    if any(float(v) != 0.0 for v in ctl["rho"].values()):
        return None
    return (
        "the scenario sets no switching gain (rho0 = rho_x2 = rho_x4 = 0), so ISMC is its "
        "nominal LQR law; give one with --set controller.rho.rho0=VALUE [N m] (or design it: "
        "twmr.design.switching_gain)"
    )
