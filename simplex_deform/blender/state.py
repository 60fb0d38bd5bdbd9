"""Bound meshes in memory (DESIGN.md §2): bind, solve a frame, unbind.

A binding (the factorisation, Φ, index maps) lives only in memory, keyed by the object's name and
guarded by a fingerprint of everything it depends on. It is rebuilt lazily after a file load,
an undo or a change, and never used stale: objects are looked up again on every call.
"""

import hashlib
import time
from dataclasses import dataclass

import numpy as np

from ..core import skeleton as skel
from ..core.deformer import PIN_FOLLOWS_BONE, bind
from ..core.errors import SimplexDeformError
from ..core.mesh import is_planar_xy
from . import meshdata, output, ownership, rig, scene_data


class BindError(SimplexDeformError):
    """The object cannot be bound as it is; the message says why and what to do."""


@dataclass
class Binding:
    deformer: object
    weld_index: np.ndarray
    bone_names: list
    armature: str | None
    pin_object: str | None
    pin_target: str
    bone_mode: str
    fingerprint: str
    n_vertices: int
    n_polygons: int


_BINDINGS = {}  # object name -> Binding


def clear():
    _BINDINGS.clear()


def binding(obj):
    return _BINDINGS.get(obj.name_full)


def forget(obj_name):
    _BINDINGS.pop(obj_name, None)


def _pin_members(obj):
    settings = obj.simplex_deform
    return meshdata.vertex_group_members(obj, settings.pin_group) if settings.pin_group else \
        np.zeros(0, dtype=np.int64)


def fingerprint(obj):
    """Hash of what a bind depends on: topology, rest shape, ownership, rig rest pose, settings,
    pins."""
    s = obj.simplex_deform
    h = hashlib.blake2b(digest_size=16)
    mesh = obj.data
    h.update(meshdata.rest_vertices(mesh).tobytes())
    for a in meshdata.polygons(mesh):
        h.update(a.tobytes())
    owner = meshdata.read_face_int(mesh, ownership.OWNER)
    h.update(b"" if owner is None else owner.tobytes())
    h.update("\t".join(ownership.bone_table(obj)).encode())
    arm = s.armature
    if arm is not None:
        names, parents = rig.deform_bones(arm)
        heads, tails = rig.rest_joints(arm, names)
        h.update(("\t".join(names) + arm.name).encode())
        h.update(heads.tobytes() + tails.tobytes() + parents.tobytes())
    h.update(repr((s.energy, round(s.beta, 12), s.bone_mode, s.twist, round(s.joint_blend, 12),
                   s.force_3d, s.pin_group, s.pin_target,
                   s.pin_object.name if s.pin_object else "")).encode())
    h.update(_pin_members(obj).tobytes())
    return h.hexdigest()


def check_bindable(obj):
    if obj is None or obj.type != "MESH":
        raise BindError("select a mesh object to bind")
    if obj.mode == "EDIT":
        raise BindError(f"'{obj.name}' is in Edit Mode: leave Edit Mode to bind")
    if len(obj.data.polygons) == 0:
        raise BindError(f"'{obj.name}' has no faces to deform")


def bind_object(obj, progress=None):
    """Bind (segmenting first when the mesh has no ownership); returns the BindReport."""
    say = progress or (lambda fraction, text: None)
    check_bindable(obj)
    s = obj.simplex_deform
    arm = s.armature
    pins = _pin_members(obj)
    if arm is None and not (len(pins) and s.pin_target == "OBJECT" and s.pin_object):
        raise BindError(
            f"'{obj.name}' has no armature set: choose an armature, or pin vertices "
            f"(group '{s.pin_group}') to a target object"
        )
    say(0.0, "reading the mesh")
    arrays = scene_data.mesh_arrays(obj)
    names, rig_arrays = [], None
    if arm is not None:
        rig_arrays = scene_data.rig_arrays(obj, arm, points=arrays.vertices)
        names = rig_arrays.names
        if not names:
            raise BindError(f"armature '{arm.name}' has no deform bones (enable Deform on the "
                            "bones that should move the mesh)")
        if not ownership.has_ownership(obj):
            say(0.05, "segmenting")
            ownership.segment_object(obj, arm, delta=s.delta, arrays=arrays, rig=rig_arrays)
            s.bind_added_ownership = True
        owner = ownership.owners_for(obj, names)
    else:
        owner = np.full(len(obj.data.polygons), -1, dtype=np.int64)
    pin_index = np.unique(arrays.weld_index[pins]) if len(pins) else np.zeros(0, np.int64)
    external = 0
    if s.pin_target == "BONE" or not len(pin_index):
        pin_driver = np.full(len(pin_index), PIN_FOLLOWS_BONE)
    else:
        if s.pin_target == "OBJECT" and s.pin_object is None:
            raise BindError("Pin Target is Object, but no pin object is set")
        pin_driver = np.zeros(len(pin_index), dtype=np.int64)
        external = 1
    dim = 3 if s.force_3d or not is_planar_xy(arrays.vertices) else 2
    say(0.1, "factorising")
    t0 = time.perf_counter()
    deformer = bind(
        arrays.vertices, arrays.polygons, owner,
        rig_arrays.skeleton if rig_arrays is not None else None,
        energy=s.energy.lower(), beta=s.beta, pins=pin_index, pin_drivers=pin_driver,
        external_drivers=external, twist=s.twist, joint_blend=s.joint_blend, dim=dim,
        phi_dtype="float32",  # the output attribute is float32 (DESIGN.md §2)
        progress=lambda f, text: say(0.1 + 0.85 * f, text),
    )
    seconds = time.perf_counter() - t0
    _BINDINGS[obj.name_full] = Binding(
        deformer=deformer, weld_index=arrays.weld_index, bone_names=names,
        armature=arm.name if arm else None,
        pin_object=s.pin_object.name if (external and s.pin_target == "OBJECT") else None,
        pin_target=s.pin_target, bone_mode=s.bone_mode, fingerprint=fingerprint(obj),
        n_vertices=len(obj.data.vertices), n_polygons=len(obj.data.polygons),
    )
    if external and s.pin_target == "OBJECT":
        s.pin_object_rest = [x for row in np.array(s.pin_object.matrix_world) for x in row]
    s.is_bound = True
    s.status_faces = len(obj.data.polygons)
    s.status_bones = len(names)
    s.bind_seconds = seconds
    s.last_error = ""
    say(1.0, "bound")
    return deformer.report


