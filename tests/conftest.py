import numpy as np
import pytest
from hypothesis import settings

# property tests run the same examples every time (CI must not flake); `--hypothesis-seed N`
# or `--hypothesis-profile random` explores others
settings.register_profile("default", derandomize=True, deadline=None)
settings.register_profile("random", derandomize=False, deadline=None)
settings.load_profile("default")


def pytest_addoption(parser):
    parser.addoption("--seed", type=int, default=12345,
                     help="seed of the `rng` and `seed` fixtures: run the suite on other seeds with it")


@pytest.fixture
def seed(request) -> int:
    return int(request.config.getoption("--seed"))


@pytest.fixture
def rng(seed):
    return np.random.default_rng(seed)


@pytest.fixture(scope="session")
def spec():
    from nestedtag.pad import PadSpec

    return PadSpec.nested()
