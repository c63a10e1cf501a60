"""Gradient-based gain tuning: ``camobs-jax tune SPEC.toml --out DIR``.

A tune spec is a ``simulate`` config plus a ``[tune]`` table. The estimator's gains
are its options' *tunable parameters* (``EstimatorOptions.tunable`` /
``with_tunable``: unconstrained arrays, e.g. log K and a Cholesky factor of Λ for the
paper's observer). The loss is the time-weighted, normalised intrinsic error

    L = mean over runs r of  Σ_t w(t) Σ_j c_j ((k̂_j(t) - k_j(t)) / k_j(t))²,   Σ_t w(t) = 1,

with c_j the ``[tune.weights]`` of (fx, fy, u0, v0) and w(t) zero before ``settle``
and, after it, constant (``time_weight = "window"``) or growing linearly from 0 at
``settle`` to its largest value at the last frame (``"ramp"``); or constant on the
``[tune] windows`` ([start, stop) pairs, s) and zero elsewhere. The runs are
``simulate_run`` (the one pipeline) vmapped over (scene key, noise key) pairs; the
gradient is reverse mode through the ``lax.scan`` driver (``jax.value_and_grad``);
Adam (optax) takes the steps, on the gradient of L / L(start) so that they do not
depend on the loss's scale; the parameters named in ``[tune] fixed`` keep their start
values (e.g. ``["lambda_lower"]``: the paper's diagonal Λ). The tuned gains are the
ones with the lowest training loss seen (Adam's last step need not be its best), written back in the kind's own
keys, so ``DIR/tuned.toml`` is a runnable ``simulate`` config."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import no_type_check

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._config import RandomScene, RunConfig, parse_config
from ._errors import CamobsInputError, did_you_mean
from ._json import jsonable
from ._options import Options, as_doc, fail, option, parse_options, table
from ._run import build_recording, check_config_scene, config_keys, simulate_run, traced_numbers

TIME_WEIGHTS = ("ramp", "window")
INTRINSICS = ("fx", "fy", "u0", "v0")


@no_type_check   # validated by parse_options
@table
class LossWeights(Options):
    """``[tune.weights]``: c_j, the weight of each intrinsic's squared relative error."""

    fx: float = option(1.0, lo=0, doc="weight of fx")
    fy: float = option(1.0, lo=0, doc="weight of fy")
    u0: float = option(1.0, lo=0, doc="weight of u0")
    v0: float = option(1.0, lo=0, doc="weight of v0")

    def array(self):
        return jnp.asarray([self.fx, self.fy, self.u0, self.v0], float)

    def check(self, where):
        if not any(getattr(self, n) > 0 for n in INTRINSICS):
            fail(where, None, "at least one weight must be > 0")


@no_type_check   # validated by parse_options
@table
class TuneOptions(Options):
    """``[tune]``. ``scenes`` is None for ``scenes = "config"`` (train on the config's own
    scene; held-out runs are then the same scene with other noise draws)."""

    scenes: int | None = option(8, lo=1, traced=False,
                                doc='number of random training scenes, or "config" (the config\'s own scene)')
    noise_draws: int = option(1, lo=1, traced=False, doc="noise draws per scene")
    held_out: int = option(8, lo=0, traced=False,
                           doc="held-out scenes (other random scenes, or the config's scene with other noise)")
    steps: int = option(40, lo=0, traced=False, doc="Adam steps")
    learning_rate: float = option(0.05, lo=0, lo_open=True, traced=False,
                                  doc="Adam step size (in the unconstrained parameters: logs, factor entries)")
    seed: int = option(0, lo=0, traced=False, doc="PRNG seed of the training and held-out scenes and noise")
    settle: float = option(0.0, lo=0, traced=False, unit="s", doc="frames before this time weigh 0")
    time_weight: str = option("ramp", choices=TIME_WEIGHTS, traced=False,
                              doc="w(t) after settle: ramp (∝ t - settle) or window (constant)")
    windows: np.ndarray | None = option(None, shape=(None, 2), lo=0, traced=False, unit="s",
                                        doc="with time_weight = \"window\", instead of settle: w constant on "
                                            "the frames in any [start, stop) of these pairs, 0 elsewhere")
    weights: LossWeights = option(LossWeights(), doc="[tune.weights] { fx, fy, u0, v0 }: c_j")
    fixed: str = option("", traced=False,
                        doc="tunable parameters held at their start values (a list of names, e.g. "
                            "[\"lambda_lower\"]: the paper observer's diagonal Λ)")

    @property
    def config_scene(self) -> bool:
        return self.scenes is None

    @property
    def fixed_names(self) -> tuple[str, ...]:
        return tuple(n for n in self.fixed.split(",") if n)


