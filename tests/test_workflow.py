"""The tiny DAG of config/ci.yaml: a dry run lists every stage, and a real run finishes, with cvr
installed from its wheel and run from a folder outside the checkout."""

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
import zarr

ROOT = Path(__file__).resolve().parents[1]
STAGES = ["ingest", "normalise", "train", "encode", "metrics", "curve", "render", "comparison", "animation",
          "filters", "report"]  # fmt: skip


def snakemake(*args, cwd=ROOT, overlays=(), python=None):
    """Snakemake on the repository's Snakefile; with ``python``, that interpreter's (an installed cvr)."""
    exe = [str(python), "-m", "snakemake"] if python else [str(Path(sys.executable).with_name("snakemake"))]
    return subprocess.run([*exe, "--nolock", "--snakefile", str(ROOT / "Snakefile"), "--configfile",
                           str(ROOT / "config" / "ci.yaml"), *map(str, overlays), *args],
                          cwd=cwd, capture_output=True, text=True)  # fmt: skip


def jobs(output: str) -> dict[str, int]:
    """The job counts of a dry run's table."""
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\w+)\s+(\d+)$", output, re.M) if m[1] != "total"}


def test_dry_run_lists_every_stage(tmp_path):
    proc = snakemake("-n", "--config", f"results={tmp_path}")
    assert proc.returncode == 0, proc.stderr + proc.stdout
    for stage in [*STAGES, "synth"]:
        assert re.search(rf"^{stage}\s+1$", proc.stdout, re.M), (stage, proc.stdout)


@pytest.mark.xdist_group("ci_dag")  # the wheel is built once, on the worker that runs the DAG with it
def test_the_installed_wheel_works_from_another_folder(installed, tmp_path):
    run = {"cwd": tmp_path, "capture_output": True, "text": True}
    where = subprocess.run([str(installed), "-c", "import cvr; print(cvr.__file__)"], **run).stdout
    assert str(ROOT) not in where and "site-packages" in where
    cvr = installed.with_name("cvr")
    assert subprocess.run([str(cvr), "--help"], **run).returncode == 0
    golden = ROOT / "tests" / "golden" / "latent_v4.zarr"
    decoded = subprocess.run([str(cvr), "decode", str(golden), "--out", "d.zarr"], **run)
    assert decoded.returncode == 0, decoded.stderr
    assert (tmp_path / "d.zarr" / "zarr.json").is_file()
    config = subprocess.run([str(installed), "-c", "from cvr import config; print(config.load(None)['render']"
                             "['transfer_function'])"], **run)  # fmt: skip
    assert config.stdout.strip() == "hydration", config.stderr
    # the wheel holds SZ3's settings files (package data), and SZ3 reads them from where it lies
    settings = subprocess.run([str(installed), "-c", "import numpy as np; from cvr.codecs import sz3; "
                               "v = np.random.default_rng(0).random((16, 16, 16), dtype=np.float32); "
                               "print(len({sz3.sz3_compress(v, 1e-3, a) for a in ('INTERP', *sz3.LEVELWISE)}), "
                               "sz3.__file__)"], **run)  # fmt: skip
    assert settings.returncode == 0, settings.stderr
    assert settings.stdout.split()[0] == "3" and "site-packages" in settings.stdout, settings.stdout
    # the wheel registers its streams' Zarr codecs: zarr alone decodes a stream of a format-10 store
    stream = ROOT / "tests" / "golden" / "latent_v10.zarr" / "sz3" / "t0_v0_s0"
    plain = subprocess.run([str(installed), "-c", "import sys, zarr; print(zarr.open_array(sys.argv[1])[...].mean())",
                            str(stream)], **run)  # fmt: skip
    want = zarr.open_array(stream)[...].mean()
    assert plain.returncode == 0 and abs(float(plain.stdout) - want) <= 1e-6 * abs(want), plain.stderr


