"""The compiled kernels give the numpy reference's bits; without numba the project still runs."""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from herding import jit, portable
from herding.config import preset
from herding.dynamics import step
from herding.rollout import run
from herding.world import reset
from policies.dpmp import DPMP
from policies.netmath import PortableMLP
from policies.registry import make
from tests.helpers import ROOT

needs_numba = pytest.mark.skipif(not jit.available(), reason="numba is not installed")


def _both(fn):
    """fn() under each kernel: (numpy's result, numba's result)."""
    out = []
    for name in ("numpy", "numba"):
        with jit.use(name):
            out.append(fn())
    return out


def _same_states(a, b) -> None:
    """The same arrays, byte for byte (so a −0.0 against a 0.0 counts as a difference)."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert x.dtype == y.dtype and x.shape == y.shape, f.name
        assert np.ascontiguousarray(x).tobytes() == np.ascontiguousarray(y).tobytes(), f.name


@needs_numba
@pytest.mark.parametrize("cfg", [
    preset("paper"),
    preset("pnas-exp1"),
    preset("lab-2020", random_scale=0.5, contact_model="none"),
    # crowded (many contacts), several passes, and worlds that end (done) during the run
    preset("paper", spawn_half_x=0.05, spawn_half_y=0.05, contact_iterations=3,
           trial_length_s=1.0, success_hold_s=0.3),
    preset("paper", spawn_half_x=0.05, spawn_half_y=0.05, contact_iterations=2,
           contact_friction=0.6),
], ids=["paper", "pnas-exp1", "lab-no-contacts", "crowded-done", "crowded-friction"])
def test_physics_step_is_the_numpy_step_bit_for_bit(cfg):
    rng = np.random.default_rng(7)
    commands = rng.normal(0.0, 0.8, size=(80, 48, 2, 2))
    commands[3, 5, 0, 0] = np.nan  # a non-finite command is cleaned alike
    commands[4, 6, 1, 1] = np.inf

    def roll():
        s = reset(cfg, np.arange(48))
        states = []
        for c in commands:
            s = step(s, c, cfg)
            states.append(s)
        return states

    for a, b in zip(*_both(roll), strict=True):
        _same_states(a, b)


@needs_numba
@pytest.mark.parametrize(("task", "pair", "params"), [
    ("paper", ("dpmp", "dpmp"), {}),
    ("paper", ("dpmp-coc", "dpmp-coc"), {}),
    ("paper", ("dpmp-coc", "dpmp-coc"), {"cube": "product"}),
    ("lab-2020", ("dpmp-coc", "dpmp-coc"), {"cube": "product", "lookahead_s": 1.0}),
    ("pnas-exp1", ("dpmp-coc", "dpmp"), {}),
    ("paper", ("dpmp", "dpmp-coc"), {"arithmetic": "portable"}),
    ("lab-2020", ("dpmp-coc", "dpmp-coc"), {"arithmetic": "portable", "lookahead_s": 1.0}),
    ("paper", ("ts", "human-fit"), {"arithmetic": "portable"}),
    ("paper", ("dpmp-coc", "dpmp-coc"), {"role_split": 0.03}),
    ("paper", ("dpmp-coc", "dpmp-coc"), {"gamma_sr": 1.5, "alpha_b_sr": 20.0}),
    ("paper", ("dpmp-coc", "dpmp-coc"), {"gamma_sr": 1.5, "cube": "power"}),
    ("paper", ("dpmp", "dpmp"), {"gamma_sr": 2.0}),
])
def test_dpmp_trials_are_the_numpy_trials_bit_for_bit(task, pair, params):
    cfg = preset(task, trial_length_s=12.0)
    a, b = _both(lambda: run(cfg, np.arange(500, 516), [make(m, **params) for m in pair]))
    for f in ("herder_pos", "herder_vel", "target_pos", "target_vel"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    _same_states(a.final, b.final)


@needs_numba
def test_a_selector_of_its_own_and_a_subclass_work_under_either_kernel():
    cfg = preset("paper", trial_length_s=4.0)

    class Odd(DPMP):
        def _accelerations(self, s, env, p):
            rdd, thdd, bd, omd = super()._accelerations(s, env, p)
            return rdd, 0.5 * thdd, bd, omd

    def pair():
        fixed = [DPMP(select=lambda state, c, h, look: np.full(state.batch, 2)), Odd()]
        return run(cfg, np.arange(8), fixed)

    a, b = _both(pair)
    assert np.array_equal(a.herder_pos, b.herder_pos)


def test_cube_choice_is_validated_and_described():
    with pytest.raises(ValueError, match="cube"):
        make("dpmp-coc", cube="cubed")
    assert make("dpmp-coc").describe()["cube"] == "product"  # portable, and compiled whole
    assert make("dpmp-coc", cube="power").describe()["cube"] == "power"


def test_a_description_rebuilds_its_arithmetic():
    from policies.registry import make_described

    assert make_described({"name": "dpmp-coc"}).cube == "power"  # recordings before the choice
    assert make_described({"name": "dpmp-coc", "cube": "product"}).cube == "product"
    assert make_described(make("dpmp").describe()).name == "dpmp"
    assert make_described({"name": "dpmp"}).arithmetic == "native"  # before issue 19
    for name in ("dpmp", "dpmp-coc", "human-fit"):
        portable = make(name, arithmetic="portable")
        assert portable.describe()["arithmetic"] == "portable"
        assert make_described(portable.describe()).arithmetic == "portable"
    with pytest.raises(ValueError, match="portable arithmetic computes"):
        make("dpmp-coc", cube="power", arithmetic="portable")
    with pytest.raises(ValueError, match="arithmetic='exact'"):
        make("dpmp", arithmetic="exact")


def test_use_rejects_unknown_kernels():
    with pytest.raises(ValueError, match="unknown kernel"):
        with jit.use("cuda"):
            pass


_SCRIPT = """
import json, sys
import numpy as np
import herding, herding.dynamics, policies.dpmp
imported_early = "numba" in sys.modules
from herding import jit, portable
from herding.config import preset
from herding.rollout import run
from policies.registry import make
r = run(preset("paper", trial_length_s=3.0), np.arange(4),
        [make("dpmp-coc", cube="product"), make("dpmp")])
