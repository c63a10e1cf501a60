"""Search gains for the paper's observer on the section-4 scenario (noise-free and
experiment-1 noise), vmapped over the gain grid. Prints the tables behind the
defaults in camobs_jax/_gains.py.

    .venv/bin/python experiments/tune_gains.py [--seeds 4]
"""

import argparse
import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
from camobs_jax import paper
from camobs_jax.pipeline import gramian_gain, regressor_gramian

POINTS = paper.POINTS
GUESS = jnp.asarray(paper.GUESS)


def score(obs_batch, meas, truth):
    sols = eqx.filter_vmap(lambda o: cj.solve_observer(o, meas, GUESS), in_axes=(eqx.if_array(0),))(obs_batch)
    rel = jax.vmap(lambda k: cj.relative_error(k, truth.intrinsics))(sols.intrinsics)
    tconv = jax.vmap(lambda r: cj.settle_time(truth.ts, jnp.all(r <= 0.01, -1)))(rel)
    final = rel[:, -1].max(-1)
    late = rel[:, truth.ts >= 8.0].max((1, 2))
    return np.asarray(tconv), np.asarray(final), np.asarray(late)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=4)
    args = ap.parse_args()
    truth = cj.simulate_truth(cj.paper_scenario(POINTS))
    clean = cj.measure(truth)
    g = np.asarray(regressor_gramian(truth.pixels, truth.omega))
    print(f"mean WᵀW: condition {np.linalg.cond(g):.3g}; Jacobi-scaled "
          f"{np.linalg.cond(g / np.sqrt(np.outer(np.diag(g), np.diag(g)))):.3g}")

    # Diagonal (paper form): Λ_jj = c / G_jj (per-parameter scaling) and K = k.
    cs = [1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6]
    ks = [5.0, 20.0, 100.0]
    combos = list(itertools.product(cs, ks))
    obs = cj.Fang2011Observer(jnp.stack([jnp.full(6, k) for _, k in combos]),
                              jnp.stack([jnp.diag(c / jnp.diag(jnp.asarray(g))) for c, _ in combos]))
    tconv, final, late = score(obs, clean, truth)
    print("\nDiagonal Λ = c·diag(1/G_jj), noise off: c, k, t(1%) s, final max rel err, max rel err t>=8s")
    for (c, k), a, b, d in zip(combos, tconv, final, late):
        print(f"  c={c:8.0e} k={k:5.0f}  t1%={a:6.2f}  final={b:.4f}  late={d:.4f}")
    best = int(np.argmin(np.where(np.isfinite(late), late, np.inf)))  # NaN = unstable RK4
    print(f"best diagonal: c={combos[best][0]:.0e}, k={combos[best][1]}, late max rel err {late[best]:.4f}")
    print("  Λ diag =", np.asarray(obs.gain[best]).diagonal().tolist())

    # Full gain Λ = rate·k·Ĝ⁻¹ from the predicted Gramian.
    rates = [0.1, 0.3, 1.0, 1.5, 3.0, 5.0]
    ks = [10.0, 20.0, 50.0]
    combos = list(itertools.product(rates, ks))
    obs = cj.Fang2011Observer(jnp.stack([jnp.full(6, k) for _, k in combos]),
                              jnp.stack([gramian_gain(clean, GUESS, r * k) for r, k in combos]))
    tconv, final, late = score(obs, clean, truth)
    noisy_late = []
    for s in range(args.seeds):
        meas = cj.measure(truth, jax.random.PRNGKey(s), pixel_noise=cj.PaperGlobalNoise(), filter=cj.LowPassFilter())
        obs_n = cj.Fang2011Observer(obs.k_output, jnp.stack([gramian_gain(meas, GUESS, r * k) for r, k in combos]))
        noisy_late.append(score(obs_n, meas, truth)[2])
    noisy_late = np.median(noisy_late, axis=0)
    print("\nFull Λ = rate·k·Ĝ⁻¹: rate, k, noise-off t(1%) s, final, late; experiment-1 noise late (median)")
    for (r, k), a, b, d, e in zip(combos, tconv, final, late, noisy_late):
        print(f"  rate={r:4.1f} k={k:5.0f}  t1%={a:6.2f}  final={b:.5f}  late={d:.5f}  noisy late={e:.4f}")


if __name__ == "__main__":
    main()
