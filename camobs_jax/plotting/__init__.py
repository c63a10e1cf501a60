"""The toolkit's figures, in one home: runs (the paper's Figs 3-8, a RUN.npz), sweeps,
tuning. One module per figure family; the names below are the public ones.

Matplotlib's object API (``Figure``, no pyplot state): importing this package does not
switch the user's backend, and a figure is freed with its last reference."""

from ._runs import COLORS as COLORS
from ._runs import CSV_RTOL as CSV_RTOL
from ._runs import plot_intrinsics as plot_intrinsics
from ._runs import plot_output_errors as plot_output_errors
from ._runs import plot_run_file as plot_run_file
from ._runs import write_csv as write_csv
from ._sweeps import DEFAULT_METRICS as DEFAULT_METRICS
from ._sweeps import heatmap_values as heatmap_values
from ._sweeps import plot_convergence_histogram as plot_convergence_histogram
from ._sweeps import plot_heatmap as plot_heatmap
from ._sweeps import plot_metric_vs_axis as plot_metric_vs_axis
from ._sweeps import plot_sweep as plot_sweep
from ._tune import save_tune_figure as save_tune_figure
