"""The documentation points only inside the repository: every relative Markdown link resolves to
a file a user who cloned the repository has, and nothing names the team's private folders."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tracked(*patterns: str) -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files", "-z", *patterns], cwd=ROOT, capture_output=True, check=True
    ).stdout
    return [ROOT / p for p in out.decode().split("\0") if p]


MARKDOWN = _tracked("*.md")
TEXT = _tracked("*.md", "*.rs", "*.py", "*.toml", "*.sh")
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def test_there_is_documentation_to_check() -> None:
    names = {p.relative_to(ROOT).as_posix() for p in MARKDOWN}
    assert {"README.md", "docs/MODEL.md", "docs/ALGORITHMS.md"} <= names


@pytest.mark.parametrize("doc", MARKDOWN, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_resolve(doc: Path) -> None:
    broken = [
        target
        for target in LINK.findall(doc.read_text(encoding="utf-8"))
        if not re.match(r"[a-z]+:", target) and not (doc.parent / target).exists()
    ]
    assert not broken, f"{doc.relative_to(ROOT)}: links to missing files {broken}"


def test_nothing_points_outside_the_repository() -> None:
    outside = re.compile(r"\.\./shared/|/work/shared|\.\./\.library")
    hits = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in TEXT
        if p.resolve() != Path(__file__).resolve()
        for i, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1)
        if outside.search(line)
    ]
    assert not hits, f"references to files a user does not have: {hits}"
