"""One writer per sweep folder: ``DIR/.lock``, held for the whole run.

The lock is an ``flock`` on ``DIR/.lock`` (released by the kernel when the holder
dies, however it dies) and the file names its holder (pid, host, start time, last
chunk time). A second writer is refused, naming the holder. The holder's record is
also checked, for filesystems where ``flock`` does not reach other hosts: a record
left by a process that is no longer running on this host, or by another host and not
refreshed for :data:`STALE_AFTER_S`, is a killed run's and is taken over with a note
on stderr; any other record is a live writer."""

from __future__ import annotations

import json
import os
import socket
import sys
import time

from .._errors import CamobsInputError

LOCK_NAME = ".lock"
# A record from another host not refreshed for this long belongs to a dead run (the
# holder refreshes it after every chunk; a chunk is sized to take seconds to a minute).
STALE_AFTER_S = 3600.0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:    # someone else's process: it exists
        return True
    return True


def _describe(rec: dict) -> str:
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(rec.get("started", 0)))
    return f"pid {rec.get('pid')} on host {rec.get('host')!r}, started {when}"


class SweepLock:
    """The writer's lock on a sweep folder (a context manager; :meth:`touch` after each chunk)."""

    def __init__(self, out_dir, what: str = "sweep"):
        self.path = os.path.join(os.fspath(out_dir), LOCK_NAME)
        self.out_dir = os.fspath(out_dir)
        self.what = what
        self.fd: int | None = None
        self.record: dict = {}

    def _read(self) -> dict:
        try:
            os.lseek(self.fd, 0, os.SEEK_SET)
            raw = os.read(self.fd, 65536)
            return json.loads(raw.decode()) if raw.strip() else {}
        except (OSError, ValueError, UnicodeDecodeError):
            return {}

    def _write(self) -> None:
        data = json.dumps(self.record).encode()
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, data, 0)
        os.fsync(self.fd)

    def _refuse(self, holder: dict, why: str = ""):
        self._close()
        raise CamobsInputError(
            f"{self.out_dir} is in use by another {self.what} ({_describe(holder) if holder else 'its holder'}"
            f"{why}); wait for it to finish or give another out_dir=")

    def acquire(self) -> SweepLock:
        import fcntl

        try:
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
        except OSError as err:
            raise CamobsInputError(f"cannot create the lock file {self.path}: {err.strerror}") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._refuse(self._read())
        except OSError:        # no flock here (some network filesystems): the record alone decides
            pass
        holder = self._read()
        host = socket.gethostname()
        if holder and holder.get("pid") is not None:
            same_host = holder.get("host") == host
            age = time.time() - float(holder.get("touched", holder.get("started", 0)))
            if same_host and holder["pid"] != os.getpid() and _alive(int(holder["pid"])):
                self._refuse(holder)
            if not same_host and age < STALE_AFTER_S:
                self._refuse(holder, f", last active {age:.0f} s ago")
            if holder["pid"] != os.getpid():
                how = ("is no longer running" if same_host
                       else f"has not been active for {age / 3600:.1f} h")
                print(f"note: {self.out_dir}: taking over the lock of a killed {self.what} "
                      f"({_describe(holder)}), which {how}", file=sys.stderr)
        now = time.time()
        self.record = {"pid": os.getpid(), "host": host, "started": now, "touched": now}
        self._write()
        return self

    def touch(self) -> None:
        """Refresh the record (a sign of life for writers on other hosts)."""
        if self.fd is not None:
            self.record["touched"] = time.time()
            self._write()

    def _close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)      # closing drops the flock
            self.fd = None

    def release(self) -> None:
        if self.fd is not None:
            self.record = {}
            try:
                os.ftruncate(self.fd, 0)    # an empty record: free (the file stays: unlinking races)
            except OSError:
                pass
            self._close()

    def __enter__(self) -> SweepLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