def _evaluated(obj, depsgraph):
    """The object as `depsgraph` evaluated it (a render evaluates its own copies and does not
    write the pose back to the original objects)."""
    return obj.evaluated_get(depsgraph) if depsgraph is not None else obj


def bone_transforms(obj, b, depsgraph=None):
    """(B, 3, 4) bone maps in the mesh's local space for the current pose."""
    import bpy

    arm = bpy.data.objects.get(b.armature)
    if arm is None or arm.type != "ARMATURE":
        raise BindError(f"the armature '{b.armature}' this mesh was bound to is gone")
    pose_bones = arm.pose.bones
    missing = [n for n in b.bone_names if n not in pose_bones]
    if missing:
        raise BindError(f"bone '{missing[0]}' of armature '{arm.name}' was renamed or deleted: "
                        "rename it back, or bind again")
    arm = _evaluated(arm, depsgraph)
    to_mesh = skel.space_map(*rig.world_matrices(_evaluated(obj, depsgraph), arm))
    maps = skel.blender_transforms(rig.pose_matrices(arm, b.bone_names),
                                   rig.rest_matrices(arm, b.bone_names), to_mesh)
    if b.bone_mode == "SEGMENT":
        sk = b.deformer.skeleton
        heads = np.einsum("bij,bj->bi", maps[:, :, :3], sk.heads) + maps[:, :, 3]
        tails = np.einsum("bij,bj->bi", maps[:, :, :3], sk.tails) + maps[:, :, 3]
        maps = skel.segment_transforms(sk, heads, tails, stretch=True)
    return maps


def external_transforms(obj, b, depsgraph=None):
    """(1, 3, 4) pin-target map in the mesh's local space, or None."""
    if not b.deformer.external_drivers:
        return None
    if b.pin_target == "REST":
        return skel.identity_transforms(1)
    import bpy

    target = bpy.data.objects.get(b.pin_object or "")
    if target is None:
        raise BindError(f"the pin object '{b.pin_object}' is gone: set Pin Object and bind again")
    rest = np.array(obj.simplex_deform.pin_object_rest, dtype=np.float64).reshape(4, 4)
    return skel.object_motion(np.array(_evaluated(obj, depsgraph).matrix_world), rest,
                              np.array(_evaluated(target, depsgraph).matrix_world))[None]


def solve_object(obj, depsgraph=None):
    """Deform one bound object for the current pose and write the output. Returns seconds.
    Binds first when there is no binding in memory (after load or undo) or the topology changed."""
    if obj.mode == "EDIT":
        return 0.0
    b = binding(obj)
    if b is None or len(obj.data.vertices) != b.n_vertices or \
            len(obj.data.polygons) != b.n_polygons:
        bind_object(obj)
        b = binding(obj)
    t0 = time.perf_counter()
    bones = bone_transforms(obj, b, depsgraph) if b.armature else None
    x = b.deformer.deform(bones, external_transforms(obj, b, depsgraph))
    output.write_positions(obj.data, x[b.weld_index])
    seconds = time.perf_counter() - t0
    obj.simplex_deform.frame_ms = 1e3 * seconds
    return seconds


def is_stale(obj):
    """True when what the binding depends on changed (checked after edits, not per frame)."""
    b = binding(obj)
    return b is None or fingerprint(obj) != b.fingerprint


def unbind_object(obj):
    """Remove everything bind added; turn the Armature modifiers it disabled back on."""
    s = obj.simplex_deform
    output.remove_output(obj)
    for name in filter(None, s.disabled_modifiers.split("\t")):
        mod = obj.modifiers.get(name)
        if mod is not None:
            mod.show_viewport = True
            mod.show_render = True
    s.disabled_modifiers = ""
    if s.bind_added_ownership:
        for attr_name in (ownership.OWNER,):
            attr = obj.data.attributes.get(attr_name)
            if attr is not None:
                obj.data.attributes.remove(attr)
        s.bones.clear()
        s.bind_added_ownership = False
    s.is_bound = False
    s.status_faces = s.status_bones = 0
    s.bind_seconds = s.frame_ms = 0.0
    s.last_error = ""
    forget(obj.name_full)


def disable_armature_modifiers(obj):
    """Turn off Armature modifiers using the bound armature; remember them for unbind."""
    s = obj.simplex_deform
    names = []
    for mod in obj.modifiers:
        if mod.type == "ARMATURE" and mod.object is not None and mod.object == s.armature and \
                (mod.show_viewport or mod.show_render):
            mod.show_viewport = False
            mod.show_render = False
            names.append(mod.name)
    previous = [n for n in s.disabled_modifiers.split("\t") if n]
    s.disabled_modifiers = "\t".join(previous + [n for n in names if n not in previous])
