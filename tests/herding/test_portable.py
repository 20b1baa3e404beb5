"""The portable elementary functions and networks: accurate, and the same bits under any
dispatch; the trained agents' portable decisions."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from herding import jit, portable
from herding.config import preset
from herding.world import reset
from policies.netmath import PortableMLP, dense, softmax

RNG = np.random.default_rng(7)
X = np.concatenate([RNG.normal(size=20000) * 3, RNG.uniform(-1e-9, 1e-9, 500),
                    RNG.uniform(-30, 30, 5000), [0.0, -0.0, 1.0, -1.0, np.pi, -np.pi / 2]])
Y = RNG.normal(size=X.size)


def _ulps(a: np.ndarray, b: np.ndarray) -> float:
    """The largest difference of a from b in units of b's last place."""
    return float(np.max(np.abs(a - b) / np.spacing(np.maximum(np.abs(b), 1e-300))))


@pytest.mark.parametrize("name, args, reference", [
    ("sin", (X,), np.sin), ("cos", (X,), np.cos), ("tanh", (X,), np.tanh),
    ("exp", (X,), np.exp), ("expm1", (X,), np.expm1), ("log", (np.abs(X) + 1e-300,), np.log),
    ("log1p", (np.abs(X) - 0.999,), np.log1p), ("atan2", (X, Y), np.arctan2),
    ("atan2", (Y * 1e-3, X), np.arctan2),
])
def test_each_function_is_within_a_few_units_in_the_last_place(name, args, reference):
    ours = getattr(portable, name)(*args)
    assert _ulps(ours, reference(*args)) <= 4.0


def test_signs_zeros_and_limits_are_as_the_c_library_gives_them():
    for y in (0.0, -0.0, 2.0, -2.0):
        for x in (0.0, -0.0, 3.0, -3.0):
            ours, ref = portable.atan2(y, x), np.arctan2(y, x)
            assert ours == ref and np.signbit(ours) == np.signbit(ref), (y, x)
    assert portable.atan2(1.0, 0.0) == np.pi / 2 and portable.atan2(1.0, -0.0) == np.pi / 2
    t = portable.tanh(np.array([0.0, -0.0, 25.0, -25.0, 1e-20]))
    assert list(t) == [0.0, 0.0, 1.0, -1.0, 1e-20] and np.signbit(t[1])
    assert portable.exp(0.0) == 1.0 and portable.exp(800.0) == np.inf
    assert portable.exp(-800.0) == 0.0 and portable.log(1.0) == 0.0
    assert portable.log(0.0) == -np.inf and np.isnan(portable.log(-1.0))
    assert portable.log1p(1e-300) == 1e-300
    assert np.isnan(portable.sin(np.inf)) and np.isnan(portable.tanh(np.nan))