print(json.dumps({"kernel": jit.active(), "numba": "numba" in sys.modules,
                  "early": imported_early,
                  "compiled": type(policies.dpmp._coc_substeps).__name__,
                  "pos": r.herder_pos[-1].tolist(), "targets": r.target_pos[-1].tolist()}))
"""


def _child(env_extra: dict[str, str], prelude: str = "") -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT), **env_extra}
    out = subprocess.run([sys.executable, "-c", prelude + _SCRIPT], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_without_numba_the_numpy_path_runs_and_gives_the_same_trial():
    # numba made unimportable, as on a machine without it
    absent = _child({"HERDING_KERNEL": "auto"}, "import sys; sys.modules['numba'] = None\n")
    assert absent["kernel"] == "numpy"
    forced = _child({"HERDING_KERNEL": "numpy"})
    assert forced["kernel"] == "numpy" and not forced["numba"]
    assert absent["pos"] == forced["pos"] and absent["targets"] == forced["targets"]
    if jit.available():
        fast = _child({"HERDING_KERNEL": "numba"})
        assert fast["kernel"] == "numba" and fast["compiled"] == "CPUDispatcher"
        assert not fast["early"], "importing the world imports numba only when a kernel runs"
        assert fast["pos"] == forced["pos"] and fast["targets"] == forced["targets"]


_WARM = """
import json, sys
import numpy as np
import policies.dpmp
import policies.hybrid  # as the server has it when it warms up: its partners are made first
from herding import jit, portable
from herding.config import preset
from herding.rollout import run
from policies.registry import make


def compiled():
    return {f"{m}.{n}": len(getattr(sys.modules[m], n).signatures) for m, n, _ in jit._KERNELS}


jit.warm_up()
warm = compiled()
for pair in ([make("dpmp"), make("dpmp-coc")],
             [make("dpmp-coc", cube="power"), make("dpmp-coc", arithmetic="portable")],
             [make("ts", arithmetic="portable"), make("ad", arithmetic="portable")]):
    run(preset("paper", trial_length_s=1.0), np.arange(3), pair)
after = compiled()
print(json.dumps({"warm": sorted(k for k, n in warm.items() if n),
                  "compiled_in_a_trial": sorted(k for k in after if after[k] != warm[k])}))
