"""Every command's ``--help`` prints: argparse formats each help string with ``%``, so a
literal ``%`` in one (a default such as ``body_mass=30%``) crashes ``--help`` with a
TypeError unless it is written ``%%``."""

from __future__ import annotations

import argparse

import pytest
from twmr import cli


def _parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    """``twmr`` and every subcommand under it, at any depth, by their command line."""
    out: list[tuple[str, argparse.ArgumentParser]] = []

    def walk(prefix: str, parser: argparse.ArgumentParser) -> None:
        out.append((prefix, parser))
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(f"{prefix} {name}", sub)

    walk("twmr", cli.build_parser())
    return out


PARSERS = _parsers()


def test_the_walk_reaches_the_nested_commands() -> None:
    names = {n for n, _ in PARSERS}
    assert {"twmr sim", "twmr tune optimize", "twmr design margins", "twmr log info"} <= names
    assert len(names) > 25


@pytest.mark.parametrize("name", [n for n, _ in PARSERS])
def test_every_help_text_formats(name: str) -> None:
    parser = dict(PARSERS)[name]
    text = parser.format_help()
    assert text.startswith("usage: ")
