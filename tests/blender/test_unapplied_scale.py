"""An object's unapplied non-uniform scale changes nothing: a mesh whose local coordinates are
scaled by 1/s under an object scale s has the same shape in the world, and deforms the same
(core.binding.SolveSpace). Before, it was solved in its squeezed local space, where the bones'
turns are not rotations: CesiumMan under (1, 2, 0.5) came out 3.1% of its size (median) from
Blender's result, against 0.7% unscaled."""

import bpy
import numpy as np
import pytest

from blender_helpers import bind, cylinder_rig, evaluated_positions, import_rig, rest_positions


def _world(obj, local):
    m = np.array(obj.matrix_world)
    return local @ m[:3, :3].T + m[:3, 3]


def _shape_key_and_hook(obj, empty, offset_world, pinned):
    """A shape key moving the pinned vertices by offset_world (in the world), at 0.7, and those
    vertices pinned to `empty`."""
    obj.shape_key_add(name="Basis")
    key = obj.shape_key_add(name="Lift")
    linear = np.array(obj.matrix_world)[:3, :3]
    rest = rest_positions(obj)
    moved = rest.copy()
    moved[pinned] += np.linalg.solve(linear, offset_world)
    key.data.foreach_set("co", moved.ravel())
    key.value = 0.7
    group = obj.vertex_groups.new(name="Hooked")
    group.add(pinned.tolist(), 1.0, "REPLACE")
    s = obj.simplex_deform
    s.pin_group, s.pin_target, s.pin_object = "Hooked", "OBJECT", empty


@pytest.mark.parametrize("scale", [(1.0, 2.0, 0.5), (-1.0, 2.0, 1.0)])
def test_an_unapplied_non_uniform_scale_deforms_the_same(empty_scene, scale):
    obj, arm = import_rig("CesiumMan")
    twin = obj.copy()
    twin.data = obj.data.copy()
    bpy.context.scene.collection.objects.link(twin)
    twin.data.vertices.foreach_set("co", (rest_positions(obj) / np.array(scale)).ravel())
    twin.scale = scale
    bpy.context.view_layer.update()
    size = np.linalg.norm(np.ptp(_world(obj, rest_positions(obj)), axis=0))
    assert np.abs(_world(twin, rest_positions(twin)) - _world(obj, rest_positions(obj))).max() \
        < 1e-6 * size  # the same shape in the world
    empty = bpy.data.objects.new("Hook", None)
    bpy.context.scene.collection.objects.link(empty)
    top = _world(obj, rest_positions(obj))
    pinned = np.nonzero(top[:, 2] > top[:, 2].max() - 0.02 * size)[0]  # the top of the head
    for o in (obj, twin):
        _shape_key_and_hook(o, empty, np.array([0.0, 0.0, 0.01]) * size, pinned)
        assert bind(o, arm) == {"FINISHED"}, o.simplex_deform.last_error
    scene = bpy.context.scene
    for frame, lift in ((5, 0.0), (20, 0.05), (35, 0.1)):
        empty.location = (0.0, 0.0, lift * size)
        scene.frame_set(frame)
        ours = _world(obj, evaluated_positions(obj))
        scaled = _world(twin, evaluated_positions(twin))
        assert np.abs(ours - _world(obj, rest_positions(obj))).max() > 0.02 * size  # it moves
        assert np.abs(scaled - ours).max() < 1e-5 * size, np.abs(scaled - ours).max() / size


def test_segmentation_without_weights_ignores_an_unapplied_scale(empty_scene):
    """Owners from the geometry alone (no vertex groups) are found where the bones are, with
    lengths as the world has them: the same faces for the same shape."""
    cyl, arm = cylinder_rig()
    twin = cyl.copy()
    twin.data = cyl.data.copy()
    bpy.context.scene.collection.objects.link(twin)
    scale = np.array([3.0, 1.0, 0.4])
    twin.data.vertices.foreach_set("co", (rest_positions(cyl) / scale).ravel())
    twin.scale = scale
    bpy.context.view_layer.update()
    for o in (cyl, twin):
        assert bind(o, arm) == {"FINISHED"}, o.simplex_deform.last_error
    owners = []
    for o in (cyl, twin):
        owner = np.empty(len(o.data.polygons), dtype=np.int32)
        o.data.attributes["simplex_bone"].data.foreach_get("value", owner)
        owners.append(owner)
    assert len(np.unique(owners[0])) == 2
    assert np.array_equal(owners[0], owners[1])
    pb = arm.pose.bones["upper"]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.9, 0.0, 0.3)
    bpy.context.view_layer.update()
    size = np.linalg.norm(np.ptp(_world(cyl, rest_positions(cyl)), axis=0))
    ours, scaled = _world(cyl, evaluated_positions(cyl)), _world(twin, evaluated_positions(twin))
    assert np.abs(ours - _world(cyl, rest_positions(cyl))).max() > 0.1 * size
    assert np.abs(scaled - ours).max() < 1e-5 * size