@pytest.fixture(scope="module")
def ci_dag(tmp_path_factory, installed):
    """The DAG of config/ci.yaml run once for this module, by the installed wheel from a folder
    outside the checkout, into a results path with a space, a quote and a ';' (every rule
    quotes what it hands the shell), with encode and metrics scattered over two blocks of
    timesteps, as on a cluster (the npy example of tests/test_formats.py runs them as one job)."""
    tmp_path = tmp_path_factory.mktemp("dag")
    results = tmp_path / "run dir;touch INJECTED;'q'"
    where = tmp_path / "results.yaml"
    where.write_text(yaml.safe_dump({"results": str(results), "blocks": 2}))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    proc = snakemake("--cores", "2", overlays=[where], cwd=elsewhere, python=installed)
    return {"proc": proc, "tmp": tmp_path, "results": results, "where": where, "elsewhere": elsewhere}


@pytest.mark.slow
@pytest.mark.xdist_group("ci_dag")  # with pytest -n: one worker runs the module's DAG once, for both tests
def test_the_dag_runs_for_real_and_makes_its_report(ci_dag, installed):
    proc, tmp_path, results, where, elsewhere = (ci_dag[k] for k in ("proc", "tmp", "results", "where", "elsewhere"))
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert not list(ROOT.glob("INJECTED*")) and not list(tmp_path.rglob("INJECTED*"))
    d = results / "ci"
    for path in ["raw.zarr", "stats.json", "model/model.pt", "latent.zarr", "metrics/metrics.csv",
                 "metrics/summary.json", "metrics/psnr.png", "comparison.png", "report.html"]:  # fmt: skip
        assert (d / path).exists(), path
    assert sorted(p.name for p in (d / "previews").glob("*.png")) == ["t0000_C3S.png", "t0002_C3S.png"]
    assert sorted(p.name for p in (d / "animations").glob("*.gif")) == ["C3S.gif"]
    assert sorted(p.name for p in (d / "filters").glob("*.png")) == ["layer1.png", "layer2.png", "layer3.png"]
    report_html = (d / "report.html").read_text()
    assert "data:image/gif;base64" in report_html and "Learned filters" in report_html
    # codec auto: the report says what corrected SZ3 was judged on (the whole of this small dataset)
    assert "sample: 3 pieces of 24x30x36 voxels at 3 of 3 timesteps, 100.0 % of the data." in report_html
    # the wheel registers its xarray engine: the run's store opens in xarray as cvr decode gives it
    check = ("import sys, numpy as np, xarray as xr\nfrom cvr.formats.latent import LatentStore\n"
             "ds = xr.open_dataset(sys.argv[1], engine='cvr'); s = LatentStore(sys.argv[1])\n"
             "assert all(np.array_equal(ds[n].isel(time=t).values, s.decode_timestep(t)[k])\n"
             "           for t in range(s.shape[0]) for k, n in enumerate(s.variables))\n"
             "print(ds.attrs['cvr_codec'])")  # fmt: skip
    opened = subprocess.run([str(installed), "-c", check, str(d / "latent.zarr")], cwd=elsewhere,
                            capture_output=True, text=True)  # fmt: skip
    assert opened.returncode == 0 and opened.stdout.strip() in ("corrected-sz3", "autoencoder"), opened.stderr
    # nothing to do on a second run
    again = snakemake("-n", overlays=[where], cwd=elsewhere, python=installed)
    assert "Nothing to be done" in again.stdout + again.stderr
    # a metrics setting reruns the metrics and what shows them, never training or encoding
    overlay = tmp_path / "metrics_level.yaml"
    overlay.write_text("metrics:\n  level: 1\n")
    changed = snakemake("-n", overlays=[where, overlay], cwd=elsewhere, python=installed)
    assert changed.returncode == 0, changed.stderr
    assert jobs(changed.stdout) == {"metrics_block": 2, "metrics": 1, "curve": 1, "comparison": 1, "report": 1,
                                    "all": 1}  # fmt: skip
    # so does the report command by itself, from the stores on disk
    before = {p: (d / p).stat().st_mtime_ns for p in ["raw.zarr", "latent.zarr", "model/model.pt"]}
    cfg = tmp_path / "regen.yaml"
    cfg.write_text((ROOT / "config" / "ci.yaml").read_text() + "\n" + where.read_text())
    summary_before = (d / "metrics" / "summary.json").stat().st_mtime_ns
    regen = subprocess.run([str(installed), "-m", "cvr", "report", "--recompute", "--config", str(cfg)],
                           cwd=elsewhere, capture_output=True, text=True)  # fmt: skip
    assert regen.returncode == 0, regen.stderr[-3000:]
    assert (d / "metrics" / "summary.json").stat().st_mtime_ns > summary_before
    assert before == {p: (d / p).stat().st_mtime_ns for p in before}
    report = tmp_path / "snakemake-report.html"
    proc = snakemake("--cores", "1", "--report", str(report), overlays=[where], cwd=elsewhere, python=installed)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert report.stat().st_size > 10_000


