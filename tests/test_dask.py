"""Dask inside a job: a distributed scheduler's address gives what the threads scheduler gives."""

import numpy as np
import pytest
import zarr

from cvr.encode import encode
from cvr.errors import CvrError
from cvr.normalise import compute_stats
from cvr.parallel import torch_threads
from tests.conftest import tiny_config

distributed = pytest.importorskip("distributed")


pytestmark = pytest.mark.xdist_group("dask")  # with pytest -n: the LocalCluster is started on one worker, once


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=40) as c:  # fmt: skip
        yield c.scheduler_address


def test_encode_and_normalise_on_a_distributed_cluster_match_threads(pipeline, tmp_path, cluster):
    d = pipeline["dir"]
    inputs = (d / "raw.zarr", d / "stats.json", d / "model" / "model.pt")
    here = tiny_config(tmp_path, encode={"latent": "quantized"})
    there = tiny_config(tmp_path, encode={"latent": "quantized"}, dask={"scheduler": cluster})
    encode(here, *inputs, tmp_path / "threads.zarr")
    encode(there, *inputs, tmp_path / "distributed.zarr")
    a, b = (zarr.open_group(tmp_path / p, mode="r")["latent"] for p in ("threads.zarr", "distributed.zarr"))
    assert a.dtype == b.dtype and np.array_equal(a[...], b[...])
    assert compute_stats(there, d / "raw.zarr") == compute_stats(here, d / "raw.zarr")


def test_an_address_where_nothing_listens_is_one_sentence(pipeline, tmp_path):
    d = pipeline["dir"]
    cfg = tiny_config(tmp_path, dask={"scheduler": "tcp://127.0.0.1:9", "connect_timeout_s": 2})
    with pytest.raises(CvrError, match=r"tcp://127\.0\.0\.1:9.*no scheduler answers"):
        compute_stats(cfg, d / "raw.zarr")


@pytest.mark.parametrize(("cores", "workers", "threads"), [(8, 2, 4), (8, 3, 2), (2, 4, 1), (16, 1, 16)])
def test_torch_threads_times_dask_workers_never_exceed_the_cores(monkeypatch, cores, workers, threads):
    monkeypatch.setenv("CVR_CORES", str(cores))
    monkeypatch.delenv("SLURM_CPUS_PER_TASK", raising=False)
    assert torch_threads(workers) == threads
    assert torch_threads(workers) * min(workers, cores) <= cores


def test_ingest_corrected_encode_and_metrics_on_a_distributed_cluster_match_threads(pipeline, tmp_path, cluster):
    """The default codec and the stages around it, through tcp://: the same arrays and rows."""
    import csv

    from cvr import synth
    from cvr.ingest import ingest
    from cvr.metrics import compute_metrics
    from cvr.normalise import normalise

    results = {}
    for name, dask_cfg in (("threads", {}), ("distributed", {"scheduler": cluster})):
        cfg = tiny_config(tmp_path / name, dask=dask_cfg, metrics={"wavelets": ["db2"], "paper_wavelet_rows": False},
                          encode={"codec": "corrected-sz3", "target_ratio": 10, "correction": {"steps": 20}})
        d = pipeline["dir"]
        synth.write(cfg, tmp_path / name / "input")
        raw = tmp_path / name / "raw.zarr"
        ingest({**cfg, "synthetic": {**cfg["synthetic"], "enabled": False},
                "input": {**cfg["input"], "glob": str(tmp_path / name / "input" / "t*.npy"), "format": "npy",
                          "axis_order": "vzyx"}}, raw)  # fmt: skip
        stats = tmp_path / name / "stats.json"  # the statistics of this raw store (bound to it)
        normalise(cfg, raw, stats)
        encode(cfg, raw, stats, d / "model" / "model.pt", tmp_path / name / "latent.zarr")
        compute_metrics(cfg, raw, stats, tmp_path / name / "latent.zarr", tmp_path / name / "metrics")
        results[name] = tmp_path / name
    a, b = (zarr.open_group(results[n] / "raw.zarr", mode="r")["data"][...] for n in results)
    assert np.array_equal(a, b)
    ga, gb = (zarr.open_group(results[n] / "latent.zarr", mode="r") for n in results)
    streams = sorted(n for n, _ in ga["sz3"].arrays())
    assert streams == sorted(n for n, _ in gb["sz3"].arrays()) and streams
    for s in streams:
        assert np.array_equal(ga["sz3"][s][...], gb["sz3"][s][...])
    # every chunk written by the workers too (an all-zero one of sz3_corrected included): the same bytes
    assert ga.attrs["bytes"] == gb.attrs["bytes"]
    rows = [[{k: v for k, v in r.items() if "mvox" not in k and "seconds" not in k}
             for r in csv.DictReader((results[n] / "metrics" / "metrics.csv").read_text().splitlines())]
            for n in results]
    assert rows[0] == rows[1] and rows[0]
