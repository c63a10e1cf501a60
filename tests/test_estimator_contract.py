"""The contract every online estimator kind keeps, run over ``cj.KINDS`` (as diffrax's
tests run over every solver): it integrates the same under the ``lax.scan`` driver and
diffrax, under ``vmap``, with 2 or 3 gyro axes; its tunable parameters go out and
back; its ``[observer]`` table goes to the estimator and back; and each field it
declares is one key with one check, on the host and under ``jit``.

Kept cheap: one half-second recording of the paper scene, shared by every test."""

import dataclasses
import tomllib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax._config import NOISES, RunConfig, _Noise, parse_config
from camobs_jax._options import as_doc
from camobs_jax._run import build_noise
from camobs_jax._tune import config_toml

from .helpers import PAPER_POINTS

KINDS = list(cj.KINDS)
# Non-default values for the round trips and the checks (a gate, a walk, forgetting ...), so
# that the keys that only matter when set are exercised too; a kind not listed runs its defaults.
RICHER = {"ekf": {"gyro_std": 1e-3, "intrinsics_walk": [0.1, 0.0, 0.0, 0.2], "estimate_bias": True,
                  "gate_probability": 0.99, "drop_after": 3, "relinearise_at": 0.2},
          "fang2011": {"gains": "tuned-diagonal", "gate_px": 3.0, "drop_after": 2},
          "filtered-ls": {"forgetting": 0.1, "k_filter": 2.0}}
BASE = {"camera": dict(fx=710.0, fy=700.0, u0=390.0, v0=290.0), "motion": {"profile": "paper", "duration": 0.5},
        "scene": {"points": PAPER_POINTS}}


@pytest.fixture(scope="module")
def truth():
    return cj.simulate_truth(cj.paper_scenario(PAPER_POINTS, duration=0.5))


@pytest.fixture(scope="module")
def recordings(truth):
    """Two noisy recordings of one truth (2 gyro axes) and the first again with 3."""
    def rec(seed, has_omega_z=False):
        return cj.measure(truth, jax.random.PRNGKey(seed), pixel_noise=cj.GaussianNoise(0.1),
                          has_omega_z=has_omega_z)
    return rec(0), rec(1), rec(0, has_omega_z=True)


def _options(kind, extra=None):
    return parse_config(dict(BASE, observer={"kind": kind, **(extra or {})})).observer


def _solve(opts, est, rec, method):
    return cj.solve_observer(est, rec, opts.initial.array(), substeps=opts.substeps,
                             interpolation=opts.interpolation, method=method, throw=False)


def _close(a, b, rtol=1e-9):
    """Equal to round-off (infinities, such as an unset time, equal)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and np.all(np.isfinite(a) == np.isfinite(b))
    scale = np.max(np.abs(b[np.isfinite(b)]), initial=0.0)
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale)


@pytest.mark.parametrize("kind", KINDS)
def test_scan_diffrax_vmap_and_gyro_axes_agree(kind, recordings):
    """diffrax and the scan driver run the same RK4 steps (to round-off); the scan under
    ``vmap`` over two recordings gives each one's run; with 3 gyro axes and ωz = 0 (the
    paper's motion, exact gyro) the estimate is the 2-axis one."""
    rec_a, rec_b, rec_a3 = recordings
    opts = _options(kind)
    est = opts.build(rec_a)
    ref = _solve(opts, est, rec_a, "diffrax")
    assert ref.result == cj.RESULTS.successful and np.all(np.isfinite(ref.intrinsics))
    both = jax.tree_util.tree_map(lambda x, y: jnp.stack([x, y]), rec_a, rec_b)
    batch = jax.vmap(lambda rec: _solve(opts, est, rec, "scan"))(both)
    assert np.all(np.asarray(batch.result._value) == cj.RESULTS.successful._value)
    _close(batch.intrinsics[0], ref.intrinsics)
    assert not np.allclose(batch.intrinsics[1], batch.intrinsics[0])   # the second recording is its own
    three = _solve(opts, opts.build(rec_a3), rec_a3, "scan")
    assert three.result == cj.RESULTS.successful
    _close(three.intrinsics, ref.intrinsics)


@pytest.mark.parametrize("kind", KINDS)
def test_tunable_parameters_go_out_and_back(kind, recordings):
    """``with_tunable(tunable(rec))`` designs the same estimator for ``rec``, and its
    tunable parameters are the ones it was given."""
    rec = recordings[0]
    opts = _options(kind, RICHER.get(kind))
    params = opts.tunable(rec)
    back = opts.with_tunable(params)
    assert type(back) is type(opts)
    assert eqx.tree_equal(jax.tree_util.tree_structure(opts.build(rec)),
                          jax.tree_util.tree_structure(back.build(rec)))
    for x, y in zip(jax.tree_util.tree_leaves(back.build(rec)), jax.tree_util.tree_leaves(opts.build(rec))):
        _close(x, y)
    again = back.tunable(rec)
    assert set(again) == set(params)
    for key in params:
        _close(again[key], params[key])


