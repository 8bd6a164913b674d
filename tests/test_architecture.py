"""The import graph: the engine (``posetsearch/agent``) is built from its own configs and
reads no spec model, and it imports nothing from the layers that drive it."""

from __future__ import annotations

import ast
import re

from conftest import ROOT

PACKAGE = ROOT / "posetsearch"
# what drives the engine: it may not import any of these (the planner fills its configs)
ABOVE_THE_ENGINE = (
    "posetsearch.spec",
    "posetsearch.planning.trainer_plan",
    "posetsearch.planning.planner",
    "posetsearch.api",
    "posetsearch.cli",
    "posetsearch.inference.pipeline",
    "posetsearch.probing.stage1",
    "posetsearch.training.stage2",
    "posetsearch.training.comparison",
    "posetsearch.tuning",
    "posetsearch.probing.probes",
)


def imported_modules(path, module: str | None = None) -> set[str]:
    """Every module a file imports, at the top or inside a function, relative ones resolved
    (``module``: the file's dotted name, when it does not lie in the checkout)."""
    module = module or ".".join(path.relative_to(ROOT).with_suffix("").parts)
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
    # the reader the tests here rely on: an import inside a function is found...
    names = imported_modules(PACKAGE / "agent" / "trainer.py")
    assert "posetsearch.running.checkpoints" in names  # inside PeriodicCheckpoint
    assert "posetsearch.agent.config" in names
    # ...and a relative one is resolved against the file's package
    source = tmp_path / "stage1.py"
    source.write_text("def f():\n    from ..running import runs\n    from .probes import x\n")
    names = imported_modules(source, module="posetsearch.probing.stage1")
    assert {"posetsearch.running.runs", "posetsearch.probing.probes"} <= names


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


def test_the_architecture_page_names_every_package_and_module():
    page = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    missing = [
        f"`{path.relative_to(PACKAGE).as_posix()}`"
        for path in _modules()
        if path.name != "__main__.py" and f"`{path.relative_to(PACKAGE).as_posix()}`" not in page
    ]
    missing += [f"`{d.name}/`" for d in _packages() if f"`{d.name}/`" not in page]
    assert not missing, f"docs/architecture.md does not name {missing}"


def _packages():
    return sorted(d for d in PACKAGE.iterdir() if (d / "__init__.py").exists())


def _layers() -> list[set[str]]:
    """The page's layers, bottom first: each a set of units (a package, or a top module)."""
    page = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    block = page.split("<!-- layers")[1].split("<!-- /layers -->")[0]
    layers = []
    for line in block.splitlines():
        if re.match(r"\d+\. ", line):
            names = re.findall(r"`([\w]+)(?:/|\.py)`", line.split(":")[0])
            layers.append(set(names))
    return layers


def _unit(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "posetsearch" or len(parts) < 2:
        return None
    if (PACKAGE / parts[1]).is_dir() or (PACKAGE / f"{parts[1]}.py").exists():
        return parts[1]
    return None  # a name of posetsearch/__init__.py (__version__)


def test_every_import_goes_down_the_layers_the_page_draws():
    """The page's layering holds: a unit imports only its own layer and those below it
    (so no two packages import each other)."""
    layers = _layers()
    layer_of = {unit: i for i, names in enumerate(layers) for unit in names}
    units = {p.name for p in _packages()} | {
        p.stem for p in PACKAGE.glob("*.py") if p.name != "__init__.py"
    }
    assert units == set(layer_of), (units - set(layer_of), set(layer_of) - units)
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).parts
        if rel == ("__init__.py",):
            continue
        unit = rel[0].removesuffix(".py")
        for name in imported_modules(path):
            target = _unit(name)
            if target is not None and layer_of[target] > layer_of[unit]:
                upward.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not upward, sorted(set(upward))


def test_no_circle_in_the_import_graph_of_modules():
    """Inside a package too, no module imports (at the top, in a function or for typing) one
    that imports it back, directly or round a longer circle."""
    import networkx as nx

    names = {
        ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): p
        for p in PACKAGE.rglob("*.py")
    }
    graph = nx.DiGraph()
    for module, path in names.items():
        graph.add_node(module)
        graph.add_edges_from(
            (module, target) for target in imported_modules(path, module) if target in names
        )
    graph.remove_edges_from(nx.selfloop_edges(graph))
    circles = sorted(sorted(c) for c in nx.simple_cycles(graph))
    assert not circles, circles


def test_importing_the_engine_loads_no_spec_module():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import posetsearch.agent.trainer, posetsearch.agent.learner, posetsearch.agent.config\n"
        "print([m for m in sys.modules if m.startswith('posetsearch.spec')])\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "[]", proc.stdout + proc.stderr


def test_the_command_line_calls_only_the_api():
    """cli.py parses and renders; every command's work is one call into api.py."""
    allowed = {
        "posetsearch",  # __version__
        "posetsearch.__version__",
        "posetsearch.api",
        "posetsearch.cli_options",
        "posetsearch.errors",
        "posetsearch.structure.render",  # the names of the show formats, for --help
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

    from posetsearch.running.executors import EXECUTORS, KINDS, executor_kind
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
