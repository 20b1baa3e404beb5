"""The dependency rule, without exemptions: ``herding`` (the world) imports nothing of
``policies``, ``server``, torch or stable-baselines3; ``policies`` imports nothing of ``server``.

Checked twice: statically, every import statement of every module (at any depth: inside
functions too), and at run time, importing every module of ``herding`` in a fresh interpreter.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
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
