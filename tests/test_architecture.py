"""The import rules of docs/architecture.md, checked on the source: a layer that reaches into
one it may not use fails here, not in a review.

Only imports at module level count as the module's dependencies; an import inside a function
is flagged too, except for the one documented exception (``couav/cli/sim.py`` starts the
simulator lazily so that ``couav sim`` exists).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# which couav parts each part may import (itself always allowed); "*" = anything of couav.
# couav.errors, the one exception hierarchy, is a leaf that every part may raise from.
ALLOWED: dict[str, set[str]] = {
    "transport": {"errors"},
    "errors": set(),
    "geo": {"errors"},
    "records": {"errors", "geo", "record_text"},
    "record_text": set(),
    "supervise": {"errors"},
    # a tool around couav (tests, benches, rehearsals): runs ip/tc, writes a deployment file
    "mesh": {"errors", "transport"},
    "plan": {"geo", "errors"},
    "energy": {"records", "geo", "errors"},
    "agent": {"transport", "records", "geo", "plan", "errors"},
    "swarm": {"transport", "plan", "energy", "records", "geo", "errors"},
    "monitor": {"transport", "swarm", "plan", "energy", "records", "geo", "errors"},
    "demo": {"*"},
    "cli": {"*"},
    "__init__": {"*"},
}
SIM_MAY_IMPORT = {"energy", "records", "geo", "errors"}
# pure computation: no network, no autopilot, no web server
NO_IO_PARTS = {"plan", "energy"}
IO_LIBRARIES = {"zenoh", "mavsdk", "aiohttp", "socket", "asyncio"}  # pymavlink reads logs: allowed
LAZY_SIM_IMPORT_OK = {"couav/cli/sim.py"}


def _part(path: Path) -> str:
    rel = path.relative_to(ROOT / "couav")
    return rel.parts[0].removesuffix(".py")


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(module imported, at module level?) for every import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    top = {id(n) for n in tree.body}
    for n in tree.body:  # imports under `if TYPE_CHECKING:` / try at module level count as top
        if isinstance(n, (ast.If, ast.Try)):
            top |= {id(m) for m in ast.walk(n)}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, id(node) in top) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.module, id(node) in top))
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            base = path.relative_to(ROOT).parent.parts[
                : len(path.relative_to(ROOT).parent.parts) - node.level + 1
            ]
            found.append(
                (".".join(base + ((node.module,) if node.module else ())), id(node) in top)
            )
    return found


COUAV_FILES = sorted(p for p in (ROOT / "couav").rglob("*.py"))
SIM_FILES = sorted(p for p in (ROOT / "sim").rglob("*.py"))


@pytest.mark.parametrize("path", COUAV_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_each_couav_module_imports_only_what_its_layer_may(path: Path) -> None:
    part = _part(path)
    allowed = ALLOWED[part]
    rel = str(path.relative_to(ROOT))
    bad = []
    for module, top_level in _imports(path):
        root = module.split(".")[0]
        if root == "sim":
            if not (rel in LAZY_SIM_IMPORT_OK and not top_level):
                bad.append(f"{module} (couav never imports sim/)")
            continue
        if root == "couav":
            target = module.split(".")[1] if "." in module else "__init__"
            if target != part and "*" not in allowed and target not in allowed:
                bad.append(
                    f"{module} ({part} may import only {sorted(allowed) or 'nothing of couav'})"
                )
        elif part in NO_IO_PARTS and root in IO_LIBRARIES:
            bad.append(
                f"{module} ({part} is pure computation: no network, autopilot or event loop)"
            )
    assert not bad, f"{rel} imports " + "; ".join(bad)


@pytest.mark.parametrize("path", SIM_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_simulator_uses_only_couavs_flight_model_records_and_frames(path: Path) -> None:
    bad = [
        m
        for m, _ in _imports(path)
        if m.split(".")[0] == "couav"
        and (m.split(".")[1] if "." in m else "") not in SIM_MAY_IMPORT
    ]
    assert not bad, (
        f"{path.relative_to(ROOT)} imports {bad}; sim/ may use only couav.{sorted(SIM_MAY_IMPORT)}"
    )


def test_the_rules_see_every_part_of_the_package() -> None:
    parts = {_part(p) for p in COUAV_FILES}
    assert parts <= set(ALLOWED), (
        f"parts with no rule in docs/architecture.md: {sorted(parts - set(ALLOWED))}"
    )
    # the check can fail: a made-up import of the swarm from the agent is caught
    assert "swarm" not in ALLOWED["agent"] and "transport" not in ALLOWED["plan"]
    # the mesh tool is no part of an agent or of the library below the CLI and the demo
    assert all("mesh" not in ALLOWED[p] for p in ALLOWED if p not in ("demo", "cli", "__init__"))


# ---- no import cycles between modules ---------------------------------------------------------
# A cycle is two modules that each need the other: one of them holds code in the wrong place
# (and hides the dependency behind an import inside a function). Every import counts, at module
# level or inside a function; only those under ``if TYPE_CHECKING:`` do not (they never run).


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module(p): p for p in COUAV_FILES}


def _type_checking_only(tree: ast.Module) -> set[int]:
    skip: set[int] = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test):
            skip |= {id(m) for stmt in n.body for m in ast.walk(stmt)}
    return skip


def module_imports(path: Path) -> set[str]:
    """The couav modules ``path`` imports (``from couav.transport import keys`` is the module
    ``couav.transport.keys``; ``from couav.transport import Bus`` the package)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    skip = _type_checking_only(tree)
    here = _module(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names]
            out |= {n if n in MODULES else base for n in names}
    return {m for m in out if m in MODULES and m != here}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def test_no_two_modules_import_each_other() -> None:
    graph = {m: module_imports(p) for m, p in MODULES.items()}
    found = cycles(graph)
    assert not found, "import cycles: " + "; ".join(
        " <-> ".join(group)
        + " ("
        + ", ".join(f"{a} imports {b}" for a in group for b in sorted(graph[a]) if b in group)
        + ")"
        for group in found
    )
    # the check can fail: two modules that import each other, and a ring of three, are found
    assert cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c"]]
    assert module_imports(MODULES["couav.swarm.fleet"]) >= {"couav.transport.keys"}