# Keys of [tune] in README order (the README's table is checked against these).
TUNE_KEYS = tuple(f.name for f in dataclasses.fields(TuneOptions))


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    """A validated tune spec: the run config (and its document, without ``[tune]``)."""

    config: RunConfig
    tune: TuneOptions
    doc: dict


def parse_tune_spec(doc: dict) -> TuneSpec:
    """Validate a tune spec (a config mapping plus ``[tune]``) in one pass."""
    if not isinstance(doc, dict):
        raise CamobsInputError("a tune spec must be a table")
    doc = dict(doc)
    if "tune" not in doc:
        raise CamobsInputError("missing [tune] table (a tune spec is a simulate config plus [tune])")
    raw = doc.pop("tune")
    if not isinstance(raw, dict):
        fail("tune", None, "must be a table")
    cfg = parse_config(doc)
    raw = dict(raw)
    config_scene = raw.get("scenes") == "config"
    if config_scene:
        raw.pop("scenes")
    elif isinstance(raw.get("scenes"), str):
        fail("tune", "scenes", f'must be a number of random scenes or "config", got {raw["scenes"]!r}')
    if isinstance(raw.get("fixed"), (list, tuple)):
        # a TOML list of names, kept as one static string (a jit argument's static field)
        names = raw["fixed"]
        if not all(isinstance(n, str) and n and "," not in n for n in names):
            fail("tune", "fixed", f"must be a list of parameter names, got {names!r}")
        raw["fixed"] = ",".join(names)
    opts = parse_options(TuneOptions, raw, "tune")
    if config_scene:
        opts = dataclasses.replace(opts, scenes=None)
    if not opts.config_scene and not isinstance(cfg.scene, RandomScene):
        fail("tune", "scenes", 'random training scenes need a random [scene] (n_points = ...); '
                               'give scenes = "config" to train on the config\'s points')
    if opts.windows is not None:
        w = np.asarray(opts.windows)
        if opts.time_weight != "window":
            fail("tune", "windows", 'needs time_weight = "window"')
        if opts.settle:
            fail("tune", "windows", "give settle or windows, not both")
        if w.shape[0] == 0 or np.any(w[:, 0] >= w[:, 1]):
            fail("tune", "windows", f"must be one or more [start, stop] pairs with start < stop (s), got {w.tolist()}")
        if np.all(w[:, 0] >= cfg.motion.duration):
            fail("tune", "windows", f"every window starts after the end of the run ([motion] duration = "
                                    f"{cfg.motion.duration:g} s)")
    if opts.settle >= cfg.motion.duration:
        fail("tune", "settle", f"({opts.settle:g} s) must be before the end of the run "
                               f"([motion] duration = {cfg.motion.duration:g} s)")
    if cfg.observer.driver != "scan":
        fail("observer", "driver", 'tune differentiates through the scan driver (reverse mode through '
                                   'diffrax\'s checkpointed adjoint has given wrong gradients); set driver = "scan"')
    return TuneSpec(cfg, opts, doc)


def load_tune_spec(path) -> TuneSpec:
    from ._config import read_toml

    return parse_tune_spec(read_toml(path))


# --- the loss ---

def time_weights(ts: Float[ArrayLike, " T"], settle, kind: str = "ramp", windows=None) -> Float[Array, " T"]:
    """w(t): 0 before ``settle``; after it constant (``window``) or ∝ t - settle
    (``ramp``); normalised to Σ_t w(t) = 1. With ``windows`` ((n, 2) seconds, kind
    ``window``): constant on the frames in any [start, stop), 0 elsewhere (a claim's
    time windows, e.g. [[3, 6], [8, 11]]: before a disturbance and after its recovery time)."""
    ts = jnp.asarray(ts, float)
    t = ts - ts[0]
    if windows is not None and kind == "window":
        win = jnp.asarray(windows, float)
        w = jnp.any((t[:, None] >= win[None, :, 0]) & (t[:, None] < win[None, :, 1]), axis=1).astype(float)
    elif kind == "window":
        w = (t >= settle).astype(float)
    elif kind == "ramp":
        w = jnp.clip(t - settle, 0.0, None)
    else:
        raise CamobsInputError(f"[tune] time_weight: must be one of {', '.join(map(repr, TIME_WEIGHTS))}, "
                               f"got {kind!r}")
    return w / jnp.sum(w)


