"""``STORE.journal``: a header naming the journal, then one framed, checksummed batch per checkpoint.

A frame is :data:`BATCH_MAGIC`, the payload length (bytes) and the payload's CRC-32, then
the payload: an HDF5 file image of the rows that checkpoint added
(:func:`~campaign.service.store_codec.encode_batch`), and at some checkpoints a copy of the
head it published, from which a damaged head can be rebuilt
(:mod:`~campaign.service.store_repair`).

Readers stop at the committed length the head names; bytes past it belong to a checkpoint
whose head was never published. A frame is trusted only if its magic is known, its length
stays inside the bytes it may use (the committed length, or the file) and its CRC matches.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass

from campaign.service.store_model import StoreError

#: Start of ``STORE.journal``, followed by the 32-character journal id the head names.
JOURNAL_MAGIC = b"CCMJRNL1"
#: Start of each batch frame.
BATCH_MAGIC = b"CCMBATCH"
#: A frame's header: magic, payload length (bytes), CRC-32 of the payload.
FRAME = struct.Struct("<8sQI")
JOURNAL_HEADER = len(JOURNAL_MAGIC) + 32


@dataclass(frozen=True)
class Frame:
    """One trusted frame: where its header starts and its payload's length."""

    pos: int
    length: int

    @property
    def end(self):
        """Byte just past the frame."""
        return self.pos + FRAME.size + self.length


@dataclass(frozen=True)
class Damage:
    """Where a walk through the journal met bytes that are not a trusted frame, and why."""

    index: int  # frames trusted before it
    pos: int
    reason: str

    def describe(self, path):
        """One line naming the batch, where it starts and what is wrong with it."""
        return f"{path}: batch {self.index} at byte {self.pos} is damaged ({self.reason})"


def frame_bytes(payload):
    """``payload`` framed as :data:`FRAME` + payload."""
    return FRAME.pack(BATCH_MAGIC, len(payload), zlib.crc32(payload)) + payload


def walk(fh, end, decode=None):
    """Frames of the open journal ``fh`` from its header to byte ``end``.

    Returns ``(frames, decoded, damage)``: the trusted frames in order, ``decode(payload)``
    of each as it is read (nothing if ``decode`` is None; one payload at a time is held),
    and the first :class:`Damage` before ``end`` (None when the frames reach ``end`` exactly).
    """
    frames, payloads = [], []
    fh.seek(JOURNAL_HEADER)
    pos = JOURNAL_HEADER
    while pos < end:
        header = fh.read(FRAME.size)
        if len(header) < FRAME.size or pos + FRAME.size > end:
            return frames, payloads, Damage(len(frames), pos, "torn frame header")
        magic, n, crc = FRAME.unpack(header)
        if magic != BATCH_MAGIC:
            return frames, payloads, Damage(len(frames), pos, "no batch magic")
        # A damaged length must not make us read (or allocate) past the bytes we may use.
        if n > end - pos - FRAME.size:
            return frames, payloads, Damage(len(frames), pos, f"length {n} runs past byte {end}")
        payload = fh.read(n)
        if zlib.crc32(payload) != crc:
            return frames, payloads, Damage(len(frames), pos, "checksum mismatch")
        frames.append(Frame(pos, n))
        if decode is not None:
            payloads.append(decode(payload))
        pos += FRAME.size + n
    return frames, payloads, None


def journal_id(path):
    """The id in the header of the journal at ``path`` (None if missing or not a journal)."""
    try:
        with open(path, "rb") as fh:
            header = fh.read(JOURNAL_HEADER)
    except FileNotFoundError:
        return None
    if len(header) != JOURNAL_HEADER or not header.startswith(JOURNAL_MAGIC):
        return None
    return header[len(JOURNAL_MAGIC):].decode("ascii", "replace")


class JournalReplaced(Exception):
    """The journal is not the one the head names (a new campaign is being written)."""


def committed(path, journal, decode=None):
    """Walk ``path`` up to the committed length of ``journal`` (id, bytes, batches), checking every frame.

    Returns ``(frames, payloads)`` as :func:`walk`. Raises :class:`JournalReplaced` if the
    journal's id is another, StoreError if it is shorter than the head says, a frame is
    damaged (the message names it) or the number of row batches disagrees.
    """
    jid, end, count = journal
    if not os.path.exists(path):
        raise StoreError(f"{path}: missing (the store's rows are kept there)")
    if journal_id(path) != jid:
        raise JournalReplaced
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size < end:
            raise StoreError(f"{path}: shorter ({size} bytes) than its head says ({end}); the store is damaged")
        frames, payloads, damage = walk(fh, end, decode)
    if damage is not None:
        raise StoreError(damage.describe(path) + "; the store's last checkpoint needs it: "
                         f"`ccm-campaign repair {path[:-len('.journal')]} --rollback` returns to the last "
                         "checkpoint before it")
    if len(frames) != count:
        raise StoreError(f"{path}: {len(frames)} batches in {end} bytes, the head says {count}")
    return frames, payloads


def create(path, jid):
    """A new, empty journal with id ``jid`` at ``path`` (fsynced)."""
    with open(path, "wb") as fh:
        fh.write(JOURNAL_MAGIC + jid.encode())
        fh.flush()
        os.fsync(fh.fileno())


def append(path, end, payload):
    """Cut ``path`` back to ``end``, append ``payload`` as one frame, fsync; returns the new end.

    The cut removes what a killed writer appended past the committed length (a checkpoint
    whose head was never published).
    """
    data = frame_bytes(payload)
    with open(path, "r+b") as fh:
        fh.truncate(end)
        fh.seek(end)
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    return end + len(data)


def fsync_dir(directory):
    """Make renames in ``directory`` durable (where the file system allows it)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems refuse fsync on directories
        pass
    finally:
        os.close(fd)
