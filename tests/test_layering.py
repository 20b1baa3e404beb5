"""The dependency rule: the world imports nothing of the drivers or the server."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_herding_core_imports_no_policies_server_or_torch():
    for path in (ROOT / "herding").rglob("*.py"):
        if path.name == "cli.py":  # the command line is the one place that knows all three
            continue
        bad = _imports(path) & {"policies", "server", "torch", "stable_baselines3"}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_policies_import_no_server():
    for path in (ROOT / "policies").rglob("*.py"):
        assert "server" not in _imports(path), path
