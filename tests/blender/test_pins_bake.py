"""Pins, the β energy, control-vertex mode, baking and shape keys in Blender."""

import importlib

import addon_utils
import bpy
import numpy as np
import pytest

from blender_helpers import (
    activate,
    bind,
    blender_bone_maps,
    counting,
    cylinder_rig,
    evaluated_positions,
    import_rig,
    pin_in_edit_mode,
    rest_positions,
    snapshot,
    undo,
)


def _state(extension):
    return importlib.import_module(extension.__name__ + ".simplex_deform.blender.registry")


def _core_deformer(extension):
    return importlib.import_module(extension.__name__ + ".simplex_deform.core.deformer")


def _bend(arm, degrees):
    bone = arm.pose.bones["upper"]
    bone.rotation_mode = "XYZ"
    bone.rotation_euler = (np.radians(degrees), 0.0, 0.0)
    bpy.context.view_layer.update()


@pytest.mark.parametrize("target", ["BONE", "REST", "OBJECT"])
def test_pinned_vertices_sit_at_their_targets_on_every_frame(empty_scene, extension, target,
                                                             monkeypatch):
    cyl, arm = cylinder_rig()
    hook = bpy.data.objects.new("hook", None)
    bpy.context.scene.collection.objects.link(hook)
    s = cyl.simplex_deform
    s.pin_target = target
    s.pin_object = hook
    assert bind(cyl, arm) == {"FINISHED"}
    state = _state(extension)
    binds = counting(monkeypatch, _core_deformer(extension), "bind")
    pinned = pin_in_edit_mode(cyl, lambda p: (p[:, 2] > 1.55) & (p[:, 2] < 1.65))
    rest = rest_positions(cyl)
    bpy.context.view_layer.update()
    assert len(binds) == 1  # pinning re-factorised once
    for degrees, offset in ((30.0, (0.2, 0.0, 0.1)), (70.0, (-0.3, 0.4, 0.0))):
        hook.location = offset
        hook.rotation_euler = (0.0, 0.0, np.radians(degrees))
        _bend(arm, degrees)
        x = evaluated_positions(cyl)[pinned]
        if target == "BONE":
            maps = blender_bone_maps(cyl, arm, ["upper"])
            up = 0
            expected = rest[pinned] @ maps[up, :, :3].T + maps[up, :, 3]
        elif target == "REST":
            expected = rest[pinned]
        else:
            m = np.array(hook.matrix_world)
            expected = rest[pinned] @ m[:3, :3].T + m[:3, 3]
        assert np.abs(x - expected).max() < 1e-5
    assert len(binds) == 1  # frames only re-solve
    pin_in_edit_mode(cyl, lambda p: (p[:, 2] > 1.55) & (p[:, 2] < 1.65), pin=False)
    bpy.context.view_layer.update()
    assert len(binds) == 2
    assert len(state.get(cyl).deformer.fixed) <= 1  # only the anchor is left


def _stretch_pose(arm, amount):
    """Move the upper bone away from its parent: a translation the anchored energy loses."""
    bone = arm.pose.bones["upper"]
    bone.location = (0.0, amount, 0.0)  # along its own Y axis = world +Z
    bpy.context.view_layer.update()


def test_beta_follows_bone_translations_more_as_it_grows(empty_scene, extension):
    cyl, arm = cylinder_rig(connected=False)
    state = _state(extension)
    s = cyl.simplex_deform
    s.energy = "BETA"
    s.twist, s.joint_blend = False, 0.0
    assert bind(cyl, arm) == {"FINISHED"}
    assert len(state.get(cyl).deformer.fixed) == 0  # no anchor
    _stretch_pose(arm, 0.4)
    rest = rest_positions(cyl)
    top = rest[:, 2] > 1.5
    errors = []
    for beta in (0.01, 0.1, 1.0, 10.0, 100.0):
        activate(cyl)
        assert bpy.ops.simplex_deform.set_energy(energy="BETA", beta=beta) == {"FINISHED"}
        x = evaluated_positions(cyl)
        errors.append(float(np.abs(x[top, 2] - (rest[top, 2] + 0.4)).mean()))
    assert all(a > b for a, b in zip(errors, errors[1:], strict=False)), errors
    assert errors[-1] < 0.05 and errors[0] > 0.1


def test_control_vertex_mode_two_hooks_bend_a_bar(empty_scene):
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    bar = bpy.context.object
    bar.scale = (4.0, 0.5, 0.5)
    bpy.ops.object.transform_apply(scale=True)
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.subdivide(number_cuts=12)
    bpy.ops.object.mode_set(mode="OBJECT")
    left, right = (bpy.data.objects.new(n, None) for n in ("left", "right"))
    for hook in (left, right):
        bpy.context.scene.collection.objects.link(hook)
    s = bar.simplex_deform
    s.pin_group, s.pin_target, s.pin_object = "left", "OBJECT", left
    pin_in_edit_mode(bar, lambda p: p[:, 0] < -1.95)
    s.pin_group = "right"
    hook = s.hooks.add()
    hook.group, hook.object = "left", left
    pin_in_edit_mode(bar, lambda p: p[:, 0] > 1.95)
    s.pin_object = right
    assert bar.simplex_deform.armature is None
    assert bind(bar) == {"FINISHED"}
    rest = rest_positions(bar)
    right.location = (0.0, 0.0, 1.0)
    left.location = (0.0, 0.0, -0.2)
    bpy.context.view_layer.update()
    x = evaluated_positions(bar)
    dz = (x - rest)[:, 2]
    assert np.allclose(dz[rest[:, 0] > 1.95], 1.0, atol=1e-5)
    assert np.allclose(dz[rest[:, 0] < -1.95], -0.2, atol=1e-5)
    # Smooth in between: the mean lift of each slice rises monotonically from left to right.
    slices = np.round(rest[:, 0], 4)
    xs = np.unique(slices)
    lift = np.array([dz[slices == v].mean() for v in xs])
    assert (np.diff(lift) > -1e-6).all()
    assert -0.2 - 1e-6 <= lift.min() and lift.max() <= 1.0 + 1e-6