@pytest.mark.skipif(not jit.available(), reason="the compiled kernels need numba")
def test_the_compiled_atan2_gives_the_bits_of_the_array_operations():
    """``atan2`` on the compiled kernels (a loop of ``atan2_scalar``) against ``atan2_array``
    (one numpy ufunc per operation), over magnitudes from 1e-8 to 1e8, signed zeros and
    subnormals, in any shape."""
    rng = np.random.default_rng(11)
    y = np.concatenate([rng.normal(size=50000) * 10.0 ** rng.uniform(-8, 8, 50000),
                        [0.0, -0.0, 0.0, -0.0, 1e-310, -1e-310, 2.0, -2.0]])
    x = np.concatenate([rng.normal(size=50000) * 10.0 ** rng.uniform(-8, 8, 50000),
                        [0.0, 0.0, -0.0, -0.0, -3.0, 3.0, -1e-310, 1e-310]])
    ref = portable.atan2_array(y, x)
    with jit.use("numba"):
        ours = portable.atan2(y.reshape(2, -1), x.reshape(2, -1))
        assert np.isnan(portable.atan2(np.nan, 1.0)) and ours.shape == (2, y.size // 2)
    assert np.array_equal(ours.reshape(-1).view(np.int64), ref.view(np.int64))


_HASH = """
import hashlib, numpy as np
from herding import portable as P
rng = np.random.default_rng(0); x = rng.normal(size=50000) * 4; y = rng.normal(size=x.size)
parts = [P.sin(x), P.cos(x), P.tanh(x), P.exp(x), P.log1p(np.abs(x)), P.atan2(x, y),
         np.tanh(x)]
print(hashlib.sha256(b"".join(p.tobytes() for p in parts[:-1])).hexdigest(),
      hashlib.sha256(parts[-1].tobytes()).hexdigest())
"""


def test_the_same_bits_with_every_simd_path_numpy_has():
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__
    except ImportError:
        from numpy.core._multiarray_umath import __cpu_dispatch__
    results = []
    for disabled in ("", " ".join(__cpu_dispatch__[1:]), " ".join(__cpu_dispatch__)):
        env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": disabled}
        done = subprocess.run([sys.executable, "-c", _HASH], env=env, capture_output=True,
                              text=True, timeout=120, check=True)
        results.append(done.stdout.split())
    assert len({ours for ours, _ in results}) == 1
    # (numpy's own np.tanh is the reference that may differ: on x86 with AVX2 it does)


def test_a_dense_layer_sums_in_an_order_that_does_not_depend_on_the_batch():
    w, b = RNG.normal(size=(7, 13)), RNG.normal(size=7)
    x = RNG.normal(size=(9, 13))
    whole = dense(x, w, b)
    for i in range(9):
        assert np.array_equal(dense(x[i:i + 1], w, b)[0], whole[i])
    assert np.allclose(whole, x @ w.T + b, rtol=1e-13, atol=1e-13)


def test_a_portable_mlp_computes_what_torch_computes():
    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(12, 32), torch.nn.Tanh(), torch.nn.Linear(32, 32),
                              torch.nn.Tanh(), torch.nn.Linear(32, 3)).double()
    x = RNG.uniform(-1, 1, size=(50, 12))
    ours = PortableMLP.from_torch(list(net))(x)
    with torch.no_grad():
        ref = net(torch.as_tensor(x)).numpy()
    assert np.allclose(ours, ref, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="ReLU"):
        PortableMLP.from_torch([torch.nn.Linear(2, 2), torch.nn.ReLU()])
    with pytest.raises(ValueError, match="shape"):
        PortableMLP.from_torch(list(net))(x[:, :5])


def test_softmax_sums_to_one_and_keeps_the_order():
    logits = RNG.normal(size=(20, 4)) * 5
    p = softmax(logits)
    assert np.allclose(p.sum(1), 1.0) and np.array_equal(p.argmax(1), logits.argmax(1))


@pytest.mark.parametrize("name", ["ts", "ad", "e2e", "ad-sampled", "ts-sampled"])
def test_a_portable_agent_decides_as_its_torch_network_does_up_to_float32(name):
    """The same network either way: where torch's float32 decision is not a near tie, the
    portable float64 one is the same action to float32's precision; a world decided alone is
    decided as in a batch."""
    from policies import registry

    config = preset("paper")
    state = reset(config, list(range(40)))
    native = registry.make(name, arithmetic="native")
    ours = registry.make(name)
    assert ours.describe()["params"]["arithmetic"] == "portable"
    for c in (native, ours):
        c.reset(state, config, 1)
    obs = ours.model.observe(state, config, 1)
    a, b = native._actions(obs, state, 1), ours._actions(obs, state, 1)
    if name.startswith("ts"):
        assert np.mean(a == b) >= 0.95
    else:
        assert np.allclose(a, b, atol=1e-5)
    alone = ours._actions(obs[3:4], reset(config, [3]), 1)
    assert np.array_equal(alone[0], b[3])


def test_a_recording_without_the_arithmetic_is_rebuilt_native():
    from policies.hybrid import recorded_params

    assert recorded_params({"name": "ad"})["arithmetic"] == "native"
    assert recorded_params({"name": "ad", "params": {"decision": "sampled", "delay_min_s": 0.3,
                                                     "delay_max_s": 1.2}})["arithmetic"] == "native"
    kept = {"decision": "argmax", "delay_min_s": 0.0, "delay_max_s": 0.0,
            "arithmetic": "portable"}
    assert recorded_params({"name": "ts", "params": kept}) == kept


