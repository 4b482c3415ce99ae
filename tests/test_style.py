"""The style rules of the developers' guide that a machine can check (issue 10).

Over the three packages (``hil``, ``firmware_model``, ``virtual_plant``):

(a) every module that defines public names declares ``__all__``, and ``__all__`` names only
    what the module defines or imports;
(c) no function (method, nested function) is over :data:`MAX_LINES` lines, except the
    functions of :data:`LONG_ALLOWED`, each with the reason it stays whole.

Over the packages, ``tests/`` and ``benchmarks/``:

(b) no module uses another project module's private (``_name``) names: neither
    ``from X import _name`` nor ``X._name`` with ``X`` an imported project module, nor by string
    (``getattr``/``monkeypatch.setattr``/``mock.patch.object(X, "_name")``, ``mock.patch("X._name")``).
    Private names of other libraries (``os._exit``, ``argparse._SubParsersAction``) are not ours
    to rename; an object's private attributes (``self._x``, ``st._kc``) are not module names.

Each check is a function of one source text, so the tests below first show it catching a
small synthetic offender (and passing its corrected twin), then run it over the checkout.
"""
from __future__ import annotations

import ast
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hil", "firmware_model", "virtual_plant")
#: where (b) looks for users of private names: the packages and everything that imports them
USERS = PACKAGES + ("tests", "benchmarks")
#: "functions <= about 60 lines" (docstring and comments included, from the ``def`` line to the last line)
MAX_LINES = 60
#: functions allowed over MAX_LINES ("path::qualified name" -> why it stays in one piece)
LONG_ALLOWED = {
    # the integer step is the porting reference: it maps line for line onto board_step in
    # firmware_model/c/board.c, and a reviewer compares the two side by side (issue 10, "except the
    # integer step")
    "firmware_model/board_q.py::board_step": "maps line for line onto the C board_step",
    # the float reference step is compiled by numba into every batch kernel (hil.sim.loop) and is
    # read branch for branch against board_step (one branch per compensator, as in the integer step)
    "firmware_model/reference.py::controller_step": "the float twin of board_step, branch for branch",
}


