"""Helpers for the Blender tests (need the bpy module)."""

import pathlib

import bmesh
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


def blender_bone_maps(obj, arm, names):
    """(B, 3, 4) each bone's rest-to-pose map in obj's local space, straight from Blender's own
    matrices (mathutils), independent of the extension's code."""
    to_mesh = obj.matrix_world.inverted() @ arm.matrix_world
    maps = []
    for name in names:
        d = arm.pose.bones[name].matrix @ arm.data.bones[name].matrix_local.inverted()
        maps.append(np.array(to_mesh @ d @ to_mesh.inverted())[:3])
    return np.array(maps)


def counting(monkeypatch, module, name):
    """Wrap module.name to count its calls; returns the list that grows by one per call."""
    calls = []
    original = getattr(module, name)

    def wrapper(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapper)
    return calls


def pin_in_edit_mode(obj, predicate, pin=True):
    """Select the vertices whose rest position satisfies `predicate`, then Pin / Unpin."""
    activate(obj)
    rest = rest_positions(obj)
    chosen = np.nonzero(predicate(rest))[0]
    bpy.ops.object.mode_set(mode="EDIT")
    bm = bmesh.from_edit_mesh(obj.data)
    for v in bm.verts:
        v.select = v.index in set(chosen.tolist())
    bm.select_flush_mode()
    bmesh.update_edit_mesh(obj.data)
    result = bpy.ops.simplex_deform.pin() if pin else bpy.ops.simplex_deform.unpin()
    bpy.ops.object.mode_set(mode="OBJECT")
    assert result == {"FINISHED"}
    return chosen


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


def cylinder_rig(deform=True, connected=True):
    """A Blender-built rig: a cylinder with n-gon caps, two bones along it (the upper one
    connected to the lower unless `connected` is False, so that it can be moved)."""
    mesh = bpy.data.meshes.new("Cylinder")
    bm = bmesh.new()
    bmesh.ops.create_cone(bm, cap_ends=True, segments=16, radius1=0.3, radius2=0.3, depth=2.0)
    bmesh.ops.translate(bm, vec=(0, 0, 1), verts=bm.verts)
    for z in np.arange(0.2, 1.9, 0.2):  # rings along the side; the caps stay 16-gons
        geom = bm.verts[:] + bm.edges[:] + bm.faces[:]
        bmesh.ops.bisect_plane(bm, geom=geom, plane_co=(0, 0, z), plane_no=(0, 0, 1))
    bm.to_mesh(mesh)
    bm.free()
    cyl = bpy.data.objects.new("Cylinder", mesh)
    bpy.context.scene.collection.objects.link(cyl)
    data = bpy.data.armatures.new("Rig")
    arm = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(arm)
    activate(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    lower = data.edit_bones.new("lower")
    lower.head, lower.tail = (0, 0, 0), (0, 0, 1)
    upper = data.edit_bones.new("upper")
    upper.head, upper.tail, upper.parent = (0, 0, 1), (0, 0, 2), lower
    upper.use_connect = connected
    lower.use_deform = upper.use_deform = deform
    bpy.ops.object.mode_set(mode="OBJECT")
    return cyl, arm
