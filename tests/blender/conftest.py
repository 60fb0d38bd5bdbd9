"""Blender tests: the extension installed the real way (an extensions repository whose directory
holds this working tree, enabled as bl_ext.<repo>.simplex_deform), on real glTF rigs."""

import os
import pathlib
import tempfile

import pytest

bpy = pytest.importorskip("bpy")

import addon_utils  # noqa: E402  (ships with bpy)

ROOT = pathlib.Path(__file__).resolve().parents[2]
REPO = "simplex_dev"
MODULE = f"bl_ext.{REPO}.simplex_deform"


@pytest.fixture(scope="session")
def extension():
    """Install this working tree as an extension and enable it; returns the module."""
    bpy.ops.wm.read_homefile(use_empty=True)
    directory = tempfile.mkdtemp(prefix="simplex_ext_")
    os.symlink(ROOT, os.path.join(directory, "simplex_deform"))
    prefs = bpy.context.preferences
    repo = prefs.extensions.repos.new(name=REPO, module=REPO, custom_directory=directory,
                                      source="USER")
    module = addon_utils.enable(MODULE, default_set=True, handle_error=None)
    assert module is not None, "the extension did not enable"
    yield module
    addon_utils.disable(MODULE, default_set=True)
    prefs.extensions.repos.remove(repo)


@pytest.fixture
def empty_scene(extension):
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene
