import numpy as np
import pytest

from cvr.errors import CvrError
from cvr.raycast import render
from cvr.transfer_function import TransferFunction

SOLID = TransferFunction.from_dict({"points": [
    {"intensity": 0, "color": [0, 0, 0], "opacity": 0.0},
    {"intensity": 127, "color": [0, 0, 0], "opacity": 0.0},
    {"intensity": 128, "color": [1, 0, 0], "opacity": 1.0},
    {"intensity": 255, "color": [1, 0, 0], "opacity": 1.0},
]})  # fmt: skip


def sphere(n=41, radius=12.0):
    z, y, x = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    c = (n - 1) / 2
    return (np.sqrt((x - c) ** 2 + (y - c) ** 2 + (z - c) ** 2) <= radius).astype(np.float32)


@pytest.mark.parametrize(("azimuth", "elevation"), [(0, 0), (35, 25), (90, -60)])
def test_a_sphere_renders_as_a_disk_of_its_radius(azimuth, elevation):
    n, radius, size = 41, 12.0, 121
    image = render(sphere(n, radius), SOLID, azimuth=azimuth, elevation=elevation,
                   size=(size, size), background=(1, 1, 1))  # fmt: skip
    red = (image[..., 0] > 0.5) & (image[..., 1] < 0.5)
    # the image spans the bounding sphere of the box: half-diagonal * 1.02 per half-width
    half_width_world = 0.5 * np.sqrt(3) * (n - 1) * 1.02
    pixel = 2 * half_width_world / size
    measured = np.sqrt(red.sum() / np.pi) * pixel
    assert measured == pytest.approx(radius + 0.5, abs=1.0)
    ys, xs = np.nonzero(red)
    assert ys.mean() == pytest.approx((size - 1) / 2, abs=1.0)
    assert xs.mean() == pytest.approx((size - 1) / 2, abs=1.0)


def test_zero_opacity_gives_the_background_exactly():
    tf = TransferFunction.from_dict(
        {
            "points": [
                {"intensity": 0, "color": [1, 0, 0], "opacity": 0},
                {"intensity": 255, "color": [0, 1, 0], "opacity": 0},
            ]
        }
    )
    background = (0.2, 0.4, 0.6)
    image = render(sphere(), tf, size=(32, 24), background=background)
    assert image.shape == (24, 32, 3)
    assert np.array_equal(image, np.broadcast_to(np.array(background), image.shape))


def test_transfer_function_interpolates_exactly():
    tf = TransferFunction.from_dict({"points": [
        {"intensity": 255, "color": "#ffffff", "opacity": 1.0},
        {"intensity": 0, "color": [0, 0, 0], "opacity": 0.0},
        {"intensity": 51, "color": [1, 0, 0], "opacity": 0.5},
    ]})  # fmt: skip
    rgb, alpha = tf(np.array([0.0, 0.1, 0.2, 0.6, 1.0, 1.5]))
    # 0.1 -> 25.5 (half way to the red point), 0.6 -> 153 (half way from red to white)
    assert np.allclose(rgb, [[0, 0, 0], [0.5, 0, 0], [1, 0, 0], [1, 0.5, 0.5], [1, 1, 1], [1, 1, 1]])
    assert np.allclose(alpha, [0, 0.25, 0.5, 0.75, 1, 1])


@pytest.mark.parametrize(
    ("points", "message"),
    [
        ([], "non-empty"),
        ([{"intensity": 300, "color": [0, 0, 0], "opacity": 0}], "0-255"),
        ([{"intensity": 3, "color": [0, 0, 2], "opacity": 0}], "colour"),
        ([{"intensity": 3, "color": "#12", "opacity": 0}], "colour"),
        ([{"intensity": 3, "color": [0, 0, 0], "opacity": -1}], "opacity"),
        ([{"intensity": 3, "color": [0, 0, 0]}], "needs"),
        ([{"intensity": 3, "color": [0, 0, 0], "opacity": 0}] * 2, "share"),
    ],
)
def test_bad_transfer_functions(points, message):
    with pytest.raises(CvrError, match=message):
        TransferFunction.from_dict({"points": points}, "tf.json")


def test_anisotropic_spacing_stretches_the_image():
    vol = sphere(21, 8.0)
    tall = render(vol, SOLID, spacing=(3.0, 1.0, 1.0), azimuth=0, elevation=0, size=(80, 80))
    red = (tall[..., 0] > 0.5) & (tall[..., 1] < 0.5)
    rows = np.nonzero(red.any(axis=1))[0]
    cols = np.nonzero(red.any(axis=0))[0]
    assert (rows.max() - rows.min()) > 2.5 * (cols.max() - cols.min())
