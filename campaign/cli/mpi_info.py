"""``ccm-campaign mpi-info``: which MPI library, launcher and mpi4py build this installation uses.

Run it the way the campaign is run (``srun ccm-campaign mpi-info`` in a job,
``mpirun -n 2 ccm-campaign mpi-info`` on a laptop) to check that the ranks run
on the site's MPI and not on the ``mpich`` wheel; rank 0 prints, the others
stay silent. Exit code 0, or 1 if ``mpi4py`` cannot load an MPI library.
"""

from __future__ import annotations

import os
import shutil
import sys

from campaign.cli.args import parse


def build_parser():
    import argparse

    p = argparse.ArgumentParser(prog="ccm-campaign mpi-info", description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="print the facts as JSON")
    return p


def loaded_mpi_libraries():
    """Paths of the ``libmpi*`` shared libraries mapped into this process (Linux; empty elsewhere)."""
    try:
        with open("/proc/self/maps") as fh:
            paths = {os.path.realpath(line.split()[-1]) for line in fh if "libmpi" in line and "/" in line}
    except OSError:
        return []
    return sorted(paths)


def wheel_files(name):
    """Resolved paths of the files the installed distribution ``name`` put down (empty if not installed)."""
    import importlib.metadata

    try:
        files = importlib.metadata.distribution(name).files or []
    except importlib.metadata.PackageNotFoundError:
        return set()
    return {os.path.realpath(f.locate()) for f in files}


def mpi_facts():
    """What this process runs on, as plain strings (imports ``mpi4py.MPI``)."""
    import mpi4py
    from mpi4py import MPI

    from campaign.service.transport import heartbeats_granted, launcher_name

    libraries = loaded_mpi_libraries()
    config = mpi4py.get_config()
    return {
        "mpi_library": MPI.Get_library_version().strip().splitlines()[0],
        "mpi_standard": "%d.%d" % MPI.Get_version(),
        "vendor": "%s %s" % (MPI.get_vendor()[0], ".".join(map(str, MPI.get_vendor()[1]))),
        "library_files": libraries,
        "from_mpich_wheel": bool(set(libraries) & wheel_files("mpich")),
        "mpi4py": mpi4py.__version__,
        "mpi4py_built_with": config.get("mpicc", "") or "(binary wheel)",
        "thread_level_multiple": MPI.Query_thread() == MPI.THREAD_MULTIPLE,
        # which engines' worker ranks send heartbeats at this thread level (parallel.heartbeat_timeout_s)
        "heartbeats": ("builtin and futures" if heartbeats_granted(executor=True) else
                       "builtin only" if heartbeats_granted() else "none (evaluation.kill_after_s only)"),
        "launcher": launcher_name() or "none (singleton)",
        "world_size": MPI.COMM_WORLD.Get_size(),
        "mpirun_on_path": shutil.which("mpirun") or "",
        "srun_on_path": shutil.which("srun") or "",
    }


def main(argv=None):
    args, code = parse(build_parser(), argv)
    if args is None:
        return code
    try:
        facts = mpi_facts()
    except (ImportError, RuntimeError) as err:
        print(f"ccm-campaign mpi-info: mpi4py cannot load an MPI library: {err}", file=sys.stderr)
        return 1
    from mpi4py import MPI

    if MPI.COMM_WORLD.Get_rank() != 0:
        return 0
    if args.json:
        import json

        print(json.dumps(facts, indent=2))
        return 0
    width = max(map(len, facts))
    for key, value in facts.items():
        if isinstance(value, list):
            value = ", ".join(value) or "-"
        print(f"{key.replace('_', ' '):<{width}}  {value}")
    if facts["from_mpich_wheel"] and os.environ.get("SLURM_JOB_ID"):
        print("note: this Slurm job runs on the mpich wheel, not the site's MPI (see docs/scaling.md, "
              "'Cluster install')")
    return 0
