"""The package's import structure, read from the source with ``ast`` (nothing is imported).

(a) No import cycle among memrl_trl's modules. (b) No module outside ``memrl_trl/envs/`` and ``memrl_trl/exact/``
imports a *family module*: everything a family offers beyond the contract reaches the rest of the library through
the env (``memrl_trl.envs.family``'s protocols), never by name.

How imports become edges:

* every ``import`` and ``from ... import`` statement counts, at module level and inside functions or classes
  (a function-level import still runs, only later), and so does ``importlib.import_module("<constant>")``;
  imports under ``if TYPE_CHECKING:`` do not (they never run);
* ``from pkg import name`` is an edge to ``pkg.name`` when that is a module, else to ``pkg`` (its ``__init__``);
* a package's ``__init__`` re-exports count: ``memrl_trl/envs/__init__.py`` importing ``grid_navigation`` is an
  edge, and a ``from memrl_trl.envs import GridNavigationEnv`` elsewhere is, for rule (b), an import of the module
  that defines the name (the re-export is followed to its origin);
* importing ``pkg.sub`` is *not* also an edge to ``pkg``'s ``__init__``, although Python runs it first. Counted, it
  would make a cycle of almost anything: ``memrl_trl/__init__.py`` reaches the CLI (lazily, in ``__getattr__``),
  the CLI reaches every module, and every module is inside ``memrl_trl``. A package ``__init__`` that only
  re-exports its submodules cannot take part in a real cycle through that implicit edge unless one of its
  submodules imports the package itself, which the explicit edges catch.

Modules are discovered from the files, so the test holds whatever modules exist (``trainer.py`` being split into
others changes nothing here).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "memrl_trl"

#: modules of memrl_trl/envs/ that every family shares (the contract, the task samplers, the env transforms, the
#: package inits); every *other* module under memrl_trl/envs/ is a family module (grid_navigation, point_navigation,
#: locomotion, metaworld, gym_*, grid_actions, plots.*), found from the files so a new family is covered without an
#: edit here
SHARED_ENV_MODULES = {"memrl_trl.envs", "memrl_trl.envs.family", "memrl_trl.envs.tasks", "memrl_trl.envs.transforms",
                      "memrl_trl.envs.plots"}
#: packages whose modules may import family modules: the envs themselves and the grid's tabular model
FAMILY_IMPORTERS = ("memrl_trl.envs", "memrl_trl.exact")
#: (importer, family module) -> why it is allowed; empty today. An entry needs a reason and, if temporary, an issue.
KNOWN_EXCEPTIONS: dict[tuple[str, str], str] = {}


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def discover(package: Path = PACKAGE) -> dict[str, Path]:
    """Every module of the package: dotted name -> file."""
    return {module_name(p, package.parent): p for p in sorted(package.rglob("*.py"))}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _import_nodes(tree: ast.AST):
    """Import statements and constant ``importlib.import_module`` calls anywhere in ``tree``, except under
    ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str) and (
                    (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                    or (isinstance(node.func, ast.Name) and node.func.id in ("import_module", "__import__"))):
            yield ast.Import(names=[ast.alias(name=node.args[0].value)])
        stack.extend(ast.iter_child_nodes(node))


def _resolve(name: str, modules) -> str | None:
    """The module ``name`` denotes: itself, or the closest enclosing module (an attribute path); None if outside."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def _base(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    parts = module.split(".")
    parts = parts if is_package else parts[:-1]
    parts = parts[: len(parts) - (node.level - 1)]
    return ".".join(parts + ([node.module] if node.module else []))


def imports_of(modules: dict[str, Path]) -> dict[str, dict[str, set[str]]]:
    """module -> {imported module -> names imported from it (empty for ``import x``)}, within the package."""
    graph: dict[str, dict[str, set[str]]] = {}
    for module, path in modules.items():
        edges: dict[str, set[str]] = {}
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in _import_nodes(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    target = _resolve(alias.name, modules)
                    if target:
                        edges.setdefault(target, set())
                continue
            base = _base(module, path.name == "__init__.py", node)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                if sub in modules:
                    edges.setdefault(sub, set())
                else:
                    target = _resolve(base, modules)
                    if target:
                        edges.setdefault(target, set()).add(alias.name)
        edges.pop(module, None)
        graph[module] = edges
    return graph


def find_cycles(graph: dict[str, set[str] | dict]) -> list[list[str]]:
    """The strongly connected components with more than one node, or with a self-edge (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def origin(module: str, name: str, graph, modules) -> str:
    """The module that defines ``name`` imported from ``module``: a package ``__init__``'s re-export is followed to
    the submodule it imports the name from (transitively); otherwise ``module`` itself."""
    if modules[module].name != "__init__.py":
        return module
    for target, names in graph[module].items():
        if name in names and target != module:
            return origin(target, name, graph, modules)
    return module


def _inside(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def is_family_module(module: str) -> bool:
    return _inside(module, "memrl_trl.envs") and module not in SHARED_ENV_MODULES


def family_imports_outside_envs(graph, modules) -> list[tuple[str, str]]:
    """(importer, family module) for every import of a family module from outside envs/ and exact/."""
    bad = []
    for importer, edges in graph.items():
        if any(_inside(importer, package) for package in FAMILY_IMPORTERS):
            continue
        for target, names in edges.items():
            hits = {target} | {origin(target, n, graph, modules) for n in names}
            bad.extend((importer, t) for t in sorted(hits) if is_family_module(t))
    return sorted(set(bad) - set(KNOWN_EXCEPTIONS))


# ---- the checks ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def package():
    modules = discover()
    return modules, imports_of(modules)


def test_the_package_is_read_with_function_level_imports_and_re_exports(package):
    modules, graph = package
    assert {"memrl_trl", "memrl_trl.envs", "memrl_trl.envs.family", "memrl_trl.exact.tabular"} <= set(modules)
    # a module-level import, a function-level one (GridNavigationEnv.exact_model) and a re-export
    assert "memrl_trl.envs.family" in graph["memrl_trl.envs.grid_navigation"]
    assert "memrl_trl.exact.tabular" in graph["memrl_trl.envs.grid_navigation"]
    assert "memrl_trl.envs.grid_navigation" in graph["memrl_trl.envs"]
    assert origin("memrl_trl.envs", "GridNavigationEnv", graph, modules) == "memrl_trl.envs.grid_navigation"
    # an import under `if TYPE_CHECKING:` is no edge (exact/oracle.py's TabularGrid, an annotation)
    assert "memrl_trl.exact.tabular" not in graph["memrl_trl.exact.oracle"]


def test_no_import_cycle(package):
    _, graph = package
    cycles = find_cycles(graph)
    assert not cycles, "import cycles among memrl_trl modules (break each, e.g. move the shared piece into a " \
                       f"module both can import): {cycles}"


def test_no_family_module_is_imported_outside_envs_and_exact(package):
    modules, graph = package
    bad = family_imports_outside_envs(graph, modules)
    assert not bad, ("these modules import a task family by name; reach it through the env and the protocols of "
                     f"memrl_trl.envs.family instead (or add a KNOWN_EXCEPTIONS entry with a reason): {bad}")


def test_known_exceptions_are_still_needed(package):
    modules, graph = package
    everything = set()
    for importer, edges in graph.items():
        for target, names in edges.items():
            everything |= {(importer, t) for t in {target} | {origin(target, n, graph, modules) for n in names}}
    assert set(KNOWN_EXCEPTIONS) <= everything, set(KNOWN_EXCEPTIONS) - everything


# ---- the checks can fail ---------------------------------------------------------------------------------------
def test_the_cycle_finder_finds_cycles_and_only_cycles():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert find_cycles({"a": {"a"}}) == [["a"]]
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": set(), "d": {"b", "c"}}) == []
    assert find_cycles({"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"c"}}) == [["a", "b"], ["c", "d"]]


def test_a_synthetic_package_with_a_cycle_and_a_family_import_fails_both_checks(tmp_path):
    """A small package on disk, read exactly as memrl_trl is: a function-level import closes a cycle, and a
    module outside envs/ imports a family class through the envs package's re-export."""
    pkg = tmp_path / "memrl_trl"
    (pkg / "envs").mkdir(parents=True)
    files = {
        "__init__.py": "",
        "a.py": "from memrl_trl import b\n",
        "b.py": "def f():\n    import memrl_trl.a\n",
        "trainerish.py": "from memrl_trl.envs import GridEnv\n",
        "typed.py": ("from typing import TYPE_CHECKING\n"
                     "if TYPE_CHECKING:\n    from memrl_trl.envs.grid import GridEnv\n"),
        "envs/__init__.py": "from memrl_trl.envs.grid import GridEnv\nfrom memrl_trl.envs.family import helper\n",
        "envs/family.py": "def helper():\n    pass\n",
        "envs/grid.py": "from .family import helper\nclass GridEnv:\n    pass\n",
    }
    for name, text in files.items():
        (pkg / name).write_text(text)
    modules = discover(pkg)
    graph = imports_of(modules)
    assert graph["memrl_trl.envs.grid"] == {"memrl_trl.envs.family": {"helper"}}       # a relative import
    assert find_cycles(graph) == [["memrl_trl.a", "memrl_trl.b"]]
    assert family_imports_outside_envs(graph, modules) == [("memrl_trl.trainerish", "memrl_trl.envs.grid")]


# ---- docs/architecture.md draws the package as its imports -----------------------------------------------------
DRAWING = ROOT / "docs" / "architecture.md"
#: imported from everywhere and importing only each other: left out of the drawing (its text says so)
SUPPORT = {"checkpoint", "rundir", "validation", "interrupts", "loggers", "plotting", "stats", "streams", "distributed",
           "peer_watch", "pickle_scan", "resume", "trust", "allocator"}


def part(module: str) -> str:
    """The drawing's node of a module: its folder under memrl_trl, or its own name at the top level."""
    parts = module.split(".")
    if len(parts) == 1:
        return "memrl_trl"
    return "main" if parts[1] == "__main__" else parts[1]


def part_imports(graph) -> set[tuple[str, str]]:
    return {(part(a), part(b)) for a, edges in graph.items() for b in edges if part(a) != part(b)}


def drawn_arrows(text: str) -> tuple[set[tuple[str, str]], set[tuple[str, str]]]:
    """(solid, dotted) arrows of the ```mermaid block of the page."""
    block = text.split("```mermaid", 1)[1].split("```", 1)[0]
    solid, dotted = set(), set()
    for line in block.splitlines():
        for arrow, out in (("-.->", dotted), ("-->", solid)):
            if arrow in line:
                a, b = (s.strip() for s in line.split(arrow))
                out.add((a, b))
                break
    return solid, dotted


def test_the_drawing_of_the_package_is_its_imports(package):
    _, graph = package
    imports = part_imports(graph)
    solid, dotted = drawn_arrows(DRAWING.read_text())
    into_support = {(a, b) for a, b in imports if b in SUPPORT}
    support_out = {(a, b) for a, b in imports if a in SUPPORT and b not in SUPPORT}
    assert not support_out, f"a support module imports a part of the library; draw it or move it: {support_out}"
    expected = imports - into_support
    assert solid == expected, (f"docs/architecture.md's drawing differs from the imports: drawn but not imported "
                               f"{sorted(solid - expected)}, imported but not drawn {sorted(expected - solid)}")
    assert not dotted & imports, "a dotted arrow (made from the config) is an import: draw it solid"


def test_the_drawing_check_sees_a_missing_and_an_extra_arrow():
    graph = {"memrl_trl.trainer": {"memrl_trl.build": set(), "memrl_trl.rundir": set()},
             "memrl_trl.build": {"memrl_trl.envs.family": set()}, "memrl_trl.envs.family": {}}
    assert part_imports(graph) == {("trainer", "build"), ("trainer", "rundir"), ("build", "envs")}
    solid, dotted = drawn_arrows("x\n```mermaid\nflowchart TD\n    trainer --> build\n    build -.-> meta\n```\n")
    assert solid == {("trainer", "build")} and dotted == {("build", "meta")}
    assert solid != part_imports(graph) - {("trainer", "rundir")}       # build --> envs is not drawn
