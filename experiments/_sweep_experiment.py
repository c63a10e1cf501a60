"""What the sweep experiments share: the command line, and spec → resumable sweep → dataset.

Full runs write their figures into ``paper_figs/``; ``--quick`` runs write into
``paper_figs/quick/`` so that a smoke run never overwrites the published figures."""

import argparse
import pathlib

import camobs_jax  # noqa: F401  (float64)
from camobs_jax.pipeline import read_toml
from camobs_jax.sweeps import parse_sweep, run_sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]


def run_experiment(description: str, name: str, spec_file: str, quick_help: str, trajectories_help: str, quick,
                   argv=None):
    """Parse the experiment's arguments, apply ``quick(doc)`` with ``--quick``, run (or
    resume) the sweep of ``examples/SPEC_FILE`` in ``sweeps/NAME[_quick]``; returns
    (spec, dataset (xarray), sweep dir, figure dir)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--quick", action="store_true", help=quick_help + " (figures go to paper_figs/quick/)")
    ap.add_argument("--trajectories", type=int, default=None, help=trajectories_help)
    ap.add_argument("--spec", default=str(ROOT / "examples" / spec_file))
    ap.add_argument("--out", default=None, help=f"sweep directory (default sweeps/{name}[_quick])")
    ap.add_argument("--figs", default=None, help="figure directory (default paper_figs, or paper_figs/quick)")
    ap.add_argument("--chunk-size", type=int, default=None)
    ap.add_argument("--overwrite", action="store_true", help="discard a different sweep in --out")
    args = ap.parse_args(argv)

    doc = read_toml(args.spec)
    if args.quick:
        quick(doc)
    if args.trajectories:
        doc["sweep"]["trajectories"] = args.trajectories
    spec = parse_sweep(doc)
    out = pathlib.Path(args.out or ROOT / "sweeps" / (f"{name}_quick" if args.quick else name))
    ds = run_sweep(spec, out, chunk_size=args.chunk_size, overwrite=args.overwrite).dataset
    figs = pathlib.Path(args.figs or (ROOT / "paper_figs" / ("quick" if args.quick else "")))
    figs.mkdir(parents=True, exist_ok=True)
    return spec, ds, out, figs