def renamed_classes(tree: ast.AST) -> list[str]:
    """``from couav... import Name as Other`` of a class: a second name for one thing, or one
    name for two things that a rename would end (``Problem as Issue`` hid two Problems)."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in (
            "couav",
            "sim",
        ):
            for a in node.names:
                is_class = a.name[:1].isupper() and not a.name.isupper()
                if is_class and a.asname not in (None, a.name) and not a.asname.startswith("_"):
                    out.append(f"line {node.lineno}: {a.name} as {a.asname}")
    return out


def test_no_class_of_couav_is_imported_under_another_name() -> None:
    found = {
        str(p.relative_to(ROOT)): r
        for p in COUAV_FILES + SIM_FILES
        if (r := renamed_classes(ast.parse(p.read_text())))
    }
    assert found == {}
    # the check can fail: a class renamed on import is found, a module or constant is not
    code = "from couav.errors import Problem as Issue\nfrom couav.x import CAUSES as C, y as z\n"
    assert renamed_classes(ast.parse(code)) == ["line 1: Problem as Issue"]


# names still shared by two classes, each with the reason it waits (one name for one thing)
SHARED_CLASS_NAMES: dict[str, set[str]] = {}


def test_no_two_classes_share_a_name() -> None:
    where: dict[str, set[str]] = {}
    for p in COUAV_FILES + SIM_FILES:
        for node in ast.parse(p.read_text()).body:
            if isinstance(node, ast.ClassDef):
                where.setdefault(node.name, set()).add(p.relative_to(ROOT).as_posix())
    shared = {name: files for name, files in where.items() if len(files) > 1}
    assert shared == SHARED_CLASS_NAMES


def test_every_module_has_its_line_in_docs_modules_md() -> None:
    """docs/modules.md maps every module to its job: a module added, moved or removed without its
    line there fails here."""
    listed: set[str] = set()
    package = None
    for line in (ROOT / "docs" / "modules.md").read_text().splitlines():
        if line.startswith("## `") and line.endswith("/`"):
            package = line[4:-2]
        elif line.startswith("| `") and package is not None:
            listed.add(f"{package}/{line.split('`')[1]}")
    modules = {
        p.relative_to(ROOT).as_posix()
        for top in ("couav", "sim")
        for p in (ROOT / top).rglob("*.py")
        if p.name != "__init__.py"
    }
    assert not modules - listed, (
        f"modules without a line in docs/modules.md: {sorted(modules - listed)}"
    )
    assert not listed - modules, (
        f"docs/modules.md lists modules that do not exist: {sorted(listed - modules)}"
    )


def test_the_command_line_starts_without_the_planner_or_the_solvers() -> None:
    """Every couav process (an agent, each ``couav cmd``) builds the whole parser: a subcommand
    module that imports the planner at its top gave every agent scipy, clarabel and elkai
    (about 30 MiB of its RSS and 0.8 s of start-up) for nothing."""
    import subprocess
    import sys

    heavy = ("scipy", "sklearn", "clarabel", "elkai", "matplotlib", "couav.plan", "couav.energy")
    code = (
        "import sys; from couav.cli.main import build_parser; build_parser(); "
        f"print(' '.join(m for m in {heavy!r} if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"the couav parser imports {out.stdout.strip()}"


def test_couav_plan_documents_the_layer_spacing_it_uses() -> None:
    from couav.cli.main import build_parser
    from couav.swarm.plan_task import LAYER_M

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    layer = next(a for a in sub.choices["plan"]._actions if a.dest == "layer")
    assert f"LAYER_M: {LAYER_M:g})" in layer.help
