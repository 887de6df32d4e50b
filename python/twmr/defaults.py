"""The core's defaults, read from the Rust core: their one home.

Each ``ismc-core`` configuration type (the physical model, the controller, the drive mapping,
the estimator, the safety limits, the reference) owns its defaults and its validation. The
Python side does not declare them again; it reads them here::

    >>> from twmr import defaults
    >>> defaults.section("estimator")["speed_cutoff_hz"]
    10.0

The field host's options (``twmr run``) have their defaults in ``ismc-host``; read them with
:func:`host_options`.

The default robot's hardware numbers are in ``twmr/robots/default.toml`` too; a test holds the
file and these defaults equal.
"""

from __future__ import annotations

import copy
import json
from typing import Any, Final

from . import _core

SECTIONS: Final[tuple[str, ...]] = (
    "model",
    "controller",
    "drive",
    "estimator",
    "safety",
    "reference",
    "yaw",
)

_CORE: Final[dict[str, Any]] = json.loads(_core.core_defaults())
_HOST: Final[dict[str, Any]] = json.loads(_core.host_option_defaults())


def section(name: str) -> dict[str, Any]:
    """A fresh copy of one section of the core's defaults (SI units, the core's field names).

    Parameters
    ----------
    name : str
        One of :data:`SECTIONS`.

    Returns
    -------
    dict
        The section; changing it does not change the defaults.

    Raises
    ------
    KeyError
        For an unknown section, naming the allowed ones.
    """
    if name not in _CORE:
        raise KeyError(f"unknown defaults section {name!r}; allowed: {', '.join(SECTIONS)}")
    return copy.deepcopy(_CORE[name])


def host_options() -> dict[str, Any]:
    """A fresh copy of the field host's defaults, ``ismc_host::HostOptions::default()`` (SI
    units: ``arm_limit_rad``, ``link_timeout_ticks``, ``lockstep_resend_s``, ...)."""
    return copy.deepcopy(_HOST)
