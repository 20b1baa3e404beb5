"""The installable package: the wheel holds the pages and the shipped agents, and a
non-editable install of it, away from the source tree, serves the pages and loads the agents.

The wheel is built offline (``pip wheel --no-deps --no-build-isolation``, with the project
venv's setuptools) from a copy of the project, so the checkout gets no build folders. The
install goes into a fresh venv whose own site-packages come first and which reaches the project
venv's packages (torch, stable-baselines3, fastapi, ...) through a ``.pth`` line, so nothing is
downloaded. (``venv --system-site-packages`` would reach the base interpreter's packages, not
the project venv's.)
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import sysconfig
import time
import urllib.request
import zipfile
from pathlib import Path

import pytest

from tests.helpers import ROOT

pytestmark = pytest.mark.wheel

PACKAGED = ["herding", "policies", "server", "web", "trained"]
"""The folders the wheel is made of (with pyproject.toml and README.md)."""


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project's wheel, built from a copy of the working tree."""
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for name in PACKAGED:
        shutil.copytree(ROOT / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "--no-build-isolation", "-w", str(dist), str(src)],
                   check=True, capture_output=True, text=True)
    (found,) = dist.glob("herding_testbed-*.whl")
    return found


def test_the_wheel_holds_the_code_pages_and_shipped_agents(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder, pattern in (("web", "*.*"), ("trained", "*.*"),
                            ("server/protocols", "*.toml"), ("herding/envs", "*.py"),
                            ("herding/measures", "*.py"), ("policies", "*.py")):
        on_disk = {f"{folder}/{p.name}" for p in (ROOT / folder).glob(pattern)
                   if p.is_file() and not p.name.endswith(".pyc")}
        assert on_disk and on_disk <= names, sorted(on_disk - names)
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "herding = server.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()


@pytest.fixture(scope="module")
def installed(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the wheel installed (not editable); returns its bin/ folder."""
    venv = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = Path(subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True).stdout.strip())
    (site / "project_venv.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q",
                    "--no-deps", "--no-index", str(wheel)], check=True, capture_output=True,
                   text=True)
    return venv / "bin"


def _run(exe: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(exe), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def test_the_install_uses_its_own_copy_not_the_source_tree(installed: Path,
                                                            tmp_path: Path) -> None:
    code = ("import herding, policies, server, web, trained\n"
            "from server.assets import web_dir\nfrom policies.hybrid import trained_dir\n"
            "print(herding.__file__, server.__file__, web_dir(), trained_dir())\n")
    out = _run(installed / "python", "-c", code, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    site = str(installed.parent)
    paths = out.stdout.split()
    assert len(paths) == 4 and all(p.startswith(site) for p in paths), (site, paths)


def test_the_installed_command_evaluates_the_shipped_agent(installed: Path,
                                                           tmp_path: Path) -> None:
    out = _run(installed / "herding", "eval", "--pair", "ts", "ts", "--trials", "2",
               "--out", str(tmp_path / "ev"), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "ev" / "summary.json").read_text())
    driver = summary["pairs"][0]["drivers"][0]
    assert driver["name"] == "ts" and driver["path"].startswith(str(installed.parent))


def test_the_installed_server_answers_its_start_page(installed: Path, tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [str(installed / "herding"), "serve", "--port", "0", "--partner", "dpmp",
         "--recordings", str(tmp_path / "rec")],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines: list[str] = []
        # a guard against a hang, not a timing: a fresh install compiles its kernels in every
        # worker, which took over 120 s beside three trainings and another test process
        deadline = time.monotonic() + 600
        base = None
        while base is None and time.monotonic() < deadline and proc.poll() is None:
            line = proc.stdout.readline()  # type: ignore[union-attr]
            lines.append(line)
            m = re.search(r"Open (http://[\d.]+:\d+)/", line)
            base = m.group(1) if m else None
        assert base, "the server did not start: " + "".join(lines)
        for path, needle in (("/", b"<html"), ("/web/play.js", b"")):
            with urllib.request.urlopen(base + path, timeout=10) as r:
                assert r.status == 200 and needle in r.read()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
