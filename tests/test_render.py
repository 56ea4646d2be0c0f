"""Rendering from latent.zarr: transfer functions, progressive passes, resolution, animation,
learned filters and the command line."""

import itertools
import json

import numpy as np
import pytest
from PIL import Image

from cvr.cli import main
from cvr.errors import CvrError
from cvr.filters import tile, visualise
from cvr.formats.latent import LatentStore
from cvr.raycast import render
from cvr.render import animation, progressive
from cvr.transfer_function import PRESETS, TransferFunction
from tests.conftest import tiny_config

PARAVIEW = [{
    "ColorSpace": "RGB", "Name": "two-tone", "NanColor": [1, 1, 0],
    "RGBPoints": [-2.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0, 2.0, 1.0, 0.0, 0.0],
    "Points": [-2.0, 0.0, 0.5, 0.0, 1.0, 0.8, 0.5, 0.0, 2.0, 0.8, 0.5, 0.0],
}]  # fmt: skip


def test_a_paraview_colour_map_is_read_with_its_range_mapped_to_0_255(tmp_path):
    path = tmp_path / "pv.json"
    path.write_text(json.dumps(PARAVIEW))
    tf = TransferFunction.load(path)
    assert tf.name == "two-tone"
    # colour points at -2, 0, 2 and an opacity point at 1 -> 0, 127.5, 191.25, 255
    np.testing.assert_allclose(tf.intensity, [0, 127.5, 191.25, 255])
    rgb, alpha = tf(np.array([0.0, 0.5, 0.75, 1.0]))
    np.testing.assert_allclose(rgb, [[0, 0, 1], [1, 1, 1], [1, 0.5, 0.5], [1, 0, 0]])
    np.testing.assert_allclose(alpha, [0, 0.8 * 2 / 3, 0.8, 0.8])
    saved = TransferFunction.load(tf.save(tmp_path / "cvr.json"))  # and back as cvr's own JSON
    assert np.array_equal(saved.intensity, tf.intensity) and np.array_equal(saved.rgb, tf.rgb)


def test_a_paraview_map_without_opacity_gets_a_ramp(tmp_path):
    path = tmp_path / "pv.json"
    path.write_text(json.dumps([{k: v for k, v in PARAVIEW[0].items() if k != "Points"}]))
    _, alpha = TransferFunction.load(path)(np.array([0.0, 0.25, 1.0]))
    np.testing.assert_allclose(alpha, [0, 0.25, 1])


@pytest.mark.parametrize(
    ("data", "message"),
    [([{"Name": "x"}], "no RGBPoints"), ([{"RGBPoints": [0, 1, 1]}], "x, r, g, b"),
     ([{"RGBPoints": [1, 0, 0, 0, 0, 1, 1, 1]}], "must increase")],
)  # fmt: skip
def test_bad_paraview_maps_are_refused_by_name(tmp_path, data, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CvrError, match=message):
        TransferFunction.load(path)


def test_every_preset_loads_by_name_and_the_default_file_is_the_hydration_preset():
    for name in PRESETS:
        assert TransferFunction.load(name).name == name
    default = TransferFunction.load("config/transfer_function.json")
    preset = TransferFunction.load("hydration")
    assert np.allclose(default.rgb, preset.rgb) and np.allclose(default.opacity, preset.opacity)
    with pytest.raises(CvrError, match="nor a preset"):
        TransferFunction.load("no-such-map")


