"""``STORE.journal``: a header naming the journal, then one framed, checksummed batch per checkpoint.

A frame is :data:`BATCH_MAGIC`, the payload length (bytes) and its CRC-32, then the payload
(an HDF5 file image, :func:`~campaign.service.store_codec.encode_batch`). Readers stop at the
committed length the head names; bytes past it belong to a checkpoint whose head was never
published.
"""

from __future__ import annotations

import os
import struct
import zlib

from campaign.service.store_codec import decode_batch
from campaign.service.store_model import StoreError

#: Start of ``STORE.journal``, followed by the 32-character journal id the head names.
JOURNAL_MAGIC = b"CCMJRNL1"
#: Start of each batch frame: magic, payload length (bytes), CRC-32 of the payload.
BATCH_MAGIC = b"CCMBATCH"
FRAME = struct.Struct("<8sQI")
JOURNAL_HEADER = len(JOURNAL_MAGIC) + 32


def fsync_dir(directory):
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


class JournalReplaced(Exception):
    """The journal is not the one the head names (a new campaign is being written)."""


def check_journal(path, journal):
    """Raise :class:`JournalReplaced` or StoreError unless ``path`` is the journal ``journal`` names."""
    jid, end, _ = journal
    try:
        with open(path, "rb") as fh:
            header = fh.read(JOURNAL_HEADER)
            size = os.fstat(fh.fileno()).st_size
    except FileNotFoundError:
        raise StoreError(f"{path}: missing (the store's rows are kept there)") from None
    if header != JOURNAL_MAGIC + jid.encode():
        raise JournalReplaced
    if size < end:
        raise StoreError(f"{path}: shorter ({size} bytes) than its head says ({end}); the store is damaged")


def read_journal(path, journal):
    """Decoded batches of ``path`` up to the committed length of ``journal``."""
    check_journal(path, journal)
    jid, end, count = journal
    out = []
    with open(path, "rb") as fh:
        fh.seek(JOURNAL_HEADER)
        pos = JOURNAL_HEADER
        while pos < end:
            frame = fh.read(FRAME.size)
            magic, n, crc = FRAME.unpack(frame) if len(frame) == FRAME.size else (b"", 0, 0)
            # A damaged length must not make us read (or allocate) past the committed end.
            if magic != BATCH_MAGIC or n > end - pos - FRAME.size:
                raise StoreError(f"{path}: batch {len(out)} at byte {pos} is damaged")
            payload = fh.read(n)
            if len(payload) != n or zlib.crc32(payload) != crc:
                raise StoreError(f"{path}: batch {len(out)} at byte {pos} is damaged")
            out.append(decode_batch(payload))
            pos += FRAME.size + n
    if pos != end or len(out) != count:
        raise StoreError(f"{path}: {len(out)} batches in {pos} bytes, the head says {count} in {end}")
    return out
