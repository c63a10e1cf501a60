"""Sweeps and Monte Carlo studies: a run config plus axes, vmapped and sharded,
chunked, resumable, labelled with xarray (the application layer above the library).

    spec = load_sweep_spec("examples/sweep_noise_gain.toml")
    run = run_sweep(spec, "sweeps/noise_gain")      # resumes where it stopped
    ds = load_sweep("sweeps/noise_gain")            # xarray.Dataset
"""

from ._dataset import load_sweep as load_sweep
from ._dataset import select as select
from ._dataset import summary as summary
from ._dataset import summary_text as summary_text
from ._driver import SweepRun as SweepRun
from ._driver import blocked as blocked
from ._driver import blocking as blocking
from ._driver import compiler_options as compiler_options
from ._driver import init_distributed as init_distributed
from ._driver import merge_sweep as merge_sweep
from ._driver import run_sweep as run_sweep
from ._plan import SweepPlan as SweepPlan
from ._plan import chunk_items as chunk_items
from ._plan import make_plan as make_plan
from ._spec import SweepSpec as SweepSpec
from ._spec import load_sweep_spec as load_sweep_spec
from ._spec import parse_sweep as parse_sweep
from ._trajectory import trajectory_fn as trajectory_fn
from ._trajectory import trajectory_keys as trajectory_keys
