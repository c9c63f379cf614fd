"""Imports point one way: ``envs`` ← ``icrl`` ← ``attacks`` ← ``certify`` (a package imports only its own and lower ones).

Inside two packages the same holds one level down: ``icrl.rl`` (generic RL) ← the rest of ``icrl`` (inverse
constrained RL), and the mathematics of ``certify`` ← ``certify.app`` (the command-line application).

Every import statement of every module of the four packages is read with :mod:`ast` — at module level, inside
functions, classes and ``if``/``try``/``with`` blocks alike — and checked for three things:

* **direction**: a module never imports a package above its own, nor a part above its own inside its package
  (:data:`SUB_LAYERS`);
* **no cycle dodging**: a function never imports a module of the project (a function-local import of the
  project is how a cycle is hidden); a function-local import of a third-party library is allowed only to
  defer a heavy or optional dependency, and then the function says so in a ``# local:`` comment;
* **no private names across modules**: nothing named ``_name`` is imported from, or read as an attribute of,
  another module of the project, and no private module (``pkg._mod``) is imported from another package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The packages, lowest first; a module may import its own package and those before it.
LAYERS = ("envs", "icrl", "attacks", "certify")
RANK = {name: i for i, name in enumerate(LAYERS)}

#: Inside a package, its two parts, lower first, each named by a module prefix; ``None`` is the rest of the
#: package.  A module of the lower part imports nothing of the upper one.
SUB_LAYERS: dict[str, tuple[str | None, str | None]] = {"icrl": ("icrl.rl", None), "certify": (None, "certify.app")}


def _inside(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def part(module: str) -> int | None:
    """0 for a module of its package's lower part, 1 for the upper, ``None`` in a package without parts."""
    parts = SUB_LAYERS.get(module.split(".")[0])
    if parts is None:
        return None
    lower, upper = parts
    if lower is not None:
        return 0 if _inside(module, lower) else 1
    return 1 if _inside(module, str(upper)) else 0


def modules() -> list[Path]:
    """Every Python file of the four packages."""
    return sorted(p for pkg in LAYERS for p in (ROOT / pkg).rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imported(node: ast.Import | ast.ImportFrom, importer: str, is_package: bool) -> list[tuple[str, list[str]]]:
    """``(module, names)`` pairs of an import statement, relative imports resolved against ``importer``."""
    if isinstance(node, ast.Import):
        return [(alias.name, []) for alias in node.names]
    module = node.module or ""
    if node.level:
        base = importer.split(".")
        base = base if is_package else base[:-1]
        base = base[: len(base) - (node.level - 1)]
        module = ".".join([*base, module] if module else base)
    if not module:  # ``from ... import pkg``: the names are the modules
        return [(alias.name, []) for alias in node.names]
    return [(module, [alias.name for alias in node.names])]


def violations(path: Path, source: str | None = None) -> list[str]:
    """Every breach of the three rules in one file, as ``"file:line: what"``.

    Args:
        path: The file (under the repository root; its package decides its layer).
        source: Its text (default: read from ``path``).
    """
    source = path.read_text(encoding="utf-8") if source is None else source
    lines = source.splitlines()
    tree = ast.parse(source, filename=str(path))
    importer = _module_name(path)
    own = importer.split(".")[0]
    where = path.relative_to(ROOT)
    found: list[str] = []

    def visit(node: ast.AST, function: ast.AST | None) -> None:
        for child in ast.iter_child_nodes(node):
            inner = child if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) else function
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                check(child, function)
            visit(child, inner)

    def check(node: ast.Import | ast.ImportFrom, function: ast.AST | None) -> None:
        for module, names in _imported(node, importer, path.name == "__init__.py"):
            top = module.split(".")[0]
            at = f"{where}:{node.lineno}"
            if top in RANK:
                if RANK[top] > RANK[own]:
                    found.append(f"{at}: upward import of {module} ({own} sits below {top}; move what it needs "
                                 f"down to {own} or lower)")
                elif top == own and part(importer) == 0 and part(module) == 1:
                    found.append(f"{at}: upward import of {module} inside {own} ({importer} is in its lower part; "
                                 f"move what it needs down out of {module})")
                if function is not None:
                    found.append(f"{at}: function-local import of {module}; import it at module level (a local "
                                 "import of the project hides a cycle)")
                private = [n for n in names if n.startswith("_") and not n.startswith("__")]
                if private and module != importer:
                    found.append(f"{at}: private name(s) {private} imported from {module}; make them public or move them")
                if top != own and any(p.startswith("_") and not p.startswith("__") for p in module.split(".")):
                    found.append(f"{at}: private module {module} imported from another package")
            elif function is not None:
                body = lines[function.lineno - 1 : function.end_lineno]
                if not any("# local:" in line for line in body):
                    found.append(f"{at}: function-local import of {module} without a '# local:' comment saying "
                                 "which heavy or optional dependency it defers")

    visit(tree, None)
    aliases = _project_module_aliases(tree, importer, path.name == "__init__.py")
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                and node.attr.startswith("_") and not node.attr.startswith("__")):
            found.append(f"{where}:{node.lineno}: private name {node.attr} of {aliases[node.value.id]} used; make it "
                         "public or move it")
    return found


