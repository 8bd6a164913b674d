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


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py")


def test_no_module_over_400_lines_and_no_function_over_80_outside_the_engine():
    """Small modules with one job each; the engine's hand-written passes are exempt (a pass
    written out in one place reads better than one cut into pieces)."""
    long_modules, long_functions = [], []
    for path in _modules():
        if "agent" in path.relative_to(PACKAGE).parts:
            continue
        text = path.read_text(encoding="utf-8")
        if len(text.splitlines()) > 400:
            long_modules.append(f"{path.relative_to(ROOT)}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = node.end_lineno - node.lineno + 1
                if length > 80:
                    long_functions.append(f"{path.relative_to(ROOT)}:{node.name} ({length})")
    assert not long_modules and not long_functions, (long_modules, long_functions)


def test_the_architecture_page_names_every_module():
    page = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    missing = [
        str(path.relative_to(PACKAGE))
        for path in _modules()
        if path.name != "__main__.py" and path.name not in page
    ]
    assert not missing, f"docs/architecture.md does not name {missing}"


def test_the_command_line_calls_only_the_api():
    """cli.py parses and renders; every command's work is one call into api.py."""
    allowed = {
        "posetsearch",  # __version__
        "posetsearch.__version__",
        "posetsearch.api",
        "posetsearch.cli_options",
        "posetsearch.errors",
        "posetsearch.render",  # the names of the show formats, for --help
    }
    imported = {
        name
        for name in imported_modules(PACKAGE / "cli.py")
        if name.startswith("posetsearch")
        and not any(name == a or name.startswith(a + ".") for a in allowed - {"posetsearch"})
        and name != "posetsearch"
    }
    assert not imported, imported


def test_every_module_imports_first_on_its_own():
    """A module imported before any other (as a Ray worker or a script may) must not meet a
    partly initialised one: each is imported into a fresh posetsearch, in one subprocess."""
    import subprocess
    import sys

    names = [
        ".".join(path.relative_to(ROOT).with_suffix("").parts)
        for path in _modules()
        if path.name != "__main__.py"
    ]
    script = (
        "import importlib, sys\n"
        f"for name in {names!r}:\n"
        "    for key in [k for k in sys.modules if k.split('.')[0] == 'posetsearch']:\n"
        "        del sys.modules[key]\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except Exception as exc:\n"
        "        print(name, type(exc).__name__, exc)\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stdout, proc.stdout + proc.stderr


def test_one_list_of_executors_read_by_the_spec_the_cli_and_the_planner():
    import typing

    from posetsearch.executors import EXECUTORS, KINDS, executor_kind
    from posetsearch.spec import Spec

    field = Spec.model_fields["executor"].annotation
    assert tuple(typing.get_args(field)) == KINDS == tuple(EXECUTORS)
    assert executor_kind("local").job_threads(None, 1) >= 1
    assert executor_kind("ray").job_threads(None, 4) == 1  # a task asks the cluster for one
    assert executor_kind("ray").job_threads(3, 4) == 3  # the spec's count wins
    # no command compares executor names: each asks the registry what the executor needs
    for path in _modules():
        if path.name in ("executors.py", "ray_executor.py") or "spec" in path.parts:
            continue
        text = path.read_text(encoding="utf-8")
        assert '== "ray"' not in text and '!= "ray"' not in text, path
