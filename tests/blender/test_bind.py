"""Bind and live deformation on real rigs (DESIGN.md §2), through the installed extension."""

import bpy
import numpy as np
import pytest

from blender_helpers import (
    activate,
    bind,
    blender_bone_maps,
    cylinder_rig,
    evaluated_positions,
    import_rig,
    rest_positions,
    snapshot,
    undo,
)


def _deform_module(extension):
    import importlib

    return importlib.import_module(extension.__name__ + ".simplex_deform.blender.registry")


def _face_centroids(obj, positions):
    mesh = obj.data
    totals = np.array([p.loop_total for p in mesh.polygons])
    corners = np.array([lv.vertex_index for lv in mesh.loops])
    face = np.repeat(np.arange(len(totals)), totals)
    sums = np.zeros((len(totals), 3))
    np.add.at(sums, face, positions[corners])
    return sums / totals[:, None]


@pytest.mark.parametrize("rig", ["RiggedFigure", "CesiumMan"])
def test_bound_rig_follows_its_skeleton_and_survives_save_and_reload(empty_scene, extension,
                                                                     rig, tmp_path):
    obj, arm = import_rig(rig)
    before = snapshot(obj)
    assert bind(obj, arm) == {"FINISHED"}
    armature_mods = [m for m in obj.modifiers if m.type == "ARMATURE"]
    assert armature_mods and not any(m.show_viewport or m.show_render for m in armature_mods)
    registry = _deform_module(extension)
    binding = registry.get(obj)
    rest = rest_positions(obj)
    size = np.linalg.norm(np.ptp(rest, axis=0))
    frame = 12
    bpy.context.scene.frame_set(frame)
    posed = evaluated_positions(obj)
    assert np.abs(posed - rest).max() > 0.05 * size
    # Each bone's faces sit near where that bone's own transform puts them.
    maps = blender_bone_maps(obj, arm, binding.bone_names)
    owners = np.empty(len(obj.data.polygons), dtype=np.int32)
    obj.data.attributes["simplex_bone"].data.foreach_get("value", owners)
    table = [b.name for b in obj.simplex_deform.bones]
    index = [binding.bone_names.index(table[o]) for o in owners]
    c_rest = _face_centroids(obj, rest)
    c_posed = _face_centroids(obj, posed)
    m = maps[index]
    expected = np.einsum("fij,fj->fi", m[:, :, :3], c_rest) + m[:, :, 3]
    error = np.linalg.norm(c_posed - expected, axis=1) / size
    assert np.median(error) < 0.02 and np.percentile(error, 95) < 0.08
    # Save, reopen, frame_set: the same result.
    path = str(tmp_path / f"{rig}.blend")
    name = obj.name
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects[name]
    assert obj.simplex_deform.is_bound
    bpy.context.scene.frame_set(1)
    bpy.context.scene.frame_set(frame)
    assert np.array_equal(evaluated_positions(obj), posed)
    # Unbind restores the mesh exactly.
    activate(obj)
    assert bpy.ops.simplex_deform.unbind() == {"FINISHED"}
    assert snapshot(obj) == before
    s = obj.simplex_deform  # and the owners bind added are gone with their table and source
    assert not len(s.bones) and s.owners_source == ""


def test_several_meshes_follow_one_armature(empty_scene):
    obj, arm = import_rig("RiggedSimple")
    twin = obj.copy()
    twin.data = obj.data.copy()
    bpy.context.scene.collection.objects.link(twin)
    assert bind(obj, arm) == {"FINISHED"} and bind(twin, arm) == {"FINISHED"}
    bpy.context.scene.frame_set(20)
    a, b = evaluated_positions(obj), evaluated_positions(twin)
    assert np.abs(a - rest_positions(obj)).max() > 0.5
    # Equal to float32 output: each bind times its own per-frame path (Φ in float32 or the
    # float64 solve) and keeps the faster, so the twins may take different ones.
    size = np.linalg.norm(np.ptp(rest_positions(obj), axis=0))
    assert np.abs(a - b).max() < 1e-6 * size


def test_bind_takes_the_armature_of_the_mesh_s_armature_modifier(empty_scene):
    """An imported mesh keeps its Armature modifier: Bind with no armature chosen uses that
    modifier's armature (the panel's field is filled in), and the mesh follows it."""
    obj, arm = import_rig("RiggedSimple")
    assert obj.simplex_deform.armature is None
    assert bind(obj) == {"FINISHED"}
    assert obj.simplex_deform.armature == arm
    bpy.context.scene.frame_set(20)
    assert np.abs(evaluated_positions(obj) - rest_positions(obj)).max() > 0.5


def test_posing_a_bone_updates_the_mesh_live(empty_scene):
    obj, arm = import_rig("RiggedSimple")
    assert bind(obj, arm) == {"FINISHED"}
    before = evaluated_positions(obj)
    bone = arm.pose.bones[-1]
    bone.rotation_mode = "XYZ"
    bone.rotation_euler = (0.8, 0.0, 0.0)
    bpy.context.view_layer.update()
    assert np.abs(evaluated_positions(obj) - before).max() > 0.5


