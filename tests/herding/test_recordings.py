"""Recordings kept from earlier versions verify on any machine: the world re-run from their
commands bit for bit, every driver re-deciding within the tolerance, under other CPU
dispatch too; and a closed-loop re-run is bit for bit where the platform is the recording's."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from herding.machine import differences
from herding.record import read_trial
from herding.verify import TOLERANCE
from policies import registry
from policies.netmath import describe_platform
from server.replay import compare_frames, rerun, verify
from tests.helpers import DATA

KEPT = sorted(DATA.glob("*.jsonl.gz"))
PORTABLE = [p for p in KEPT if p.name.startswith("v19-")]
"""Made since issue 19: with the platform in the header and the trained networks' portable
arithmetic."""
EXACT = {"human", "ts", "ad", "e2e"}
"""Drivers whose every operation is portable (a person's input, the trained agents in portable
arithmetic, TS's DPMP mover included): their re-decided commands are the recorded ones, bit for
bit, on any machine. ``human-fit`` is a DPMP in native arithmetic (the default: see the
README)."""


def test_the_kept_recordings_are_there():
    names = {p.name for p in KEPT}
    assert len([n for n in names if n.startswith("legacy-")]) >= 4
    for partner in ("ts", "ad", "e2e", "human-fit", "human"):
        assert f"v19-human-{partner}.jsonl.gz" in names


@pytest.mark.parametrize("path", KEPT, ids=[p.name for p in KEPT])
def test_a_kept_recording_verifies(path):
    trial = read_trial(path)
    assert trial.inputs, "a co-play recording holds its participant's input events"
    result = verify(trial, registry.make_described, describe_platform())
    assert result["world"]["identical"], result
    assert result["world"]["frames"] == trial.frames
    assert result["passes"], result
    for d in result["decisions"]:
        assert d["relative"] <= TOLERANCE


@pytest.mark.parametrize("path", PORTABLE, ids=[p.name for p in PORTABLE])
def test_a_recording_reruns_closed_loop_bit_for_bit_on_its_own_platform(path):
    trial = read_trial(path)
    differ = differences(trial.meta["platform"], describe_platform())
    if differ:
        pytest.skip(f"recorded on another platform (differs in {', '.join(differ)})")
    assert compare_frames(trial, rerun(trial, registry.make_described))["identical"]


_CHILD = """
import json, sys
from pathlib import Path
from herding import jit
from herding.record import read_trial
from policies import registry
from policies.netmath import describe_platform
from server.replay import verify
out = {}
for p in sorted(Path(sys.argv[1]).glob("*.jsonl.gz")):
    r = verify(read_trial(p), registry.make_described)
    out[p.name] = {"passes": r["passes"], "world": r["world"]["identical"],
                   "drivers": [d["driver"] for d in r["decisions"]],
                   "diff": [d["max_difference"] for d in r["decisions"]]}
print(json.dumps({"platform": describe_platform(), "results": out}))
"""


def _dispatch() -> list[str]:
    """numpy's dispatched SIMD targets, lowest first (x86: X86_V3 = AVX2, then AVX-512)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__
    except ImportError:
        from numpy.core._multiarray_umath import __cpu_dispatch__
    return list(__cpu_dispatch__)


def _variants() -> list[dict[str, str]]:
    """Other dispatch, each value at least once: numpy without its AVX-512 group, and without
    its AVX2 group too; torch's default and AVX2 kernels; the numpy and numba kernel paths.
    (The process running the suite is the variant with nothing disabled.)"""
    targets = _dispatch()
    above_lowest, every = " ".join(targets[1:]), " ".join(targets)
    return [
        {"NPY_DISABLE_CPU_FEATURES": above_lowest, "ATEN_CPU_CAPABILITY": "default",
         "HERDING_KERNEL": "numpy"},
        {"NPY_DISABLE_CPU_FEATURES": every, "ATEN_CPU_CAPABILITY": "avx2",
         "HERDING_KERNEL": "numba"},
    ]


@pytest.mark.parametrize("variant", _variants(), ids=lambda v: " ".join(
    f"{k}={v[k] or '-'}" for k in sorted(v)))
def test_every_kept_recording_verifies_under_other_dispatch(variant):
    if variant["HERDING_KERNEL"] == "numba":
        pytest.importorskip("numba")
    env = {k: v for k, v in os.environ.items()
           if k not in ("NPY_DISABLE_CPU_FEATURES", "ATEN_CPU_CAPABILITY", "HERDING_KERNEL")}
    env.update({k: v for k, v in variant.items() if v})
    done = subprocess.run([sys.executable, "-c", _CHILD, str(DATA)], env=env,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["platform"]["kernel"] == variant["HERDING_KERNEL"]
    assert report["platform"]["numpy_simd"]["disabled"] == variant.get(
        "NPY_DISABLE_CPU_FEATURES", "")
    results = report["results"]
    assert set(results) == {p.name for p in KEPT}
    for name, r in results.items():
        assert r["world"] and r["passes"], (name, r)
        if name.startswith("v19-"):  # portable agents and people: the very same commands
            for driver, diff in zip(r["drivers"], r["diff"], strict=True):
                assert driver not in EXACT or diff == 0.0, (name, r)


_DESCRIBE = """
import json, sys
from policies.netmath import describe_platform
out = describe_platform()
print(json.dumps({"torch_loaded": "torch" in sys.modules, "platform": out}))
"""


def test_the_platform_is_described_without_importing_torch_and_kept_for_the_next_process(
        tmp_path):
    """A server worker describes the platform for its recordings at start: torch's import
    (seconds, holding the interpreter lock) is left to a fresh interpreter once, then read
    from a kept file; the description is the one torch gives in-process."""
    env = {**os.environ, "HERDING_CACHE": str(tmp_path)}

    def child() -> dict:
        done = subprocess.run([sys.executable, "-c", _DESCRIBE], capture_output=True, text=True,
                              env=env, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        return json.loads(done.stdout.splitlines()[-1])

    first = child()
    assert not first["torch_loaded"]
    from policies.netmath import _torch_platform_here

    here = _torch_platform_here()
    assert {k: first["platform"][k] for k in here} == here
    kept = list(tmp_path.glob("torch-platform-*.json"))
    assert len(kept) == 1 and json.loads(kept[0].read_text()) == here
    kept[0].write_text(json.dumps({**here, "torch_cpu": "KEPT"}))  # the next one reads it
    assert child()["platform"]["torch_cpu"] == "KEPT"
    other = "avx2" if os.environ.get("ATEN_CPU_CAPABILITY") == "default" else "default"
    env["ATEN_CPU_CAPABILITY"] = other  # another dispatch (than this run's): another file
    assert child()["platform"]["aten_cpu_capability"] == other
    assert len(list(tmp_path.glob("torch-platform-*.json"))) == 2
