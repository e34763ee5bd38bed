"""The package's import graph: commands import the library, never the reverse;
models never import Lightning; no import cycles between modules."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "sga"
COMMANDS = {
    "fit",
    "evaluate",
    "align",
    "register",
    "build",
    "retrieval",
    "index",
    "demo",
}
TOP = {f"sga.{c}" for c in COMMANDS}


def _module(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """sga modules imported anywhere in `path` (in functions too)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        out |= {n for n in names if n == "sga" or n.startswith("sga.")}
    return out


MODULES = {_module(p): p for p in SRC.rglob("*.py")}
GRAPH = {
    m: {i for i in _imports(p) if i in MODULES and i != m} for m, p in MODULES.items()
}


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m not in TOP))
def test_library_modules_import_no_command(module):
    bad = sorted(GRAPH[module] & TOP)
    assert not bad, f"{module} imports the command module(s) {bad}"


def test_no_module_below_lit_imports_lit():
    for m, deps in GRAPH.items():
        if m in TOP or m.startswith("sga.lit") or m == "sga":
            continue
        assert not {d for d in deps if d.startswith("sga.lit")}, m


def test_no_import_cycles():
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for d in sorted(GRAPH[m]):
            # a package's __init__ re-exporting its submodules is not a cycle
            if d.startswith(m + ".") or m.startswith(d + "."):
                continue
            if state.get(d) == 1:
                pytest.fail("import cycle: " + " -> ".join([*stack, m, d]))
            if d not in state:
                visit(d, [*stack, m])
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m, [])


def test_models_load_without_lightning_and_the_data_api_is_exported_lazily():
    """Models, the aligner and `sga.data` load no Lightning (a notebook or a robot
    uses them alone); `from sga.data import ScanNetSGDataModule` still works (it
    lived only in a submodule). One interpreter for both: each start costs ~12 s."""
    code = (
        "import sys, sga.models, sga.pipelines.aligner, sga.pipelines.align_graphs, "
        "sga.data; print('lightning' in sys.modules); "
        "from sga.data import ScanNetSGDataModule, GraphPair, read_topology_map; "
        "import sga.data.datamodule as d; print(ScanNetSGDataModule is d."
        "ScanNetSGDataModule, 'lightning' in sys.modules, sorted(sga.data.__all__)"
        " == sorted(dir(sga.data)))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.split() == ["False", "True", "True", "True"], r.stderr[-2000:]


#: what a command module may define besides `main` and private helpers: the CLI
#: class of LightningCLI and the two checks it runs on a `--ckpt_path`
CLI_NAMES = {"SGACLI", "find_last_checkpoint", "check_checkpoint"}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_commands_are_thin(command):
    """A command parses arguments and calls the library: its only public function
    is `main` (the library code it runs lives in pipelines/ and below)."""
    tree = ast.parse((SRC / f"{command}.py").read_text())
    public = {
        n.name
        for n in tree.body
        if isinstance(n, ast.FunctionDef | ast.ClassDef) and not n.name.startswith("_")
    }
    assert "main" in public
    assert public - {"main"} <= CLI_NAMES, sorted(public - {"main"})
    code = [n for n in tree.body if not isinstance(n, ast.Expr | ast.Import)]
    lines = sum(n.end_lineno - n.lineno + 1 for n in code)
    assert lines <= 150, f"{command}.py: {lines} lines of code besides the docstring"
