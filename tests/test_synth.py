import itertools

import numpy as np
import pytest

from cvr.errors import CvrError
from cvr.synthetic import HydrationSeries, variable_names


@pytest.fixture(scope="module")
def series():
    return HydrationSeries(shape=(40, 40, 40), variables=5, timesteps=6, seed=11, voxel_size_um=2.0)


def test_same_seed_same_data_other_seed_other_data(series):
    again = HydrationSeries(shape=(40, 40, 40), variables=5, timesteps=6, seed=11, voxel_size_um=2.0)
    other = HydrationSeries(shape=(40, 40, 40), variables=5, timesteps=6, seed=12, voxel_size_um=2.0)
    assert np.array_equal(series.timestep(3), again.timestep(3))
    assert not np.array_equal(series.timestep(3), other.timestep(3))


def test_particles_are_parked_to_the_volume_fraction(series):
    c3s = series.timestep(0)[0]
    solid = float(np.mean(c3s > 0.5))
    assert 0.30 < solid < 0.45, solid


def test_particles_dissolve_while_product_grows(series):
    c3s = [float(series.timestep(i)[0].mean()) for i in range(series.t)]
    csh = [float(series.timestep(i)[1].mean()) for i in range(series.t)]
    assert all(a > b for a, b in itertools.pairwise(c3s))
    assert all(a < b for a, b in itertools.pairwise(csh))


def test_fields_correlate_with_the_phases(series):
    v = series.timestep(4)
    pore = 1 - v[0] - v[1]
    # aqueous calcium lives in the pore space
    assert np.corrcoef(v[3].ravel(), pore.ravel())[0, 1] > 0.5


def test_up_to_39_variables_with_names():
    s = HydrationSeries(shape=(16, 16, 16), variables=39, timesteps=2, seed=1, voxel_size_um=3.0)
    v = s.timestep(1)
    assert v.shape == (39, 16, 16, 16) and v.dtype == np.float32
    assert np.isfinite(v).all()
    assert len(set(variable_names(39))) == 39
    with pytest.raises(CvrError):
        HydrationSeries(variables=40)
