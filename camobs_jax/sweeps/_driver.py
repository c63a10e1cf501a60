"""The sweep driver: plan -> chunks -> sharded vmap -> metrics on device -> written
chunk by chunk, resumable, over the local devices and several processes or hosts.

Every trajectory draws its randomness from ``fold_in(fold_in(PRNGKey(seed), point), r)``
(``point`` = 0 with ``common_random_numbers``), never from its position in a chunk, so
results do not depend on chunk size, device count or process count."""

from __future__ import annotations

import dataclasses
import hashlib
import pathlib
import sys
import time
from collections.abc import Callable

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from .._errors import CamobsInputError
from .._json import write_json
from ._dataset import (
    assemble_arrays,
    check_folder,
    done_chunks,
    read_plan,
    save_arrays,
    to_xarray,
    write_chunk,
)
from ._lock import SweepLock
from ._plan import SweepPlan, auto_chunk_size, chunk_items, make_plan
from ._spec import SEED_AXES, SweepSpec
from ._trajectory import trajectory_fn


def _err(msg):
    raise CamobsInputError(msg)


# At most this many trajectories are vmapped together on a CPU device. A vmapped RK4
# step over a whole chunk (up to 2048 per device) works on arrays (B x 6 x 6 regressor
# blocks) that outgrow the core's cache; in blocks of a few hundred (``lax.map`` over
# blocks, vmap within one) the sweep's program ran 1.35x faster in CPU time
# (benchmarks/bench_sweep.py). A GPU wants the whole chunk at once.
CPU_BLOCK = 256

# XLA's older CPU fusion emitter compiles the sweep's program in 5.4 s of CPU against
# 8.4 s and runs it 7 % faster (the same operations, the same results).
CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