def test_progressive_passes_converge_to_the_full_decode_and_render(pipeline):
    d = pipeline["dir"]
    store = LatentStore(d / "latent.zarr", device="cpu")
    tf = TransferFunction.load("hydration")
    full = store.decode_volume(1, 0, "unit")
    target = render(full, tf, size=(48, 48))
    passes = [(s, v.copy()) for s, v in store.decode_progressive(1, 0, strides=(8, 4, 2, 1))]
    assert [s for s, _ in passes] == [8, 4, 2, 1]
    np.testing.assert_allclose(passes[-1][1], full, atol=1e-6)  # the last pass is the full decode
    errors = [np.abs(render(v, tf, size=(48, 48)) - target).mean() for _, v in passes]
    assert errors[-1] < 1e-5
    assert errors[0] > errors[-1] and all(a >= b - 1e-6 for a, b in itertools.pairwise(errors))
    # the first pass decoded every 8th slice (and the last) exactly, the rest lie between them
    first = passes[0][1]
    np.testing.assert_allclose(first[[0, 8, 15]], full[[0, 8, 15]], atol=1e-6)
    np.testing.assert_allclose(first[4], (first[0] + first[8]) / 2, atol=1e-6)


def test_decoding_at_a_lower_resolution_averages_blocks_of_decoded_slices(pipeline):
    store = LatentStore(pipeline["dir"] / "latent.zarr", device="cpu")
    full = store.decode_volume(0, 1, "unit")
    half = store.decode_at(0, 1, 2)
    assert half.shape == (8, 12, 16)
    expected = full[::2].reshape(8, 12, 2, 16, 2).mean(axis=(2, 4))
    np.testing.assert_allclose(half, expected, atol=1e-6)


def test_progressive_frames_animations_and_filters_are_written(pipeline, tmp_path):
    render_section = {"image_size": 40, "variables": [0], "timesteps": [1], "animation": {"image_size": 40},
                      "filters": {"iterations": 8, "per_layer": 9}}  # fmt: skip
    cfg = tiny_config(pipeline["config"]["results"], render=render_section)
    d = pipeline["dir"]
    frames = progressive(cfg, d / "latent.zarr", tmp_path / "progressive")
    assert [f.name for f in frames] == [f"t0001_{n}_pass{i}_stride{s}.png"
                                        for n in [LatentStore(d / "latent.zarr").variables[0]]
                                        for i, s in enumerate([8, 4, 2, 1], start=1)]  # fmt: skip
    timings = json.loads((tmp_path / "progressive" / "timings.json").read_text())
    assert [r["stride"] for r in timings] == [8, 4, 2, 1]
    assert all(a["seconds_since_switch"] < b["seconds_since_switch"] for a, b in itertools.pairwise(timings))
    gifs = animation(cfg, d / "latent.zarr", tmp_path / "animations")
    with Image.open(gifs[0]) as gif:
        assert gif.n_frames == 3 and gif.size == (40, 40)
        first = np.asarray(gif.convert("RGB")).copy()
        gif.seek(2)
        assert not np.array_equal(first, np.asarray(gif.convert("RGB")))  # the frames differ over time
    grids = visualise(cfg, d / "model" / "model.pt", tmp_path / "filters")
    assert [g.name for g in grids] == ["layer1.png", "layer2.png", "layer3.png"]


def test_tiles_are_scaled_each_to_its_own_range():
    images = np.stack([np.zeros((4, 4)), np.arange(16.0).reshape(4, 4) * 3])
    grid = tile(images, gap=1)
    assert grid.shape == (4, 9)  # two tiles side by side, a one-pixel gap
    assert grid[:4, :4].tolist() == [[0.5] * 4] * 4  # a constant tile is mid-grey
    np.testing.assert_allclose(grid[:4, 5:9], np.arange(16.0).reshape(4, 4) / 15)


def test_the_command_line_renders_one_image_with_its_camera_options(pipeline, tmp_path, capsys):
    d = pipeline["dir"]
    cfg = json.dumps(tiny_config(pipeline["config"]["results"]))
    out = tmp_path / "one.png"
    rc = main(["render", "--image", "--config", cfg, "--latent", str(d / "latent.zarr"), "--out", str(out),
               "--timestep", "2", "--variable", "1", "--projection", "perspective", "--azimuth", "80",
               "--size", "64", "--height", "32", "--no-shading", "--transfer-function", "viridis"])  # fmt: skip
    assert rc == 0
    with Image.open(out) as png:
        assert png.size == (64, 32)
    rc = main(["render", "--image", "--config", cfg, "--latent", str(d / "latent.zarr"), "--out", str(out),
               "--zoom", "-1"])  # fmt: skip
    assert rc == 2
    assert "zoom" in capsys.readouterr().err
    assert main(["tf", "cool-warm", "--plot", str(tmp_path / "tf.png"), "--save", str(tmp_path / "tf.json")]) == 0
    assert TransferFunction.load(tmp_path / "tf.json").name == "cool-warm"
    with Image.open(tmp_path / "tf.png") as png:
        assert png.size[0] > 200


