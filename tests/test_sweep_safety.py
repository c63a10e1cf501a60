"""Sweeps that cannot mix (issue 19, item 6): one writer per folder (a second
``--overwrite`` started while the first runs is refused with exit 2; a killed run's
lock is taken over), chunks that carry their plan's id (a chunk copied from a sweep
with another seed, checksum and all, is refused by name), no writing into a folder
that is not a sweep, and no symlink followed out of a sweep folder.

The sweeps are tiny (a fixed scene, 2 points x 2 trajectories, 1 s, 2 chunks) and run
in subprocesses (tests/_sweep_worker.py) that share the session's compilation cache."""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import tomllib

import pytest

from camobs_jax._errors import CamobsInputError
from camobs_jax.cli import main
from camobs_jax.sweeps import load_sweep, parse_sweep
from camobs_jax.sweeps._dataset import chunk_path, done_chunks, read_plan
from camobs_jax.sweeps._driver import _open_plan
from camobs_jax.sweeps._lock import LOCK_NAME, STALE_AFTER_S, SweepLock

from .test_sweep import ROOT, WORKER

SPEC = """
[camera]
fx = 710.0
fy = 700.0
u0 = 390.0
v0 = 290.0
[motion]
duration = 1.0
[scene]
points = [[-0.3, 0.2, 3.0], [0.4, -0.1, 2.5], [0.1, 0.35, 4.0], [-0.2, -0.3, 3.5]]
[noise]
kind = "gaussian"
std = 0.5
[observer]
gains = "paper"
[sweep]
trajectories = 2
seed = {seed}
chunk_size = 2
[sweep.axes]
"observer.gain_scale" = [0.5, 2.0]
[metrics]
settle = 0.5
"""
N_CHUNKS = 2


def _env():
    env = dict(os.environ, EQX_ON_ERROR="nan", JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    env.pop("XLA_FLAGS", None)
    return env


def _cmd(spec, out, *extra, delay=None):
    pre = ["--delay", str(delay)] if delay else []
    return [sys.executable, str(WORKER), *pre, "sweep", str(spec), "--out", str(out), "--no-progress", *extra]


def _run(args, code=0, timeout=300):
    r = subprocess.run(args, env=_env(), capture_output=True, text=True, timeout=timeout)
    assert r.returncode == code, f"exit {r.returncode}, wanted {code}:\n{r.stdout}\n{r.stderr[-3000:]}"
    return r


def _cli(capsys, *argv):
    code = main(list(argv))
    return code, capsys.readouterr().err


def _snapshot(folder):
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(folder.rglob("*"))}


@pytest.fixture(scope="module")
def specs(tmp_path_factory):
    d = tmp_path_factory.mktemp("safety")
    a, b = d / "seed7.toml", d / "seed8.toml"
    a.write_text(SPEC.format(seed=7))
    b.write_text(SPEC.format(seed=8))
    return {"dir": d, "a": a, "b": b}


@pytest.fixture(scope="module")
def finished(specs):
    """The seed-7 and seed-8 sweeps, run to the end."""
    _run(_cmd(specs["a"], specs["dir"] / "a"))
    _run(_cmd(specs["b"], specs["dir"] / "b"))
    return specs


@pytest.fixture(autouse=True)
def _keep_xla_flags(monkeypatch):
    # `sweep` sets XLA_FLAGS for its own backend; keep this process's as it was.
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))


# --- the lock ---