def blocking(per_device: int, platform: str) -> tuple[int, int]:
    """(trajectories per device, block) for ``per_device`` trajectories per device: on a
    CPU, equal blocks of at most ``CPU_BLOCK``, the batch padded to a whole number of
    them (a remainder block would be a second program to compile); elsewhere one block."""
    if platform != "cpu" or per_device <= CPU_BLOCK:
        return per_device, per_device
    n_blocks = -(-per_device // CPU_BLOCK)
    block = -(-per_device // n_blocks)
    return n_blocks * block, block


def blocked(fn: Callable, block: int) -> Callable:
    """``vmap(fn)`` over the leading axis, run ``block`` trajectories at a time (each is
    computed on its own, so the results do not depend on the blocking)."""
    def batch(*args):
        if jax.tree_util.tree_leaves(args)[0].shape[0] <= block:
            return jax.vmap(fn)(*args)
        return jax.lax.map(lambda a: fn(*a), args, batch_size=block)

    return batch


def compiler_options(platform: str) -> dict | None:
    """The sweep's XLA compiler options on ``platform`` (``jax.jit``'s ``compiler_options``)."""
    return CPU_COMPILER_OPTIONS if platform == "cpu" else None


def _sharded_batch(fn: Callable, mesh: Mesh, block: int) -> Callable:
    """The batch over the mesh, each device running its own slice (no communication)
    in blocks of ``block``."""
    mapped = jax.shard_map(blocked(fn, block), mesh=mesh, in_specs=P("batch"), out_specs=P("batch"),
                           check_vma=False)
    return jax.jit(mapped, compiler_options=compiler_options(mesh.devices.flat[0].platform))


# --- the driver ---

@dataclasses.dataclass
class SweepRun:
    """What :func:`run_sweep` did: chunks run by this process, skipped, still missing,
    and the merged dataset (process 0, once every chunk exists)."""

    out_dir: pathlib.Path
    n_chunks: int
    ran: list[int]
    skipped: list[int]
    missing: list[int]
    dataset: object | None      # xarray.Dataset


def code_fingerprint() -> str:
    """Hash of the package's source files, stored with a plan to flag resumes across code changes."""
    h = hashlib.sha256()
    for p in sorted(pathlib.Path(__file__).parents[1].rglob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _open_plan(spec: SweepSpec, out_dir: pathlib.Path, chunk_size: int | None, devices, overwrite: bool) -> SweepPlan:
    """The stored plan when resuming, else a new one. With several processes every one
    calls the same collectives in the same order (a lone caller would hang), takes
    process 0's chunk size, and deletes only its own chunk files on ``overwrite``."""
    pid, nproc = jax.process_index(), jax.process_count()
    plan_path = out_dir / "sweep.json"
    stored = None
    if plan_path.is_file() and not overwrite:
        stored = read_plan(out_dir)
        if stored.fingerprint != spec.fingerprint():
            _err(f"{out_dir} holds a different sweep (its spec differs from this one); use another out_dir=, "
                 "or overwrite=True to discard it")
    # Resume with the stored chunking, whatever this machine would choose now.
    size = stored.chunk_size if stored else (chunk_size or spec.chunk_size or auto_chunk_size(spec, devices))
    if nproc > 1:
        from jax.experimental import multihost_utils

        size = int(multihost_utils.broadcast_one_to_all(np.int64(size)))
        if stored is not None and stored.chunk_size != size:
            _err(f"{out_dir}: this process's stored plan has chunk_size {stored.chunk_size} but process 0 "
                 f"uses {size}; the processes see different sweep directories")
    if stored is not None:
        if stored.code != code_fingerprint():
            print(f"warning: camobs_jax changed since {out_dir} was started; the finished chunks came from "
                  "the older code (use --overwrite to recompute everything)", file=sys.stderr)
        return stored
    if overwrite and out_dir.exists():
        chunk_dir = out_dir / "chunks"
        for p in sorted(chunk_dir.glob("c*.npz*")) if chunk_dir.is_dir() else []:
            stem = p.name.split(".")[0]
            if stem[1:].isdigit() and int(stem[1:]) % nproc == pid:
                p.unlink()
        if pid == 0:
            for name in ("dataset.npz", "dataset.json", "summary.csv"):
                if (out_dir / name).exists():
                    (out_dir / name).unlink()
    plan = dataclasses.replace(make_plan(spec, int(size)), code=code_fingerprint())
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(plan_path, plan.to_json())   # identical in every process; atomic
    return plan


def _lock_folder(out_dir: pathlib.Path) -> SweepLock | None:
    """Process 0 takes the folder's lock (one writer per folder: a second sweep into it
    is refused, not mixed in); with several processes the others learn whether it did,
    so that all stop together rather than hang in a collective."""
    pid, nproc = jax.process_index(), jax.process_count()
    lock, refusal = None, None
    if pid == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
        try:
            lock = SweepLock(out_dir).acquire()
        except CamobsInputError as err:
            refusal = err
    if nproc > 1:
        from jax.experimental import multihost_utils

        ok = int(multihost_utils.broadcast_one_to_all(np.int64(refusal is None)))
        if not ok and pid != 0:
            _err(f"process 0 could not lock {out_dir} (see its message)")
    if refusal is not None:
        raise refusal
    return lock


def run_sweep(
    spec: SweepSpec,
    out_dir,
    *,
    chunk_size: int | None = None,
    progress: bool = True,
    devices=None,
    overwrite: bool = False,
    on_chunk: Callable[[int], None] | None = None,
    spec_text: str | None = None,
) -> SweepRun:
    """Run (or resume) a sweep into ``out_dir``.

    The items (point, trajectory) are cut into chunks within each static group; this
    process runs the chunks ``c`` with ``c % process_count == process_index`` that are
    not on disk yet, each as one vmapped batch padded to a multiple of the local device
    count and sharded along a ``"batch"`` mesh axis, writing each chunk as it finishes.
    With several processes (``jax.distributed``) all wait at a barrier; process 0 then
    merges ``dataset.npz`` and ``summary.csv`` if every chunk is present (shared
    filesystem), else :func:`merge_sweep` does it later. ``on_chunk(chunk_id)`` is
    called after each chunk is written.

    One writer at a time: ``out_dir`` is locked for the run (a second writer is
    refused; a killed run's lock is taken over, with a note). A non-empty folder that
    is not a sweep, a symlink leading out of the folder and a chunk of another plan are
    refused (:class:`CamobsInputError`) before anything is deleted or written."""
    out_dir = pathlib.Path(out_dir)
    devices = list(devices or jax.local_devices())
    check_folder(out_dir, writing=True)
    lock = _lock_folder(out_dir)
    try:
        return _run_locked(spec, out_dir, chunk_size, progress, devices, overwrite, on_chunk, spec_text, lock)
    finally:
        if lock is not None:
            lock.release()


def _run_locked(spec, out_dir, chunk_size, progress, devices, overwrite, on_chunk, spec_text, lock) -> SweepRun:
    plan = _open_plan(spec, out_dir, chunk_size, devices, overwrite)
    if spec_text is not None and (overwrite or not (out_dir / "spec.toml").exists()):
        (out_dir / "spec.toml").write_text(spec_text)   # the spec the plan now describes
    pid, nproc = jax.process_index(), jax.process_count()
    mine = [c for c in range(plan.n_chunks) if c % nproc == pid]
    have = done_chunks(out_dir, repair=True, plan=plan)   # damaged: recomputed; foreign: refused
    todo = [c for c in mine if c not in have]
    skipped = [c for c in mine if c in have]
    label = "sweep" if nproc == 1 else f"sweep[{pid}/{nproc}]"
    sizes = [plan.chunks[c].count for c in mine]
    from tqdm.auto import tqdm

    bar = tqdm(total=sum(sizes), initial=sum(plan.chunks[c].count for c in skipped), desc=label,
               unit="traj", disable=not progress, file=sys.stderr, dynamic_ncols=True, mininterval=1.0)

    mesh = Mesh(np.array(devices), ("batch",))
    sharding = NamedSharding(mesh, P("batch"))
    groups = plan.groups
    compiled: dict[int, tuple[Callable, int]] = {}
    r = plan.trajectories
    ndev = len(devices)
    clock = {"first_chunk_s": 0.0, "compute_s": 0.0, "write_s": 0.0}   # wall times of this process
    for i, cid in enumerate(todo):
        t0 = time.perf_counter()
        g = plan.chunks[cid].group
        if g not in compiled:
            cfg = spec.group_config(groups[g].static)
            size = min(plan.chunk_size, len(groups[g].points) * r)
            per_device, block = blocking(-(-size // ndev), devices[0].platform)
            compiled[g] = (_sharded_batch(trajectory_fn(cfg, spec), mesh, block), per_device * ndev)
        fn, batch = compiled[g]
        items = chunk_items(plan, cid)
        padded = np.concatenate([items, np.full(batch - items.size, items[-1])])
        point, traj = padded // r, padded % r
        values = {a: np.asarray([spec.points[a][p] for p in point],
                                dtype=np.uint32 if a in SEED_AXES else np.float64)
                  for a in spec.value_axes}
        args = jax.device_put((values, point.astype(np.uint32), traj.astype(np.uint32)), sharding)
        out = jax.device_get(fn(*args))
        t1 = time.perf_counter()
        arrays = {k: np.asarray(v)[: items.size] for k, v in out.items()}
        arrays["index"] = items
        arrays["process"] = np.asarray(pid)
        arrays["n_devices"] = np.asarray(ndev)
        write_chunk(out_dir, cid, arrays, plan.plan_id)
        if lock is not None:
            lock.touch()
        clock["first_chunk_s" if i == 0 else "compute_s"] += t1 - t0   # the first one compiles
        clock["write_s"] += time.perf_counter() - t1
        bar.update(items.size)
        if on_chunk is not None:
            on_chunk(cid)

    if nproc > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("camobs_jax.sweep.done")
    bar.close()
    missing = sorted(set(range(plan.n_chunks)) - done_chunks(out_dir, plan=plan))
    dataset = None
    if pid == 0 and not missing:
        t0 = time.perf_counter()
        data = assemble_arrays(out_dir, plan)
        save_arrays(out_dir, data, plan)
        dataset = to_xarray(data, plan)
        clock["merge_s"] = time.perf_counter() - t0
    if pid == 0 and todo:
        write_json(out_dir / "timings.json", dict(clock, chunks_run=len(todo), devices=ndev,
                                                   trajectories_run=int(sum(plan.chunks[c].count for c in todo))))
    return SweepRun(out_dir, plan.n_chunks, todo, skipped, missing, dataset)


def merge_sweep(out_dir):
    """Merge the chunk files of a finished sweep (e.g. copied together from hosts
    without a shared filesystem) into ``dataset.npz`` and ``summary.csv``."""
    out_dir = pathlib.Path(out_dir)
    if not (out_dir / "sweep.json").is_file():
        _err(f"{out_dir} is not a sweep directory (no sweep.json)")
    check_folder(out_dir, writing=True)
    with SweepLock(out_dir, what="sweep or merge"):
        return _merge_locked(out_dir)


def _merge_locked(out_dir: pathlib.Path):
    plan = read_plan(out_dir)
    missing = sorted(set(range(plan.n_chunks)) - done_chunks(out_dir, plan=plan))
    if missing:
        shown = ", ".join(map(str, missing[:10])) + (" ..." if len(missing) > 10 else "")
        _err(f"{out_dir}: {len(missing)} of {plan.n_chunks} chunks are missing ({shown}); "
             "run the sweep again to resume")
    data = assemble_arrays(out_dir, plan)
    save_arrays(out_dir, data, plan)
    return to_xarray(data, plan)


def init_distributed(coordinator: str, num_processes: int, process_id: int, timeout_s: int = 300) -> None:
    """``jax.distributed.initialize`` for a multi-process sweep (call before any JAX work).

    A process whose peers never arrive aborts (SIGABRT) after ``timeout_s``."""
    if num_processes < 1 or not 0 <= process_id < num_processes:
        _err(f"process_id= must be in [0, {num_processes}), got {process_id}")
    jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id,
                               initialization_timeout=int(timeout_s))
