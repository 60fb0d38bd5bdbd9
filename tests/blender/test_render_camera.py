"""The command line's automatic camera and frame range (issue 15 item 8)."""

from importlib import import_module

import bpy
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

from blender_helpers import DATA


def _modules(extension):
    base = extension.__name__ + ".simplex_deform.blender."
    return import_module(base + "commands"), import_module(base + "render")


def overshoot(scene, camera, objects, frames):
    """How far (in picture widths / heights) the furthest vertex falls outside the picture."""
    worst = 0.0
    for frame in frames:
        scene.frame_set(frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for obj in objects:
            ev = obj.evaluated_get(depsgraph)
            world = ev.matrix_world
            for v in ev.data.vertices:
                x, y, _ = world_to_camera_view(scene, camera, world @ Vector(v.co))
                worst = max(worst, -x, x - 1.0, -y, y - 1.0)
    return worst


def test_the_automatic_camera_frames_the_whole_character_over_the_shot(empty_scene, extension):
    commands, render = _modules(extension)
    obj, arm = commands.import_skinned(str(DATA / "CesiumMan.glb"))
    commands.bind_meshes([obj], arm, {}, say=lambda text: None)
    scene = bpy.context.scene
    start, end = commands.shot_range([obj], scene)
    assert (start, end) == tuple(int(f) for f in arm.animation_data.action.frame_range)
    plain = bpy.data.objects.new("prop", bpy.data.meshes.new("prop"))  # an unbound mesh too
    plain.data.from_pydata([(0.0, 0.6, 0.0), (0.2, 0.6, 0.0), (0.0, 0.6, 0.2)], [], [(0, 1, 2)])
    scene.collection.objects.link(plain)
    render.workbench(scene, resolution=(640, 480))
    meshes = render.visible_meshes(scene)
    assert set(meshes) == {obj, plain}
    camera = render.frame_shot(scene, meshes, range(start, end + 1), direction=(0.6, 1.0, -0.35))
    frames = range(start, end + 1, max(1, (end - start) // 12))
    assert overshoot(scene, camera, meshes, frames) <= 0.0
    # ... and does not leave the character tiny: some vertex comes within 10% of an edge.
    scene.frame_set(start)
    assert overshoot(scene, camera, meshes, [start]) > -0.1


def test_meshes_in_a_collection_hidden_from_renders_are_not_framed(empty_scene, extension):
    """The glTF importer puts its bone display shapes (CesiumMan's Icosphere, 2 units across
    against the man's 1.5) in a collection hidden from renders: the camera frames what
    renders, not them."""
    commands, render = _modules(extension)
    commands.load(str(DATA / "CesiumMan.glb"))
    scene = bpy.context.scene
    shape = bpy.data.objects["Icosphere"]
    assert not shape.hide_render and all(c.hide_render for c in shape.users_collection)
    assert [o.name for o in render.visible_meshes(scene)] == ["Cesium_Man"]
    shape.users_collection[0].hide_render = False
    assert {o.name for o in render.visible_meshes(scene)} == {"Cesium_Man", "Icosphere"}


def test_render_defaults_to_the_action_and_warns_outside_a_bake(empty_scene, extension, tmp_path):
    commands, _ = _modules(extension)
    obj, arm = commands.import_skinned(str(DATA / "RiggedSimple.glb"))
    commands.bind_meshes([obj], arm, {}, say=lambda text: None)
    scene = bpy.context.scene
    action = arm.animation_data.action
    assert commands.shot_range([obj], scene) == tuple(int(f) for f in action.frame_range)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    commands.bake_file("1:8", say=lambda text: None)
    warnings = []
    commands.render_file("9:9", str(tmp_path / "frames"), say=lambda text: None,
                         warn=warnings.append)
    assert len(warnings) == 1 and "baked for frames 1..8" in warnings[0], warnings
    assert "--frames 1:9" in warnings[0]
    warnings.clear()
    commands.render_file("2:3", str(tmp_path / "frames"), say=lambda text: None,
                         warn=warnings.append)
    assert warnings == []
