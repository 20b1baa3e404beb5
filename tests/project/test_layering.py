"""The dependency rule, without exemptions: ``herding`` (the world) imports nothing of
``policies``, ``server``, torch or stable-baselines3; ``policies`` imports nothing of ``server``;
and inside ``herding``, ``policies`` and ``server`` no modules import one another in a circle.

Checked statically, every import statement of every module (at any depth: inside functions and
``if TYPE_CHECKING:`` blocks too, so an import moved into a function to dodge a circle is
still the circle), and at run time, importing every module of ``herding`` in a fresh
interpreter.
"""

from __future__ import annotations

import ast
import subprocess
import sys

import pytest

from tests.helpers import ROOT

UPWARD = {
    "herding": {"policies", "server", "torch", "stable_baselines3"},
    "policies": {"server"},
}
"""For each package, the top-level modules it must never import."""


def _imports(source: str) -> set[str]:
    """The top-level module names that ``source`` imports, at any depth of the module."""
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def _violations(package: str) -> list[str]:
    """'FILE imports [names]' for each module of ``package`` that imports upward."""
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        found = _imports(path.read_text()) & UPWARD[package]
        if found:
            bad.append(f"{path.relative_to(ROOT).as_posix()} imports {sorted(found)}")
    return bad


@pytest.mark.parametrize("package", sorted(UPWARD))
def test_no_module_imports_upward(package: str) -> None:
    assert _violations(package) == []


@pytest.mark.parametrize(
    "source",
    [
        "import policies",
        "import server.app",
        "from policies.registry import make",
        "import numpy, torch as t",
        "def f():\n    from stable_baselines3 import PPO\n",
        "class C:\n    def m(self):\n        import server\n",
        "try:\n    import torch\nexcept ImportError:\n    pass\n",
    ],
)
def test_the_check_sees_every_form_of_import(source: str) -> None:
    assert _imports(source) & UPWARD["herding"]


def test_the_check_lets_the_world_import_its_own_modules() -> None:
    source = "from herding.config import preset\nfrom . import rng\nimport numpy as np\n"
    assert not _imports(source) & UPWARD["herding"]


CIRCLE_FREE = ("herding", "policies", "server")
"""The packages inside which no modules import one another in a circle."""


def _internal(module: str, package: bool, source: str, modules: set[str]) -> set[str]:
    """The modules of ``modules`` that ``source`` (module ``module``; ``package``: it is an
    ``__init__``) imports by name, at any depth. ``from p import m`` imports module ``p.m``
    where that is a module, else ``p``; a parent package that Python imports on the way is
    not counted (every module of a package would import it)."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = module.split(".") if package else module.split(".")[:-1]
                base = ".".join(here[: len(here) - node.level + 1] + ([base] if base else []))
            found |= {f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                      for a in node.names}
    return (found & modules) - {module}


def _graph(sources: dict[str, tuple[bool, str]]) -> dict[str, set[str]]:
    """module → the modules it imports, for modules given as name → (is a package, source)."""
    names = set(sources)
    return {m: _internal(m, package, text, names) for m, (package, text) in sources.items()}


def _sources(package: str) -> dict[str, tuple[bool, str]]:
    """Every module of ``package`` in this tree: dotted name → (is a package, source)."""
    out = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        init = parts[-1] == "__init__"
        out[".".join(parts[:-1] if init else parts)] = (init, path.read_text())
    return out


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The modules that import one another in a circle, one sorted list per circle."""
    reach = {}
    for start in graph:
        seen: set[str] = set()
        todo = [start]
        while todo:
            for nxt in graph[todo.pop()] - seen:
                seen.add(nxt)
                todo.append(nxt)
        reach[start] = seen
    circles = {tuple(sorted(w for w in graph if w in reach[m] and m in reach[w]))
               for m in graph if m in reach[m]}
    return sorted(list(c) for c in circles)


@pytest.mark.parametrize("package", CIRCLE_FREE)
def test_no_modules_of_a_package_import_one_another_in_a_circle(package: str) -> None:
    assert _circles(_graph(_sources(package))) == []


@pytest.mark.parametrize(("sources", "circles"), [
    ({"p.a": "from p import b\n", "p.b": "from p.a import x\n"}, [["p.a", "p.b"]]),
    ({"p.a": "import p.b\n", "p.b": "def f():\n    from p import a\n"}, [["p.a", "p.b"]]),
    ({"p.a": "from p.b import B\n",
      "p.b": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from p.a import A\n"},
     [["p.a", "p.b"]]),
    ({"p.a": "from . import b\n", "p.b": "from .c import x\n", "p.c": "from .a import y\n",
      "p.d": "from p import a\n"}, [["p.a", "p.b", "p.c"]]),
    ({"p.a": "from p import b\n", "p.b": "import numpy\nfrom p.c import x\n",
      "p.c": "def f():\n    import p.d\n", "p.d": "import q.a\n"}, []),
], ids=["module-level", "inside-a-function", "type-checking", "three-relative", "none"])
def test_the_circle_check_sees_every_form_of_circle(
    sources: dict[str, str], circles: list[list[str]]
) -> None:
    assert _circles(_graph({m: (False, text) for m, text in sources.items()})) == circles


def test_the_circle_check_resolves_names_of_a_package_and_its_submodules() -> None:
    sources = {"p": (True, "from p.a import f\nfrom .sub import g\n"),
               "p.a": (False, "from p import sub\n"), "p.sub": (True, "from .. import a\n"),
               "p.sub.b": (False, "from . import c\n")}
    assert _graph(sources) == {"p": {"p.a", "p.sub"}, "p.a": {"p.sub"}, "p.sub": {"p.a"},
                               "p.sub.b": {"p.sub"}}
    assert _circles(_graph(sources)) == [["p.a", "p.sub"]]


def test_importing_every_module_of_the_world_imports_nothing_above_it() -> None:
    code = (
        "import importlib, pkgutil, sys, herding\n"
        "for m in pkgutil.walk_packages(herding.__path__, 'herding.'):\n"
        "    importlib.import_module(m.name)\n"
        "above = ('policies', 'server', 'torch', 'stable_baselines3')\n"
        "print(sorted(n for n in sys.modules if n.split('.')[0] in above))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"


def test_the_command_line_help_does_not_load_torch_or_the_server_stack() -> None:
    code = ("import contextlib, io, sys\nfrom server.cli import main\n"
            "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
            "    main(['--help'])\n"
            "print(sorted(n for n in ('torch', 'stable_baselines3', 'fastapi', 'viser', 'uvicorn')"
            " if n in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"
