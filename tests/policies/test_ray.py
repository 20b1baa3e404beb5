"""Sweeps on Ray (``policies.sweep``): on a local Ray instance of 2 CPUs, ``reproduce``, the
cross-play grid and a fit give what they give without Ray, for the same seeds; and ``--ray``
fails with one clear sentence when ray is missing or the cluster cannot be reached."""

from __future__ import annotations

import json
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from herding.humans import read_human_dir
from server.cli import main
from tests.policies.test_fit import CONFIG, TINY, write_humans
from tests.policies.test_reproduce import TINY_REPRODUCE

SHORT = ["--set", "trial_length_s=4", "--set", "success_hold_s=1"]


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """A local Ray instance of 2 CPUs for this module's tests, without usage statistics; its
    address (HOST:PORT). Its workers inherit this process's environment, so they import this
    checkout."""
    ray = pytest.importorskip("ray", reason="ray is not installed (the ray extra)")
    with pytest.MonkeyPatch.context() as env:
        env.setenv("RAY_USAGE_STATS_ENABLED", "0")
        context = ray.init(num_cpus=2, include_dashboard=False,
                           object_store_memory=200 * 1024**2)
        yield context.address_info["gcs_address"]
        ray.shutdown()


def test_reproduce_on_ray_gives_the_local_table(cluster: str, tmp_path: Path) -> None:
    from policies.reproduce import reproduce

    local = reproduce(tmp_path / "local", workers=2, **TINY_REPRODUCE)
    finished: list[tuple[int, int]] = []
    on_ray = reproduce(tmp_path / "ray", ray_address=cluster,
                       progress=lambda done, total: finished.append((done, total)),
                       **TINY_REPRODUCE)
    def without_cpu(methods: dict) -> dict:  # the CPU time of a run is its own
        return {m: {k: v for k, v in row.items() if k != "cpu_s"} for m, row in methods.items()}

    assert on_ray["dpmp"] == local["dpmp"]  # the table and the figure's data
    assert without_cpu(on_ray["methods"]) == without_cpu(local["methods"])
    for a, b in zip(on_ray["runs"], local["runs"], strict=True):
        assert a.pop("path") == str(tmp_path / "ray" / Path(b.pop("path")).relative_to(
            tmp_path / "local"))
        for run in (a, b):
            del run["cpu_s"], run["wall_s"]
        assert a == b
    assert finished == [(1, 4), (2, 4), (3, 4), (4, 4)]
    # every run's folder came back from the Ray workers as it was written there
    for run in ("ts_seed0", "ts_seed1", "ad_seed0", "ad_seed1"):
        def files(root: Path, run: str = run) -> list[str]:
            return sorted(p.relative_to(root / run).as_posix()
                          for p in (root / run).rglob("*") if p.is_file() and "tb" not in p.parts)
        assert files(tmp_path / "ray") == files(tmp_path / "local") != []
    table = json.loads((tmp_path / "ray" / "table.json").read_text())
    assert without_cpu(table["methods"]) == json.loads(json.dumps(without_cpu(local["methods"])))
    assert (tmp_path / "ray" / "figure.png").stat().st_size > 0
    # run again, it finds every run finished and sends nothing to the cluster
    again: list[tuple[int, int]] = []
    rerun = reproduce(tmp_path / "ray", ray_address=cluster,
                      progress=lambda done, total: again.append((done, total)), **TINY_REPRODUCE)
    assert again == [(4, 4)] and rerun["methods"] == on_ray["methods"]


def test_crossplay_on_ray_gives_the_local_cells(cluster: str, tmp_path: Path) -> None:
    grid = ["crossplay", "--agents", "dpmp,ts", "--partners", "dpmp-coc,still", "--trials", "2",
            "--seed", "40", *SHORT]
    assert main([*grid, "--out", str(tmp_path / "local")]) == 0
    assert main([*grid, "--ray", cluster, "--out", str(tmp_path / "ray")]) == 0

    def cells(folder: str) -> list[dict[str, object]]:
        data = json.loads((tmp_path / folder / "crossplay.json").read_text())
        return [{k: v for k, v in c.items() if k != "wall_s"} for c in data["cells"]]

    assert cells("ray") == cells("local") and len(cells("ray")) == 4


def test_fit_on_ray_is_the_local_fit(cluster: str, tmp_path: Path) -> None:
    from policies.fit import fit

    humans = read_human_dir(write_humans(tmp_path / "humans"))
    local = fit(humans, CONFIG, TINY, tmp_path / "local")
    on_ray = fit(humans, CONFIG, TINY, tmp_path / "ray", ray_address=cluster)
    for key in ("params", "scores", "finalists", "chosen", "best_during_fit", "sha256"):
        assert on_ray[key] == local[key], key
    assert [h["median"] for h in on_ray["history"]] == [h["median"] for h in local["history"]]


def _reproduce(ray: str, out: Path) -> list[str]:
    return ["reproduce", "--seeds", "1", "--steps", "10", "--ray", ray, "--out", str(out)]


def test_ray_missing_is_one_clear_error(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails
    out = tmp_path / "rep"
    assert main(_reproduce("auto", out)) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("herding reproduce: error: --ray auto: ray is not installed; install the "
                   "ray extra: pip install -e '.[ray]'")
    assert not out.exists()


def test_unreachable_cluster_is_one_clear_error(tmp_path: Path, capsys) -> None:
    pytest.importorskip("ray", reason="ray is not installed (the ray extra)")
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "rep"
    assert main(_reproduce(f"127.0.0.1:{port}", out)) == 2
    err = capsys.readouterr().err
    assert f"--ray 127.0.0.1:{port}: cannot reach the Ray cluster: nothing answers" in err
    assert main(_reproduce("somewhere", out)) == 2
    assert "expected auto, HOST:PORT or ray://HOST:PORT" in capsys.readouterr().err
    assert main([*_reproduce("auto", out), "--workers", "2"]) == 2
    assert "with --ray the cluster's CPUs decide" in capsys.readouterr().err
    assert not out.exists()
