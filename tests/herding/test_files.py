"""The atomic-write helper: a finished file or the old one, never half, and no litter."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from herding.errors import InputError
from herding.files import atomic_write, atomic_write_json, held_alone


def test_text_bytes_and_json_are_written_whole(tmp_path: Path) -> None:
    assert atomic_write(tmp_path / "a" / "t.txt", "héllo\n").read_text() == "héllo\n"
    assert atomic_write(tmp_path / "b.bin", b"\x00\x01").read_bytes() == b"\x00\x01"
    atomic_write_json(tmp_path / "c.json", {"x": [1, 2]})
    assert json.loads((tmp_path / "c.json").read_text()) == {"x": [1, 2]}
    assert (tmp_path / "c.json").read_text().endswith("}\n")
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a", "b.bin", "c.json", "t.txt"]


def test_a_callback_gets_a_new_temporary_path_with_the_same_suffix(tmp_path: Path) -> None:
    seen: list[Path] = []

    def write(tmp: Path) -> None:
        seen.append(tmp)
        with open(tmp, "x") as f:  # the path is new: exclusive writers work too
            f.write("model")

    out = atomic_write(tmp_path / "m.zip", write)
    assert out.read_text() == "model"
    assert seen[0].parent == tmp_path and seen[0].suffix == ".zip" and seen[0] != out
    assert not seen[0].exists()


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = atomic_write(tmp_path / "f.json", "old")

    def fail(tmp: Path) -> None:
        tmp.write_text("half")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        atomic_write(path, fail)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.json"]


def test_the_file_gets_the_usual_permissions(tmp_path: Path) -> None:
    umask = os.umask(0o022)
    try:
        path = atomic_write(tmp_path / "p.txt", "x")
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o644


def test_a_callback_that_writes_nothing_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        atomic_write(tmp_path / "none.txt", lambda tmp: None)
    assert list(tmp_path.iterdir()) == []


def test_a_held_folder_is_refused_to_a_second_process_and_free_again_after(
        tmp_path: Path) -> None:
    import subprocess
    import sys

    child = ("import sys; from pathlib import Path; from herding.files import held_alone\n"
             "with held_alone(Path(sys.argv[1]), 'a test'):\n"
             "    print('holding', flush=True); sys.stdin.read()\n")
    proc = subprocess.Popen([sys.executable, "-c", child, str(tmp_path)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline() == "holding\n"  # the child holds the folder now
        with pytest.raises(InputError, match=rf"in use by a test \(process {proc.pid}\); wait"):
            with held_alone(tmp_path, "a search"):
                pass
    finally:
        proc.communicate("")  # the child lets go and ends
    with held_alone(tmp_path, "a search"):  # free again
        assert (tmp_path / ".lock").read_text() == f"a search (process {os.getpid()})\n"
