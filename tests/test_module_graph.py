"""The Rust crates' modules import one way: no cycle among the modules of a crate (the ismc-sim
cycle actuator -> plant -> config -> actuator is gone and must not come back)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CRATES = sorted(
    p.parent.parent
    for p in [*ROOT.glob("crates/*/src/lib.rs"), ROOT / "firmware-bridge/src/lib.rs"]
)
# `use crate::a::...`, `use crate::{a::X, b}` and `crate::a::f(...)` paths in code
USE = re.compile(r"\bcrate::(?:\{([^}]*)\}|([a-z_][a-z0-9_]*))")


def module_graph(src: Path) -> dict[str, set[str]]:
    """Module name -> the sibling modules it names through ``crate::`` (comments dropped)."""
    mods = {p.stem for p in src.glob("*.rs")} - {"lib", "main"}
    graph: dict[str, set[str]] = {}
    for m in mods:
        text = re.sub(r"//[^\n]*", "", (src / f"{m}.rs").read_text(encoding="utf-8"))
        # a module's own #[cfg(test)] tests may use anything
        text = text.split("#[cfg(test)]", 1)[0]
        deps: set[str] = set()
        for group, single in USE.findall(text):
            names = [single] if single else [g.strip().split("::")[0] for g in group.split(",")]
            deps |= {n for n in names if n in mods and n != m}
        graph[m] = deps
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path ``[a, b, ..., a]``, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph[n]):
            if state.get(d) == 1:
                return [*stack[stack.index(d) :], d]
            if d not in state and (c := visit(d)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_the_old_ismc_sim_edges_are_seen() -> None:
    g = module_graph(ROOT / "crates/ismc-sim/src")
    assert "plant" in g["actuator"] and "config" in g["plant"]  # the graph parser sees them


@pytest.mark.parametrize("crate", CRATES, ids=lambda p: p.name)
def test_no_module_cycle(crate: Path) -> None:
    cycle = find_cycle(module_graph(crate / "src"))
    assert cycle is None, f"{crate.name}: modules import in a cycle: {' -> '.join(cycle or [])}"
