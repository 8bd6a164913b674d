"""The repository is the user's whole world: no tracked file points at a file or an issue
tracker the user does not have."""

from __future__ import annotations

import re
import subprocess

from conftest import ROOT

# built from parts, so that this file does not name what it looks for
OUTSIDE = re.compile(
    "|".join(
        [
            re.escape("METHOD" + ".md"),
            re.escape("STYLE" + ".md"),
            re.escape(".." + "/shared"),
            r"\b[Ii]ssue" + r" #?\d+",
        ]
    )
)


def _tracked() -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout
    return [p for p in out.decode().split("\0") if p]


def test_no_tracked_file_points_outside_the_repository():
    found = []
    for name in _tracked():
        path = ROOT / name
        if not path.is_file() or path.is_symlink():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:  # images
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                found.append(f"{name}:{number}: {line.strip()[:100]}")
    assert not found, "\n".join(found)


def test_the_method_page_the_code_points_at_is_there():
    text = (ROOT / "docs" / "concepts.md").read_text(encoding="utf-8")
    sections = re.findall(r"^## (\d+)\. ", text, flags=re.M)
    assert sections == [str(i) for i in range(1, 10)]
    cited = set()
    for name in _tracked():
        if name.endswith((".py", ".yaml", ".md")) and (ROOT / name).is_file():
            body = (ROOT / name).read_text(encoding="utf-8", errors="ignore")
            cited |= set(re.findall(r"docs/concepts\.md sections? (\d)", body))
    assert cited and cited <= set(sections), cited
