"""``ccm-campaign repair STORE``: check a store and rebuild a damaged head from its journal.

Exit codes: 0 the store is readable (it was, or it has been rebuilt), 2 it cannot be
repaired as asked (the message says why and what would), or its run lock is held.
"""

from __future__ import annotations

import argparse
import os
import sys


def build_parser():
    p = argparse.ArgumentParser(prog="ccm-campaign repair",
                                description="Check a campaign store; rebuild a damaged head from the copies its "
                                            "journal keeps (docs/store.md).")
    p.add_argument("store", help="the store's head, e.g. results/sweep.h5 (its journal is beside it)")
    p.add_argument("--rollback", action="store_true",
                   help="if a batch the last checkpoint needs is damaged, go back to the last checkpoint before it "
                        "(a resumed run evaluates the later steps again)")
    return p


def main(argv=None):
    """Entry point; returns the exit code."""
    from campaign.service.run_lock import RunLock
    from campaign.service.store import StoreError
    from campaign.service.store_repair import repair

    args = build_parser().parse_args(argv)
    if not any(os.path.exists(args.store + tail) for tail in ("", ".journal")):
        print(f"ccm-campaign repair: {args.store}: no such store (neither it nor its journal exists)", file=sys.stderr)
        return 2
    lock = RunLock(args.store)
    try:
        lock.acquire()  # no run may write while the head is rebuilt
        try:
            lines = repair(args.store, rollback=args.rollback)
        finally:
            lock.release()
    except StoreError as err:
        print(f"ccm-campaign repair: {err}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 0
