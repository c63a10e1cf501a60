"""Plain NumPy pieces of the reference integrations: linear interpolation of frame
samples and classic RK4 with ``substeps`` equal steps per frame interval."""

import numpy as np


def sample(ts, a, t):
    """Frame samples ``a`` (T, ...) linearly interpolated at time t."""
    j = min(max(np.searchsorted(ts, t, side="right") - 1, 0), len(ts) - 2)
    s = (t - ts[j]) / (ts[j + 1] - ts[j])
    return (1 - s) * a[j] + s * a[j + 1]


def rk4_frames(ts, f, x0, substeps=10):
    """x at every frame time for x' = f(t, x), x(ts[0]) = x0."""
    out = [x0]
    x = x0.copy()
    for a in range(len(ts) - 1):
        h = (ts[a + 1] - ts[a]) / substeps
        for b in range(substeps):
            t = ts[a] + (ts[a + 1] - ts[a]) * b / substeps
            k1 = f(t, x)
            k2 = f(t + h / 2, x + h / 2 * k1)
            k3 = f(t + h / 2, x + h / 2 * k2)
            k4 = f(t + h, x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x)
    return np.array(out)