def test_a_bad_config_stops_snakemake_with_one_sentence(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  batch_size: lots\n")
    exe = Path(sys.executable).with_name("snakemake")
    proc = subprocess.run([str(exe), "-n", "--configfile", str(bad)], cwd=ROOT, capture_output=True, text=True)
    output = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert "cvr: error:" in output and "train.batch_size must be of type integer" in output
    assert "Traceback" not in output


@pytest.mark.slow
@pytest.mark.xdist_group("ci_dag")
def test_blocks_scatter_encode_and_metrics_and_give_the_same_store(ci_dag, tmp_path):
    """blocks: 2 ran encode and metrics as two jobs each (and a gather), and latent.zarr holds
    the arrays that one encode of the same raw.zarr, stats and model gives, value for value."""
    import numpy as np
    import zarr

    from cvr import config as cvr_config
    from cvr.encode import encode

    proc = ci_dag["proc"]
    assert proc.returncode == 0, proc.stderr[-4000:]
    counts = jobs(proc.stdout + proc.stderr)
    assert {r: counts.get(r) for r in ("encode_plan", "encode_block", "encode_gather", "metrics_block", "metrics")} \
        == {"encode_plan": 1, "encode_block": 2, "encode_gather": 1, "metrics_block": 2, "metrics": 1}, counts
    assert "encode" not in counts
    d = ci_dag["results"] / "ci"
    settings = yaml.safe_load((ROOT / "config" / "ci.yaml").read_text())
    # each block starts a group (timesteps 0-1 and 2), closed at the block's end: one encode of the same
    # blocks cuts and closes its groups there too
    cfg = cvr_config.load({**settings, "results": str(tmp_path), "blocks": 2})
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", tmp_path / "one.zarr")
    a, b = (zarr.open_group(p, mode="r") for p in (d / "latent.zarr", tmp_path / "one.zarr"))
    # consolidated metadata: Snakemake's .snakemake_timestamp in the folder is never listed (nor warned of)
    assert (d / "latent.zarr" / ".snakemake_timestamp").exists()
    arrays = {n: m for n, m in a.members(max_depth=None) if isinstance(m, zarr.Array)}
    others = {n: m for n, m in b.members(max_depth=None) if isinstance(m, zarr.Array)}
    assert sorted(arrays) == sorted(others) and arrays
    assert a.attrs["codec"]["name"] == b.attrs["codec"]["name"]
    for name, array in arrays.items():
        assert array.dtype == others[name].dtype and np.array_equal(array[...], others[name][...]), name
    assert not list((d / "encode").glob("block*.zarr"))  # the blocks are temporary
    rows = (d / "metrics" / "metrics.csv").read_text().splitlines()
    # every (timestep, variable, method) once: the store, SZ3, SPERR, ZFP, config/ci.yaml's 2 wavelets and
    # their 2 paper-count rows, and the candidate encode.codec auto did not keep (scored in the gather)
    assert len(rows) == 1 + 3 * 2 * 9
    assert sum(",candidate-" in r for r in rows) == 3 * 2


def test_snakemake_lint_finds_nothing(tmp_path):
    proc = snakemake("--lint", "--config", f"results={tmp_path}")
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "Lints for" not in proc.stdout + proc.stderr, proc.stdout[-3000:]
