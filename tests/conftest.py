import numpy as np
import pytest

from data_synth import dataset
from data_synth.navigation import OccupancyGrid
from data_synth.scene import generate_scene


@pytest.fixture(scope="session")
def debug_dataset_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "debug"
    dataset.build(out, "debug", seed=0, workers=1, progress=False)
    return out


@pytest.fixture(scope="session")
def debug_dataset(debug_dataset_dir):
    return dataset.load(debug_dataset_dir)


@pytest.fixture(scope="session")
def scene():
    return generate_scene(3, seed=0)


@pytest.fixture(scope="session")
def grid(scene):
    return OccupancyGrid(scene)


@pytest.fixture
def rng():
    return np.random.default_rng(123)