def intrinsic_loss(
    estimate: Float[ArrayLike, "T 4"],
    truth: Float[ArrayLike, "T 4"],
    weights_t: Float[ArrayLike, " T"],
    weights_k: Float[ArrayLike, "4"],
) -> Float[Array, ""]:
    """Σ_t w(t) Σ_j c_j ((k̂_j - k_j) / k_j)² for one run."""
    rel = (jnp.asarray(estimate) - jnp.asarray(truth)) / jnp.asarray(truth)
    return jnp.sum(jnp.asarray(weights_t)[:, None] * jnp.asarray(weights_k)[None, :] * rel**2)


def _runs(params, cfg: RunConfig, tune: TuneOptions, scene_keys, noise_keys):
    """Per-run loss and the estimated and true intrinsics, vmapped over the keys."""
    c = dataclasses.replace(cfg, observer=cfg.observer.with_tunable(params))
    wk = tune.weights.array()

    def one(sk, nk):
        r = simulate_run(c, sk, nk)
        wt = time_weights(r.measurements.ts, tune.settle, tune.time_weight, tune.windows)
        return (intrinsic_loss(r.solution.intrinsics, r.truth.intrinsics, wt, wk), r.solution.intrinsics,
                r.truth.intrinsics, r.measurements.ts)

    return jax.vmap(one)(scene_keys, noise_keys)


def batch_loss(params, cfg: RunConfig, tune: TuneOptions, scene_keys, noise_keys):
    """The training loss, :func:`intrinsic_loss` averaged over the runs, and as aux the
    per-run losses, estimated and true intrinsics (runs, T, 4) and frame times."""
    out = _runs(params, cfg, tune, scene_keys, noise_keys)
    return jnp.mean(out[0]), out


# Compiled once per config structure and batch size (the config is an argument, its
# numbers traced): the tuner, its held-out evaluation and the tests share it.
loss_and_grad = jax.jit(jax.value_and_grad(batch_loss, has_aux=True))
loss_and_grad.__doc__ = """``((loss, aux), grad)`` of :func:`batch_loss`: reverse mode through the scan driver."""


def _evaluate(params, cfg, tune, keys, batch: int):
    """Per-run (loss, k_hat, k_true, ts) of the runs ``keys``, in chunks of ``batch``
    (padded by repeating the first run), so the training compile is reused."""
    sk, nk = keys
    n = sk.shape[0]
    outs = []
    for start in range(0, n, batch):
        idx = np.minimum(np.arange(start, start + batch), n - 1)
        idx = np.where(np.arange(start, start + batch) < n, idx, 0)
        (_, aux), _ = loss_and_grad(params, cfg, tune, sk[idx], nk[idx])
        m = min(batch, n - start)
        outs.append([np.asarray(a)[:m] for a in aux])
    return [np.concatenate([o[i] for o in outs]) for i in range(4)]


# --- scenes and noise draws ---

_scenes_valid = jax.jit(jax.vmap(lambda cfg, key: build_recording(cfg, key, key)[2], in_axes=(None, 0)))


@jax.jit
def _recording(cfg: RunConfig, scene_key, noise_key):
    return build_recording(cfg, scene_key, noise_key)[1]


def run_keys(spec: TuneSpec) -> tuple[tuple[Array, Array], tuple[Array, Array] | None]:
    """((scene keys, noise keys) of the training runs, the same of the held-out runs, or None
    without held-out runs).

    Random scenes are drawn from ``[tune] seed``; candidates whose scene is not found
    or leaves the image are skipped. Each scene gets ``noise_draws`` noise keys."""
    cfg, t = spec.config, spec.tune
    root = jax.random.PRNGKey(t.seed)
    scene_root, noise_root = jax.random.split(root)
    if t.config_scene:
        sk = config_keys(cfg)[0]
        check_config_scene(cfg, sk)
        n_scene = 1 + t.held_out
        scene = jnp.broadcast_to(sk, (n_scene,) + sk.shape)
        train_idx, held_idx = [0], list(range(1, n_scene))
    else:
        need = t.scenes + t.held_out
        found = []
        check = lambda keys: _scenes_valid(traced_numbers(cfg), keys)
        start = 0
        while len(found) < need and start < 20 * need + 64:
            cand = jax.vmap(lambda i: jax.random.fold_in(scene_root, i))(jnp.arange(start, start + need + 8))
            ok = np.asarray(check(cand))
            found += [cand[i] for i in np.flatnonzero(ok)]
            start += need + 8
        if len(found) < need:
            raise CamobsInputError(
                f"[scene] only {len(found)} of {start} random scenes of {cfg.n_points} points stay in the "
                f"image for the whole run ({need} needed for [tune] scenes + held_out); reduce [motion] "
                "amplitude or [scene] region")
        scene = jnp.stack(found[:need])
        train_idx, held_idx = list(range(t.scenes)), list(range(t.scenes, need))

    def pairs(idx, offset):
        sks, nks = [], []
        for s in idx:
            for d in range(t.noise_draws):
                sks.append(scene[s])
                nks.append(jax.random.fold_in(jax.random.fold_in(noise_root, s + offset), d))
        if not sks:
            return None
        return jnp.stack(sks), jnp.stack(nks)

    # A config scene's held-out runs are its own scene with other noise draws.
    return pairs(train_idx, 0), pairs(held_idx, 0)


