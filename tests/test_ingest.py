"""Ingest from every format cvr reads, value for value, and every bad input refused by name."""

import hashlib
import json
import subprocess
import sys
import warnings

import numpy as np
import pytest
import zarr

from cvr.errors import CvrError
from cvr.formats.stats import from_unit, ranges, to_unit
from cvr.ingest import ingest
from cvr.inputs import natural_key, plan
from cvr.normalise import normalise
from tests.conftest import tiny_config

RNG = np.random.default_rng(0)


def user_config(tmp_path, ingest_keys=None, **input_keys):
    extra = {"ingest": ingest_keys} if ingest_keys else {}
    return tiny_config(tmp_path, synthetic={"enabled": False}, input=input_keys, **extra)


def volumes(t=3, k=2, shape=(5, 6, 7), dtype=np.float32):
    """(T, K, Z, Y, X) values with a full float32 mantissa, so any rounding would show."""
    return RNG.normal(size=(t, k, *shape)).astype(dtype)


def stored(out):
    group = zarr.open_group(out, mode="r")
    return group, group["data"][:]


def assert_no_store(tmp_path, name="raw.zarr"):
    assert not (tmp_path / name).exists()
    assert not list(tmp_path.glob(f".{name}.tmp-*"))


def test_natural_sort():
    files = ["t10.npy", "t2.npy", "t1.npy"]
    assert sorted(files, key=natural_key) == ["t1.npy", "t2.npy", "t10.npy"]


# ---------------------------------------------------------------- formats, value for value


def test_npy_round_trip_is_bit_exact_naturally_ordered_with_provenance(tmp_path):
    data = volumes(t=11)
    (tmp_path / "in").mkdir()
    for i in range(11):
        np.save(tmp_path / "in" / f"t{i}.npy", data[i])
    cfg = user_config(tmp_path, glob=str(tmp_path / "in" / "t*.npy"), rename={"var0": "u", "var1": "v"})
    group, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert values.dtype == np.float32
    assert np.array_equal(values, data)
    assert group["data"].metadata.dimension_names == ("time", "variable", "z", "y", "x")
    attrs = group.attrs.asdict()
    assert attrs["variables"] == ["u", "v"]
    assert attrs["source_variables"] == ["var0", "var1"]
    assert attrs["timesteps"] == [f"t{i}" for i in range(11)]
    first = tmp_path / "in" / "t0.npy"
    source = attrs["source_files"][0]
    assert source["file"] == str(first.resolve())
    assert source["bytes"] == first.stat().st_size
    assert source["sha256"] == hashlib.sha256(first.read_bytes()).hexdigest()
    assert attrs["reader"]["format"] == "npy" and attrs["reader"]["axis_order"] == "vzyx"
    assert attrs["cvr_version"]


def test_three_dimensional_files_are_one_variable(tmp_path):
    (tmp_path / "in").mkdir()
    for i in range(2):
        np.save(tmp_path / "in" / f"s{i}.npy", np.full((4, 4, 4), i, np.float32))
    group, values = stored(ingest(user_config(tmp_path, glob=str(tmp_path / "in" / "*.npy")), tmp_path / "raw.zarr"))
    assert values.shape == (2, 1, 4, 4, 4)
    assert group.attrs["variables"] == ["var0"]


def test_npz_variables_are_selected_in_order_and_renamed(tmp_path):
    data = volumes(t=2, k=3)
    (tmp_path / "in").mkdir()
    for i in range(2):
        np.savez(tmp_path / "in" / f"t{i}.npz", rho=data[i, 0], p=data[i, 1], T=data[i, 2], x=np.arange(7.0))
    cfg = user_config(tmp_path, glob=str(tmp_path / "in" / "t*.npz"), variables=["T", "rho"], rename={"T": "temp"})
    group, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert group.attrs["variables"] == ["temp", "rho"]
    assert np.array_equal(values, data[:, [2, 0]])


def test_raw_all_variables_in_one_file_in_x_fastest_fortran_order(tmp_path):
    data = volumes(t=3, k=2, shape=(5, 6, 7))
    (tmp_path / "in").mkdir()
    for i in range(3):  # a Fortran code writes a(x, y, z, v) with x fastest: C order (v, z, y, x)
        data[i].tofile(tmp_path / "in" / f"out_{i}.f32")
    cfg = user_config(tmp_path, glob=str(tmp_path / "in" / "out_*.f32"),
                      raw={"dtype": "float32", "shape": [2, 5, 6, 7]}, axis_order="vzyx")  # fmt: skip
    _, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert np.array_equal(values, data)


def test_raw_axis_order_xyz_is_transposed_to_zyx(tmp_path):
    data = volumes(t=2, k=1, shape=(5, 6, 7))
    (tmp_path / "in").mkdir()
    for i in range(2):  # stored a[x, y, z] in C order
        np.ascontiguousarray(data[i, 0].transpose(2, 1, 0)).tofile(tmp_path / "in" / f"f{i}.dat")
    cfg = user_config(tmp_path, glob=str(tmp_path / "in" / "f*.dat"), raw={"shape": [7, 6, 5]}, axis_order="xyz")
    _, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert np.array_equal(values, data)


