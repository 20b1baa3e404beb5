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
        rel = path.relative_to(ROOT).as_posix()
        if rel == "herding/cli.py":  # the command line is the one place that knows all three
            continue
        forbidden = {"policies", "server", "torch", "stable_baselines3"}
        if rel == "herding/envs/vec.py":  # the stable-baselines3 shell over the batched core
            forbidden -= {"stable_baselines3"}
        bad = _imports(path) & forbidden
        assert not bad, f"{rel} imports {sorted(bad)}"


def test_importing_the_world_does_not_import_torch():
    import subprocess
    import sys

    code = "import herding, herding.envs, herding.rollout, sys; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_policies_import_no_server():
    for path in (ROOT / "policies").rglob("*.py"):
        assert "server" not in _imports(path), path