# --- the tuner ---

@dataclasses.dataclass(frozen=True)
class TuneResult:
    """What :func:`tune` found. ``losses[i]`` is the training loss at the parameters
    before Adam step i (``steps + 1`` values: the last is after the last step);
    ``best_step`` indexes the tuned parameters. ``held_out_*`` are None without
    held-out runs; ``held_out_error_*`` are the RMS over held-out runs of the relative
    error of (fx, fy, u0, v0) per frame (``ts``)."""

    initial_params: dict
    params: dict
    losses: np.ndarray
    best_step: int
    train_before: float
    train_after: float
    held_out_before: float | None
    held_out_after: float | None
    ts: np.ndarray
    held_out_error_before: np.ndarray | None
    held_out_error_after: np.ndarray | None
    config: RunConfig
    doc: dict
    n_train: int
    n_held_out: int


def initial_parameters(spec: TuneSpec, scene_key, noise_key) -> dict:
    """The options' tunable parameters, designed on the first training recording."""
    cfg = spec.config
    rec = _recording(traced_numbers(cfg), scene_key, noise_key)
    params = cfg.observer.tunable(rec)
    if not params:
        fail("observer", "kind", f"{cfg.observer.TAG!r} has no tunable parameters")
    return {k: jnp.asarray(v, float) for k, v in params.items()}


def check_fixed(tune_opts: TuneOptions, params: dict, kind: str) -> frozenset:
    """The ``[tune] fixed`` names, each one of ``params`` (the kind's tunable parameters)."""
    for name in tune_opts.fixed_names:
        if name not in params:
            fail("tune", "fixed", f"{name!r} is not a tunable parameter of {kind!r} (its parameters: "
                                  f"{', '.join(params)}){did_you_mean(name, list(params))}")
    if set(tune_opts.fixed_names) == set(params):
        fail("tune", "fixed", "fixes every tunable parameter: nothing left to tune")
    return frozenset(tune_opts.fixed_names)


def tune(spec: TuneSpec, *, progress: bool = True) -> TuneResult:
    """Tune the estimator's gains on the spec's training runs (see the module doc)."""
    import optax
    from tqdm.auto import tqdm

    cfg, t = traced_numbers(spec.config), spec.tune
    train, held = run_keys(spec)
    params0 = initial_parameters(spec, train[0][0], train[1][0])
    fixed = check_fixed(t, params0, spec.config.observer.TAG)
    t = dataclasses.replace(t, fixed="")   # a static field the loss does not read: one compile for both

    opt = optax.apply_if_finite(optax.adam(t.learning_rate), max_consecutive_errors=max(t.steps, 1))
    state = opt.init(params0)
    params, history, losses = params0, [], []
    bar = tqdm(range(t.steps + 1), desc="tune", unit="step", disable=not progress, leave=False)
    scale = None
    for i in bar:
        (loss, _), grad = loss_and_grad(params, cfg, t, *train)
        loss = float(loss)
        losses.append(loss)
        history.append(params)
        bar.set_postfix(loss=f"{loss:.3e}")
        if i == t.steps:
            break
        if scale is None:
            scale = 1.0 / loss if math.isfinite(loss) and loss > 0 else 1.0
        # Adam sees the gradient of L / L(start): its eps (1e-8) is absolute, and the loss of an
        # accurate estimator (a squared relative error, ~1e-8 for the EKF) has gradients below it,
        # which shrank Adam's steps ~1000x. Adam is otherwise invariant to the scale.
        # A fixed parameter's gradient is zero, so Adam's moments and steps for it stay exactly 0.
        grad = {k: jnp.zeros_like(g) if k in fixed else g * scale for k, g in grad.items()}
        updates, state = opt.update(grad, state, params)
        params = optax.apply_updates(params, updates)
    bar.close()
    losses = np.asarray(losses)
    best = int(np.argmin(np.where(np.isfinite(losses), losses, np.inf)))
    tuned = {k: np.asarray(v) for k, v in history[best].items()}

    held_before = held_after = err_before = err_after = None
    batch = int(train[0].shape[0])
    if held is not None:
        lb, kb, kt, ts = _evaluate(params0, cfg, t, held, batch)
        la, ka, _, _ = _evaluate(tuned, cfg, t, held, batch)
        held_before, held_after = float(np.mean(lb)), float(np.mean(la))
        err_before = np.sqrt(np.mean(((kb - kt) / kt) ** 2, axis=0))
        err_after = np.sqrt(np.mean(((ka - kt) / kt) ** 2, axis=0))
        ts = ts[0]
    else:
        ts = np.asarray(_recording(cfg, train[0][0], train[1][0]).ts)

    tuned_opts = spec.config.observer.with_tunable({k: jnp.asarray(v) for k, v in tuned.items()})
    tuned_opts = jax.tree_util.tree_map(lambda x: np.asarray(x) if isinstance(x, jax.Array) else x, tuned_opts)
    tuned_cfg = dataclasses.replace(spec.config, observer=tuned_opts)
    doc = dict(spec.doc, observer=observer_doc(tuned_opts))
    return TuneResult(
        initial_params={k: np.asarray(v) for k, v in params0.items()}, params=tuned, losses=losses,
        best_step=best, train_before=float(losses[0]), train_after=float(losses[best]),
        held_out_before=held_before, held_out_after=held_after, ts=ts, held_out_error_before=err_before,
        held_out_error_after=err_after, config=tuned_cfg, doc=doc, n_train=batch,
        n_held_out=0 if held is None else int(held[0].shape[0]))


