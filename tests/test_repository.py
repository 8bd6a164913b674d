"""The repository is the user's whole world: no tracked file points at a file or an issue
tracker the user does not have."""

from __future__ import annotations

import re
import subprocess

from conftest import ROOT, load_benchmark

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


# a file of the repository named in prose (a shipped spec may be named by its short path,
# specs/ and its name)
NAMED_FILE = re.compile(
    r"(?<![\w/.])((?:posetsearch|tests|benchmarks|docs|specs)/[\w/-]+"
    r"\.(?:py|md|yaml|json|csv|png))"
)


def test_every_repository_file_the_docs_and_code_name_is_there():
    """A module moved or renamed leaves no page or comment pointing at its old path."""
    missing = []
    for name in _tracked():
        if not name.endswith((".md", ".py", ".yaml", ".toml")) or name.startswith(
            "benchmarks/results"  # records say what produced them, at that time
        ):
            continue
        text = (ROOT / name).read_text(encoding="utf-8", errors="ignore")
        for number, line in enumerate(text.splitlines(), 1):
            for named in NAMED_FILE.findall(line):
                if not ((ROOT / named).exists() or (ROOT / "posetsearch" / named).exists()):
                    missing.append(f"{name}:{number}: {named}")
    assert not missing, "\n".join(missing)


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


def test_the_docs_site_builds_strict(tmp_path):
    """``mkdocs build --strict``: a broken link, a page missing from the nav or a stale
    generated page (the CLI's, the API's) fails here."""
    import os
    import sys

    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    built = {p.parent.name for p in (tmp_path / "site").glob("*/index.html")}
    pages = {p.stem for p in (ROOT / "docs").glob("*.md")} - {"index"}
    assert pages <= built, pages - built
    assert "posetsearch infer" in (tmp_path / "site" / "cli" / "index.html").read_text()


def test_the_readme_stays_short():
    assert len((ROOT / "README.md").read_text(encoding="utf-8").splitlines()) <= 250


def test_the_structure_file_page_consumer_runs_on_a_real_file(tmp_path, monkeypatch, capsys):
    import json

    from conftest import good_file

    text = (ROOT / "docs" / "structure-file.md").read_text(encoding="utf-8")
    code = re.findall(r"```python\n(.*?)```", text, flags=re.S)[-1]
    (tmp_path / "structure.json").write_text(json.dumps(good_file()), encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "structure-file.md", "exec"), {})
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "0 foot_joint reads the trunk only"
    assert "1 thigh_joint reads ['foot_joint']" in out


def test_the_measured_blocks_are_those_the_records_give():
    """README.md, the reproduction and performance pages show what the tracked records in
    benchmarks/results/ say (``python benchmarks/update_docs.py`` fills them): a figure
    typed by hand, or a record added without updating the pages, fails here."""
    module = load_benchmark("update_docs")
    stale = [
        str(path.relative_to(ROOT))
        for path, text in module.rendered().items()
        if path.read_text(encoding="utf-8") != text
    ]
    assert not stale, f"run python benchmarks/update_docs.py: {stale} differ from the records"
