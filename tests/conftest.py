"""Shared fixtures."""

import numpy as np
import pytest

from simplex_deform.core import shapes


@pytest.fixture
def rng():
    return np.random.default_rng(7)


@pytest.fixture(scope="session")
def two_bone_tube():
    """A capped tube of radius 0.25 along z in [0, 2], two bones meeting at z = 1."""
    vertices, triangles = shapes.tube(rings=41, sides=24)
    skeleton = shapes.chain_skeleton(2)
    owner = shapes.nearest_bone_owner(vertices, triangles, skeleton)
    return vertices, triangles, skeleton, owner