def observer_doc(opts) -> dict:
    """``[observer]`` of ``opts`` as a config document: its keys, minus those that have
    no effect with the others (``k`` beside ``k_output``), so it parses again."""
    doc = {"kind": opts.TAG, **as_doc(opts)}
    for obj in (opts, *(getattr(opts, f.name) for f in dataclasses.fields(opts)
                        if f.metadata.get("variants") is not None)):
        for key in obj.inactive():
            doc.pop(key, None)
    return doc


def report(result: TuneResult, spec: TuneSpec) -> dict:
    """``report.json``'s content."""
    t = spec.tune
    wsum = float(np.sum(np.asarray(t.weights.array())))

    def rms(loss):
        return None if loss is None else math.sqrt(max(loss, 0.0) / wsum)

    out = {
        "kind": spec.config.observer.TAG,
        "loss": "mean over runs of sum_t w(t) sum_j c_j ((k_hat_j - k_j) / k_j)^2, sum_t w(t) = 1",
        "time_weight": t.time_weight, "settle": t.settle,
        "windows": None if t.windows is None else np.asarray(t.windows).tolist(), "weights": dict(zip(INTRINSICS, np.asarray(
            t.weights.array()).tolist())),
        "steps": t.steps, "learning_rate": t.learning_rate, "seed": t.seed, "fixed": list(t.fixed_names),
        "train_runs": result.n_train, "held_out_runs": result.n_held_out,
        "scenes": "config" if t.config_scene else t.scenes, "noise_draws": t.noise_draws,
        "loss_per_step": result.losses.tolist(), "best_step": result.best_step,
        "train": {"before": result.train_before, "after": result.train_after,
                  "rms_relative_error_before": rms(result.train_before),
                  "rms_relative_error_after": rms(result.train_after)},
        "held_out": {"before": result.held_out_before, "after": result.held_out_after,
                     "rms_relative_error_before": rms(result.held_out_before),
                     "rms_relative_error_after": rms(result.held_out_after)},
        "initial_params": {k: np.asarray(v).tolist() for k, v in result.initial_params.items()},
        "tuned_params": {k: np.asarray(v).tolist() for k, v in result.params.items()},
        "tuned_observer": jsonable(observer_doc(result.config.observer)),
    }
    if result.held_out_error_before is not None:
        out["held_out"]["final_rms_relative_error_before"] = dict(
            zip(INTRINSICS, result.held_out_error_before[-1].tolist()))
        out["held_out"]["final_rms_relative_error_after"] = dict(
            zip(INTRINSICS, result.held_out_error_after[-1].tolist()))
    return out


# --- writing ---

def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (np.ndarray, np.generic)):
        v = np.asarray(v).tolist()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write {v!r} to TOML")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def config_toml(doc: dict, header: str = "") -> str:
    """A config document (tables of keys; sub-tables inline) as TOML text."""
    lines = [f"# {ln}" if ln else "#" for ln in header.splitlines()]
    for name, tab in doc.items():
        if not isinstance(tab, dict):
            lines.append(f"{name} = {_toml_value(tab)}")
            continue
        lines += ["", f"[{name}]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in tab.items()]
    return "\n".join(lines).lstrip("\n") + "\n"
