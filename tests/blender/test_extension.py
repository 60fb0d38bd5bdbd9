"""Registration, settings changes, rendering with `-a`, all through the installed extension."""

import addon_utils
import bpy
import numpy as np

from blender_helpers import bind, evaluated_positions, import_rig


def _handler_names():
    names = set()
    for attr in ("frame_change_post", "depsgraph_update_post", "load_post", "undo_post"):
        names |= {getattr(h, "__module__", "") for h in getattr(bpy.app.handlers, attr)}
    return {n for n in names if "simplex_deform" in n}


def test_unregister_leaves_nothing_and_register_again_works(extension):
    module = extension.__name__
    assert hasattr(bpy.types.Object, "simplex_deform") and _handler_names()
    assert hasattr(bpy.ops.simplex_deform, "bind")
    addon_utils.disable(module, default_set=True)
    try:
        assert not hasattr(bpy.types.Object, "simplex_deform")
        assert not _handler_names()
        assert not hasattr(bpy.types, "SIMPLEX_PT_deform")
        assert not hasattr(bpy.types, "SIMPLEX_OT_bind")
    finally:
        assert addon_utils.enable(module, default_set=True) is not None
    assert hasattr(bpy.types.Object, "simplex_deform") and _handler_names()
    # Enabling twice (a reload) does not double the handlers.
    addon_utils.enable(module, default_set=True)
    handlers = [h for h in bpy.app.handlers.frame_change_post
                if "simplex_deform" in getattr(h, "__module__", "")]
    assert len(handlers) == 1


def _state(extension):
    import importlib

    return importlib.import_module(extension.__name__ + ".simplex_deform.blender.registry")


def test_a_setting_change_refactorises_and_a_pose_change_only_resolves(empty_scene, extension):
    obj, arm = import_rig("RiggedSimple")
    assert bind(obj, arm) == {"FINISHED"}
    state = _state(extension)
    first = state.get(obj)
    bpy.context.scene.frame_set(20)
    assert state.get(obj) is first  # the pose changed: same factorisation
    posed = evaluated_positions(obj)
    obj.simplex_deform.limb_blend = 0.0  # the default band's width: limb radii
    bpy.context.view_layer.update()
    second = state.get(obj)
    assert second is not None and second is not first
    assert second.deformer.settings.joint_blend == 0.0
    assert np.abs(evaluated_positions(obj) - posed).max() > 1e-3


def test_rendering_an_animation_deforms_every_frame(empty_scene, tmp_path):
    obj, arm = import_rig("RiggedSimple")
    assert bind(obj, arm) == {"FINISHED"}
    scene = bpy.context.scene
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    cam.location = (0.0, -25.0, 0.0)
    cam.rotation_euler = (np.pi / 2, 0.0, 0.0)
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x = scene.render.resolution_y = 64
    scene.frame_start, scene.frame_end = 1, 3
    scene.frame_step = 9
    scene.render.filepath = str(tmp_path / "frame_")
    scene.render.image_settings.file_format = "PNG"
    bpy.ops.render.render(animation=True)
    frames = sorted(tmp_path.glob("frame_*.png"))
    assert [f.name for f in frames] == ["frame_0001.png"]
    scene.frame_end = 20
    bpy.ops.render.render(animation=True)
    frames = sorted(tmp_path.glob("frame_*.png"))
    assert len(frames) == 3
    pixels = []
    for f in frames:
        img = bpy.data.images.load(str(f))
        px = np.empty(len(img.pixels), dtype=np.float32)
        img.pixels.foreach_get(px)
        pixels.append(px)
    assert np.abs(pixels[0] - pixels[2]).max() > 0.1  # the pose shows in the pictures
    assert scene.render.use_lock_interface is False  # restored after rendering
    assert obj.simplex_deform.last_error == ""
