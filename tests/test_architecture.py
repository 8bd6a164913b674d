"""The import graph: the engine (``posetsearch/agent``) is built from its own configs and
reads no spec model, and it imports nothing from the layers that drive it."""

from __future__ import annotations

import ast

from conftest import ROOT

PACKAGE = ROOT / "posetsearch"
# what drives the engine: it may not import any of these (the planner fills its configs)
ABOVE_THE_ENGINE = (
    "posetsearch.spec",
    "posetsearch.trainer_plan",
    "posetsearch.planner",
    "posetsearch.api",
    "posetsearch.cli",
    "posetsearch.inference",
    "posetsearch.stage1",
    "posetsearch.stage2",
    "posetsearch.comparison",
    "posetsearch.tuning",
    "posetsearch.probes",
)


def imported_modules(path) -> set[str]:
    """Every module a file imports, at the top or inside a function, relative ones resolved."""
    module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
    package = module.rsplit(".", 1)[0] if path.name != "__init__.py" else module
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.add(name)
            found.update(f"{name}.{alias.name}" for alias in node.names)
    return found


def test_the_engine_imports_no_spec_model_and_nothing_that_drives_it():
    offending = {}
    for path in sorted((PACKAGE / "agent").glob("*.py")):
        bad = sorted(
            name
            for name in imported_modules(path)
            if any(name == up or name.startswith(up + ".") for up in ABOVE_THE_ENGINE)
        )
        if bad:
            offending[path.name] = bad
    assert not offending, offending


def test_the_import_reader_sees_relative_and_function_level_imports(tmp_path):
    # the reader the test above relies on: a relative import inside a function is found
    names = imported_modules(PACKAGE / "agent" / "trainer.py")
    assert "posetsearch.runs" in names  # imported inside PeriodicCheckpoint.on_episode_end
    assert "posetsearch.agent.config" in names


def test_the_manual_engine_and_the_spec_agree_on_the_autograd_only_options():
    from posetsearch.agent.config import MANUAL_LACKS
    from posetsearch.spec.learning import AUTOGRAD_ONLY

    assert tuple(AUTOGRAD_ONLY) == tuple(MANUAL_LACKS)
