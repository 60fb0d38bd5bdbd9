"""Bad input: a clear message, and the mesh exactly as it was."""

import bmesh
import bpy
import numpy as np
import pytest

from blender_helpers import (
    activate,
    bind,
    cylinder_rig,
    evaluated_positions,
    import_rig,
    rest_positions,
    snapshot,
)


def _bend(arm, degrees=60.0):
    bone = arm.pose.bones["upper"]
    bone.rotation_mode = "XYZ"
    bone.rotation_euler = (np.radians(degrees), 0, 0)
    bpy.context.view_layer.update()


def _fails(obj, match):
    before = snapshot(obj)
    with pytest.raises(RuntimeError, match=match):
        bind(obj)
    assert snapshot(obj) == before
    assert not obj.simplex_deform.is_bound
    assert obj.simplex_deform.last_error


def test_ngon_mesh_on_a_blender_rig_binds_and_bends(empty_scene):
    cyl, arm = cylinder_rig()
    assert max(p.loop_total for p in cyl.data.polygons) == 16  # the caps are n-gons
    assert bind(cyl, arm) == {"FINISHED"}
    _bend(arm)
    moved = evaluated_positions(cyl) - rest_positions(cyl)
    top = rest_positions(cyl)[:, 2] > 1.9
    assert np.linalg.norm(moved[top], axis=1).min() > 0.5
    assert np.abs(moved[rest_positions(cyl)[:, 2] < 0.1]).max() < 0.01  # the base stays


def test_no_armature_and_no_pins(empty_scene):
    cyl, _ = cylinder_rig()
    _fails(cyl, "no armature set")


def test_armature_without_deform_bones(empty_scene):
    cyl, arm = cylinder_rig(deform=False)
    cyl.simplex_deform.armature = arm
    _fails(cyl, "has no deform bones")


def test_edit_mode(empty_scene):
    cyl, arm = cylinder_rig()
    cyl.simplex_deform.armature = arm
    activate(cyl)
    bpy.ops.object.mode_set(mode="EDIT")
    with pytest.raises(RuntimeError, match="Edit Mode"):
        bind(cyl)
    bpy.ops.object.mode_set(mode="OBJECT")
    assert not cyl.simplex_deform.is_bound


def test_loose_vertices_and_non_manifold_edges_still_bind(empty_scene):
    cyl, arm = cylinder_rig()
    bm = bmesh.new()
    bm.from_mesh(cyl.data)
    bm.verts.new((0.0, 0.0, 2.5))  # above the top, attached to nothing
    loose = len(bm.verts) - 1
    edge = next(e for e in bm.edges if all(v.co.z > 1.5 for v in e.verts) and
                len(e.link_faces) == 2)
    fin = bm.verts.new((0.0, 1.0, 1.7))
    bm.faces.new((edge.verts[0], edge.verts[1], fin))  # a third face on one edge
    bm.to_mesh(cyl.data)
    bm.free()
    assert bind(cyl, arm) == {"FINISHED"}
    _bend(arm, 45.0)
    moved = evaluated_positions(cyl) - rest_positions(cyl)
    assert np.linalg.norm(moved[loose]) > 0.3  # the loose vertex rides along
    assert np.isfinite(moved).all()


def test_topology_changed_after_bind_rebinds(empty_scene):
    cyl, arm = cylinder_rig()
    assert bind(cyl, arm) == {"FINISHED"}
    bm = bmesh.new()
    bm.from_mesh(cyl.data)
    bmesh.ops.delete(bm, geom=[f for f in bm.faces if f.calc_center_median().z > 1.95],
                     context="FACES_ONLY")
    bm.to_mesh(cyl.data)
    bm.free()
    cyl.data.update()
    _bend(arm)
    bpy.context.scene.frame_set(2)
    assert cyl.simplex_deform.last_error == ""
    posed = evaluated_positions(cyl)
    assert len(posed) == len(cyl.data.vertices)
    assert np.abs(posed - rest_positions(cyl)).max() > 0.5


