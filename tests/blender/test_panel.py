"""The panel's draw code, run against the real RNA: every property it shows exists on the data it
names and every button is a registered operator (a UI layout cannot be made headless, so the
layout calls are recorded and checked instead of drawn)."""

import bpy
import pytest

from blender_helpers import activate, bind, import_rig


class RecordingLayout:
    def __init__(self, log):
        self.log = log
        self.use_property_split = False
        self.active = self.enabled = True
        self.scale_y = 1.0

    def _child(self, *args, **kwargs):
        return RecordingLayout(self.log)

    column = row = box = _child

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, f"{type(data).__name__} has no '{name}'"
        self.log.append(("prop", name))

    def prop_search(self, data, name, search_data, search_name, **kwargs):
        assert name in data.bl_rna.properties
        assert search_name in search_data.bl_rna.properties
        self.log.append(("prop_search", name))

    def operator(self, idname, **kwargs):
        group, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, group), name), idname
        self.log.append(("operator", idname))
        return type("Props", (), {})()

    def label(self, text="", **kwargs):
        self.log.append(("label", text))

    def separator(self, **kwargs):
        pass


@pytest.mark.parametrize("mode", ["OBJECT", "EDIT"])
def test_panel_draws_every_setting_and_button(empty_scene, mode):
    obj, arm = import_rig("RiggedSimple")
    assert bind(obj, arm) == {"FINISHED"}
    obj.simplex_deform.hooks.add()
    obj.simplex_deform.pin_target = "OBJECT"
    activate(obj)
    if mode == "EDIT":
        bpy.ops.object.mode_set(mode="EDIT")
    log = []
    panel = bpy.types.SIMPLEX_PT_deform
    assert panel.poll(bpy.context)
    fake = type("PanelSelf", (), {"layout": RecordingLayout(log)})()
    panel.draw(fake, bpy.context)
    shown = {name for kind, name in log if kind in ("prop", "prop_search")}
    assert {"armature", "energy", "beta", "bone_follow", "bone_mode", "twist", "band", "limb_blend",
            "bend_stretch", "bend_volume", "force_3d",
            "pin_group", "pin_target", "pin_object", "delta", "group", "object"} <= shown
    buttons = {name for kind, name in log if kind == "operator"}
    assert {"simplex_deform.bind", "simplex_deform.unbind", "simplex_deform.segment",
            "simplex_deform.show_segments", "simplex_deform.bake",
            "simplex_deform.hook_add"} <= buttons
    if mode == "EDIT":
        assert {"simplex_deform.pin", "simplex_deform.assign_faces"} <= buttons
        bpy.ops.object.mode_set(mode="OBJECT")
    assert any(kind == "label" and text.startswith("Bound:") for kind, text in log)


def test_vertex_menus_offer_pin_and_unpin(extension):
    log = []
    fake = type("MenuSelf", (), {"layout": RecordingLayout(log)})()
    module = __import__(extension.__name__ + ".simplex_deform.blender.interface",
                        fromlist=["interface"])
    module.draw_vertex_menu(fake, bpy.context)
    assert [name for _, name in log] == ["simplex_deform.pin", "simplex_deform.unpin"]
    for menu in module.MENUS:
        assert module.draw_vertex_menu in getattr(bpy.types, menu)._dyn_ui_initialize()