def test_bake_plays_back_without_the_extension(empty_scene, extension, tmp_path):
    obj, arm = import_rig("RiggedSimple")
    assert bind(obj, arm) == {"FINISHED"}
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 30
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    live = {}
    for f in range(1, 31):
        scene.frame_set(f)
        live[f] = evaluated_positions(obj)
    activate(obj)
    assert bpy.ops.simplex_deform.bake() == {"FINISHED"}
    assert (tmp_path / f"shot_{obj.name}.pc2").exists()  # named after the .blend and the mesh
    assert bpy.ops.simplex_deform.bake() == {"FINISHED"}  # again: replaced, not stacked
    assert [m.type for m in obj.modifiers].count("MESH_CACHE") == 1
    size = np.linalg.norm(np.ptp(rest_positions(obj), axis=0))
    addon_utils.disable(extension.__name__, default_set=True)
    try:
        for f in range(1, 31):
            scene.frame_set(f)
            assert np.abs(evaluated_positions(obj) - live[f]).max() < 1e-5 * size
    finally:
        addon_utils.enable(extension.__name__, default_set=True)


def test_undo_after_pin_and_after_bake(empty_scene, tmp_path):
    cyl, arm = cylinder_rig()
    assert bind(cyl, arm) == {"FINISHED"}
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "undo.blend"))
    name = cyl.name
    before = snapshot(cyl)
    bpy.ops.ed.undo_push(message="before pin")
    activate(cyl)
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.simplex_deform.pin("EXEC_DEFAULT", True)
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.ed.undo_push(message="after pin")
    assert "simplex_pins" in cyl.vertex_groups
    undo()  # leaves edit mode's step
    undo()
    cyl = bpy.data.objects[name]
    assert "simplex_pins" not in cyl.vertex_groups or not len(
        [v for v in cyl.data.vertices if v.groups])
    bpy.context.scene.frame_set(5)
    assert cyl.simplex_deform.last_error == ""
    bpy.ops.ed.undo_push(message="before bake")
    activate(cyl)
    assert bpy.ops.simplex_deform.bake("EXEC_DEFAULT", True) == {"FINISHED"}
    assert cyl.modifiers.get("Simplex Deform Cache") is not None
    undo()
    cyl = bpy.data.objects[name]
    assert cyl.modifiers.get("Simplex Deform Cache") is None
    assert not cyl.simplex_deform.baked
    bpy.context.scene.frame_set(6)
    assert cyl.simplex_deform.last_error == ""
    assert snapshot(cyl)[0] == before[0]


def test_shape_key_offsets_ride_with_their_bone(empty_scene):
    cyl, arm = cylinder_rig()
    cyl.shape_key_add(name="Basis")
    bump = cyl.shape_key_add(name="bump", from_mix=False)
    bump.value = 0.0
    rest = rest_positions(cyl)
    top = rest[:, 2] > 1.95
    for i in np.nonzero(top)[0]:
        bump.data[int(i)].co.z += 0.25
    assert bind(cyl, arm) == {"FINISHED"}
    _bend(arm, 90.0)
    plain = evaluated_positions(cyl)
    bump.value = 1.0
    bpy.context.view_layer.update()
    keyed = evaluated_positions(cyl)
    offset = (keyed - plain)[top]
    # Rotated by the upper bone's 90° about X: +Z becomes -Y.
    assert np.allclose(offset, [0.0, -0.25, 0.0], atol=1e-4)
    assert np.abs((keyed - plain)[~top]).max() < 1e-6


@pytest.mark.parametrize(("start", "end", "step"), [(5, 29, 3), (1, 30, 2), (2, 20, 1)])
def test_bake_with_a_frame_step_plays_the_baked_frames(empty_scene, tmp_path, start, end, step):
    """Issue 15 item 2: each baked frame plays back the pose solved for it."""
    obj, arm = import_rig("RiggedSimple")
    assert bind(obj, arm) == {"FINISHED"}
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end, scene.frame_step = start, end, step
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "step.blend"))
    frames = range(start, end + 1, step)
    live = {}
    for f in frames:
        scene.frame_set(f)
        live[f] = evaluated_positions(obj)
    activate(obj)
    assert bpy.ops.simplex_deform.bake() == {"FINISHED"}
    size = np.linalg.norm(np.ptp(rest_positions(obj), axis=0))
    errors = {}
    for f in frames:
        scene.frame_set(f)
        errors[f] = np.abs(evaluated_positions(obj) - live[f]).max() / size
    assert max(errors.values()) < 1e-5, errors