# --------------------------------------------------------------------------- the checks
def is_private(name: str) -> bool:
    """``_name`` but not ``__dunder__``."""
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def module_name(path: Path) -> str:
    """``hil/sim/loop.py`` -> ``hil.sim.loop``; a package's ``__init__.py`` -> the package."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def source_files(*tops: str) -> list[Path]:
    """The ``*.py`` files under ``tops`` (no build folders, no caches)."""
    out = []
    for top in tops:
        for p in sorted((ROOT / top).rglob("*.py")):
            rel = p.relative_to(ROOT).parts
            if not any(part == "__pycache__" or part.startswith("build") for part in rel):
                out.append(p)
    return out


def _top_level_names(tree: ast.Module) -> tuple[list[str], set[str], list[str] | None]:
    """(defined names in order, imported names, the literal ``__all__`` or None)."""
    defined: list[str] = []
    imported: set[str] = set()
    all_: list[str] | None = None
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            defined.append(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                if isinstance(t, ast.Name) and t.id == "__all__":
                    all_ = list(ast.literal_eval(node.value))
                else:
                    defined += [e.id for e in ast.walk(t) if isinstance(e, ast.Name)]
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            imported |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, (ast.If, ast.Try)):          # guarded definitions / imports count too
            sub = ast.Module(body=list(ast.iter_child_nodes(node)), type_ignores=[])
            d, i, _ = _top_level_names(sub)
            defined += d
            imported |= i
    return defined, imported, all_


def all_problems(source: str) -> list[str]:
    """(a): a module with public names and no ``__all__``; an ``__all__`` entry that is not defined."""
    defined, imported, all_ = _top_level_names(ast.parse(source))
    public = [n for n in defined if not n.startswith("_")]
    if all_ is None:
        return [f"public names {', '.join(public[:6])}{' ...' if len(public) > 6 else ''} but no __all__"] \
            if public else []
    return [f"__all__ names {n!r}, which the module neither defines nor imports"
            for n in all_ if n not in defined and n not in imported]


def _resolve(me: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute module of ``from <node.module> import ...`` written in module ``me``."""
    if node.level == 0:
        return node.module or ""
    base = me.split(".") if is_package else me.split(".")[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def private_uses(source: str, me: str, project: set[str], is_package: bool = False) -> list[str]:
    """(b): ``from X import _y`` and ``X._y`` in module ``me`` for project modules X (``project``)."""
    tree = ast.parse(source)
    found = []
    modules: dict[str, str] = {}                 # local name -> project module it is bound to
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            src = _resolve(me, is_package, node)
            if src.split(".")[0] not in {m.split(".")[0] for m in project}:
                continue
            for a in node.names:
                if f"{src}.{a.name}" in project:
                    modules[a.asname or a.name] = f"{src}.{a.name}"
                if is_private(a.name) and src != me:
                    found.append(f"line {node.lineno}: from {'.' * node.level}{node.module or ''} import {a.name}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in {m.split(".")[0] for m in project}:
                    modules[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
    found += _private_strings(tree, me, project, modules)
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and is_private(node.attr)):
            continue
        chain, base = [], node
        while isinstance(base, ast.Attribute):
            chain.append(base.attr)
            base = base.value
        if not (isinstance(base, ast.Name) and base.id in modules):
            continue
        mod = modules[base.id]
        for attr in reversed(chain):             # walk down the submodules: hil.sim.loop._x
            if f"{mod}.{attr}" in project and not is_private(attr):
                mod = f"{mod}.{attr}"
                continue
            if is_private(attr) and mod != me:
                found.append(f"line {node.lineno}: {ast.unparse(node)}")
            break
    return sorted(set(found))


#: calls that name a module's attribute by a string: getattr(mod, "_x"), monkeypatch.setattr(mod, "_x", v),
#: mock.patch.object(mod, "_x")
_BY_NAME = {"getattr", "setattr", "hasattr", "delattr", "object"}


def _private_strings(tree: ast.AST, me: str, project: set[str], modules: dict[str, str]) -> list[str]:
    """The string forms of (b): ``setattr(mod, "_x", ...)`` and friends, ``mock.patch("pkg.mod._x")``."""
    tops = {m.split(".")[0] for m in project}
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        fn = node.func.id if isinstance(node.func, ast.Name) else getattr(node.func, "attr", "")
        args = node.args
        if fn in _BY_NAME and len(args) >= 2 and isinstance(args[0], ast.Name) and args[0].id in modules \
                and isinstance(args[1], ast.Constant) and isinstance(args[1].value, str) \
                and is_private(args[1].value) and modules[args[0].id] != me:
            found.append(f"line {node.lineno}: {ast.unparse(node)}")
        elif fn == "patch" and args and isinstance(args[0], ast.Constant) and isinstance(args[0].value, str):
            parts = args[0].value.split(".")
            if parts[0] in tops and any(is_private(x) for x in parts[1:]):
                found.append(f"line {node.lineno}: {ast.unparse(node)}")
    return found


def long_functions(source: str, limit: int = MAX_LINES) -> dict[str, int]:
    """(c): qualified name -> lines, for every function over ``limit`` lines (methods, nested too)."""
    out = {}

    def visit(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = f"{prefix}{child.name}"
                if not isinstance(child, ast.ClassDef) and child.end_lineno - child.lineno + 1 > limit:
                    out[name] = child.end_lineno - child.lineno + 1
                visit(child, name + ".")
            else:
                visit(child, prefix)
    visit(ast.parse(source), "")
    return out


def project_modules() -> set[str]:
    return {module_name(p) for p in source_files(*USERS)}


# --------------------------------------------------------------------------- each check can fail
def test_all_check_catches_a_module_without_all():
    assert all_problems("def f():\n    pass\n") == ["public names f but no __all__"]
    assert all_problems("X = 1\ndef f():\n    pass\n__all__ = ['X', 'f']\n") == []
    assert all_problems("def _helper():\n    pass\n") == []             # nothing public: nothing to declare
    assert all_problems('"""Only a docstring."""\n') == []


def test_all_check_catches_a_name_that_does_not_exist():
    assert all_problems("def f():\n    pass\n__all__ = ['f', 'g']\n") == \
        ["__all__ names 'g', which the module neither defines nor imports"]
    assert all_problems("from os import path\n__all__ = ['path']\n") == []      # a re-export is fine


PROJECT = {"hil", "hil.sim", "hil.sim.loop", "hil.sim.metrics", "tests.sim.test_x"}


@pytest.mark.parametrize("src", [
    "from hil.sim.loop import _board\n",
    "from hil.sim.loop import KERNELS, _board as b\n",
    "from hil.sim import loop\nloop._board(1)\n",
    "from hil.sim import loop as sim\nx = sim._batch_kernel.stats\n",
    "import hil.sim.loop\nhil.sim.loop._board(1)\n",
    "import hil.sim.loop as L\nL._board\n",
    "from .loop import _board\n",
    "def f():\n    from hil.sim.loop import _board\n",
    "from hil.sim import loop\nf = getattr(loop, '_board')\n",
    "from hil.sim import loop\ndef test(monkeypatch):\n    monkeypatch.setattr(loop, '_board', None)\n",
    "from unittest import mock\nfrom hil.sim import loop\nmock.patch.object(loop, '_board')\n",
    "from unittest import mock\nmock.patch('hil.sim.loop._board')\n",
])
def test_private_check_catches_each_form(src):
    assert len(private_uses(src, "hil.sim.metrics", PROJECT)) == 1, src


@pytest.mark.parametrize("src", [
    "from hil.sim.loop import batch_board, KERNELS\n",
    "from hil.sim import loop\nloop.KERNELS['vec']\n",
    "import os\nos._exit(0)\n",                                  # not a project module
    "import argparse\nargparse._SubParsersAction\n",
    "from hil.sim import loop\nloop.KERNELS._private_attr_of_a_value\n",   # an object's, not the module's
    "class A:\n    def f(self):\n        return self._x\n",
    "from collections import _chain\n",
    "from hil.sim import loop\nf = getattr(loop, 'KERNELS')\n",
    "from unittest import mock\nmock.patch('os._exit')\n",
    "from unittest import mock\nmock.patch('hil.sim.loop.KERNELS')\n",
])
def test_private_check_passes_public_uses(src):
    assert private_uses(src, "hil.sim.metrics", PROJECT) == [], src


def test_private_check_allows_a_module_its_own_names():
    assert private_uses("import hil.sim.loop\nhil.sim.loop._board\n", "hil.sim.loop", PROJECT) == []


def test_long_function_check_counts_lines_of_every_function():
    body = "".join(f"    x{j} = {j}\n" for j in range(59))
    at_limit = f"def f():\n{body}"                                # 60 lines: allowed
    assert long_functions(at_limit) == {}
    over = f"def f():\n{body}    return x0\n"                     # 61 lines
    assert long_functions(over) == {"f": 61}
    nested = "class C:\n    def m(self):\n        def inner():\n" + textwrap.indent(body + "    pass\n", "        ")
    assert long_functions(nested) == {"C.m": 62, "C.m.inner": 61}


def test_allow_list_entries_are_current():
    """Each allowed function exists and is still long (a split one leaves the list)."""
    for key in LONG_ALLOWED:
        path, name = key.split("::")
        long = long_functions((ROOT / path).read_text())
        assert name in long, f"{key} is no longer over {MAX_LINES} lines (or gone): remove it from LONG_ALLOWED"


# --------------------------------------------------------------------------- the checkout
def test_every_module_declares_all():
    bad = {}
    for p in source_files(*PACKAGES):
        if problems := all_problems(p.read_text()):
            bad[str(p.relative_to(ROOT))] = problems
    assert not bad, "\n".join(f"{k}: {'; '.join(v)}" for k, v in sorted(bad.items()))


def test_no_private_names_across_modules():
    project = project_modules()
    bad = {}
    for p in source_files(*USERS):
        if uses := private_uses(p.read_text(), module_name(p), project, p.name == "__init__.py"):
            bad[str(p.relative_to(ROOT))] = uses
    assert not bad, "\n".join(f"{k}: {'; '.join(v)}" for k, v in sorted(bad.items()))


def test_no_function_over_the_limit():
    bad = {}
    for p in source_files(*PACKAGES):
        rel = str(p.relative_to(ROOT))
        for name, n in long_functions(p.read_text()).items():
            if f"{rel}::{name}" not in LONG_ALLOWED:
                bad[f"{rel}::{name}"] = n
    assert not bad, "\n".join(f"{k}: {n} lines (limit {MAX_LINES})" for k, n in sorted(bad.items()))