def test_an_unknown_arithmetic_is_a_clear_error():
    from policies import registry

    with pytest.raises(ValueError, match=r"arithmetic='fast'.*native, portable"):
        registry.make("ad", arithmetic="fast")


_TRIAL = """
import hashlib
from herding import jit
from herding.config import preset
from herding.rollout import run
from policies import registry
cfg = preset("paper", trial_length_s=8.0)
pair = [registry.make("dpmp-coc", arithmetic="portable"), registry.make("ts")]
out = run(cfg, [3, 4], pair)
print(jit.active(), hashlib.sha256(out.herder_pos.tobytes() + out.target_pos.tobytes())
      .hexdigest())
"""


def test_a_portable_trial_is_the_same_under_every_dispatch_and_kernel(tmp_path):
    """A portable DPMP beside a portable TS: the same frames whatever numpy, torch and the
    kernel path dispatch to, the compiled kernels built for this CPU or a generic one."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__
    except ImportError:
        from numpy.core._multiarray_umath import __cpu_dispatch__
    variants = [{"HERDING_KERNEL": "numpy"},
                {"HERDING_KERNEL": "numpy", "NPY_DISABLE_CPU_FEATURES": " ".join(__cpu_dispatch__),
                 "ATEN_CPU_CAPABILITY": "default"}]
    try:
        import numba  # noqa: F401

        variants.append({"HERDING_KERNEL": "numba",
                         "NPY_DISABLE_CPU_FEATURES": " ".join(__cpu_dispatch__[1:])})
        # the kernels compiled for a generic x86-64 or arm64 CPU (no AVX), not this one's
        variants.append({"HERDING_KERNEL": "numba", "NUMBA_CPU_NAME": "generic",
                         "NUMBA_CACHE_DIR": str(tmp_path / "numba-generic")})
    except ImportError:
        pass
    env = {k: x for k, x in os.environ.items()
           if k not in ("NPY_DISABLE_CPU_FEATURES", "ATEN_CPU_CAPABILITY", "HERDING_KERNEL")}
    running = [subprocess.Popen([sys.executable, "-c", _TRIAL], env={**env, **v}, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
               for v in variants]  # side by side: each spends most of its time importing
    hashes = set()
    for v, proc in zip(variants, running, strict=True):
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-2000:]
        kernel, digest = out.split()[-2:]
        assert kernel == v["HERDING_KERNEL"]
        hashes.add(digest)
    assert len(hashes) == 1


@pytest.mark.parametrize("name", ["ts", "ad", "e2e"])
def test_a_shipped_agent_is_read_without_torch_into_torchs_own_weights(name):
    from policies.hybrid import HybridController
    from policies.sb3zip import read_actor

    actor = read_actor(HybridController.load(name).path)
    through_torch = HybridController.load(name, arithmetic="native")
    assert not isinstance(through_torch.policy, type(actor))  # SB3's policy
    for ours, theirs in zip(actor.net.layers, through_torch._portable_net().layers, strict=True):
        assert ours[2] == theirs[2]
        assert np.array_equal(ours[0], theirs[0]) and np.array_equal(ours[1], theirs[1])
    if name == "ts":
        assert actor.log_std is None
    else:
        assert np.array_equal(actor.log_std, through_torch._log_std())


def test_loading_an_agent_to_decide_portably_imports_neither_torch_nor_sb3():
    code = ("import sys\nfrom policies import registry\n"
            "for name in ('ts', 'ad', 'e2e'):\n    registry.make(name)\n"
            "print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[-1] == "[]"


def test_a_model_file_cannot_make_the_reader_run_code(tmp_path):
    import io
    import pickle
    import zipfile

    from policies.sb3zip import Unsupported, state_dict

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned > " + str(tmp_path / "ran"),))

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("archive/data.pkl", pickle.dumps({"w": Evil()}, protocol=2))
        z.writestr("archive/byteorder", "little")
    with pytest.raises(Unsupported, match="system"):
        state_dict(buf.getvalue())
    assert not (tmp_path / "ran").exists()
