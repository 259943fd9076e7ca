import numpy as np
import pytest
from hypothesis import settings

# property tests draw the same examples on every run, so a CI result is reproducible
settings.register_profile("srfm", derandomize=True, deadline=None)
settings.load_profile("srfm")


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)
