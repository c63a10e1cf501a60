"""The sweep driver's CPU blocks: a chunk run ``CPU_BLOCK`` trajectories at a time
(``lax.map`` over blocks, vmap within one, the driver's compiler options) gives what
one vmap over the whole chunk gives."""

import jax
import numpy as np
import pytest
from jax.sharding import Mesh

import camobs_jax  # noqa: F401  (float64)
from camobs_jax.sweeps import parse_sweep
from camobs_jax.sweeps._driver import CPU_BLOCK, _sharded_batch, blocking
from camobs_jax.sweeps._trajectory import trajectory_fn

# a short random-scene sweep trajectory with noise, so that every trajectory differs
_DOC = {"camera": {"fx": 710.0, "fy": 700.0, "u0": 390.0, "v0": 290.0},
        "motion": {"profile": "paper", "duration": 1.0, "fps": 30.0}, "scene": {"n_points": 4},
        "noise": {"kind": "paper"}, "observer": {"kind": "fang2011", "gains": "example"},
        "metrics": {"settle": 0.5}, "sweep": {"trajectories": 7, "seed": 3}}


@pytest.mark.parametrize("per_device", [1, CPU_BLOCK - 1, CPU_BLOCK, CPU_BLOCK + 1, 683, 2048, 5000])
def test_blocking_pads_to_equal_blocks_of_at_most_cpu_block(per_device):
    padded, block = blocking(per_device, "cpu")
    assert padded >= per_device and padded % block == 0 and block <= max(CPU_BLOCK, per_device)
    assert padded - per_device < padded // block   # less than one trajectory of padding per block
    if per_device <= CPU_BLOCK:
        assert padded == block == per_device
    assert blocking(per_device, "gpu") == (per_device, per_device)


def test_blocked_batch_equals_one_vmap():
    spec = parse_sweep(_DOC)
    fn = trajectory_fn(spec.group_config({}), spec)
    n = 7
    args = ({}, np.zeros(n, np.uint32), np.arange(n, dtype=np.uint32))
    ref = jax.jit(jax.vmap(fn))(*args)
    mesh = Mesh(np.array(jax.local_devices()[:1]), ("batch",))
    # blocks of 3: two full blocks and a remainder; blocks of 7: one vmap
    for block in (3, 7):
        out = _sharded_batch(fn, mesh, block)(*args)
        assert set(out) == set(ref)
        for k, a in ref.items():
            b = np.asarray(out[k])
            assert b.shape == a.shape and b.dtype == a.dtype, k
            if b.dtype.kind == "f":
                np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12, equal_nan=True, err_msg=k)
            else:
                np.testing.assert_array_equal(b, a, err_msg=k)
    fx = np.asarray(ref["final_error"])[:, 0]
    assert len(np.unique(fx)) == n   # seven different trajectories (the blocks are not all the same one)
