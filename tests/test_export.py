"""`cvr decode` to NetCDF and VTK, read back by xarray and VTK's own reader; `cvr info`."""

import json

import numpy as np
import pytest
import xarray as xr

from cvr.decode import decode
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore


@pytest.fixture(scope="module")
def golden():
    from pathlib import Path

    return Path(__file__).resolve().parent / "golden" / "latent_v5.zarr"


def test_a_netcdf_export_reads_back_in_xarray_as_cvr_decode(golden, tmp_path):
    out = decode(golden, tmp_path / "run.nc")
    store = LatentStore(golden, device="cpu")
    ds = xr.open_dataset(out)
    assert ds.attrs["Conventions"] == "CF-1.8" and list(ds["timestep_label"].values) == store.timesteps
    for t in range(store.shape[0]):
        expected = store.decode_timestep(t)
        for k, name in enumerate(store.variables):
            assert np.array_equal(ds[name].isel(time=t).values, expected[k], equal_nan=True)  # NaN/Inf too


def test_a_vti_series_reads_back_in_vtk(golden, tmp_path):
    vtk_io = pytest.importorskip("vtkmodules.vtkIOXML")
    from vtkmodules.util.numpy_support import vtk_to_numpy

    out = decode(golden, tmp_path / "run.pvd")
    store = LatentStore(golden, device="cpu")
    listed = out.read_text()
    assert listed.count("<DataSet ") == store.shape[0]
    for t in range(store.shape[0]):
        reader = vtk_io.vtkXMLImageDataReader()
        reader.SetFileName(str(tmp_path / "run" / f"t{t:04d}.vti"))
        reader.Update()
        image = reader.GetOutput()
        assert image.GetDimensions() == tuple(store.shape[2:][::-1])
        assert image.GetSpacing() == tuple(float(s) for s in store.attrs["spacing"][::-1])
        expected = store.decode_timestep(t)
        for k, name in enumerate(store.variables):
            values = vtk_to_numpy(image.GetPointData().GetArray(name)).reshape(store.shape[2:])
            assert np.array_equal(values, expected[k], equal_nan=True)


def test_an_extension_and_a_format_that_disagree_are_refused(golden, tmp_path):
    with pytest.raises(CvrError, match="extension must name its format"):
        decode(golden, tmp_path / "run.vti")
    with pytest.raises(CvrError, match="extension must name its format"):
        decode(golden, tmp_path / "run.nc", fmt="vti")
    assert not list(tmp_path.iterdir())


def test_info_describes_a_store_in_text_and_json(golden, capsys):
    from cvr.cli import main

    assert main(["info", str(golden)]) == 0
    text = capsys.readouterr().out
    assert "corrected-sz3" in text and "C3S, CSH" in text and "verified" in text
    assert main(["info", str(golden), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    store = LatentStore(golden, device="cpu")
    assert d["codec"] == "corrected-sz3" and d["variables"] == store.variables
    assert d["bytes"]["ratio_with_weights"] == pytest.approx(store.bytes["ratio_with_decoder"])
    assert d["shape"] == dict(zip(["time", "variable", "z", "y", "x"], store.shape, strict=True))