def test_raw_one_file_per_variable_big_endian_integers(tmp_path):
    """SDRBench style: {variable}f{t}.bin, here big-endian int16."""
    data = RNG.integers(-30000, 30000, size=(3, 2, 4, 5, 6)).astype(">i2")
    (tmp_path / "in").mkdir()
    for i in range(3):
        for k, name in enumerate(["U", "V"]):
            data[i, k].tofile(tmp_path / "in" / f"{name}f{i + 1}.bin")
    cfg = user_config(tmp_path, glob=str(tmp_path / "in" / "{variable}f*.bin"), variables=["V", "U"],
                      raw={"dtype": "int16", "byte_order": "big", "shape": [4, 5, 6]})  # fmt: skip
    group, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert group.attrs["variables"] == ["V", "U"]
    assert group.attrs["timesteps"] == ["Vf1", "Vf2", "Vf3"]
    assert np.array_equal(values, data[:, [1, 0]].astype(np.float32))
    assert group.attrs["source_dtype"] == {"V": "int16", "U": "int16"}
    assert len(group.attrs["source_files"]) == 6


def test_float64_input_is_rounded_and_the_rounding_counted(tmp_path):
    data = RNG.normal(size=(2, 1, 4, 4, 4))
    data[0, 0, 0, 0, 0] = 0.5  # exactly representable
    (tmp_path / "in").mkdir()
    for i in range(2):
        data[i].tofile(tmp_path / "in" / f"t{i}.f64")
    cfg = user_config(tmp_path, glob=str(tmp_path / "in" / "t*.f64"), raw={"dtype": "float64", "shape": [1, 4, 4, 4]})
    group, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert np.array_equal(values, data.astype(np.float32))
    assert group.attrs["nonfinite_and_rounded"]["var0"]["rounded"] == data.size - 1


def test_hdf5_timesteps_as_files_with_a_dataset_per_variable(tmp_path):
    h5py = pytest.importorskip("h5py")
    data = volumes(t=3, k=2)
    (tmp_path / "in").mkdir()
    for i in range(3):
        with h5py.File(tmp_path / "in" / f"plt{i:05d}.h5", "w") as f:
            f["fields/density"] = data[i, 0]
            f["fields/pressure"] = data[i, 1]
            f["time"] = np.array([i * 0.1])
            f["grid/x"] = np.arange(7.0)
    cfg = user_config(tmp_path, glob=str(tmp_path / "in" / "plt*.h5"), dataset="fields/{variable}")
    group, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert group.attrs["variables"] == ["density", "pressure"]
    assert np.array_equal(values, data)


def test_hdf5_timesteps_as_datasets_in_one_file(tmp_path):
    h5py = pytest.importorskip("h5py")
    data = volumes(t=12, k=2)
    with h5py.File(tmp_path / "run.h5", "w") as f:
        for i in range(12):
            f[f"step{i}/u"] = data[i, 0]
            f[f"step{i}/w"] = data[i, 1]
    cfg = user_config(tmp_path, files=[str(tmp_path / "run.h5")], dataset="step{timestep}/{variable}")
    group, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert group.attrs["timesteps"] == [str(i) for i in range(12)]  # naturally sorted: 2 before 10
    assert np.array_equal(values, data)


def test_hdf5_one_dataset_with_a_time_axis_chunked_and_compressed(tmp_path):
    h5py = pytest.importorskip("h5py")
    data = volumes(t=4, k=1)
    with h5py.File(tmp_path / "series.hdf5", "w") as f:
        f.create_dataset("temperature", data=data[:, 0], chunks=(1, 5, 6, 7), compression="gzip")
    cfg = user_config(tmp_path, files=[str(tmp_path / "series.hdf5")])
    group, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert group.attrs["reader"]["axis_order"] == "tzyx"
    assert group.attrs["variables"] == ["temperature"]
    assert np.array_equal(values, data)


def test_netcdf_through_xarray_one_file_with_a_time_dimension(tmp_path):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("netCDF4")
    data = volumes(t=3, k=2)
    dims = ("time", "z", "y", "x")
    ds = xr.Dataset({"theta": (dims, data[:, 0]), "qv": (dims, data[:, 1])},
                    coords={"time": [0.0, 1.0, 2.0], "x": np.arange(7.0)})  # fmt: skip
    ds.to_netcdf(tmp_path / "cm1out.nc", engine="netcdf4")
    cfg = user_config(tmp_path, files=[str(tmp_path / "cm1out.nc")])
    group, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert group.attrs["variables"] == ["theta", "qv"]
    assert np.array_equal(values, data)


