import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def spec():
    from nestedtag.pad import PadSpec

    return PadSpec.nested()
