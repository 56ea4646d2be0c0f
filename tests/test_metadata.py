"""A scientist's metadata survives: units, standard names, coordinates, times and global attrs
from a CF NetCDF input through ingest and encode to the xarray engine and `cvr info`."""

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr

import cvr
from cvr import config as cvr_config
from cvr.errors import CvrError, StoreError, StoreNotFoundError
from cvr.ingest import ingest
from tests.conftest import sz3_store

T, Z, Y, X = 3, 8, 12, 16


def cf_source(path):
    """dims (time, z, y, x); theta in K with a standard name, qv in kg kg-1; real coordinates
    with an origin; datetime times; a global institution."""
    rng = np.random.default_rng(1)
    z = 500.0 + 25.0 * np.arange(Z)
    y = -3000.0 + 250.0 * np.arange(Y)
    x = 1000.0 + 250.0 * np.arange(X)
    times = pd.date_range("2024-07-01T06:00", periods=T, freq="30min")
    zz, yy, xx = np.meshgrid(z, y, x, indexing="ij")
    theta = np.stack([300 + 0.004 * zz + np.sin(xx / 900 + t) + 0.01 * rng.normal(size=zz.shape) for t in range(T)])
    qv = np.stack([0.01 * np.exp(-zz / 2000) * (1 + 0.1 * np.cos(yy / 700 - t)) for t in range(T)])
    ds = xr.Dataset(
        {"theta": (("time", "z", "y", "x"), theta.astype(np.float32),
                   {"units": "K", "standard_name": "air_potential_temperature", "long_name": "potential temperature"}),
         "qv": (("time", "z", "y", "x"), qv.astype(np.float32),
                {"units": "kg kg-1", "standard_name": "humidity_mixing_ratio", "long_name": "water vapour"})},
        coords={"time": times, "z": ("z", z, {"units": "m", "standard_name": "altitude", "axis": "Z"}),
                "y": ("y", y, {"units": "m", "standard_name": "projection_y_coordinate", "axis": "Y"}),
                "x": ("x", x, {"units": "m", "standard_name": "projection_x_coordinate", "axis": "X"})},
        attrs={"institution": "cvr test bench", "title": "a small CF case", "Conventions": "CF-1.8"},
    )  # fmt: skip
    ds.to_netcdf(path, encoding={"time": {"units": "hours since 2024-07-01 00:00:00", "calendar": "standard",
                                         "dtype": "float64"}})
    return ds


@pytest.fixture(scope="module")
def cf_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("cf")
    source = cf_source(root / "case.nc")
    store = sz3_store({"dataset": "cf", "results": str(root), "dask": {"workers": 1},
                       "input": {"files": [str(root / "case.nc")], "format": "netcdf"}}, target_ratio=8)  # fmt: skip
    return {"source": source, "store": store, "dir": store.parent}


@pytest.mark.xdist_group("cf_store")
def test_the_engine_gives_back_the_sources_attrs_coordinates_and_times(cf_store):
    source, ds = cf_store["source"], xr.open_dataset(cf_store["store"], engine="cvr")
    assert ds.time.dtype.kind == "M" and np.array_equal(ds.time.values, source.time.values)
    for axis in "zyx":
        assert np.array_equal(ds[axis].values, source[axis].values), axis
        assert ds[axis].attrs["units"] == "m" and ds[axis].attrs["standard_name"] == source[axis].attrs["standard_name"]
    for name in ("theta", "qv"):
        for key in ("units", "standard_name", "long_name"):
            assert ds[name].attrs[key] == source[name].attrs[key], (name, key)
    assert ds.attrs["institution"] == "cvr test bench" and ds.attrs["title"] == "a small CF case"
    assert "decoded by cvr" in ds.attrs["history"] and ds.attrs["cvr_codec"] == "corrected-sz3"
    # selection by the source's own coordinate values
    picked = ds.theta.sel(time=source.time[1], z=525.0)
    assert picked.shape == (Y, X)
    assert float(np.max(np.abs(picked.values - source.theta.isel(time=1, z=1).values))) < 0.5
    assert list(ds.timestep_label.values) == ["0", "1", "2"]


@pytest.mark.xdist_group("cf_store")
def test_the_engine_takes_xarrays_decoder_keywords(cf_store):
    raw = xr.open_dataset(cf_store["store"], engine="cvr", decode_times=False)
    assert raw.time.dtype.kind == "f" and raw.time.attrs["units"].startswith("hours since 2024-07-01")
    assert raw.time.attrs["calendar"] == "standard"
    assert list(raw.time.values) == [6.0, 6.5, 7.0]
    plain = xr.open_dataset(cf_store["store"], engine="cvr", mask_and_scale=False, decode_coords=False,
                            concat_characters=False, decode_timedelta=False)  # fmt: skip
    assert plain.theta.shape == (T, Z, Y, X)
    cf = xr.open_dataset(cf_store["store"], engine="cvr", decode_times=xr.coders.CFDatetimeCoder(use_cftime=True))
    assert type(cf.time.values[0]).__module__.startswith("cftime")
    assert np.array_equal(cvr.open_dataset(cf_store["store"]).theta.values, plain.theta.values)


