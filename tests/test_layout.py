"""The package's import graph: commands import the library, never the reverse;
models never import Lightning; no import cycles between modules."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "sga"
ARCHITECTURE = ROOT / "docs" / "architecture.md"
#: command modules (name -> file): argument parsing and a call into the library
COMMANDS = {
    "sga.fit": "fit.py",
    "sga.evaluate": "evaluate.py",
    "sga.evaluate_retrieval": "evaluate_retrieval.py",
    "sga.evaluate_registration": "evaluate_registration.py",
    "sga.align": "align.py",
    "sga.relocalize": "relocalize.py",
    "sga.experiments": "experiments.py",
    "sga.build": "build.py",
    "sga.demo": "demo.py",
    "sga.index.cli": "index/cli.py",
    "sga.data.synth.cli": "data/synth/cli.py",
}
#: entry points and deprecated aliases: they only import a command's `main`
ENTRY_POINTS = {
    "sga.retrieval",
    "sga.register",
    "sga.index.__main__",
    "sga.data.synth.__main__",
}
TOP = set(COMMANDS) | ENTRY_POINTS
DATA_CORE = "sga.data (core)"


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


def _rules() -> list[tuple[str, set[str]]]:
    """(package, packages it may import) of each row of the architecture table,
    bottom row first."""
    rows = []
    lines = ARCHITECTURE.read_text().splitlines()
    start = lines.index("<!-- the layout table: tests/test_layout.py parses it -->")
    for line in lines[start + 3 :]:
        if not line.startswith("|"):
            break
        package, _, allowed = (c.strip() for c in line.strip("|").split("|"))
        rows.append((package.strip("`"), allowed))
    out: list[tuple[str, set[str]]] = []
    for package, allowed in rows:
        if allowed == "anything":
            names = {p for p, _ in rows}
        elif allowed.startswith("every package above but"):
            but = {n.strip("` ") for n in allowed.split("but", 1)[1].split(",")}
            names = {p for p, _ in out} - but
        else:
            names = {n.strip("` ") for n in allowed.split(",") if n.strip()}
        out.append((package, names))
    return out


RULES = dict(_rules())
ROW_PACKAGES = sorted((p for p in RULES if p not in (DATA_CORE, "commands")), key=len)


def _row(module: str) -> str:
    """The architecture row a module belongs to."""
    if module in TOP or module == "sga":  # `sga` only re-exports lazily
        return "commands"
    if module.startswith("sga.data.") and module.count(".") == 2:
        if module.split(".")[2] not in ("datamodule", "stats", "io", "cache", "synth"):
            return DATA_CORE
    best = [p for p in ROW_PACKAGES if module == p or module.startswith(p + ".")]
    assert best, f"{module} is in no row of docs/architecture.md"
    return max(best, key=len)


def test_the_architecture_table_names_every_package():
    assert "commands" in RULES and DATA_CORE in RULES, sorted(RULES)
    for module in MODULES:
        _row(module)  # asserts
    for package in RULES:
        if package not in ("commands", DATA_CORE):
            assert package in MODULES, f"docs/architecture.md names {package}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_follow_the_architecture_table(module):
    """Each sga import of `module` is allowed by its row of docs/architecture.md
    (or stays inside its own row)."""
    row = _row(module)
    allowed = RULES[row] | {row}
    bad = sorted(d for d in GRAPH[module] if _row(d) not in allowed)
    assert not bad, f"{module} ({row}) may not import {bad}: see docs/architecture.md"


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
    tree = ast.parse((SRC / COMMANDS[command]).read_text())
    public = {
        n.name
        for n in tree.body
        if isinstance(n, ast.FunctionDef | ast.ClassDef) and not n.name.startswith("_")
    }
    assert "main" in public
    assert public - {"main"} <= CLI_NAMES, sorted(public - {"main"})
    code = [n for n in tree.body if not isinstance(n, ast.Expr | ast.Import)]
    lines = sum(n.end_lineno - n.lineno + 1 for n in code)
    assert lines <= 150, f"{command}: {lines} lines of code besides the docstring"


@pytest.mark.parametrize("module", sorted(ENTRY_POINTS))
def test_entry_points_only_run_a_command(module):
    """`python -m` entry points and deprecated aliases import one command's main."""
    deps = GRAPH[module]
    assert deps and deps <= set(COMMANDS) | {f"{c}.main" for c in COMMANDS}, deps


def test_no_two_source_files_share_a_name_unless_the_map_says_why():
    from collections import Counter

    names = Counter(p.name for p in SRC.rglob("*.py"))
    doc = ARCHITECTURE.read_text()
    section = doc.split("## Names that appear twice, on purpose", 1)[1].split("\n## ")[
        0
    ]
    for name, n in names.items():
        if n > 1:
            assert f"{name}" in section, f"{n} files are called {name}"


def test_no_source_file_past_500_lines_unless_the_map_says_why():
    doc = ARCHITECTURE.read_text()
    section = doc.split("## Files past ~500 lines", 1)[1]
    for p in SRC.rglob("*.py"):
        n = len(p.read_text().splitlines())
        if n > 520:
            rel = str(p.relative_to(SRC))
            assert rel in section, f"{rel}: {n} lines"
            doc = ast.get_docstring(ast.parse(p.read_text())) or ""
            assert "past 500 lines on purpose" in doc, f"{rel}: its docstring says why"