def _grid_with_armature(flat=True):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=20, y_subdivisions=8, size=2.0)
    plane = bpy.context.object
    plane.scale = (2.0, 0.5, 1.0)
    bpy.ops.object.transform_apply(scale=True)
    if not flat:
        plane.data.vertices[0].co.z += 0.3
    arm_data = bpy.data.armatures.new("Arm2D")
    arm = bpy.data.objects.new("Arm2D", arm_data)
    bpy.context.scene.collection.objects.link(arm)
    activate(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    a = arm_data.edit_bones.new("a")
    a.head, a.tail = (-2.0, 0, 0), (0.0, 0, 0)
    b = arm_data.edit_bones.new("b")
    b.head, b.tail, b.parent, b.use_connect = (0.0, 0, 0), (2.0, 0, 0), a, True
    bpy.ops.object.mode_set(mode="OBJECT")
    return plane, arm


def test_a_flat_mesh_uses_2d_simplices_unless_forced(empty_scene, extension):
    plane, arm = _grid_with_armature()
    registry = _deform_module(extension)
    assert bind(plane, arm) == {"FINISHED"}
    assert registry.get(plane).deformer.dim == 2
    arm.pose.bones["b"].rotation_mode = "XYZ"
    arm.pose.bones["b"].rotation_euler = (0.0, 0.0, 0.6)  # in the plane
    bpy.context.view_layer.update()
    posed = evaluated_positions(plane)
    assert np.abs(posed[:, 2]).max() < 1e-6 and np.abs(posed - rest_positions(plane)).max() > 0.3
    plane.simplex_deform.force_3d = True
    assert bind(plane) == {"FINISHED"}
    assert registry.get(plane).deformer.dim == 3


def test_undo_after_bind_restores_the_previous_state(empty_scene):
    obj, arm = import_rig("RiggedSimple")
    obj.simplex_deform.armature = arm
    activate(obj)
    before = snapshot(obj)
    bpy.ops.ed.undo_push(message="before bind")
    assert bind(obj, push_undo=True) == {"FINISHED"}
    assert obj.simplex_deform.is_bound
    name = obj.name
    undo()
    obj = bpy.data.objects[name]
    assert not obj.simplex_deform.is_bound
    assert snapshot(obj) == before
    bpy.context.scene.frame_set(10)
    assert obj.simplex_deform.last_error == ""


def test_exports_carry_the_deformation(empty_scene, tmp_path):
    obj, arm = import_rig("RiggedSimple")
    assert bind(obj, arm) == {"FINISHED"}
    bpy.context.scene.frame_set(20)
    posed = evaluated_positions(obj)
    activate(obj)
    path = tmp_path / "posed.obj"
    bpy.ops.wm.obj_export(filepath=str(path), export_selected_objects=True,
                          apply_modifiers=True, export_uv=False, export_normals=False,
                          export_materials=False, forward_axis="Y", up_axis="Z")
    exported = np.array([[float(x) for x in line.split()[1:4]]
                         for line in path.read_text().splitlines() if line.startswith("v ")])
    world = np.array(obj.matrix_world)
    expected = posed @ world[:3, :3].T + world[:3, 3]
    assert len(exported) == len(expected)
    assert np.abs(exported - expected).max() < 1e-4
    assert np.abs(exported - (rest_positions(obj) @ world[:3, :3].T + world[:3, 3])).max() > 0.5


def _control_bones(arm):
    """Give cylinder_rig's armature the structure of a rig generated by Rigify: a non-deform
    root, and each deform bone under a non-deform ORG bone standing where it stands; the upper
    DEF bone hangs from the upper ORG bone, which hangs from the lower ORG bone."""
    activate(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    bones = arm.data.edit_bones
    root = bones.new("root")
    root.head, root.tail, root.use_deform = (0, -1, 0), (0, -0.5, 0), False
    org = {}
    for name in ("lower", "upper"):
        deform = bones[name]
        org[name] = bones.new("ORG-" + name)
        org[name].head, org[name].tail = deform.head.copy(), deform.tail.copy()
        org[name].use_deform = False
        deform.name = "DEF-" + name
    org["lower"].parent = root
    org["upper"].parent = org["lower"]
    bones["DEF-lower"].parent = org["lower"]
    bones["DEF-upper"].use_connect = False
    bones["DEF-upper"].parent = org["upper"]
    bpy.ops.object.mode_set(mode="OBJECT")


def test_deform_bones_hanging_from_control_bones_keep_their_joint(empty_scene, extension):
    """A deform bone whose parent does not deform takes as its parent the deform bone standing
    where one of its ancestors stands (Rigify's DEF-thigh hangs from ORG-spine, which DEF-spine
    copies): the joint is there, and the mesh bends as on the plain chain."""
    from importlib import import_module

    armature_io = import_module(extension.__name__ + ".simplex_deform.blender.armature_io")
    results = []
    for controls in (False, True):
        cyl, arm = cylinder_rig(connected=False)
        if controls:
            _control_bones(arm)
            names, parents = armature_io.deform_bones(arm)
            assert dict(zip(names, parents.tolist(), strict=True)) == \
                {"DEF-lower": -1, "DEF-upper": names.index("DEF-lower")}
        assert bind(cyl, arm) == {"FINISHED"}
        bent = arm.pose.bones["ORG-upper" if controls else "upper"]
        bent.rotation_mode = "XYZ"
        bent.rotation_euler = (np.radians(90), 0.0, 0.0)
        bpy.context.view_layer.update()
        results.append(evaluated_positions(cyl))
    plain, controlled = results
    assert np.abs(plain - rest_positions(cyl)).max() > 0.5  # it bends
    assert np.abs(controlled - plain).max() < 1e-5


def test_unbind_unsets_the_armature_bind_took_from_the_modifier(empty_scene):
    """Bind takes the armature of the mesh's Armature modifier when none is set; unbind leaves
    it unset again (nothing of the bind stays behind), an armature the user chose stays."""
    obj, arm = import_rig("RiggedSimple")
    assert obj.simplex_deform.armature is None
    activate(obj)
    assert bpy.ops.simplex_deform.bind() == {"FINISHED"}
    assert obj.simplex_deform.armature == arm
    assert bpy.ops.simplex_deform.unbind() == {"FINISHED"}
    assert obj.simplex_deform.armature is None
    assert bind(obj, arm) == {"FINISHED"}  # chosen by the user
    assert bpy.ops.simplex_deform.unbind() == {"FINISHED"}
    assert obj.simplex_deform.armature == arm


def test_a_failed_bind_leaves_the_armature_unset(empty_scene):
    obj, arm = import_rig("RiggedSimple")
    for bone in arm.data.bones:
        bone.use_deform = False  # bind fails: no deform bones
    activate(obj)
    with pytest.raises(RuntimeError, match="no deform bones"):
        bpy.ops.simplex_deform.bind()
    assert obj.simplex_deform.armature is None


def test_bone_follow_pulls_the_skin_onto_its_bones_and_survives_save_and_reload(
        empty_scene, extension, tmp_path):
    """The Joint Follow and Bone Follow settings rebind with their terms (slabs at the joints,
    core/joint_follow.py; a translation weight per face, deformer.follow_weights) and each
    brings each bone's faces nearer the bone's own placement than the bands alone (CesiumMan's
    walk, frame 12: 2.1% of its size; the defaults' Joint Follow 0.3, 0.9%; Bone Follow 30,
    which turns Joint Follow off, 0.85%); both are kept in the file."""
    obj, arm = import_rig("CesiumMan")
    assert bind(obj, arm) == {"FINISHED"}
    registry = _deform_module(extension)
    rest = rest_positions(obj)
    size = np.linalg.norm(np.ptp(rest, axis=0))
    frame = 12
    table = [b.name for b in obj.simplex_deform.bones]
    owners = np.empty(len(obj.data.polygons), dtype=np.int32)
    obj.data.attributes["simplex_bone"].data.foreach_get("value", owners)

    def off_bones():
        bpy.context.scene.frame_set(frame)
        binding = registry.get(obj)
        maps = blender_bone_maps(obj, arm, binding.bone_names)
        m = maps[[binding.bone_names.index(table[o]) for o in owners]]
        c_rest = _face_centroids(obj, rest)
        expected = np.einsum("fij,fj->fi", m[:, :, :3], c_rest) + m[:, :, 3]
        posed = evaluated_positions(obj)
        return np.linalg.norm(_face_centroids(obj, posed) - expected, axis=1).mean() / size, \
            posed

    defaults, _ = off_bones()
    first = registry.get(obj)
    obj.simplex_deform.joint_follow = 0.0
    bpy.context.view_layer.update()
    assert registry.get(obj) is not first  # rebound
    before, _ = off_bones()
    assert defaults < 0.6 * before, (defaults, before)
    obj.simplex_deform.joint_follow = 0.5  # left on: Bone Follow turns it off
    obj.simplex_deform.bone_follow = 30.0
    bpy.context.view_layer.update()
    after, posed = off_bones()
    assert after < 0.8 * before, (before, after)
    path = str(tmp_path / "follow.blend")
    name = obj.name
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects[name]
    assert obj.simplex_deform.bone_follow == 30.0
    assert obj.simplex_deform.joint_follow == 0.5
    bpy.context.scene.frame_set(1)
    bpy.context.scene.frame_set(frame)
    assert np.abs(evaluated_positions(obj) - posed).max() < 1e-6 * size
