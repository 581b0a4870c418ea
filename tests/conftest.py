"""Shared fixtures. Random test networks: ``fbslab.models.random_network``."""

import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(20221215)
