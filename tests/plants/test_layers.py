"""The layers of the package, read from the source: every module's imports (module level
and inside functions, not ``if TYPE_CHECKING:`` blocks) parsed with ``ast``, and the
machinery searched for per-plant tables."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "nmpc_gym"
SHIPPED = tuple(sorted(p.name for p in (PKG / "plants").iterdir()
                       if (p / "__init__.py").is_file()))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in PKG.rglob("*.py")}
PACKAGES = {_module_name(p) for p in PKG.rglob("__init__.py")}


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(path: Path, name: str) -> set[str]:
    """The nmpc_gym modules ``path`` imports at run time (``from a import b`` counts as
    ``a.b`` where that is a module)."""
    tree = ast.parse(path.read_text(), str(path))
    out: set[str] = set()
    package = name if name in PACKAGES else name.rpartition(".")[0]

    def visit(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.orelse:
                    visit_one(sub)
                continue
            visit_one(child)

    def visit_one(child):
        if isinstance(child, ast.Import):
            out.update(a.name for a in child.names)
        elif isinstance(child, ast.ImportFrom):
            base = child.module or ""
            if child.level:
                up = package.split(".")[: len(package.split(".")) - child.level + 1]
                base = ".".join(up + ([base] if base else []))
            out.add(base)
            for a in child.names:
                if f"{base}.{a.name}" in MODULES:
                    out.add(f"{base}.{a.name}")
        visit(child)

    visit(tree)
    return {m for m in out if m == "nmpc_gym" or m.startswith("nmpc_gym.")}


IMPORTS = {name: _imports(path, name) for name, path in MODULES.items()}

#: Known violations, each to be removed where it is fixed (the tests fail on a new one,
#: and on one listed here that is gone); none today.
KNOWN: set[tuple[str, str]] = set()


def _check(bad) -> None:
    """Fail on a violation not in KNOWN; return those of KNOWN still present."""
    new = [b for b in bad if b not in KNOWN]
    assert not new, new


def _in(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def _plant_package(module: str) -> str | None:
    """``nmpc_gym.plants.<name>`` of a module inside a plant package, else None."""
    parts = module.split(".")
    if len(parts) >= 3 and parts[:2] == ["nmpc_gym", "plants"] and parts[2] in SHIPPED:
        return ".".join(parts[:3])
    return None


def test_the_import_graph_is_read():
    assert "nmpc_gym.plants.spec" in IMPORTS["nmpc_gym.envs.base"]
    assert "nmpc_gym.agents.estimator_settings" in IMPORTS["nmpc_gym.agents.tuning"]
    assert len(SHIPPED) >= 3


def test_envs_and_agents_never_import_each_other():
    bad = [(m, i) for m, deps in IMPORTS.items() for i in deps
           if (_in(m, "nmpc_gym.envs") and _in(i, "nmpc_gym.agents"))
           or (_in(m, "nmpc_gym.agents") and _in(i, "nmpc_gym.envs"))]
    _check(bad)


def test_nothing_below_imports_the_programs():
    below = ("nmpc_gym.plants", "nmpc_gym.envs", "nmpc_gym.agents", "nmpc_gym.models")
    top = ("nmpc_gym.evaluation", "nmpc_gym.training", "nmpc_gym.realtime",
           "nmpc_gym.commands")
    bad = [(m, i) for m, deps in IMPORTS.items() if _in(m, *below)
           for i in deps if _in(i, *top)]
    _check(bad)


def test_the_machinery_never_imports_a_plant_package():
    """envs and agents find plants by name through the registry
    (``nmpc_gym.plants.spec``, ``nmpc_gym.plants.registry`` and the other plant-layer
    modules are fine)."""
    bad = [(m, i) for m, deps in IMPORTS.items() if _in(m, "nmpc_gym.envs", "nmpc_gym.agents")
           for i in deps if _plant_package(i)]
    _check(bad)


def test_the_known_violations_are_still_there():
    """A known violation that is gone must leave KNOWN (so KNOWN never hides a new one)."""
    gone = [(m, i) for m, i in KNOWN if i not in IMPORTS.get(m, ())]
    assert not gone, f"fixed: remove {gone} from KNOWN"


def _node(module: str) -> str:
    """The node of the package graph: the module's package (a plant package counts as
    its own); the modules directly in ``nmpc_gym`` (programs and helpers beside the
    subpackages) are nodes of their own."""
    if module in PACKAGES:
        return module
    parent = module.rpartition(".")[0]
    return module if parent == "nmpc_gym" else parent


def _package_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for m, deps in IMPORTS.items():
        a = _node(m)
        for i in deps:
            if (m, i) in KNOWN:
                continue
            b = _node(i if i in MODULES else i.rpartition(".")[0] or i)
            if a == b or b.startswith(a + "."):  # a package importing its own parts
                continue
            graph.setdefault(a, set()).add(b)
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(v):
        state[v] = 1
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state:
                found = dfs(w)
                if found:
                    return found
        stack.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state:
            found = dfs(v)
            if found:
                return found
    return None


def test_the_package_graph_has_no_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]  # it finds one
    assert _cycle({"a": {"b"}, "b": set()}) is None
    cycle = _cycle(_package_graph())
    assert cycle is None, " -> ".join(cycle)


# ------------------------------------------------------------------------ no plant tables
MACHINERY = [PKG / "envs", PKG / "agents", PKG / "evaluation", PKG / "training",
             PKG / "realtime", PKG / "__init__.py", PKG / "commands.py"]


def _plant_keys() -> set[str]:
    """The shipped plants' names and env ids (and the ids' short forms)."""
    import nmpc_gym

    keys = set(SHIPPED)
    for env_id in nmpc_gym.ENV_IDS:
        keys |= {env_id, env_id.split("/")[-1]}
    return keys


def _literal_keys(tree: ast.AST) -> list[tuple[int, str]]:
    """String constants used as table keys: dict keys, ``==``/``in`` comparisons with a
    name, and the elements of tuples or lists of two or more plant-naming strings."""
    keys = _plant_keys()
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for k in node.keys:
                if isinstance(k, ast.Constant) and k.value in keys:
                    found.append((k.lineno, k.value))
                # a key that is a tuple holding a plant name: ("ppo", "Arm-v0")
                if isinstance(k, ast.Tuple):
                    found += [(e.lineno, e.value) for e in k.elts
                              if isinstance(e, ast.Constant) and e.value in keys]
        elif isinstance(node, ast.Compare):
            for c in [node.left, *node.comparators]:
                if isinstance(c, ast.Constant) and c.value in keys:
                    found.append((c.lineno, c.value))
        elif isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            named = [e for e in node.elts if isinstance(e, ast.Constant) and e.value in keys]
            if len(named) >= 2:
                found += [(e.lineno, e.value) for e in named]
        elif isinstance(node, ast.Assign):
            v = node.value
            if isinstance(v, ast.Constant) and v.value in keys:
                found.append((v.lineno, v.value))
    return found


def _machinery_files():
    for target in MACHINERY:
        yield from ([target] if target.is_file() else sorted(target.rglob("*.py")))


def test_the_table_finder_finds_tables():
    code = ('A = {"arm": 1}\nB = ("nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0")\n'
            'if plant == "crane":\n    pass\nC = {("ppo", "Arm-v0"): 1.0}\nD = "arm"\n'
            '"""Docstrings may name the arm, crane and mobile_robot."""\n')
    assert [v for _, v in _literal_keys(ast.parse(code))] == [
        "arm", "nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0", "crane", "Arm-v0", "arm"] or sorted(
        v for _, v in _literal_keys(ast.parse(code))) == sorted(
        ["arm", "nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0", "crane", "Arm-v0", "arm"])


@pytest.mark.parametrize("path", list(_machinery_files()),
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_no_per_plant_table_in_the_machinery(path):
    found = _literal_keys(ast.parse(path.read_text(), str(path)))
    assert not found, f"{path.relative_to(ROOT)}: plant names as table keys at {found}"


def test_no_plant_package_is_named_in_the_machinery():
    """The machinery's code names no plant package (docstrings and comments may)."""
    pattern = re.compile(r"nmpc_gym\.plants\.(" + "|".join(SHIPPED) + r")\b")
    bad = []
    for path in _machinery_files():
        tree = ast.parse(path.read_text(), str(path))
        docs = {id(n.body[0].value) for n in ast.walk(tree)
                if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef,
                                  ast.AsyncFunctionDef))
                and n.body and isinstance(n.body[0], ast.Expr)
                and isinstance(n.body[0].value, ast.Constant)}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                    and id(node) not in docs and pattern.search(node.value)):
                bad.append((str(path.relative_to(ROOT)), node.lineno, node.value[:60]))
    assert not bad, bad
