"""The sweep spec's own tables, ``[sweep]`` and ``[metrics]``, as typed option tables
(``_options``): parsed and checked like the run config's, with its messages
(``[sweep] key: problem``, unknown keys with "did you mean"), and listed in the config
reference from the same declarations (:func:`sweep_reference`)."""

from __future__ import annotations

import dataclasses
from typing import no_type_check

from .._metrics import MetricSpec
from .._options import MISSING, Options, fail, keys_of, option, parse_options, table

SWEEP_MODES = ("grid", "random")


@no_type_check   # validated by parse_options
@table
class SweepOptions(Options):
    """``[sweep]``: how many runs at which points. ``axes`` (``[sweep.axes]``) is read by
    the spec (``_spec.parse_sweep``): its keys are the run config's dotted keys."""

    trajectories: int = option(lo=1, traced=False, why="runs per point",
                               doc="R trajectories per point; with `scene.n_points` each gets a fresh random scene")
    seed: int = option(0, lo=0, traced=False,
                       doc="root seed: trajectory r at point p draws from `fold_in(fold_in(PRNGKey(seed), p), r)`; "
                           "it replaces the base config's `[scene] seed` and `[noise] seed` (vary them with the "
                           "`scene.seed` / `noise.seed` axes)")
    mode: str = option("grid", choices=SWEEP_MODES, traced=False,
                       doc='`"grid"` (the full product of the axes) or `"random"` (`samples` points drawn in the '
                           "axes' ranges)")
    samples: int | None = option(None, lo=1, traced=False, doc='`mode = "random"`: the number of random points')
    axes: dict = option({}, traced=False,
                        doc="`[sweep.axes]`: dotted config key → a list of values, or a table: grid "
                            "`{ start, stop, num, log }`; random `{ min, max, log }` (a list in random mode is a "
                            "uniform choice); `key[j]` is one element of an array key")
    chunk_size: int | None = option(None, lo=1, traced=False,
                                    doc="trajectories per chunk (none: sized to a quarter of device memory)")
    save_trajectories: bool = option(False, traced=False, doc="also store every trajectory's intrinsic estimates")
    common_random_numbers: bool = option(False, traced=False,
                                         doc="the same scenes and noise draws at every point (`seed`'s p = 0)")

    def check(self, where):
        if self.mode == "random" and self.samples is None:
            fail(where, None, "mode = 'random' needs samples = <number of random points>")
        if self.mode != "random" and self.samples is not None:
            fail(where, "samples", "only applies to mode = 'random'")


@no_type_check   # validated by parse_options
@table
class MetricsOptions(Options):
    """``[metrics]``: the keys of :class:`~camobs_jax.MetricSpec`, declared there."""

    _spec = keys_of(MetricSpec)    # epsilon, settle, diverge, hold

    def check(self, where):
        self.build()   # diverge > epsilon: MetricSpec's own rule, in its words

    def build(self) -> MetricSpec:
        return MetricSpec(**{f.name: getattr(self, f.name) for f in dataclasses.fields(self)})


def parse_sweep_table(table) -> SweepOptions:
    """``[sweep]`` (``axes`` must be a table; its entries are checked by the spec)."""
    if not isinstance(table, dict):
        fail("sweep", None, "must be a table")
    axes = table.get("axes", {})
    if not isinstance(axes, dict):
        fail("sweep.axes", None, 'must be a table of "dotted.key" = [values]')
    opts = parse_options(SweepOptions, {k: v for k, v in table.items() if k != "axes"}, "sweep")
    return dataclasses.replace(opts, axes=dict(axes))


def parse_metrics_table(table) -> MetricSpec:
    """``[metrics]`` as the :class:`~camobs_jax.MetricSpec` it describes."""
    if not isinstance(table, dict):
        fail("metrics", None, "must be a table")
    return parse_options(MetricsOptions, table, "metrics").build()


def sweep_reference() -> list[str]:
    """Rows of the config reference (``_config.config_reference``'s columns) for the
    spec's ``[sweep]`` and ``[metrics]`` keys, from the declarations above."""
    rows = []
    for name, cls in (("sweep", SweepOptions), ("metrics", MetricsOptions)):
        for f in dataclasses.fields(cls):
            d = f.default_factory() if f.default_factory is not MISSING else f.default
            shown = ("required" if d is MISSING else "—" if d in (None, {}) else f'`"{d}"`' if isinstance(d, str)
                     else f"`{str(d).lower()}`" if isinstance(d, bool) else f"{d:g}" if isinstance(d, float)
                     else f"`{d}`")
            rows.append(f"| `[{name}]` | `{f.name}` | sweep specs | {f.metadata['doc']} | {f.metadata['unit']} | "
                        f"{shown} | — |")
    return rows