@pytest.mark.parametrize("kind", KINDS)
def test_config_table_goes_to_the_estimator_and_back(kind, recordings):
    """The ``[observer]`` table, parsed, written as TOML and parsed again, is the same
    table and builds the same estimator; every key the estimator declares is in it."""
    rec = recordings[0]
    cfg = parse_config(dict(BASE, observer={"kind": kind, **RICHER.get(kind, {})}))
    opts = cfg.observer
    again = parse_config(tomllib.loads(config_toml(cfg.to_doc()))).observer
    assert type(again) is type(opts) and as_doc(again) == as_doc(opts)
    est, est2 = opts.build(rec), again.build(rec)
    assert type(est) is type(est2)
    for x, y in zip(jax.tree_util.tree_leaves(est), jax.tree_util.tree_leaves(est2)):
        np.testing.assert_array_equal(x, y)
    taken = {f.name: f.metadata["of"] for f in dataclasses.fields(type(opts)) if "of" in f.metadata}
    assert taken, f"{kind}: its table takes no key from its estimator"
    for name, owner in taken.items():
        declared = owner.__dataclass_fields__[name].metadata["param"]
        meta = next(f.metadata for f in dataclasses.fields(type(opts)) if f.name == name)
        assert (meta["lo"], meta["lo_open"], meta["hi"], meta["hi_open"], meta["unit"]) == (
            declared["lo"], declared["lo_open"], declared["hi"], declared["hi_open"], declared["unit"]), name


def _bad(meta, value):
    """A value just outside the declared bounds, shaped like ``value``."""
    if meta["lo"] is not None:
        out = meta["lo"] if meta["lo_open"] else meta["lo"] - 1.0
    else:
        out = meta["hi"] if meta["hi_open"] else meta["hi"] + 1.0
    return np.full(np.shape(value), float(out))


@pytest.mark.parametrize("kind", KINDS)
def test_each_declared_bound_is_one_check_on_the_host_and_traced(kind, recordings):
    """For every bounded array field of the kind's estimator: a value outside the bound
    is an error naming the field and the bound on the host (the same bound as its
    ``[observer]`` key's), and ``valid()`` false under ``jit`` (no error, no branch)."""
    rec = recordings[0]
    opts = _options(kind, RICHER.get(kind))
    est = opts.build(rec)
    fields = [f for f in dataclasses.fields(est) if "param" in f.metadata and not f.metadata.get("static")
              and (f.metadata["param"]["lo"] is not None or f.metadata["param"]["hi"] is not None)]
    assert fields, f"{type(est).__name__} declares no bounded field"
    assert bool(jax.jit(lambda e: e.valid())(est))
    keys = {f.name for f in dataclasses.fields(type(opts)) if "of" in f.metadata}
    for f in fields:
        meta = f.metadata["param"]
        value = _bad(meta, getattr(est, f.name))
        bad = eqx.tree_at(lambda e: getattr(e, f.name), est, jnp.asarray(value))
        with pytest.raises(cj.CamobsInputError, match=rf"{type(est).__name__} {f.name} must be [<>]=? ?"):
            bad.valid()
        assert not bool(jax.jit(lambda e: e.valid())(bad)), f.name
        if f.name in keys:
            table = {"kind": kind, **RICHER.get(kind, {}), f.name: value.tolist() if value.ndim else float(value)}
            with pytest.raises(cj.CamobsInputError, match=rf"\[observer\] {f.name}: (values )?must be [<>]"):
                parse_config(dict(BASE, observer=table))


def test_every_motion_and_scene_table_builds():
    """Each ``[motion]`` profile builds its ω(t) (a 2-row multisine padded with ωz = 0);
    each ``[scene]`` builds its points and whether they are valid."""
    tables = {"paper": {}, "multisine": {"amplitude": [[0.05], [0.08]], "frequency": [[0.2], [0.1]]},
              "samples": {"t": [0.0, 1.0], "omega": [[0.0, 0.1], [0.1, 0.0]]}}
    built = {tag: parse_config(dict(BASE, motion={"profile": tag, **t})).motion.build() for tag, t in tables.items()}
    assert {tag: type(b) for tag, b in built.items()} == {"paper": cj.PaperAngularVelocity,
                                                          "multisine": cj.MultisineAngularVelocity,
                                                          "samples": cj.SampledAngularVelocity}
    t = 0.7
    np.testing.assert_allclose(built["multisine"](t), [0.05 * np.sin(2 * np.pi * 0.2 * t),
                                                       0.08 * np.sin(2 * np.pi * 0.1 * t), 0.0], rtol=1e-12)
    from camobs_jax._run import build_scenario

    cfg = parse_config(dict(BASE, scene={"n_points": 5, "seed": 3}))
    scenario, ok = build_scenario(cfg, jax.random.PRNGKey(3))
    assert bool(ok) and scenario.points.shape == (5, 3) and np.all(np.asarray(scenario.points)[:, 2] > 0)
    scenario, ok = build_scenario(parse_config(BASE), jax.random.PRNGKey(0))
    np.testing.assert_array_equal(scenario.points, PAPER_POINTS)


def test_every_noise_table_builds_and_an_unknown_kind_is_refused():
    """``build_noise`` is each ``[noise]`` kind's ``build()``; a kind without one raises
    instead of running without noise."""
    built = {cls.TAG: type(build_noise(parse_config(dict(BASE, noise={"kind": cls.TAG, "std": 0.1}
                                                         if cls.TAG in ("gaussian", "step") else {"kind": cls.TAG}))))
             for cls in NOISES.classes}
    assert built == {"off": cj.NoNoise, "paper": cj.PaperGlobalNoise, "step": cj.StepNoise,
                     "gaussian": cj.GaussianNoise}
    cfg = parse_config(BASE)

    @dataclasses.dataclass(frozen=True)
    class Unknown(_Noise):   # a kind the pipeline does not know (it used to run without noise)
        TAG = "unknown"

    with pytest.raises(NotImplementedError, match="Unknown"):
        build_noise(dataclasses.replace(cfg, noise=Unknown()))
    assert isinstance(cfg, RunConfig)