def test_deleting_a_bound_bone_is_reported_and_shows_the_rest_mesh(empty_scene):
    cyl, arm = cylinder_rig()
    assert bind(cyl, arm) == {"FINISHED"}
    _bend(arm)
    assert np.abs(evaluated_positions(cyl) - rest_positions(cyl)).max() > 0.5
    activate(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    arm.data.edit_bones.remove(arm.data.edit_bones["upper"])
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.scene.frame_set(3)
    assert "'upper'" in cyl.simplex_deform.last_error
    assert np.allclose(evaluated_positions(cyl), rest_positions(cyl))


def test_missing_rig_file_path_is_an_error(empty_scene, tmp_path):
    with pytest.raises(RuntimeError):
        bpy.ops.import_scene.gltf(filepath=str(tmp_path / "missing.glb"))
    assert import_rig  # the real rigs load (used above)


@pytest.mark.parametrize("which", ["mesh", "armature"])
def test_an_object_scaled_to_zero_says_so(empty_scene, which):
    """Issue 15 item 6: no raw numpy message ("Singular matrix"): what is wrong, what to do."""
    cyl, arm = cylinder_rig()
    target = cyl if which == "mesh" else arm
    target.scale = (1.0, 1.0, 0.0)
    bpy.context.view_layer.update()
    cyl.simplex_deform.armature = arm
    _fails(cyl, f"{which} .* scaled to zero")
    assert "Singular" not in cyl.simplex_deform.last_error
    # Bound first, scaled afterwards: the frame reports it the same way.
    target.scale = (1.0, 1.0, 1.0)
    bpy.context.view_layer.update()
    assert bind(cyl, arm) == {"FINISHED"}
    target.scale = (1.0, 0.0, 1.0)
    bpy.context.view_layer.update()
    bpy.context.scene.frame_set(2)
    message = cyl.simplex_deform.last_error
    assert "scaled to zero" in message and "Singular" not in message, message
    assert "non-zero scale" in message


def test_a_nan_pose_is_reported_and_never_written(empty_scene):
    """A constraint or driver can make a bone's matrix NaN (Stretch To aimed at its own head).
    NaN passed every tolerance test of the rigid-motion reuse, so the frame wrote NaN
    positions, or kept the old ones, with no error; now the frame names the bone."""
    cyl, arm = cylinder_rig()
    assert bind(cyl, arm) == {"FINISHED"}
    _bend(arm)
    bpy.context.scene.frame_set(2)
    assert cyl.simplex_deform.last_error == ""
    arm.pose.bones["lower"].location = (float("nan"), 0.0, 0.0)
    bpy.context.view_layer.update()
    bpy.context.scene.frame_set(3)
    message = cyl.simplex_deform.last_error
    assert "NaN or infinite" in message and "'lower'" in message, message
    assert np.isfinite(evaluated_positions(cyl)).all()


def test_vertices_added_by_a_script_after_a_frame_rebind(empty_scene):
    """A script adds a vertex, then the pose changes and the frame moves on (no Edit Mode):
    the frame wrote the old count into the mesh and raised RuntimeError, on every later frame
    too; now it binds again."""
    cyl, arm = cylinder_rig()
    assert bind(cyl, arm) == {"FINISHED"}
    bm = bmesh.new()
    bm.from_mesh(cyl.data)
    bm.verts.new((0.0, 0.0, 5.0))
    bm.to_mesh(cyl.data)
    bm.free()
    cyl.data.update()
    bone = arm.pose.bones["upper"]
    bone.rotation_mode = "XYZ"
    bone.rotation_euler = (np.radians(60.0), 0, 0)
    bpy.context.scene.frame_set(2)
    assert cyl.simplex_deform.last_error == ""
    posed = evaluated_positions(cyl)
    assert len(posed) == len(cyl.data.vertices) and np.isfinite(posed).all()
    assert np.abs(posed - rest_positions(cyl)).max() > 0.5


def test_a_nan_vertex_is_a_clear_error(empty_scene):
    cyl, arm = cylinder_rig()
    cyl.data.vertices[0].co = (float("nan"), 0.0, 0.0)
    cyl.simplex_deform.armature = arm
    _fails(cyl, "NaN or infinite")


@pytest.mark.parametrize("kind", ["MIRROR", "ARRAY"])
def test_a_mirror_before_the_armature_modifier_says_to_apply_it(empty_scene, kind):
    """A half character mirrored live above its Armature modifier: Blender deforms the mirrored
    half by its own bones, the bind would make it repeat this half's pose (a cylinder's copy
    bent the other way, 1.2 of its 2.0 length off Blender's). Refused, naming the modifier;
    below the Armature modifier it copies the posed mesh in Blender too, and binds."""
    cyl, arm = cylinder_rig()
    cyl.modifiers.new("Armature", "ARMATURE").object = arm
    copies = cyl.modifiers.new("Copies", kind)
    cyl.modifiers.move(1, 0)
    cyl.simplex_deform.armature = arm
    _fails(cyl, "modifier 'Copies' before its Armature modifier.*Apply 'Copies'")
    cyl.modifiers.move(0, 1)
    assert [m.type for m in cyl.modifiers] == ["ARMATURE", kind] and copies.show_viewport
    assert bind(cyl) == {"FINISHED"}


def test_a_linked_duplicate_of_a_bound_mesh_says_to_make_it_single_user(empty_scene):
    """Two objects sharing one mesh: the posed positions live on the mesh data, so the second
    bind would make each show the other's pose (CesiumMan's linked duplicate on a second
    armature came out 13.9% of its size from Blender's result). Refused; the first stays as it
    was, and a copy with its own mesh binds."""
    cyl, arm = cylinder_rig()
    assert bind(cyl, arm) == {"FINISHED"}
    _bend(arm)
    posed = evaluated_positions(cyl)
    twin = cyl.copy()
    twin.simplex_deform.is_bound = False
    for mod in [m for m in twin.modifiers if m.type == "NODES"]:
        twin.modifiers.remove(mod)
    bpy.context.scene.collection.objects.link(twin)
    twin.location = (2.0, 0.0, 0.0)
    _fails(twin, "shares its mesh data 'Cylinder' with 'Cylinder', which is bound.*Make Single")
    bpy.context.view_layer.update()
    assert np.array_equal(evaluated_positions(cyl), posed)
    twin.data = cyl.data.copy()
    assert bind(twin) == {"FINISHED"}


@pytest.mark.parametrize("setting", ["vertex_group", "envelopes"])
def test_armature_modifier_settings_bind_does_not_read_are_named(extension, empty_scene,
                                                                 setting):
    """The Armature modifier limited to a vertex group, or using bone envelopes: Blender's own
    result differs from the bound one (the cylinder's unmasked part 0.37 of its 2.0 length off
    it), so the bind's line says what it did not read."""
    import importlib

    actions = importlib.import_module(extension.__name__ + ".simplex_deform.blender.actions")
    cyl, arm = cylinder_rig()
    mod = cyl.modifiers.new("Rig", "ARMATURE")
    mod.object = arm
    if setting == "vertex_group":
        cyl.vertex_groups.new(name="Tip")
        mod.vertex_group, mod.invert_vertex_group = "Tip", True
        expected = "'Rig' limits the armature to vertex group 'Tip' (inverted), which bind"
    else:
        mod.use_bone_envelopes = True
        expected = "'Rig' uses bone envelopes, which bind does not read"
    cyl.simplex_deform.armature = arm
    summary = actions.bind(cyl)
    assert len(summary.unread) == 1 and expected in summary.unread[0]
    assert expected in summary.line()
    plain = cylinder_rig()[0]
    plain.simplex_deform.armature = arm
    assert actions.bind(plain).unread == []


def _linked_into_a_new_file(path):
    """Save the scene as `path`, then link its Cylinder and Rig into an empty file."""
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(path, link=True) as (_, linked):
        linked.objects = ["Cylinder", "Rig"]
    for obj in linked.objects:
        bpy.context.scene.collection.objects.link(obj)
    return bpy.data.objects["Cylinder"], bpy.data.objects["Rig"]


@pytest.mark.parametrize("how", ["linked", "override"])
def test_a_mesh_from_a_library_says_to_make_it_local(empty_scene, tmp_path, how):
    """Linked from another file, or a library override of it: its mesh cannot take the owners
    and positions a bind stores (before: an error about the owner array, or a Python
    traceback from the override's bone table). A clear message, nothing changed."""
    cylinder_rig()
    cyl, arm = _linked_into_a_new_file(str(tmp_path / "library.blend"))
    if how == "override":
        arm = arm.override_create(remap_local_usages=True)
        cyl = cyl.override_create(remap_local_usages=True)
        cyl.simplex_deform.armature = arm
    match = "is linked from '.*library.blend'" if how == "linked" else "is a library override"
    with pytest.raises(RuntimeError, match=f"'Cylinder': the object {match}.*Make Local"):
        bind(cyl)
    assert not cyl.simplex_deform.is_bound
    assert not any(m.type == "NODES" for m in cyl.modifiers)


def test_a_bound_mesh_linked_into_another_file_plays_its_rig_and_says_why(empty_scene,
                                                                         tmp_path):
    """Bound in its own file, linked into a shot: its posed positions cannot be written there,
    so it plays Blender's Armature modifier (saved on) and names the way to play ours."""
    cyl, arm = cylinder_rig()
    for name, low in (("lower", True), ("upper", False)):
        group = cyl.vertex_groups.new(name=name)
        group.add([v.index for v in cyl.data.vertices if (v.co.z < 1.0) == low], 1.0, "REPLACE")
    cyl.modifiers.new("Armature", "ARMATURE").object = arm
    assert bind(cyl, arm) == {"FINISHED"}
    cyl, _ = _linked_into_a_new_file(str(tmp_path / "character.blend"))
    bpy.context.scene.frame_set(2)
    assert "plays its rig's own Armature modifier here" in cyl.simplex_deform.last_error
    assert "Make the object and its mesh local" in cyl.simplex_deform.last_error
    assert [(m.type, m.show_viewport) for m in cyl.modifiers][0] == ("ARMATURE", True)
