"""Helpers for the Blender tests (need the bpy module)."""

import pathlib

import bpy
import numpy as np

DATA = pathlib.Path(__file__).resolve().parent / "data"


def import_rig(name):
    """Import a glTF rig; returns (skinned mesh object, armature object)."""
    bpy.ops.import_scene.gltf(filepath=str(DATA / f"{name}.glb"))
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    mesh = max((o for o in bpy.data.objects if o.type == "MESH"),
               key=lambda o: len(o.vertex_groups))
    return mesh, arm


def activate(obj):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)


def evaluated_positions(obj):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = obj.evaluated_get(depsgraph).data
    co = np.empty(3 * len(mesh.vertices), dtype=np.float64)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def rest_positions(obj):
    co = np.empty(3 * len(obj.data.vertices), dtype=np.float64)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def undo():
    """Undo one step (the bpy module has one window; undo needs it in the context)."""
    with bpy.context.temp_override(window=bpy.context.window_manager.windows[0]):
        bpy.ops.ed.undo()


def bind(obj, armature=None, push_undo=False):
    if armature is not None:
        obj.simplex_deform.armature = armature
    activate(obj)
    if push_undo:
        return bpy.ops.simplex_deform.bind("EXEC_DEFAULT", True)
    return bpy.ops.simplex_deform.bind()


def snapshot(obj):
    """Everything unbind must restore: positions, topology, attributes, modifiers."""
    mesh = obj.data
    attrs = {}
    for a in mesh.attributes:
        if a.data_type == "STRING":
            continue
        key = "vector" if a.data_type in ("FLOAT_VECTOR", "FLOAT2") else \
            "color" if a.data_type in ("FLOAT_COLOR", "BYTE_COLOR") else "value"
        first = getattr(a.data[0], key) if len(a.data) else 0
        width = len(first) if hasattr(first, "__len__") else 1
        if a.data_type == "FLOAT4X4":
            width = 16
        buf = np.zeros(len(a.data) * width, dtype=bool if a.data_type == "BOOLEAN" else float)
        a.data.foreach_get(key, buf)
        attrs[(a.name, a.domain, a.data_type)] = buf.tobytes()
    mods = [(m.name, m.type, m.show_viewport, m.show_render) for m in obj.modifiers]
    return rest_positions(obj).tobytes(), attrs, mods, len(mesh.polygons), len(mesh.loops)