def _project_module_aliases(tree: ast.Module, importer: str, is_package: bool) -> dict[str, str]:
    """Local names bound to another module of the project (``import envs``, ``from certify import store``)."""
    aliases: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in RANK:
                    aliases[alias.asname or alias.name.split(".")[0]] = alias.name
        elif isinstance(node, ast.ImportFrom):
            for module, names in _imported(node, importer, is_package):
                if module.split(".")[0] in RANK:
                    for alias in node.names:
                        aliases[alias.asname or alias.name] = f"{module}.{alias.name}"
    aliases.pop(importer.split(".")[-1], None)
    return aliases


def test_every_import_points_down_and_is_at_module_level() -> None:
    problems = [v for path in modules() for v in violations(path)]
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    ("path", "source", "expected"),
    [
        ("icrl/x.py", "from certify import store\n", "upward import of certify"),
        ("envs/x.py", "def f():\n    import attacks.base\n", "upward import of attacks.base"),
        ("attacks/x.py", "def f():\n    from icrl.rl.policy import GaussianPolicy\n", "function-local import of icrl.rl.policy"),
        ("certify/x.py", "from certify.app.pipeline import _helper\n", "private name(s) ['_helper']"),
        ("certify/x.py", "from envs._bullet import quiet_stdout\n", "private module envs._bullet"),
        ("certify/x.py", "class A:\n    def f(self):\n        import matplotlib\n", "without a '# local:' comment"),
        ("certify/x.py", "from certify import bounds\nx = bounds._check(1)\n", "private name _check of certify.bounds"),
        ("icrl/sub/x.py", "from ..policy import GaussianPolicy\nfrom ... import certify\n", "upward import of certify"),
        ("icrl/rl/x.py", "from icrl.constraint import ConstraintNet\n", "upward import of icrl.constraint inside icrl"),
        ("certify/x.py", "from certify.app import store\n", "upward import of certify.app inside certify"),
        ("certify/propagation/x.py", "from certify.app.cli import main\n", "upward import of certify.app.cli"),
    ],
)
def test_the_check_finds_each_kind_of_breach(path: str, source: str, expected: str) -> None:
    found = violations(ROOT / path, source)
    assert any(expected in v for v in found), found
    assert all(v.startswith(path) for v in found), "each finding names the file and line"


@pytest.mark.parametrize(
    ("path", "source"),
    [
        ("certify/x.py", "import envs\nfrom attacks.registry import Models\nfrom icrl.rl.artifacts import load_policy\n"),
        ("certify/app/x.py", "from certify.bounds import LEMMAS\nfrom certify.app import store\n"),
        ("icrl/x.py", "from icrl.rl.policy import GaussianPolicy\n"),
        ("envs/x.py", "from envs._bullet import quiet_stdout\n"),
        ("attacks/x.py", "def f():\n    import ray  # local: an optional dependency\n"),
    ],
)
def test_the_check_accepts_what_is_allowed(path: str, source: str) -> None:
    assert violations(ROOT / path, source) == []
