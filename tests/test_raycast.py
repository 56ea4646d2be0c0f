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


@pytest.mark.parametrize(("azimuth", "elevation", "fov"), [(0, 0, 30.0), (35, 25, 50.0), (120, -40, 20.0)])
def test_a_sphere_renders_as_a_disk_of_its_radius_in_perspective(azimuth, elevation, fov):
    n, radius, size = 41, 12.0, 121
    image = render(sphere(n, radius), SOLID, azimuth=azimuth, elevation=elevation, size=(size, size),
                   projection="perspective", fov=fov)  # fmt: skip
    red = (image[..., 0] > 0.5) & (image[..., 1] < 0.5)
    # the eye is where the box's bounding sphere (x 1.02) just fills the view
    distance = 0.5 * np.sqrt(3) * (n - 1) * 1.02 / np.sin(np.radians(fov) / 2)
    # the disk's radius in pixels is the tangent of the sphere's angular radius, asin(r / distance)
    pixels = np.sqrt(red.sum() / np.pi)
    measured = distance * np.sin(np.arctan(pixels / (size / 2) * np.tan(np.radians(fov) / 2)))
    assert measured == pytest.approx(radius + 0.5, abs=1.0)  # as orthographic: voxels a half past r
    ys, xs = np.nonzero(red)
    assert ys.mean() == pytest.approx((size - 1) / 2, abs=1.0)
    assert xs.mean() == pytest.approx((size - 1) / 2, abs=1.0)


def test_perspective_shows_the_inside_of_a_tube_seen_end_on():
    # a square tube along x seen end on: orthographic sees its walls edge on, perspective their insides
    n = 33
    cube = np.zeros((n, n, n), np.float32)
    cube[:, [0, -1], :] = 1
    cube[[0, -1], :, :] = 1
    ortho = render(cube, SOLID, azimuth=0, elevation=0, size=(99, 99))
    persp = render(cube, SOLID, azimuth=0, elevation=0, size=(99, 99), projection="perspective", fov=40)
    red_o = (ortho[..., 0] > 0.5) & (ortho[..., 1] < 0.5)
    red_p = (persp[..., 0] > 0.5) & (persp[..., 1] < 0.5)
    assert red_p.sum() > 3 * red_o.sum()


def test_a_zoom_of_two_doubles_the_disk():
    one = render(sphere(), SOLID, azimuth=10, elevation=5, size=(81, 81))
    two = render(sphere(), SOLID, azimuth=10, elevation=5, size=(81, 81), zoom=2.0)
    area = [((im[..., 0] > 0.5) & (im[..., 1] < 0.5)).sum() for im in (one, two)]
    assert np.sqrt(area[1] / area[0]) == pytest.approx(2.0, rel=0.05)


def test_a_wide_image_keeps_the_disk_round_and_centred():
    image = render(sphere(), SOLID, azimuth=0, elevation=0, size=(160, 80))
    assert image.shape == (80, 160, 3)
    red = (image[..., 0] > 0.5) & (image[..., 1] < 0.5)
    ys, xs = np.nonzero(red)
    assert (xs.max() - xs.min()) == pytest.approx(ys.max() - ys.min(), abs=1)
    assert xs.mean() == pytest.approx(79.5, abs=1.0)


def test_shading_darkens_the_rim_of_a_sphere_and_keeps_its_centre():
    flat = render(sphere(), SOLID, azimuth=0, elevation=0, size=(81, 81))
    lit = render(sphere(), SOLID, azimuth=0, elevation=0, size=(81, 81), shading=True)
    centre, rim_y = 40, 40
    red = (flat[..., 0] > 0.5) & (flat[..., 1] < 0.5)
    rim_x = np.nonzero(red[rim_y])[0].min() + 1
    assert lit[centre, centre, 0] == pytest.approx(1.0, abs=0.02)  # facing the light: ambient + diffuse = 1
    assert lit[rim_y, rim_x, 0] < 0.75 * flat[rim_y, rim_x, 0]  # grazing: darker
    assert np.array_equal(lit[0, 0], flat[0, 0])  # background untouched


def test_the_renderer_matches_a_plain_numpy_ray_march():
    """Independent check of sampling and compositing: one orthographic ray along x through a ramp."""
    ramp = np.broadcast_to(np.linspace(0, 1, 21, dtype=np.float32), (21, 21, 21)).copy()
    tf = TransferFunction.from_dict({"points": [
        {"intensity": 0, "color": [0, 0, 1], "opacity": 0.0},
        {"intensity": 255, "color": [1, 0, 0], "opacity": 0.2},
    ]})  # fmt: skip
    step = 0.5
    image = render(ramp, tf, azimuth=0, elevation=0, size=(1, 1), step=step, background=(0, 0, 0))
    # the ray starts on +x, 2 bounding-sphere radii from the centre, and looks along -x; its
    # samples are the planes k * step from its origin that lie inside the box (x in 0..20)
    ox = 10 + 2 * 0.5 * np.sqrt(3) * 20 * 1.02
    k = np.arange(np.ceil((ox - 20) / step), np.floor(ox / step) + 1)
    v = (ox - k * step) / 20
    rgb, a = tf(v)
    a = 1 - (1 - a) ** step
    before = np.cumprod(np.concatenate([[1.0], 1 - a[:-1]]))
    expected = (before[:, None] * a[:, None] * rgb).sum(0)
    np.testing.assert_allclose(image[0, 0], expected, atol=2e-3)