"""


@needs_numba
@pytest.mark.parametrize("name", ["tanh", "sin", "cos"])
def test_portable_functions_are_the_numpy_reference_bit_for_bit(name):
    """The compiled loop of each scalar function against its numpy reference, edge values
    included (signed zeros, tanh's ±20 cut, subnormals, large arguments, infinities, nan)."""
    rng = np.random.default_rng(7)
    x = np.concatenate([rng.normal(0, 3, 20_000), rng.normal(0, 40, 2_000 - 16),
                        [0.0, -0.0, 20.0, -20.0, np.nextafter(20.0, 0.0), 1e-300, -5e-324,
                         np.inf, -np.inf, np.nan, 40.0, 1e-9, 709.5, 1e6, -3e8,
                         np.pi / 4]]).reshape(-1, 8)
    fn = getattr(portable, name)
    numpy_out, numba_out = _both(lambda: fn(x))
    assert numpy_out.shape == numba_out.shape == x.shape
    assert numpy_out.tobytes() == numba_out.tobytes()
    with jit.use("numpy"):
        reference = getattr(portable, f"{name}_array")(x)
    assert reference.tobytes() == numpy_out.tobytes()


@needs_numba
@pytest.mark.parametrize("sizes", [(24, 128, 128, 4), (13, 7, 3), (1, 1), (5, 9, 2, 6)])
@pytest.mark.parametrize("rows", [1, 3, 17])
def test_the_portable_network_is_the_numpy_reference_bit_for_bit(sizes, rows):
    """``PortableMLP`` compiled, layer by layer, against its numpy reference: odd and even
    widths (the pairwise tree's carries), batches, and inputs with nan, ±inf and −0.0."""
    rng = np.random.default_rng(sum(sizes) + rows)
    layers = [(rng.normal(0, 1, (j, k)).astype(np.float32), rng.normal(0, 1, j),
               "tanh" if n + 2 < len(sizes) else "identity")
              for n, (k, j) in enumerate(itertools.pairwise(sizes))]
    net = PortableMLP(layers)
    x = rng.normal(0, 5, (rows, sizes[0]))
    x.flat[::7] = -0.0
    if x.size > 3:
        x.flat[1], x.flat[2], x.flat[3] = np.nan, np.inf, -np.inf
    with np.errstate(invalid="ignore"):  # inf − inf in a sum: nan, as meant
        numpy_out, numba_out = _both(lambda: net(x))
    # the same bits, but for a nan's sign (numpy's own depends on the batch size)
    same = np.where(np.isnan(numpy_out), np.nan, numpy_out)
    assert same.tobytes() == np.where(np.isnan(numba_out), np.nan, numba_out).tobytes()


@needs_numba
@pytest.mark.parametrize("name", ["tanh", "sin", "cos"])
def test_a_portable_function_of_a_float_is_a_0d_array_under_either_kernel(name):
    numpy_out, numba_out = _both(lambda: getattr(portable, name)(0.5))
    assert numpy_out.shape == numba_out.shape == ()
    assert numpy_out.tobytes() == numba_out.tobytes()


@needs_numba
def test_the_warm_ups_compile_every_kernel_a_trial_runs():
    """The world, ``policies.dpmp``, ``herding.portable`` and ``policies.netmath`` each
    register their own warm-up (the server runs them before it answers): after ``warm_up`` no
    trial of either DPMP or of a portable trained agent compiles a kernel."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HERDING_KERNEL": "numba"}
    out = subprocess.run([sys.executable, "-c", _WARM], env=env, cwd=ROOT, capture_output=True,
                         text=True, timeout=300, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["compiled_in_a_trial"] == []
    assert {"herding.dynamics._physics", "policies.selection._select",
            "policies.dpmp._coc_substeps", "policies.dpmp._finish",
            "policies.netmath._dense_layer", "herding.portable._tanh_loop"} <= set(result["warm"])


@pytest.mark.parametrize("name", ["dpmp", "dpmp-coc", "human-fit", "ts", "ts-fit", "ad"])
def test_a_registered_agents_description_rebuilds_that_agent(name):
    """A re-run rebuilds each agent from its recorded description: ``ts-fit`` carries the path
    of the TS network it wraps, and must come back as ts-fit, not as plain ts."""
    from policies.registry import make_described

    described = make(name).describe()
    assert make_described(described).describe() == described