def test_a_sparse_fields_structures_span_the_fitted_transfer_function():
    """Structures in the bottom tenth of the range (one outlier sets the max) fill the picture
    under render.window: fit, and are all but invisible under range."""
    from cvr.transfer_function import fitted_window, windowed

    rng = np.random.default_rng(0)
    unit = np.zeros((32, 32, 32), np.float32)
    unit[10:22, 8:24, 8:24] = 0.04 + 0.05 * rng.random((12, 16, 16))
    unit[0, 0, 0] = 1.0
    lo, hi = fitted_window(unit)
    assert lo == 0.0 and 0.08 < hi <= 0.09
    assert fitted_window(unit, "range") == (0.0, 1.0)
    assert fitted_window(np.full((4, 4, 4), 0.3, np.float32)) == (0.0, 1.0)  # one value: nothing to fit
    tf = TransferFunction.load("hydration")  # the default

    def seen(volume):  # how far the picture is from the empty background, on average
        image = render(volume, tf, size=(64, 64), background=(1.0, 1.0, 1.0), shading=False)
        return float(np.mean(np.abs(image - 1.0)))

    assert seen(windowed(unit, (lo, hi))) > 3 * seen(unit)


def test_an_image_of_96_pixels_or_more_carries_its_colour_bar():
    from cvr.legend import with_legend

    tf = TransferFunction.load("viridis")
    image = np.ones((128, 160, 3), np.float32)
    out = np.asarray(with_legend(image, tf, (280.5, 310.25, "theta (K)")))
    assert out.shape == (128, 160, 3)  # the image keeps its size
    row = out[128 - 20 + 3]  # the bar, from the window's low end to its high
    ends = (np.asarray(tf(np.array([0.0, 1.0]))[0]) * 255).round()
    assert np.abs(row[4].astype(int) - ends[0]).max() <= 2 and np.abs(row[155].astype(int) - ends[1]).max() <= 2
    assert not np.array_equal(out[-5], np.full_like(out[-5], 255))  # the values' text under it
    small = np.asarray(with_legend(np.ones((48, 48, 3), np.float32), tf, (0.0, 1.0, "x")))
    assert (small == 255).all()  # too small for a bar: left as rendered


def test_a_variables_window_sees_a_field_that_grows_over_the_run(tmp_path):
    """Noise alone at the first timestep, a solid phase at the last: the window spans the phase
    (fitted on the first timestep alone it would span the noise and burn the phase out)."""
    from cvr.transfer_function import fitted_window, variable_window
    from tests.conftest import sz3_store

    rng = np.random.default_rng(0)
    for t in range(3):
        field = 0.02 * rng.normal(size=(16, 20, 24))
        field[4:12, 5:15, 6:18] += t / 2  # grows from nothing
        np.save(tmp_path / f"s{t}.npy", field.astype(np.float32)[None])
    latent = sz3_store({"dataset": "grow", "results": str(tmp_path / "r"),
                        "input": {"glob": str(tmp_path / "s*.npy"), "axis_order": "vzyx"}}, target_ratio=8)  # fmt: skip
    store = LatentStore(latent, device="cpu")
    lo, hi = variable_window(store, 0)
    assert hi > 0.9 and lo < 0.1, (lo, hi)
    assert fitted_window(store.decode_volume(0, 0, "unit"))[1] < 0.2  # the first timestep's alone
    assert variable_window(store, 0, "range") == (0.0, 1.0)
