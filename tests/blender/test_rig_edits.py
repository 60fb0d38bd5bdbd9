"""The binding against Blender's own Armature modifier with hard weights on moved, rotated and
scaled objects; rest-pose edits and faces added after bind (issue: Reliability, 4, 5 and 9)."""

import bmesh
import bpy
import numpy as np
import pytest

from blender_helpers import activate, bind, cylinder_rig, evaluated_positions, rest_positions


def _two_blocks(arm):
    """Two separate boxes, each weighted entirely to one bone (rigid pieces), skinned to arm."""
    bm = bmesh.new()
    for z, size in ((0.5, 0.4), (1.5, 0.3)):
        piece = bmesh.ops.create_cube(bm, size=size)
        bmesh.ops.translate(bm, vec=(0.1, 0.0, z), verts=piece["verts"])
    mesh = bpy.data.meshes.new("Blocks")
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new("Blocks", mesh)
    bpy.context.scene.collection.objects.link(obj)
    lower, upper = obj.vertex_groups.new(name="lower"), obj.vertex_groups.new(name="upper")
    for v in mesh.vertices:
        (lower if v.co.z < 1.0 else upper).add([v.index], 1.0, "REPLACE")
    obj.modifiers.new("Armature", "ARMATURE").object = arm
    return obj


def _pose(arm, degrees):
    for name, axis in (("lower", (0.3, 0.0, 0.2)), ("upper", (1.0, 0.4, 0.0))):
        pb = arm.pose.bones[name]
        pb.rotation_mode = "XYZ"
        pb.rotation_euler = np.radians(degrees) * np.array(axis)
    arm.pose.bones["lower"].location = (0.2, 0.1, -0.3)
    bpy.context.view_layer.update()


@pytest.mark.parametrize("parented", [False, True])
def test_rigid_pieces_equal_blenders_armature_modifier_on_moved_objects(empty_scene, parented):
    _, arm = cylinder_rig(connected=False)
    arm.location, arm.rotation_euler, arm.scale = (1.0, -2.0, 0.5), (0.3, 0.0, 0.7), (1.5,) * 3
    obj = _two_blocks(arm)
    obj.location, obj.rotation_euler, obj.scale = (-0.5, 0.3, 2.0), (0.0, 0.9, -0.4), (0.7,) * 3
    if parented:
        obj.parent = arm
    bpy.context.view_layer.update()
    reference = obj.copy()
    reference.data = obj.data.copy()
    bpy.context.scene.collection.objects.link(reference)
    assert bind(obj, arm) == {"FINISHED"}
    size = np.linalg.norm(np.ptp(rest_positions(obj), axis=0))
    for degrees in (0.0, 35.0, 80.0):
        _pose(arm, degrees)
        ours, blender = evaluated_positions(obj), evaluated_positions(reference)
        assert np.abs(blender - rest_positions(obj)).max() > 0.05 * size
        assert np.abs(ours - blender).max() < 1e-6 * size


def test_a_rest_pose_edit_of_the_armature_rebinds(empty_scene):
    cyl, arm = cylinder_rig()
    assert bind(cyl, arm) == {"FINISHED"}
    activate(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    arm.data.edit_bones["lower"].tail = (0.0, 0.0, 1.3)  # the joint moves, upper's head too
    bpy.ops.object.mode_set(mode="OBJECT")
    pb = arm.pose.bones["upper"]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.9, 0.0, 0.0)
    bpy.context.view_layer.update()
    after_edit = evaluated_positions(cyl)
    fresh = cyl.copy()
    fresh.data = cyl.data.copy()
    bpy.context.scene.collection.objects.link(fresh)
    fresh.simplex_deform.is_bound = False
    for mod in list(fresh.modifiers):
        if mod.type == "NODES":
            fresh.modifiers.remove(mod)
    assert bind(fresh, arm) == {"FINISHED"}
    assert cyl.simplex_deform.last_error == ""
    assert np.abs(after_edit - evaluated_positions(fresh)).max() < 1e-5


def test_a_face_added_after_bind_takes_its_neighbours_owner(empty_scene):
    cyl, arm = cylinder_rig()
    assert bind(cyl, arm) == {"FINISHED"}
    activate(cyl)
    bpy.ops.object.mode_set(mode="EDIT")
    bm = bmesh.from_edit_mesh(cyl.data)
    bm.verts.ensure_lookup_table()
    top = sorted((v for v in bm.verts if abs(v.co.z - 1.8) < 1e-4), key=lambda v: v.co.y)[:2]
    middle = (top[0].co + top[1].co) / 2
    new = bm.verts.new((middle.x * 1.3, middle.y * 1.3, 1.8))  # a fin outside the surface
    bm.faces.new((top[0], top[1], new))
    bmesh.update_edit_mesh(cyl.data)
    bpy.ops.object.mode_set(mode="OBJECT")
    pb = arm.pose.bones["upper"]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.8, 0.0, 0.0)
    bpy.context.view_layer.update()
    assert cyl.simplex_deform.last_error == ""
    owner = np.empty(len(cyl.data.polygons), dtype=np.int32)
    cyl.data.attributes["simplex_bone"].data.foreach_get("value", owner)
    table = [b.name for b in cyl.simplex_deform.bones]
    assert table[owner[-1]] == "upper"
    # Its new vertex moves with the upper bone, as the vertices around it do.
    moved = evaluated_positions(cyl)[-1] - rest_positions(cyl)[-1]
    assert np.linalg.norm(moved) > 0.2


def _bend_upper(arm, angle=0.9):
    pb = arm.pose.bones[[b.name for b in arm.data.bones][1]]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (angle, 0.0, 0.0)
    bpy.context.view_layer.update()


def test_a_renamed_bone_keeps_its_faces(empty_scene, tmp_path):
    """Renaming a bound bone (Blender renames its vertex groups too) leaves the deformation as
    it was: the owner table follows the bone by its rest head and tail, on the next frame and
    after saving and opening the file. Before, the mesh fell back to its rest shape."""
    cyl, arm = cylinder_rig()
    assert bind(cyl, arm) == {"FINISHED"}
    _bend_upper(arm)
    before = evaluated_positions(cyl)
    assert np.abs(before - rest_positions(cyl)).max() > 0.5
    arm.data.bones["upper"].name = "forearm"
    bpy.context.scene.frame_set(2)
    assert cyl.simplex_deform.last_error == ""
    assert [b.name for b in cyl.simplex_deform.bones] == ["lower", "forearm"]
    assert np.abs(evaluated_positions(cyl) - before).max() < 1e-6
    path = str(tmp_path / "renamed.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    cyl, arm = bpy.data.objects["Cylinder"], bpy.data.objects["Rig"]
    arm.data.bones["forearm"].name = "upper.001"  # a second rename, in the opened file
    bpy.context.scene.frame_set(3)
    assert cyl.simplex_deform.last_error == ""
    assert np.abs(evaluated_positions(cyl) - before).max() < 1e-6


def test_a_deleted_bone_and_a_new_one_in_its_place_is_not_a_rename(empty_scene):
    """Only a bone standing where the stored one stood is taken for it: a new bone elsewhere
    is not, and the error says what to do."""
    cyl, arm = cylinder_rig()
    assert bind(cyl, arm) == {"FINISHED"}
    activate(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    arm.data.edit_bones.remove(arm.data.edit_bones["upper"])
    other = arm.data.edit_bones.new("other")
    other.head, other.tail = (0.0, 0.0, 1.0), (0.0, 0.5, 2.0)
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.scene.frame_set(2)
    assert "'upper'" in cyl.simplex_deform.last_error
    assert "Segment" in cyl.simplex_deform.last_error
