"""Reading vertex-group weights: the bulk read (through a temporary Geometry Nodes evaluation)
gives exactly what the per-vertex loop gives, and leaves nothing behind."""

import bpy
import numpy as np

from blender_helpers import import_rig


def test_bulk_weights_equal_the_loop_and_leave_nothing(empty_scene, monkeypatch):
    from simplex_deform.blender import mesh_io

    obj, _ = import_rig("CesiumMan")
    names = ["not a group"] + [g.name for g in obj.vertex_groups][::-1]
    before = (len(bpy.data.scenes), len(bpy.data.objects), len(bpy.data.node_groups),
              obj.data.users)
    loop = mesh_io.vertex_group_weights(obj, names, bulk=False)
    monkeypatch.setattr(mesh_io, "BULK_WEIGHTS_MIN_VERTICES", 0)
    calls = []
    original = mesh_io._weights_by_nodes
    monkeypatch.setattr(mesh_io, "_weights_by_nodes",
                        lambda *a: calls.append(1) or original(*a))
    bulk = mesh_io.vertex_group_weights(obj, names)
    assert calls, "the bulk read did not run"
    assert bulk.dtype == loop.dtype and np.array_equal(bulk, loop)
    assert (loop[:, 1:] > 0).any() and not loop[:, 0].any()
    after = (len(bpy.data.scenes), len(bpy.data.objects), len(bpy.data.node_groups),
             obj.data.users)
    assert after == before
    assert bpy.context.scene == empty_scene