def test_a_netcdf_file_with_surface_fields_gives_its_volumes_and_says_what_it_left_out(tmp_path, caplog):
    """A CMIP-like file, (time, lev, lat, lon) volumes beside a (time, lat, lon) surface pressure and
    (time, bnds) bounds, nothing named in the config: the volumes are read, the surface field is
    named in the log as left out; named, it is still refused for its axes; the volumes named, they
    are read (the surface field beside them was refused for its axes before); a name the file does
    not hold is refused with every variable it does."""
    xr = pytest.importorskip("xarray")
    pytest.importorskip("netCDF4")
    data = volumes(t=3, k=2)
    dims = ("time", "lev", "lat", "lon")
    ds = xr.Dataset({"ta": (dims, data[:, 0]), "ps": (("time", "lat", "lon"), data[:, 1, 0]),
                     "ua": (dims, data[:, 1]), "time_bnds": (("time", "bnds"), np.zeros((3, 2)))})  # fmt: skip
    ds.to_netcdf(tmp_path / "cmip.nc", engine="netcdf4")
    with caplog.at_level("INFO", logger="cvr"):
        group, values = stored(ingest(user_config(tmp_path, files=[str(tmp_path / "cmip.nc")]), tmp_path / "raw.zarr"))
    assert group.attrs["variables"] == ["ta", "ua"] and np.array_equal(values, data)
    assert "ps (3 axes) left out (fewer axes than the 4 of the volumes)" in caplog.text
    assert "voxels stored as missing" not in caplog.text  # xarray's NaN fill, declared, none held
    assert "mask" not in group and group.attrs["fill_value"] is None  # and so no mask of zeros
    with pytest.raises(CvrError, match=r"cmip\.nc: array 'ps' has 3 axes, others 4"):
        ingest(user_config(tmp_path, files=[str(tmp_path / "cmip.nc")], variables=["ta", "ps"]), tmp_path / "n.zarr")
    assert_no_store(tmp_path, "n.zarr")
    named = user_config(tmp_path, files=[str(tmp_path / "cmip.nc")], variables=["ua", "ta"])  # the volumes named
    _, values = stored(ingest(named, tmp_path / "named.zarr"))
    assert np.array_equal(values, data[:, ::-1])
    with pytest.raises(CvrError, match=r"has no variable 'rho' \(timestep 0\); it holds \['ta', 'ps', 'ua'\]"):
        ingest(user_config(tmp_path, files=[str(tmp_path / "cmip.nc")], variables=["ta", "rho"]), tmp_path / "r.zarr")


def test_netcdf_timesteps_as_files(tmp_path):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("netCDF4")
    data = volumes(t=3, k=1)
    (tmp_path / "in").mkdir()
    for i in range(3):
        xr.Dataset({"vort": (("z", "y", "x"), data[i, 0])}).to_netcdf(tmp_path / "in" / f"o{i}.nc")
    _, values = stored(ingest(user_config(tmp_path, glob=str(tmp_path / "in" / "o*.nc")), tmp_path / "raw.zarr"))
    assert np.array_equal(values, data)


def test_an_existing_zarr_array_and_a_zarr_group(tmp_path):
    data = volumes(t=3, k=2)
    arr = zarr.create_array(tmp_path / "sim.zarr", shape=data.shape, chunks=(1, 1, 5, 6, 7), dtype="float32")
    arr[:] = data
    cfg = user_config(tmp_path, files=[str(tmp_path / "sim.zarr")])
    _, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert np.array_equal(values, data)
    g = zarr.open_group(tmp_path / "g.zarr", mode="w")
    for k, name in enumerate(["a", "b"]):
        g.create_array(name, shape=data[:, k].shape, dtype="float32")[:] = data[:, k]
    cfg = user_config(tmp_path, files=[str(tmp_path / "g.zarr")], variables=["b"])
    group, values = stored(ingest(cfg, tmp_path / "raw2.zarr"))
    assert group.attrs["variables"] == ["b"]
    assert np.array_equal(values, data[:, [1]])
    assert len(group.attrs["source_files"][0]["sha256"]) == 64


def test_xarray_open_zarr_shows_named_dimensions(tmp_path):
    xr = pytest.importorskip("xarray")
    (tmp_path / "in").mkdir()
    np.save(tmp_path / "in" / "t0.npy", volumes(t=1)[0])
    out = ingest(user_config(tmp_path, glob=str(tmp_path / "in" / "*.npy")), tmp_path / "raw.zarr")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = xr.open_zarr(out)
    assert ds["data"].dims == ("time", "variable", "z", "y", "x")


@pytest.mark.parametrize(("chunks", "shard"), [([2, 0, 0, 0], 0), ([1, 2, 0, 0], 0), ([1, 2, 0, 0], 2),
                                               ([1, 0, 0, 0], 4)])  # fmt: skip
def test_chunking_and_shards_keep_every_value(tmp_path, chunks, shard):
    data = volumes(t=5, k=2)
    (tmp_path / "in").mkdir()
    for i in range(5):
        np.save(tmp_path / "in" / f"t{i}.npy", data[i])
    cfg = user_config(tmp_path, {"chunks": chunks, "shard_timesteps": shard}, glob=str(tmp_path / "in" / "*.npy"))
    group, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    assert np.array_equal(values, data)
    array = group["data"]
    assert array.chunks[0] == chunks[0] and array.chunks[1] == 1
    if shard:
        assert array.shards[0] == min(shard, 5) and array.shards[1] == 2
    else:
        assert array.shards is None


@pytest.mark.parametrize("t", [1, 5, 8])
@pytest.mark.parametrize(("chunks", "shard"), [([1, 0, 0, 0], 0), ([3, 0, 0, 0], 0), ([2, 5, 0, 0], 4),
                                               ([1, 0, 0, 0], 3), ([0, 0, 0, 0], 0)])  # fmt: skip
def test_each_writer_takes_whole_chunks_or_shards(t, chunks, shard):
    """Writers' blocks of timesteps start on chunk (or shard) boundaries and never share one."""
    from cvr.config import load
    from cvr.ingest import _store_layout

    cfg = load({"ingest": {"chunks": chunks, "shard_timesteps": shard}})
    chunk, shards, block = _store_layout(cfg, t, 3, (16, 12, 10))
    unit = shards[0] if shards else chunk[0]
    assert block == unit
    assert chunk[1] == 1
    if shards:
        assert shards[1] == 3 and all(s % c == 0 for s, c in zip(shards, chunk, strict=True))
    starts = range(0, t, block)
    owners = [i // unit for s in starts for i in range(s, min(s + block, t))]
    assert owners == sorted(owners) and len(owners) == t
    assert all(len({i // unit for i in range(s, min(s + block, t))}) == 1 for s in starts)


# ---------------------------------------------------------------- non-finite values


def test_nan_and_inf_are_refused_with_counts(tmp_path):
    data = volumes(t=2, k=2)
    data[1, 1, 0, 0, :3] = np.nan
    data[1, 1, 1, 1, 1] = np.inf
    (tmp_path / "in").mkdir()
    for i in range(2):
        np.save(tmp_path / "in" / f"step{i}.npy", data[i])
    cfg = user_config(tmp_path, glob=str(tmp_path / "in" / "*.npy"), rename={"var1": "salt"})
    with pytest.raises(CvrError) as err:
        ingest(cfg, tmp_path / "raw.zarr")
    msg = str(err.value)
    assert "step1.npy" in msg and "salt" in msg and "timestep step1" in msg
    assert "3 NaN, 1 +Inf and 0 -Inf" in msg
    assert_no_store(tmp_path)


def test_fill_policy_stores_the_fill_value_and_a_mask_that_normalise_counts(tmp_path):
    data = volumes(t=2, k=2)
    data[0, 0, 0, 0, 0] = np.nan
    data[1, 1, 2, 2, 2] = -np.inf
    data[1, 1, 2, 2, 3] = np.inf
    (tmp_path / "in").mkdir()
    for i in range(2):
        np.save(tmp_path / "in" / f"t{i}.npy", data[i])
    cfg = user_config(tmp_path, glob=str(tmp_path / "in" / "*.npy"), nonfinite="fill", fill_value=0.25)
    group, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    finite = np.isfinite(data)
    assert np.array_equal(values[finite], data[finite])
    assert np.all(values[~finite] == np.float32(0.25))
    mask = group["mask"][:]
    assert mask[0, 0, 0, 0, 0] == 1 and mask[1, 1, 2, 2, 2] == 3 and mask[1, 1, 2, 2, 3] == 2
    assert np.count_nonzero(mask) == 3
    assert group.attrs["nonfinite_and_rounded"]["var1"] == {"nan": 0, "posinf": 1, "neginf": 1, "rounded": 0,
                                                               "missing": 0, "max_abs_rounding": 0.0}
    stats = normalise(cfg, tmp_path / "raw.zarr", tmp_path / "stats.json")
    v0, v1 = stats["variables"]
    assert (v0["nan"], v0["inf"], v1["nan"], v1["inf"]) == (1, 0, 0, 2)


def test_missing_values_are_stored_as_missing_under_the_default_policy(tmp_path):
    """Hurricane Isabel's land is 1e35 in float32 raw files: with input.missing_value those voxels
    are masked as NaN is (fill_value in their place) and counted, the rest bit-exact; an int16
    file's -9999 likewise; a NaN not declared is still refused under nonfinite: error."""
    data = volumes(t=2, k=2)
    land = np.zeros(data.shape[2:], bool)
    land[:2, :3] = True
    data[:, 0][:, land] = np.float32(1e35)
    data[1, 1, 4, 5, 6] = np.float32(1e35)
    (tmp_path / "in").mkdir()
    for i in range(2):
        for k, name in enumerate(["P", "TC"]):
            data[i, k].tofile(tmp_path / "in" / f"{name}f{i:02d}.bin")
    keys = {"glob": str(tmp_path / "in" / "{variable}f*.bin"), "variables": ["P", "TC"],
            "raw": {"dtype": "float32", "shape": [5, 6, 7]}, "missing_value": "1e35", "fill_value": 0.5}  # fmt: skip
    group, values = stored(ingest(user_config(tmp_path, **keys), tmp_path / "raw.zarr"))
    held = data != np.float32(1e35)
    assert np.array_equal(values[held], data[held]) and np.all(values[~held] == np.float32(0.5))
    mask = group["mask"][:]
    assert np.array_equal(mask != 0, ~held) and set(np.unique(mask)) == {0, 1}
    counts = group.attrs["nonfinite_and_rounded"]
    assert (counts["P"]["missing"], counts["TC"]["missing"], counts["P"]["nan"]) == (2 * land.sum(), 1, 0)
    assert group.attrs["missing_value"] == [1e35] and group.attrs["suspected_missing_value"] == {}

    ints = RNG.integers(0, 300, size=(1, 1, 4, 5, 6)).astype(np.int16)
    ints[0, 0, 0] = -9999
    (tmp_path / "ints").mkdir()
    np.save(tmp_path / "ints" / "t0.npy", ints[0, 0])
    group, values = stored(ingest(user_config(tmp_path, glob=str(tmp_path / "ints" / "*.npy"),
                                              missing_value=[-9999, 1e35]), tmp_path / "ints.zarr"))  # fmt: skip
    assert np.array_equal(group["mask"][0, 0, 0], np.ones((5, 6), np.uint8))
    assert np.array_equal(values[0, 0, 1:], ints[0, 0, 1:].astype(np.float32))

    data[0, 1, 0, 0, 0] = np.nan
    data[0, 1].tofile(tmp_path / "in" / "TCf00.bin")
    with pytest.raises(CvrError, match=r"TCf00\.bin: variable TC at timestep Pf00 has 1 NaN"):
        ingest(user_config(tmp_path, **keys), tmp_path / "again.zarr")
    assert_no_store(tmp_path, "again.zarr")


def test_the_files_own_marks_of_missing_data_are_stored_as_missing(tmp_path, caplog):
    """A CF NetCDF file's land (theta's _FillValue -9999, an int16 packed variable's _FillValue and
    missing_value), an HDF5 dataset's _FillValue attr and xarray's Zarr encoding of one: stored as
    missing under the default config (nonfinite: error), counted as missing, not NaN, the known
    voxels bit-exact, and named in raw.zarr's attrs; a NaN where none is declared is still refused."""
    xr = pytest.importorskip("xarray")
    pytest.importorskip("netCDF4")
    h5py = pytest.importorskip("h5py")
    data = volumes(t=2, k=2, shape=(4, 5, 6))
    land = np.zeros((4, 5, 6), bool)
    land[:, :2, :3] = True
    theta = np.where(land, np.float32(-9999), data[:, 0])
    packed = np.round(data[:, 1] * 100).astype(np.int16)
    packed[:, land] = -32767
    packed[1, 3, 4, 5] = -999
    dims = ("time", "z", "y", "x")
    ds = xr.Dataset({"theta": (dims, theta), "qv": (dims, packed, {"scale_factor": 0.01, "missing_value": -999})})
    ds.theta.encoding["_FillValue"] = np.float32(-9999)
    ds.qv.encoding.update(_FillValue=np.int16(-32767), dtype="int16")
    ds.to_netcdf(tmp_path / "out.nc", engine="netcdf4")
    cfg = user_config(tmp_path, files=[str(tmp_path / "out.nc")], variables=["theta", "qv"])
    with caplog.at_level("INFO", logger="cvr"):
        group, values = stored(ingest(cfg, tmp_path / "raw.zarr"))
    mask = group["mask"][:]
    assert np.array_equal(mask[:, 0] == 1, np.broadcast_to(land, theta.shape)) and set(np.unique(mask)) == {0, 1}
    assert np.array_equal(values[:, 0][mask[:, 0] == 0], theta[mask[:, 0] == 0])
    assert mask[1, 1, 3, 4, 5] == 1 and int((mask[:, 1] != 0).sum()) == 2 * land.sum() + 1
    counts = group.attrs["nonfinite_and_rounded"]
    assert (counts["theta"]["missing"], counts["theta"]["nan"], counts["qv"]["missing"]) == (2 * land.sum(), 0,
                                                                                             2 * land.sum() + 1)
    assert group.attrs["declared_missing"] == {"theta": {"_FillValue": [-9999.0]},
                                               "qv": {"_FillValue": [-32767.0], "missing_value": [-999.0]}}
    assert "variable theta: 48 voxels stored as missing (the files' _FillValue -9999)" in caplog.text

    # packed: the fill is in the file's units; a value that decodes to the same number is data
    packed = np.full((1, 4, 5, 6), 100, np.int16)
    packed[0, 0, 0, 0], packed[0, 1, 1, 1] = -32767, -16383  # the fill, and -16383 - 16384 = -32767
    w = xr.Dataset({"w": (dims, packed, {"scale_factor": 1.0, "add_offset": -16384.0})})
    w.w.encoding.update(_FillValue=np.int16(-32767), dtype="int16")
    w.to_netcdf(tmp_path / "packed.nc", engine="netcdf4")
    group, values = stored(ingest(user_config(tmp_path, files=[str(tmp_path / "packed.nc")]), tmp_path / "p.zarr"))
    assert int(group["mask"][:].sum()) == 1 and group["mask"][0, 0, 0, 0, 0] == 1
    assert values[0, 0, 1, 1, 1] == -32767.0

    with h5py.File(tmp_path / "sim.h5", "w") as f:
        f["rho"] = theta
        f["rho"].attrs["_FillValue"] = np.float32(-9999)
    cfg = user_config(tmp_path, files=[str(tmp_path / "sim.h5")], dataset="rho", axis_order="tzyx")
    group, values = stored(ingest(cfg, tmp_path / "h5.zarr"))
    assert np.array_equal(group["mask"][:, 0] == 1, np.broadcast_to(land, theta.shape))
    assert group.attrs["declared_missing"] == {"rho": {"_FillValue": [-9999.0]}}

    xr.Dataset({"rho": (dims, np.where(land, np.nan, theta))}).to_zarr(
        tmp_path / "sim.zarr", encoding={"rho": {"_FillValue": -9999.0}}, consolidated=False)  # fmt: skip
    cfg = user_config(tmp_path, files=[str(tmp_path / "sim.zarr")], dataset="rho", axis_order="tzyx")
    group, values = stored(ingest(cfg, tmp_path / "zarr.zarr"))
    assert np.array_equal(group["mask"][:, 0] == 1, np.broadcast_to(land, theta.shape))
    assert group.attrs["declared_missing"] == {"rho": {"_FillValue": [-9999.0]}}
    with warnings.catch_warnings():  # xarray warns that Zarr v2 is not the newest format
        warnings.simplefilter("ignore")
        xr.Dataset({"rho": (dims, np.where(land, np.nan, theta))}).to_zarr(tmp_path / "v2.zarr", zarr_format=2)
    cfg = user_config(tmp_path, files=[str(tmp_path / "v2.zarr")], dataset="rho", axis_order="tzyx")
    group, values = stored(ingest(cfg, tmp_path / "zarr2.zarr"))  # v2: the array's own NaN fill
    assert np.array_equal(group["mask"][:, 0] == 1, np.broadcast_to(land, theta.shape))

    data[0, 0, 0, 0, 0] = np.nan  # no fill declared: a NaN is the data's, refused by name
    xr.Dataset({"w": (dims, data[:, 0])}).to_netcdf(tmp_path / "nan.nc", engine="netcdf4",
                                                    encoding={"w": {"_FillValue": None}})  # fmt: skip
    with pytest.raises(CvrError, match=r"nan\.nc: variable w at timestep 0 has 1 NaN"):
        ingest(user_config(tmp_path, files=[str(tmp_path / "nan.nc")]), tmp_path / "nan.zarr")
    assert_no_store(tmp_path, "nan.zarr")


def test_the_automatic_fill_follows_the_known_values_and_stays_in_their_range():
    """fill_value: auto on a ramp of 270 .. 296 (a temperature in kelvin) with a land block and
    scattered holes: the known voxels untouched, every filled one inside the known range (0, the
    old default, would have widened it tenfold) and near the ramp, the volume's shape any."""
    from cvr.ingest import filled

    z, y, x = np.meshgrid(np.arange(9), np.arange(13), np.arange(31), indexing="ij")
    ramp = (270 + 0.8 * x + 0.1 * y).astype(np.float32)
    known = ~((x < 10) & (z < 5)) & (RNG.random(ramp.shape) > 0.1)
    out = filled(ramp, known)
    assert out.dtype == np.float32 and np.array_equal(out[known], ramp[known])
    assert ramp[known].min() <= out[~known].min() and out[~known].max() <= ramp[known].max()
    assert np.abs(out - ramp)[~known].mean() < 3.0  # a plateau at the mean would be 7 off on average
    assert np.array_equal(filled(ramp, np.ones(ramp.shape, bool)), ramp)
    assert not filled(ramp, np.zeros(ramp.shape, bool)).any()


def test_a_value_that_looks_like_a_mark_of_missing_data_is_warned_of(tmp_path, caplog):
    """1e35 in a share of the voxels, far beyond the rest, is named with the key that handles it
    (and kept in raw.zarr's attrs); a mostly empty field, a two-valued one and a field whose
    extremes repeat near the rest are not."""
    data = volumes(t=1, k=4, shape=(6, 8, 10))
    data[0, 0, :2] = np.float32(1e35)
    data[0, 1] = np.where(data[0, 1] > 1.5, data[0, 1], 0)  # mostly zeros: its minimum repeats
    data[0, 2] = (data[0, 2] > 0).astype(np.float32)  # two values
    data[0, 3] = np.clip(data[0, 3], -1, 1)  # clipped at both ends
    (tmp_path / "in").mkdir()
    np.save(tmp_path / "in" / "t0.npy", data[0])
    with caplog.at_level("WARNING", logger="cvr"):
        group, _ = stored(ingest(user_config(tmp_path, glob=str(tmp_path / "in" / "*.npy")), tmp_path / "raw.zarr"))
    found = group.attrs["suspected_missing_value"]
    assert list(found) == ["var0"] and found["var0"]["value"] == float(np.float32(1e35))
    assert found["var0"]["voxels"] == 2 * 8 * 10 and found["var0"]["file"].endswith("t0.npy")
    assert "variable var0 holds 1e+35 in 160 voxels" in caplog.text
    assert "input.missing_value: 1e+35" in caplog.text and "var1" not in caplog.text


def test_values_beyond_float32_are_refused(tmp_path):
    data = np.ones((1, 4, 4, 4))
    data[0, 1, 1, 1] = 1e300
    (tmp_path / "in").mkdir()
    np.save(tmp_path / "in" / "t0.npy", data)
    with pytest.raises(CvrError, match=r"t0\.npy: variable var0 at timestep t0 has 1 values beyond the float32"):
        ingest(user_config(tmp_path, glob=str(tmp_path / "in" / "*.npy")), tmp_path / "raw.zarr")
    assert_no_store(tmp_path)


# ---------------------------------------------------------------- bad input


def _npy_steps(tmp_path, arrays):
    (tmp_path / "in").mkdir(exist_ok=True)
    for i, a in enumerate(arrays):
        if isinstance(a, dict):  # named arrays: one .npz
            np.savez(tmp_path / "in" / f"step{i}.npz", **a)
        else:
            np.save(tmp_path / "in" / f"step{i}.npy", a)
    return {"glob": str(tmp_path / "in" / "*.npy")}


def _raw_wrong_size(tmp_path):
    (tmp_path / "in").mkdir()
    np.ones((4, 4, 4), np.float32).tofile(tmp_path / "in" / "step0.f32")
    np.ones((4, 4, 3), np.float32).tofile(tmp_path / "in" / "step1.f32")
    return {"glob": str(tmp_path / "in" / "*.f32"), "raw": {"shape": [4, 4, 4]}}


def _corrupt(tmp_path, name):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / name).write_bytes(b"this is not what the name says " * 10)
    return {"glob": str(tmp_path / "in" / name)}


def _empty_file(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "step0.npy").write_bytes(b"")
    return {"glob": str(tmp_path / "in" / "*.npy")}


def _unknown(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "step0.vtk").write_text("# vtk DataFile Version 3.0")
    return {"glob": str(tmp_path / "in" / "*.vtk")}


def _corrupt_zarr(tmp_path):
    (tmp_path / "in").mkdir()
    a = zarr.create_array(tmp_path / "in" / "step0.zarr", shape=(4, 4, 4), chunks=(2, 4, 4), dtype="float32")
    a[:] = 1.0
    chunk = next(p for p in (tmp_path / "in" / "step0.zarr").rglob("*") if p.is_file() and p.name == "0")
    chunk.write_bytes(b"garbage" * 3)
    return {"glob": str(tmp_path / "in" / "*.zarr")}


def _per_variable_counts(tmp_path):
    (tmp_path / "in").mkdir()
    for name, n in (("U", 3), ("V", 2)):
        for i in range(n):
            np.save(tmp_path / "in" / f"{name}_step{i}.npy", np.ones((4, 4, 4), np.float32))
    return {"glob": str(tmp_path / "in" / "{variable}_step*.npy"), "variables": ["U", "V"]}


BAD = {
    "glob matches nothing": (lambda p: {"glob": str(p / "none" / "*.npy")}, r"none/\*\.npy: no input files match"),
    "no glob nor files": (lambda p: {}, "input.glob and input.files are both empty"),
    "listed file missing": (lambda p: {"files": [str(p / "step9.npy")]}, r"step9\.npy: input file not found"),
    "empty file": (_empty_file, r"step0\.npy: the file is empty"),
    "shapes differ": (lambda p: _npy_steps(p, [np.ones((2, 4, 4, 4)), np.ones((2, 4, 4, 5))]),
                      r"step1\.npy: variable var0 at timestep step1 has \(z, y, x\) shape \(4, 4, 5\)"),
    "a variable on another grid": (lambda p: {**_npy_steps(p, [{"T": np.ones((4, 4, 4)), "U": np.ones((4, 4, 5))}]),
                                              "glob": str(p / "in" / "*.npz")},
                                   r"step0\.npz: variable U at timestep step0 has \(z, y, x\) shape \(4, 4, 5\), but "
                                   r"step0\.npz has \(4, 4, 4\) \(variable T's\); name the variables of one grid in "
                                   "input.variables"),
    "dtypes differ": (lambda p: _npy_steps(p, [np.ones((4, 4, 4), np.float32), np.ones((4, 4, 4))]),
                      r"step1\.npy: variable var0 at timestep step1 has dtype float64, but float32"),
    "too few axes": (lambda p: _npy_steps(p, [np.ones((4, 4))]), r"step0\.npy: the array has 2 axes"),
    "complex values": (lambda p: _npy_steps(p, [np.ones((4, 4, 4), np.complex64)]), "not a real number type"),
    "raw size": (_raw_wrong_size, r"step1\.f32: holds 192 bytes but shape 4x4x4 of float32"),
    "corrupt npy": (lambda p: _corrupt(p, "step0.npy"), r"step0\.npy: not a readable NumPy file"),
    "corrupt hdf5": (lambda p: _corrupt(p, "step0.h5"), r"step0\.h5: not a readable HDF5 file"),
    "corrupt netcdf": (lambda p: _corrupt(p, "step0.nc"), r"step0\.nc: not a readable NetCDF file"),
    "corrupt zarr chunk": (_corrupt_zarr, r"step0\.zarr: cannot read the array"),
    "unknown format": (_unknown, r"step0\.vtk: cannot tell the format"),
    "missing variable": (lambda p: {**_npy_steps(p, [np.ones((2, 4, 4, 4))]), "variables": ["var0", "rho"]},
                         r"step0\.npy: has no variable 'rho'"),
    "timesteps differ per variable": (_per_variable_counts, "variable V has 2 timesteps in its files, but variable U"),
    "axis order too short": (lambda p: {**_npy_steps(p, [np.ones((2, 4, 4, 4))]), "axis_order": "zyx"},
                             r"step0\.npy: the array has 4 axes but input.axis_order 'zyx' names 3"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_refused_by_name_and_leaves_no_store(tmp_path, case):
    make, message = BAD[case]
    cfg = user_config(tmp_path, **make(tmp_path))
    with pytest.raises(CvrError, match=message):
        ingest(cfg, tmp_path / "raw.zarr")
    assert_no_store(tmp_path)


def test_cli_prints_one_sentence_exits_2_and_leaves_nothing(tmp_path):
    (tmp_path / "in").mkdir()
    np.ones((4, 4, 4), np.float32).tofile(tmp_path / "in" / "a.f32")
    cfg = {"results": str(tmp_path), "dataset": "d", "synthetic": {"enabled": False},
           "input": {"glob": str(tmp_path / "in" / "*.f32"), "raw": {"shape": [4, 4, 5]}}}  # fmt: skip
    proc = subprocess.run([sys.executable, "-m", "cvr", "ingest", "--config", json.dumps(cfg)],
                          capture_output=True, text=True, stdin=subprocess.DEVNULL)  # fmt: skip
    assert proc.returncode == 2
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "a.f32: holds 256 bytes but shape 4x4x5" in err[0]
    assert "Traceback" not in proc.stderr
    assert_no_store(tmp_path / "d")


def test_plan_reads_headers_only(tmp_path):
    """Shape and dtype checks come before any value is read: a bad last file is found at once."""
    _npy_steps(tmp_path, [np.ones((4, 4, 4), np.float32)] * 3 + [np.ones((4, 4, 4), np.int32)])
    with pytest.raises(CvrError, match=r"step3\.npy.*dtype int32"):
        plan(user_config(tmp_path, glob=str(tmp_path / "in" / "*.npy")))


# ---------------------------------------------------------------- normalise


def test_normalise_matches_numpy_and_handles_a_constant_variable(tmp_path):
    rng = np.random.default_rng(1)
    arrays = [np.stack([rng.normal(3, 2, (4, 5, 6)), np.full((4, 5, 6), 7.5)]).astype(np.float32)
              for _ in range(3)]  # fmt: skip
    cfg = user_config(tmp_path, **_npy_steps(tmp_path, arrays))
    ingest(cfg, tmp_path / "raw.zarr")
    stats = normalise(cfg, tmp_path / "raw.zarr", tmp_path / "stats.json")
    assert json.loads((tmp_path / "stats.json").read_text()) == stats
    every = np.stack(arrays)
    v0 = stats["variables"][0]
    assert v0["min"] == float(every[:, 0].min())
    assert v0["max"] == float(every[:, 0].max())
    assert v0["mean"] == pytest.approx(float(every[:, 0].astype(np.float64).mean()), rel=1e-12)
    assert v0["std"] == pytest.approx(float(every[:, 0].astype(np.float64).std()), rel=1e-12)
    assert v0["nan"] == 0 and v0["inf"] == 0
    vmin, span = ranges(stats)
    unit = to_unit(every[:, 1], vmin[1], span[1])
    assert np.all(unit == 0)
    assert np.array_equal(from_unit(unit, vmin[1], span[1]), every[:, 1])
    unit0 = to_unit(every[:, 0], vmin[0], span[0])
    assert unit0.min() == 0 and unit0.max() == pytest.approx(1)


def test_a_killed_writers_temporary_output_is_cleaned_up(tmp_path):
    from cvr.outputs import atomic_path

    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f".out.json.tmp-{dead.pid}"
    stale.write_text("half")
    with atomic_path(tmp_path / "out.json") as tmp:
        tmp.write_text("{}")
    assert not stale.exists()
    assert (tmp_path / "out.json").read_text() == "{}"


def test_numpy_headers_are_parsed_one_at_a_time(tmp_path, monkeypatch):
    """NumPy parses a header with ast.literal_eval, which CPython 3.11 cannot run in two threads at
    once (gh-106905: a SystemError seen in ingest's threads): every parse holds the reader's lock."""
    import ast

    from cvr.readers import npy

    np.save(tmp_path / "a.npy", np.arange(24, dtype=np.float32).reshape(2, 3, 4))
    np.savez(tmp_path / "b.npz", rho=np.ones((2, 3), dtype=np.float32))
    parses, literal_eval = [], ast.literal_eval

    def checked(text):
        parses.append(npy._HEADERS.locked())
        return literal_eval(text)

    monkeypatch.setattr(ast, "literal_eval", checked)
    reader = npy.NpyReader({})
    assert reader.arrays(tmp_path / "a.npy")[None][0] == (2, 3, 4)
    assert reader.arrays(tmp_path / "b.npz")["rho"][0] == (2, 3)
    assert np.array_equal(reader.read(tmp_path / "a.npy", None, (1,)), np.arange(12, 24).reshape(3, 4))
    assert reader.read(tmp_path / "b.npz", "rho", (0,)).tolist() == [1.0, 1.0, 1.0]
    assert len(parses) == 4 and all(parses)
