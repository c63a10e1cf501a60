"""``camobs-jax sweep SPEC.toml --out DIR``: run or resume a sweep."""

from __future__ import annotations

import os
import pathlib
import sys

from ._io import check_not_input, check_output_dir

# What a sweep writes (or, with --overwrite, deletes) in --out besides chunks/ and spec.toml
# (the copy of the spec, rewritten only with the same text).
WRITES = ("sweep.json", "dataset.npz", "dataset.json", "summary.csv", "timings.json")


def register(sub):
    p = sub.add_parser("sweep", help="run (or resume) a gain / noise / Monte Carlo sweep, chunk by chunk",
                       description="Run a sweep spec (a run config plus [sweep] and [metrics] tables). "
                                   "Finished chunks are kept in DIR; running the same command again "
                                   "resumes where it stopped.")
    p.add_argument("spec", nargs="?", help="sweep spec (TOML); not needed with --merge")
    p.add_argument("--out", required=True, help="output directory (chunks, dataset, summary.csv)")
    p.add_argument("--chunk-size", type=int, default=None,
                   help="trajectories per chunk (default: [sweep] chunk_size, else sized to device memory)")
    p.add_argument("--overwrite", action="store_true", help="discard a different sweep already in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--merge", action="store_true",
                   help="only merge the chunk files in --out into the dataset and summary.csv")
    g = p.add_argument_group("multi-process (jax.distributed; shared filesystem for --out)")
    g.add_argument("--coordinator", default=None, help="HOST:PORT of process 0")
    g.add_argument("--num-processes", type=int, default=None)
    g.add_argument("--process-id", type=int, default=None)
    g.add_argument("--init-timeout", type=int, default=300,
                   help="seconds to wait for all processes (a missing peer aborts the process)")
    p.set_defaults(func=_main, library_flags={"out_dir": "--out"})   # run_sweep's argument


def use_all_cores() -> None:
    """On a CPU host, one JAX device per core, so that the sweep's sharded batches use
    every core (XLA reads this when the backend starts, i.e. at the first computation).
    An ``XLA_FLAGS`` that already sets the device count is left alone."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def _main(args) -> int:
    from .._errors import CamobsInputError

    use_all_cores()
    dist = (args.coordinator, args.num_processes, args.process_id)
    if any(x is not None for x in dist) and not all(x is not None for x in dist):
        raise CamobsInputError("--coordinator, --num-processes and --process-id go together")
    if args.chunk_size is not None and args.chunk_size < 1:
        raise CamobsInputError(f"--chunk-size must be >= 1, got {args.chunk_size}")
    check_not_input(args.out, args.spec, writes=WRITES)
    check_output_dir(args.out)
    from .. import sweeps

    if args.merge:
        ds = sweeps.merge_sweep(args.out)
        print(sweeps.summary_text(ds))
        print(f"merged {args.out}/dataset.npz and summary.csv")
        return 0
    if args.spec is None:
        raise CamobsInputError("give a sweep spec (or --merge)")
    spec_path = pathlib.Path(args.spec)
    spec = sweeps.load_sweep_spec(spec_path)   # validate before starting any runtime
    if args.coordinator is not None:
        sweeps.init_distributed(args.coordinator, args.num_processes, args.process_id, args.init_timeout)
    run = sweeps.run_sweep(spec, args.out, chunk_size=args.chunk_size, progress=not args.no_progress,
                           overwrite=args.overwrite, spec_text=spec_path.read_text())
    if run.dataset is not None:
        print(sweeps.summary_text(run.dataset))
        print(f"wrote {args.out}/dataset.npz ({run.n_chunks} chunks; {len(run.skipped)} already done) "
              f"and {args.out}/summary.csv")
    elif run.missing:
        print(f"{len(run.missing)} of {run.n_chunks} chunks not in {args.out} yet "
              f"(other processes or hosts); merge later with: camobs-jax sweep --merge --out {args.out}",
              file=sys.stderr)
    return 0
