"""No module of accel_rt/ or firmware_protocol/ reads another module's private names.

A private name (one leading underscore) is an implementation detail of the module that
defines it; a seam between modules is a public, documented name. The test walks the AST of
every module and fails on

* ``obj._name`` where ``obj`` is not ``self``/``cls`` and no code of this module defines
  ``_name`` (a ``def``/``class``, a class-body or module assignment, ``self._name = …``,
  a ``__slots__`` entry): reading or writing another module's object's privates;
* ``from module import _name``: importing another module's private name;
* importing a private module (``pkg._mod``) from outside the package ``pkg`` holding it
  (inside its own package a private module is a package-level helper, which is fine).

Names that third-party libraries document for use with an underscore are listed in
``DOCUMENTED`` with the reason.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("accel_rt", "firmware_protocol")

#: Underscore names that are public API of the library defining them.
DOCUMENTED = {
    # collections.namedtuple's documented methods and attribute
    "_replace": "namedtuple API",
    "_asdict": "namedtuple API",
    "_fields": "namedtuple API",
    "_make": "namedtuple API",
    # sys._getframe is documented (CPython implementation detail, but public)
    "_getframe": "sys._getframe, documented",
    # python-can's "Internal API" page: the hook a bus implements (or calls) to apply
    # its filters in software
    "_apply_filters": "can.BusABC._apply_filters, documented for interfaces",
}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _modules():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _package_of(path: Path) -> str:
    name = _module_name(path)
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _defined_here(tree: ast.AST) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif (
            isinstance(node, ast.Attribute)
            and isinstance(node.ctx, ast.Store)
            and isinstance(node.value, ast.Name)
            and node.value.id in ("self", "cls")
        ):
            names.add(node.attr)  # writing someone else's private is an access, not a definition
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Assign):
            for t in node.targets:
                if isinstance(t, ast.Name) and t.id == "__slots__":
                    for elt in ast.walk(node.value):
                        if isinstance(elt, ast.Constant) and isinstance(elt.value, str):
                            names.add(elt.value)
    return names


def _resolve(path: Path, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = _package_of(path).split(".")
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _violations(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    here = _defined_here(tree)
    package = _package_of(path)
    rel = path.relative_to(ROOT)
    found = []

    def private_module_outside(module: str) -> str | None:
        parts = module.split(".")
        for i, part in enumerate(parts):
            if _private(part):
                owner = ".".join(parts[:i])
                if not (package == owner or package.startswith(owner + ".")):
                    return ".".join(parts[: i + 1])
        return None

    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            v = node.value
            if isinstance(v, ast.Name) and v.id in ("self", "cls"):
                continue
            if isinstance(v, ast.Call) and isinstance(v.func, ast.Name) and v.func.id == "super":
                continue
            if node.attr in here or node.attr in DOCUMENTED:
                continue
            found.append(f"{rel}:{node.lineno}: {ast.unparse(node)}")
        elif isinstance(node, ast.ImportFrom):
            module = _resolve(path, node)
            bad = private_module_outside(module)
            if bad:
                found.append(f"{rel}:{node.lineno}: imports private module {bad}")
            for alias in node.names:
                if _private(alias.name):
                    target = f"{module}.{alias.name}"
                    # `from . import _helper` inside the package: a private module
                    if (
                        private_module_outside(target) is None
                        and (ROOT / Path(*target.split("."))).with_suffix(".py").exists()
                    ):
                        continue
                    if (ROOT / Path(*target.split("."))).is_dir() and private_module_outside(
                        target
                    ) is None:
                        continue
                    found.append(f"{rel}:{node.lineno}: from {module} import {alias.name}")
        elif isinstance(node, ast.Import):
            for alias in node.names:
                bad = private_module_outside(alias.name)
                if bad:
                    found.append(f"{rel}:{node.lineno}: imports private module {bad}")
    return found


def test_no_cross_module_private_access():
    found = [v for path in _modules() for v in _violations(path)]
    assert not found, "cross-module private access:\n" + "\n".join(found)


@pytest.mark.parametrize(
    "source, expected",
    [
        ("def f(o):\n    return o._x\n", 1),  # someone else's private
        (
            "class A:\n    def __init__(self):\n        self._x = 1\n\n"
            "def f(a):\n    return a._x\n",
            0,
        ),  # this module's own class
        ("from os.path import _joinrealpath\n", 1),
        ("from accel_rt.stream import _kernels\n", 1),  # private module of another package
        ("def f(t):\n    return t._replace(a=1)\n", 0),  # namedtuple API
        ("def f(d):\n    d._aligned = True\n", 1),  # writing another's private
    ],
)
def test_the_rule_itself(tmp_path, source, expected):
    """The checker flags what it should (so a green run means something)."""
    pkg = tmp_path / "accel_rt" / "replay"
    pkg.mkdir(parents=True)
    path = pkg / "probe.py"
    path.write_text(source)
    global ROOT
    saved, ROOT = ROOT, tmp_path
    try:
        assert len(_violations(path)) == expected
    finally:
        ROOT = saved
