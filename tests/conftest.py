"""Shared fixtures."""

import os
import sys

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


_exit_status = {}


def pytest_sessionfinish(session, exitstatus):
    _exit_status["code"] = int(exitstatus)


def pytest_unconfigure(config):
    """bpy 4.2 crashes (SIGSEGV) at interpreter exit once the extension was registered (see
    simplex_deform/__main__.py): leave with pytest's own exit code after its summary."""
    bpy = sys.modules.get("bpy")
    if bpy is not None and bpy.app.version < (4, 5, 0) and "code" in _exit_status:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_exit_status["code"])
