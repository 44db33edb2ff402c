"""The ``dask.distributed`` backend (``parallel.backend: dask``): a cluster on this machine,
its workers threads of the test process (in-process) or two worker processes (the CLI).
The same config and seed give the serial digest. Skipped, saying so, where the optional
extra is not installed (``pip install 'ccm-campaign[dask]'``; the ``test`` extra has it).
"""

import importlib.util
import os
import sys

import pytest

from campaign.cli import run as cli_run
from campaign.service.digest import digest
from campaign.service.evaluator import SyntheticEvaluator
from campaign.service.scheduler import COMPLETE
from campaign.service.store import HDF5Store
from campaign.service.transport import SerialTransport
from test_campaign_cli import digest_of, write_config
from test_scheduler import campaign, run_campaign

if importlib.util.find_spec("distributed") is None:  # pragma: no cover
    pytest.skip("dask.distributed is not installed (the optional extra: pip install 'ccm-campaign[dask]')",
                allow_module_level=True)


def test_a_dask_cluster_gives_the_serial_campaign(tmp_path):
    """Two single-threaded dask workers (threads of this process), failing candidates among
    the others: the trajectory, and so the digest, is the serial one."""
    from campaign.service.transport.dask_cluster import DaskTransport, EvaluatorPlugin, connect

    config = campaign(tmp_path, synthetic={"fault": "raise", "fault_fraction": 0.2}, stopping={"steps": 15})
    ev = SyntheticEvaluator.from_config(config.data["synthetic"])
    _, serial, _ = run_campaign(config, SerialTransport(ev, None))
    client, cluster = connect(None, 2, threads=True)
    client.register_plugin(EvaluatorPlugin(config, None), name="ccm-campaign-evaluator")
    transport = DaskTransport(client, cluster, capacity=1)
    try:
        assert transport.workers == [1, 2]
        outcome, store, _ = run_campaign(config, transport)
    finally:
        assert transport.close(10.0)
    assert outcome == COMPLETE
    assert digest(store.read()) == digest(serial.read())


def test_parallel_backend_dask_runs_the_campaign_on_two_worker_processes(tmp_path, capsys):
    cfg, out = write_config(tmp_path, steps=20, cost=0.005, replicas=1, parallel={"backend": "dask"})
    assert cli_run.main([cfg, "--processes", "2"]) == 0
    last = HDF5Store(out).read().meta["runs"][-1]
    assert (last["transport"], last["workers"], last["dask_local_cluster"]) == ("dask", 2, True)
    serial = str(tmp_path / "serial.h5")
    assert cli_run.main([cfg, "--serial", "--executor", "builtin", "--output", serial]) == 0
    assert digest_of(out, capsys) == digest_of(serial, capsys)


def test_a_bad_dask_scheduler_or_backend_is_one_line_naming_the_field(tmp_path, capsys):
    for parallel, field in (({"backend": "spark"}, "parallel.backend"), ({"dask_scheduler": 8786},
                                                                          "parallel.dask_scheduler")):
        cfg, _ = write_config(tmp_path, parallel=parallel)
        capsys.readouterr()
        assert cli_run.main([cfg, "--serial"]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and field in lines[0], lines


def test_without_the_extra_the_dask_backend_is_refused_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # an import of it raises ImportError
    monkeypatch.delitem(sys.modules, "campaign.service.transport.dask_cluster", raising=False)
    cfg, out = write_config(tmp_path, steps=3, parallel={"backend": "dask"})
    capsys.readouterr()
    assert cli_run.main([cfg]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "parallel.backend: dask needs the optional extra" in lines[0], lines
    assert not os.path.exists(out + ".lock")
