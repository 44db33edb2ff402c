"""``STORE.lock``: which run may write the store, and the fence every write passes."""

from __future__ import annotations

import json
import os
import socket
import time
import uuid

from campaign.service.store_model import StoreError


class LockLost(StoreError):
    """The run lock this run took is no longer its own (another run took it over)."""


class RunLock:
    """``STORE.lock`` naming the writer (host, pid, a random token); stale locks are taken over.

    Stale rule: a lock whose process is dead on this host is replaced
    silently. A lock of a live process, or of another host (whose processes
    cannot be checked from here, e.g. a node that failed under a batch
    scheduler), is refused with a message, unless ``force`` (``--force-unlock``):
    then it is taken over, after saying whose it was. Never waits.

    Fence: the store checks :meth:`check` before every write, so a run whose lock was taken
    over (a requeued job and a late original on another node, both with ``--force-unlock``)
    stops before it writes (:class:`LockLost`) instead of cutting the journal back under the
    other run; :meth:`release` removes the lock only while it is this run's own.
    """

    def __init__(self, store_path, force=False):
        self.path = os.fspath(store_path) + ".lock"
        self.force = force
        self.held = False
        self.taken_from = None  # the owner of a lock taken over with force
        self.token = uuid.uuid4().hex

    def acquire(self):
        info = {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time(), "token": self.token}
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                self._take_over_if_stale()
                continue
            with os.fdopen(fd, "w") as fh:
                json.dump(info, fh)
            self.held = True
            return
        raise StoreError(f"{self.path}: could not take the run lock")

    def _take_over_if_stale(self):
        try:
            with open(self.path) as fh:
                owner = json.load(fh)
        except (OSError, ValueError):
            owner = {}
        host, pid = owner.get("host"), owner.get("pid")
        if host == socket.gethostname() and isinstance(pid, int) and not _alive(pid):
            os.remove(self.path)
            return
        if self.force and not (host == socket.gethostname() and pid == os.getpid()):
            self.taken_from = owner
            os.remove(self.path)
            return
        where = "this host" if host == socket.gethostname() else f"host {host}"
        raise StoreError(
            f"{self.path}: another run (pid {pid} on {where}) holds the run lock of this store; "
            "if that run is dead (e.g. its node failed), run again with --force-unlock"
        )

    def owner(self):
        """The lock file's content ({} when missing or unreadable)."""
        try:
            with open(self.path) as fh:
                owner = json.load(fh)
        except (OSError, ValueError):
            return {}
        return owner if isinstance(owner, dict) else {}

    def check(self):
        """Raise :class:`LockLost` unless the lock file is still this run's (by its token)."""
        if not self.held:
            return
        owner = self.owner()
        if owner.get("token") != self.token:
            self.held = False  # never remove what is not ours
            who = f"pid {owner.get('pid')} on host {owner.get('host')}" if owner else "nobody (the file is gone)"
            raise LockLost(f"{self.path}: this run no longer holds the run lock (it is held by {who}); "
                           "it stops without writing, so the store keeps the other run's checkpoints")

    def release(self):
        if self.held and self.owner().get("token") == self.token:
            try:
                os.remove(self.path)
            except FileNotFoundError:
                pass
        self.held = False


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
