"""A sweep's dataset seen as points × trajectories: what its summary and its figures
pool over (``sweeps._dataset.summary``, ``plotting._sweeps``). NumPy only, below both."""

import numpy as np


def point_view(ds):
    """(values of every axis at each point, a function giving a variable as (points, R, ...)),
    points flattened in C order over the grid (or the samples)."""
    axes = ds.attrs["axes"]
    lead = [d for d in ds["done"].dims if d != "trajectory"]
    n_points = int(np.prod([ds.sizes[d] for d in lead])) if lead else 1
    if ds.attrs["mode"] == "grid":
        idx = np.unravel_index(np.arange(n_points), [ds.sizes[a] for a in axes]) if axes else ()
        coords = {a: [ds[a].values[j].item() for j in idx[i]] for i, a in enumerate(axes)}
    else:
        coords = {a: [v.item() for v in ds[a].values] for a in axes}

    def flat(name):
        a = ds[name].values
        return a.reshape((n_points,) + a.shape[len(lead):])

    return coords, flat, n_points
