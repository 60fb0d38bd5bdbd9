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