def test_a_missing_store_is_a_file_not_found_error_and_a_damaged_one_a_value_error(tmp_path, cf_store):
    with pytest.raises(FileNotFoundError, match="store not found") as missing:
        xr.open_dataset(tmp_path / "nowhere.zarr", engine="cvr")
    assert isinstance(missing.value, StoreNotFoundError) and isinstance(missing.value, CvrError)
    import shutil

    damaged = tmp_path / "damaged.zarr"
    shutil.copytree(cf_store["store"], damaged)
    meta = json.loads((damaged / "zarr.json").read_text())
    meta["attributes"]["metadata"]["variables"]["theta"]["units"] = "degC"
    (damaged / "zarr.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="altered") as altered:
        xr.open_dataset(damaged, engine="cvr")
    assert isinstance(altered.value, StoreError)


def test_the_config_names_what_a_npy_file_cannot_say(tmp_path):
    rng = np.random.default_rng(0)
    for t in range(2):
        np.save(tmp_path / f"s{t}.npy", rng.normal(size=(1, 6, 8, 10)).astype(np.float32))
    settings = {"dataset": "n", "results": str(tmp_path / "r"),
                "input": {"glob": str(tmp_path / "s*.npy"), "axis_order": "vzyx", "spacing": [2, 3, 4],
                          "rename": {"var0": "rho"},
                          "metadata": {"attrs": {"source": "a solver"}, "variables": {"rho": {"units": "kg m-3"}},
                                       "time": {"values": [0.0, 1.5], "units": "s since 2000-01-01"},
                                       "origin": [10, 20, 30], "axis_units": "m"}}}  # fmt: skip
    ds = xr.open_dataset(sz3_store(settings, target_ratio=4), engine="cvr")
    assert ds.rho.attrs["units"] == "kg m-3" and ds.attrs["source"] == "a solver"
    assert list(ds.z.values) == [10, 12, 14, 16, 18, 20] and ds.x.values[1] == 34
    assert ds.z.attrs["units"] == ds.x.attrs["units"] == "m"
    assert ds.time.values[1] - ds.time.values[0] == np.timedelta64(1500, "ms")
    cfg = cvr_config.load({**settings, "synthetic": {"enabled": False}})
    bad = {**cfg, "input": {**cfg["input"], "metadata": {"variables": {"nope": {"units": "m"}}}}}
    with pytest.raises(CvrError, match=r"input\.metadata\.variables names 'nope'"):
        ingest(bad, tmp_path / "other.zarr")
    assert not (tmp_path / "other.zarr").exists()


@pytest.mark.xdist_group("cf_store")
def test_info_names_units_and_times(cf_store):
    out = subprocess.run([sys.executable, "-m", "cvr", "info", str(cf_store["store"])], capture_output=True,
                         text=True, check=True).stdout  # fmt: skip
    assert "theta (K)" in out and "qv (kg kg-1)" in out, out
    assert "2024-07-01T06:30:00" in out and "z from 500 by 25 m" in out and "institution: cvr test bench" in out, out


@pytest.mark.xdist_group("cf_store")
def test_the_viewer_shows_the_sources_times(cf_store):
    from cvr.viewer import Session

    info = Session(cf_store["store"], cvr_config.load({})).info()
    assert info["times"] == ["2024-07-01T06:00:00", "2024-07-01T06:30:00", "2024-07-01T07:00:00"]
    assert info["timesteps"] == ["0", "1", "2"]


@pytest.mark.xdist_group("cf_store")
def test_the_netcdf_and_paraview_exports_keep_them(cf_store, tmp_path):
    source, store = cf_store["source"], cf_store["store"]
    run = {"capture_output": True, "text": True, "check": True}
    subprocess.run([sys.executable, "-m", "cvr", "decode", str(store), "--out", str(tmp_path / "d.nc")], **run)
    with xr.open_dataset(tmp_path / "d.nc") as nc:
        assert np.array_equal(nc.time.values, source.time.values)
        for axis in "zyx":
            assert np.array_equal(nc[axis].values, source[axis].values)
            assert nc[axis].attrs["units"] == "m"
        for name in ("theta", "qv"):
            assert {k: nc[name].attrs[k] for k in ("units", "standard_name", "long_name")} == \
                {k: source[name].attrs[k] for k in ("units", "standard_name", "long_name")}
        assert nc.attrs["institution"] == "cvr test bench" and nc.attrs["Conventions"] == "CF-1.8"
        assert nc.time.encoding["units"].startswith("hours since 2024-07-01")
        assert "_FillValue" not in nc.theta.encoding and "_FillValue" not in nc.z.encoding
        assert list(nc.timestep_label.values) == ["0", "1", "2"]
        import cf_xarray  # noqa: F401  (registers the .cf accessor)

        names = nc.cf.standard_names
        assert names["air_potential_temperature"] == ["theta"] and names["altitude"] == ["z"], names
        assert nc.cf["T"].name == "time" and nc.cf["Z"].name == "z"
    subprocess.run([sys.executable, "-m", "cvr", "decode", str(store), "--out", str(tmp_path / "d.pvd")], **run)
    vtk_io = pytest.importorskip("vtkmodules.vtkIOXML")
    reader = vtk_io.vtkXMLImageDataReader()
    reader.SetFileName(str(tmp_path / "d" / "t0001.vti"))
    reader.Update()
    image = reader.GetOutput()
    assert image.GetOrigin() == (1000.0, -3000.0, 500.0) and image.GetSpacing() == (250.0, 250.0, 25.0)
    assert 'timestep="6.5"' in (tmp_path / "d.pvd").read_text()


def cf_checker():
    """cfchecker's checker with the tables shipped in tests/cf/ (no network), or a skip that says
    why: its units library, cfunits, loads the UDUNITS-2 C library (Debian: libudunits2-0,
    which .ci/run installs where it can)."""
    import warnings

    try:
        with warnings.catch_warnings():  # cfchecker 4.1's patterns hold invalid escapes: a warning when first compiled
            warnings.simplefilter("ignore", (SyntaxWarning, DeprecationWarning))
            from cfchecker.cfchecks import CFChecker
    except (ImportError, OSError) as e:
        pytest.skip(f"cfchecker cannot run here ({e}); it needs the udunits2 library (Debian: libudunits2-0)")
    tables = Path(__file__).parent / "cf"
    return CFChecker(cfStandardNamesXML=str(tables / "cf-standard-name-table.xml"),
                     cfAreaTypesXML=str(tables / "area-type-table.xml"),
                     cfRegionNamesXML=str(tables / "standardized-region-list.xml"), silent=True)  # fmt: skip


@pytest.mark.xdist_group("cf_store")
def test_cfchecker_finds_no_error_and_no_warning_in_the_netcdf_export(cf_store, tmp_path):
    """The export of a store from a CF source, and of one whose source named no coordinates,
    units or times (a golden store from .npy files): CF-valid, by cfchecker. Where the source
    named no units the data variables have none, which cfchecker notes as information only."""
    from cvr.cli import main

    for name, store, info in (("cf", cf_store["store"], 0), ("npy", Path(__file__).parent / "golden" /
                                                             "latent_v9.zarr", 2)):  # fmt: skip
        out = tmp_path / f"{name}.nc"
        assert main(["decode", str(store), "--out", str(out)]) == 0
        checker = cf_checker()
        checker.checker(str(out))
        counts = checker.get_total_counts()
        messages = [m for m in checker.all_messages if m.startswith(("FATAL", "ERROR", "WARN", "INFO"))]
        assert (counts["FATAL"], counts["ERROR"], counts["WARN"], counts["INFO"]) == (0, 0, 0, info), (name, messages)


@pytest.mark.xdist_group("cf_store")
def test_a_store_without_a_network_reads_without_torch_or_snakemake(cf_store):
    """xarray's engine, cvr.open_dataset, decode and info on an SZ3-only store import neither."""
    code = ("import sys, xarray as xr, cvr\n"
            "ds = xr.open_dataset(sys.argv[1], engine='cvr'); ds.theta.values\n"
            "cvr.open_dataset(sys.argv[1]).qv.mean().compute()\n"
            "from cvr.decode import decode; decode(sys.argv[1], sys.argv[2], timestep=1)\n"
            "from cvr.info import describe; describe(sys.argv[1])\n"
            "print(sorted(m for m in ('torch', 'snakemake') if m in sys.modules))")  # fmt: skip
    with tempfile.TemporaryDirectory() as where:
        out = subprocess.run([sys.executable, "-c", code, str(cf_store["store"]), str(Path(where) / "t1.npy")],
                             capture_output=True, text=True)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]", out.stdout


@pytest.mark.xdist_group("cf_store")
def test_a_store_is_consolidated_and_a_snakemake_timestamp_in_it_warns_nothing(cf_store, tmp_path):
    """latent.zarr carries consolidated metadata: plain Zarr and xarray.open_zarr open it without a
    warning, and a .snakemake_timestamp file that Snakemake leaves in the folder is never listed
    (opening, decoding and verify warn nothing)."""
    import shutil
    import warnings

    import zarr

    from cvr.formats.latent import LatentStore
    from cvr.integrity import verify

    store = tmp_path / "latent.zarr"
    shutil.copytree(cf_store["store"], store)
    (store / ".snakemake_timestamp").touch()
    meta = json.loads((store / "zarr.json").read_text())
    assert "sz3_bound" in meta["consolidated_metadata"]["metadata"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plain = xr.open_zarr(store)
        assert "sz3_bound" in plain.variables
        group = zarr.open_group(store, mode="r")
        assert sorted(group.array_keys())
        LatentStore(store, device="cpu").decode_timestep(0)
        verify(store)
