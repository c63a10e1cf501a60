"""The figure of a gain tuning (``camobs-jax tune``'s ``tune.png``)."""

import numpy as np
from matplotlib.figure import Figure

from .._camera import INTRINSIC_NAMES


def save_tune_figure(result, path) -> None:
    """``tune.png``: training loss per step (and held-out before/after), and the
    held-out RMS relative error of each intrinsic against time, before and after, of
    a :class:`~camobs_jax.TuneResult`."""
    fig = Figure(figsize=(11, 4.2))
    a, b = fig.subplots(1, 2)
    steps = np.arange(result.losses.shape[0])
    a.semilogy(steps, result.losses, "-o", ms=2.5, label="training loss")
    a.axvline(result.best_step, color="0.6", ls=":", label=f"tuned (step {result.best_step})")
    if result.held_out_before is not None:
        a.semilogy([0], [result.held_out_before], "s", color="C3", label="held-out, before")
        a.semilogy([result.best_step], [result.held_out_after], "D", color="C2", label="held-out, after")
    a.set_xlabel("Adam step")
    a.set_ylabel("loss Σ_t w(t) Σ_j c_j (relative error)²  (dimensionless)")
    a.set_title("loss against step")
    a.legend(fontsize=8)
    if result.held_out_error_before is not None:
        for j, name in enumerate(INTRINSIC_NAMES):
            b.semilogy(result.ts, 100 * result.held_out_error_before[:, j], "--", color=f"C{j}", lw=1,
                       label=f"{name} before")
            b.semilogy(result.ts, 100 * result.held_out_error_after[:, j], "-", color=f"C{j}", lw=1.5,
                       label=f"{name} after")
        b.set_title(f"held-out runs ({result.n_held_out}): before (dashed) and after (solid)")
        b.legend(fontsize=8, ncol=2)
    else:
        b.text(0.5, 0.5, "no held-out runs ([tune] held_out = 0)", ha="center", va="center",
               transform=b.transAxes)
    b.set_xlabel("time (s)")
    b.set_ylabel("RMS relative error over runs (%)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