def test_a_second_writer_is_refused_while_the_first_runs(specs, tmp_path):
    """The reported fault: `sweep --overwrite` (another seed) started on the folder a
    sweep is writing. The second is refused with exit 2 before it deletes anything.
    The first is then killed, and the next run takes its lock over and finishes with
    only the first sweep's chunks."""
    out = tmp_path / "busy"
    first = subprocess.Popen(_cmd(specs["a"], out, delay=60.0), env=_env(), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not done_chunks(out):             # the lock is held and a chunk is on disk
            assert first.poll() is None, f"first sweep ended early:\n{first.communicate()[1][-3000:]}"
            assert time.monotonic() - t0 < 240, "no chunk written within 240 s"
            time.sleep(0.05)
        before = chunk_path(out, 0).read_bytes()
        second = _run(_cmd(specs["b"], out, "--overwrite"), code=2, timeout=120)
        assert first.poll() is None, "the first sweep had already finished: the test proved nothing"
    finally:
        first.kill()
        first.communicate()
    err = second.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "in use by another sweep" in err and f"pid {first.pid}" in err
    assert chunk_path(out, 0).read_bytes() == before      # nothing deleted or rewritten
    assert json.loads((out / LOCK_NAME).read_text())["pid"] == first.pid     # left behind by the kill

    r = _run(_cmd(specs["a"], out))
    assert f"taking over the lock of a killed sweep (pid {first.pid}" in r.stderr
    assert "1 already done" in r.stdout
    ds = load_sweep(out)
    assert ds.attrs["complete"] and ds.attrs["seed"] == 7
    plan = read_plan(out)
    assert done_chunks(out, plan=plan) == set(range(N_CHUNKS))   # every chunk is the first sweep's
    assert (out / LOCK_NAME).read_text() == ""                    # released


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_lock_records_a_live_holder_and_a_stale_one(tmp_path, capsys):
    held = SweepLock(tmp_path).acquire()
    with pytest.raises(CamobsInputError, match=f"in use by another sweep \\(pid {os.getpid()}"):
        SweepLock(tmp_path).acquire()           # its own flock: a second open file is refused
    held.release()
    host = socket.gethostname()
    cases = [  # (record, taken over?)
        ({"pid": _dead_pid(), "host": host, "started": time.time()}, True),
        ({"pid": 1, "host": host, "started": time.time()}, False),      # alive (init), no flock held
        ({"pid": 4242, "host": "elsewhere", "started": time.time() - 60}, False),
        ({"pid": 4242, "host": "elsewhere", "started": time.time() - 2 * STALE_AFTER_S}, True),
    ]
    for record, taken in cases:
        (tmp_path / LOCK_NAME).write_text(json.dumps(record))
        if taken:
            with SweepLock(tmp_path) as lock:
                assert lock.record["pid"] == os.getpid()
            assert "taking over the lock of a killed sweep" in capsys.readouterr().err
        else:
            with pytest.raises(CamobsInputError, match=f"pid {record['pid']} on host '{record['host']}'"):
                SweepLock(tmp_path).acquire()


# --- chunks that do not belong ---

def test_a_foreign_chunk_is_refused_by_name(finished, tmp_path):
    """A chunk copied, with its .sha256, from a sweep with another seed: its checksum
    matches, but it carries the other plan's id; merge and resume refuse it by name."""
    out = tmp_path / "mixed"
    shutil.copytree(finished["dir"] / "a", out)
    for suffix in ("", ".sha256"):
        src = chunk_path(finished["dir"] / "b", 1)
        shutil.copy(src.with_name(src.name + suffix), chunk_path(out, 1).with_name(src.name + suffix))
    merged = _run([sys.executable, str(WORKER), "sweep", "--merge", "--out", str(out)], code=2)
    resumed = _run(_cmd(finished["a"], out), code=2)
    for r in (merged, resumed):
        err = r.stderr.strip()
        assert len(err.splitlines()) == 1 and "Traceback" not in err
        assert f"chunk 1 ({chunk_path(out, 1)}) belongs to another sweep" in err
    with pytest.raises(CamobsInputError, match="chunk 1 .* belongs to another sweep"):
        done_chunks(out, plan=read_plan(out))
    # a chunk renamed to another id within its own sweep is refused too
    own = tmp_path / "renamed"
    shutil.copytree(finished["dir"] / "a", own)
    for suffix in ("", ".sha256"):
        src = chunk_path(own, 0)
        os.replace(src.with_name(src.name + suffix), chunk_path(own, 1).with_name(chunk_path(own, 1).name + suffix))
    assert "holds chunk 0, not chunk 1" in _run(_cmd(finished["a"], own), code=2).stderr


# --- the folder ---

def test_a_non_sweep_folder_is_refused_and_left_alone(specs, tmp_path, capsys):
    out = tmp_path / "mine"
    (out / "chunks").mkdir(parents=True)
    (out / "chunks" / "c000000.npz").write_bytes(b"my own file")
    (out / "summary.csv").write_text("a,b\n1,2\n")
    before = _snapshot(out)
    for extra in ([], ["--overwrite"]):
        code, err = _cli(capsys, "sweep", str(specs["a"]), "--out", str(out), "--no-progress", *extra)
        assert code == 2 and "is not empty and holds no sweep (no sweep.json)" in err
        assert len(err.strip().splitlines()) == 1
    assert _snapshot(out) == before


def test_a_symlink_out_of_the_folder_is_not_followed(specs, tmp_path, capsys):
    spec = parse_sweep(tomllib.loads(specs["a"].read_text()))
    out, outside = tmp_path / "linked", tmp_path / "outside"
    _open_plan(spec, out, 2, None, overwrite=False)           # a sweep folder with its plan
    outside.mkdir()
    (outside / "c000000.npz").write_bytes(b"someone else's")
    (outside / "c000000.npz.sha256").write_text("x")
    (out / "chunks").symlink_to(outside)
    before = _snapshot(outside)
    for extra in ([], ["--overwrite"]):
        code, err = _cli(capsys, "sweep", str(specs["a"]), "--out", str(out), "--no-progress", *extra)
        assert code == 2 and f"{out / 'chunks'} is a symlink to {outside}, outside the sweep folder" in err
    code, err = _cli(capsys, "sweep", "--merge", "--out", str(out))
    assert code == 2 and "outside the sweep folder" in err
    with pytest.raises(CamobsInputError, match="outside the sweep folder"):
        load_sweep(out)
    assert _snapshot(outside) == before
    # a link that stays inside the folder is fine
    (out / "chunks").unlink()
    (out / "real_chunks").mkdir()
    (out / "chunks").symlink_to(out / "real_chunks")
    code, err = _cli(capsys, "sweep", "--merge", "--out", str(out))
    assert code == 2 and "2 of 2 chunks are missing" in err
