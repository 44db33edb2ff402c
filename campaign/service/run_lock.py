"""``STORE.lock``: which run may write the store, as a lease; and the fence every write passes.

The lock file holds ``{"host", "pid", "started", "token", "expires", "lease_s"}`` of the
writing run: ``token`` is random, one per run; ``expires`` (wall clock) is pushed forward at
every checkpoint (:meth:`RunLock.check`, the store's fence). Another run may take the lock
over only when

* its lease has expired (the owner missed checkpoints for a whole lease: dead, or cut off),
* or its process is dead on this host,
* or the operator says so (``--force-unlock``);

and it does so by a compare-and-swap (:func:`swap`): the file is replaced only if it still
holds the very bytes that were judged, and two takeovers of the same bytes cannot both pass,
because each must first create ``STORE.lock.claim-<hash of those bytes>`` exclusively. All
writes of the lock file are atomic (a new file linked or renamed into place), so a reader
never sees half of one.

The owner itself rewrites its lock in place only while more than :data:`RENEW_MARGIN` of
its lease is left, when no other run may touch it; closer to expiry it renews (and
releases) through the same swap, and a swap that fails means another run has taken over:
the owner stops without writing (:class:`LockLost`).

Wall-clock time decides *who may write*, never what is written: the digest does not depend
on it. The remaining risk is a clock skew between hosts of more than half a lease.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import sys
import time
import uuid

from campaign.service.store_model import StoreError

#: Shortest lease (s). A run's lease is at least this, at least 10 checkpoint intervals
#: (:func:`lease_for`) and at least 4 times the longest gap between its checkpoints so far.
LEASE_S = 300.0
#: Share of the lease that must be left for the owner to renew or release it in place.
RENEW_MARGIN = 0.5
#: Lease of a claim file (s): a claimer that died in the middle of a swap blocks nobody longer.
CLAIM_S = 60.0
#: Seconds between looks at a lock held by another run, while waiting for it (``--lock-wait``).
POLL_S = 1.0


def lease_for(checkpoint_interval_s):
    """Lease (s) of a run that checkpoints every ``checkpoint_interval_s`` seconds."""
    return max(LEASE_S, 10.0 * float(checkpoint_interval_s))


class LockLost(StoreError):
    """The run lock this run took is no longer its own (another run took it over)."""


class RunLock:
    """``STORE.lock`` naming the writer (host, pid, a random token) with a lease; see the module docstring.

    Parameters
    ----------
    store_path : str
        The store (the lock is ``store_path + ".lock"``).
    force : bool
        ``--force-unlock``: take the lock over whatever its lease says.
    lease_s : float
        How long the lock stays valid after each checkpoint.
    wait_s : float
        How long :meth:`acquire` waits for another run's live lease to expire or be
        released before it refuses (0: refuse at once).
    say : callable, optional
        ``say(text)`` for notices (waiting, taking over); default: one line on stderr.
    """

    def __init__(self, store_path, force=False, lease_s=LEASE_S, wait_s=0.0, say=None):
        self.path = os.fspath(store_path) + ".lock"
        self.force = force
        self.lease_s = float(lease_s)
        self.wait_s = float(wait_s)
        self.say = say or (lambda text: print(f"ccm-campaign: {text}", file=sys.stderr, flush=True))
        self.held = False
        self.taken_from = None  # the owner of a lock taken over with force
        self.token = uuid.uuid4().hex
        self.started = time.time()
        self._mine = None  # the lock file's bytes as this run last wrote them
        self._renewed = None  # time.monotonic() of the last renewal
        self._longest_gap = 0.0  # between two renewals, so far (s)

    def _content(self, lease_s):
        return json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "started": self.started,
                           "token": self.token, "expires": time.time() + lease_s, "lease_s": lease_s}).encode()

    # -- taking the lock ---------------------------------------------------
    def acquire(self):
        """Take the lock: a free one, a lapsed one (:func:`lapsed`) or, with ``force``, any;
        wait up to ``wait_s`` for a live one; else raise StoreError naming its owner (or the
        file system's refusal)."""
        try:
            self._acquire()
        except OSError as err:  # e.g. a directory this user may not write
            raise StoreError(f"{self.path}: cannot take the run lock ({err})") from None
        tidy(self.path)

    def _acquire(self):
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        deadline, told = time.monotonic() + self.wait_s, False
        while True:
            new = self._content(self.lease_s)
            if create_exclusive(self.path, new):
                return self._took(new)
            current = read_bytes(self.path)
            if current is None:
                continue  # released in the meantime
            owner = parse(current)
            reason = lapsed(owner) or ("--force-unlock" if self.force and not self._is_me(owner) else None)
            if reason:
                if swap(self.path, current, new, new):
                    self._took(new)
                    return self._tell_takeover(owner, reason)
                continue  # another run swapped first: look again
            left = deadline - time.monotonic()
            if left <= 0:
                raise StoreError(refusal(self.path, owner))
            if not told:
                self.say(f"{self.path}: waiting up to {self.wait_s:.0f} s for the run lock of {describe(owner)}"
                         f"{_expiry_text(owner)}")
                told = True
            time.sleep(max(0.01, min(POLL_S, left, _seconds_left(owner) + 0.01)))

    def _is_me(self, owner):
        return owner.get("host") == socket.gethostname() and owner.get("pid") == os.getpid()

    def _took(self, content):
        self.held, self._mine, self._renewed = True, content, time.monotonic()

    def _tell_takeover(self, owner, reason):
        if reason == "--force-unlock":
            self.taken_from = owner  # the caller says so (it knows the option's name)
        else:
            self.say(f"{self.path}: took over the run lock of {describe(owner)}: {reason}")

    # -- the fence -----------------------------------------------------------
    def owner(self):
        """The lock file's content ({} when missing or unreadable)."""
        return parse(read_bytes(self.path))

    def check(self):
        """The fence before every store write: raise :class:`LockLost` unless the lock is still
        this run's; then renew its lease."""
        if not self.held:
            return
        current = read_bytes(self.path)
        if current != self._mine:
            self._lost(parse(current))
        # the lease outlasts the longest gap between checkpoints seen so far
        self._longest_gap = max(self._longest_gap, time.monotonic() - self._renewed)
        lease = max(self.lease_s, 4.0 * self._longest_gap)
        new = self._content(lease)
        if self._far_from_expiry():
            replace_atomic(self.path, new)  # no other run may touch a lease this far from expiry
        elif not swap(self.path, current, new, new):
            self._lost(self.owner())
        self._mine, self._renewed = new, time.monotonic()

    def _far_from_expiry(self):
        mine = parse(self._mine)
        return _seconds_left(mine) > RENEW_MARGIN * float(mine.get("lease_s", 0.0))

    def _lost(self, owner):
        self.held = False  # never remove what is not ours
        who = describe(owner) if owner else "nobody (the file is gone)"
        raise LockLost(f"{self.path}: this run no longer holds the run lock (it is held by {who}); "
                       "it stops without writing, so the store keeps the other run's checkpoints")

    def release(self):
        """Remove the lock if it is still this run's (never another run's)."""
        if not self.held:
            return
        self.held = False
        current = read_bytes(self.path)
        if current != self._mine:
            return
        if self._far_from_expiry():
            _remove(self.path)
        else:
            swap(self.path, current, None, self._content(CLAIM_S))


# -- the lock file's content -----------------------------------------------------
def parse(content):
    """The lock's JSON object ({} for None, empty or unreadable bytes)."""
    try:
        owner = json.loads(content) if content else {}
    except ValueError:
        return {}
    return owner if isinstance(owner, dict) else {}


def describe(owner):
    """``pid N on host H`` (this host: ``on this host``)."""
    host = owner.get("host")
    where = "this host" if host == socket.gethostname() else f"host {host}"
    return f"pid {owner.get('pid')} on {where}"


def refusal(path, owner):
    """Why the lock of ``owner`` cannot be taken now, and what would take it."""
    if isinstance(owner.get("expires"), (int, float)):
        how = (f"its lease expires in {_seconds_left(owner):.0f} s unless that run checkpoints again; a run "
               "started then (or one waiting for it with --lock-wait) takes it over; if that run is known to be "
               "dead, --force-unlock takes it over now")
    else:  # a lock without a lease (an older version's, or unreadable)
        how = "if that run is dead (e.g. its node failed), run again with --force-unlock"
    return f"{path}: another run ({describe(owner)}) holds the run lock of this store; {how}"


def lapsed(owner):
    """Why ``owner``'s lock may be taken over without force (None: it may not)."""
    if owner.get("host") == socket.gethostname() and isinstance(owner.get("pid"), int) and not _alive(owner["pid"]):
        return "its process is gone"
    if isinstance(owner.get("expires"), (int, float)) and _seconds_left(owner) < 0:
        return f"its lease expired {-_seconds_left(owner):.0f} s ago"
    return None


def _seconds_left(owner):
    expires = owner.get("expires")
    return float(expires) - time.time() if isinstance(expires, (int, float)) else float("inf")


def _expiry_text(owner):
    left = _seconds_left(owner)
    return f" (its lease expires in {left:.0f} s)" if left != float("inf") else " (a lock without a lease)"


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# -- atomic file operations ----------------------------------------------------------
def swap(path, expected, new, claimer):
    """Replace the bytes ``expected`` at ``path`` by ``new`` (None: remove the file), if they are
    still there; True if done.

    Two swaps of the same ``expected`` never both succeed: each first creates
    ``path.claim-<hash of expected>`` exclusively (holding ``claimer``, the claimer's own lock
    content, whose lease and pid say when a claimer that died mid-swap may be ignored), then
    checks that ``path`` still holds ``expected``, then replaces it atomically.
    """
    claim = f"{path}.claim-{hashlib.sha256(expected).hexdigest()[:16]}"
    if not create_exclusive(claim, claimer):
        held = read_bytes(claim)
        # a claimer that died mid-swap: take its claim over the same way
        if held is None or not lapsed(parse(held)) or not swap(claim, held, claimer, claimer):
            return False
    try:
        if read_bytes(path) != expected:
            return False
        if new is None:
            _remove(path)
        else:
            replace_atomic(path, new)
        return True
    finally:
        _remove(claim)


def tidy(path):
    """Delete what killed runs left beside the lock ``path``: temporary files older than a
    claim's lease and claims whose claimer lapsed (they block nobody, but pile up)."""
    directory, base = os.path.split(os.path.abspath(path))
    for name in os.listdir(directory):
        full = os.path.join(directory, name)
        try:
            if name.startswith(base + ".") and ".new-" in name and time.time() - os.path.getmtime(full) > CLAIM_S:
                _remove(full)
            elif name.startswith(base + ".claim-") and lapsed(parse(read_bytes(full))):
                _remove(full)
        except OSError:  # gone meanwhile
            pass


def create_exclusive(path, content):
    """Create ``path`` holding ``content`` unless it exists (atomically: a temporary file is
    hard-linked into place, so no one sees it empty); True if created."""
    tmp = f"{path}.new-{uuid.uuid4().hex}"
    with open(tmp, "wb") as fh:
        fh.write(content)
    try:
        os.link(tmp, path)
        return True
    except FileExistsError:
        return False
    except OSError:  # no hard links here: an exclusive create, written at once
        return _create_by_open(path, content)
    finally:
        _remove(tmp)


def _create_by_open(path, content):
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "wb") as fh:
        fh.write(content)
    return True


def replace_atomic(path, content):
    """Put ``content`` at ``path`` by renaming a complete temporary file over it."""
    tmp = f"{path}.new-{uuid.uuid4().hex}"
    with open(tmp, "wb") as fh:
        fh.write(content)
    os.replace(tmp, path)


def read_bytes(path):
    """The bytes of ``path`` (None if it does not exist, its directory included)."""
    try:
        with open(path, "rb") as fh:
            return fh.read()
    except (FileNotFoundError, NotADirectoryError):
        return None


def _remove(path):
    try:
        os.remove(path)
    except FileNotFoundError:
        pass
