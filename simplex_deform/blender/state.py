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
from . import meshdata, output, ownership, rig, scene_data, shape_keys


class BindError(SimplexDeformError):
    """The object cannot be bound as it is; the message says why and what to do."""


@dataclass
class Binding:
    deformer: object
    weld_index: np.ndarray
    bone_names: list
    armature: str | None
    externals: list  # per external driver: ('REST' | 'OBJECT', object name, rest world matrix)
    bone_mode: str
    fingerprint: str
    n_vertices: int
    n_polygons: int
    shape_keys: object = None  # shapes.ShapeKeys, or None
    vertex_bone: np.ndarray | None = None  # per original vertex, the bone carrying its offset
    last_inputs: bytes | None = None  # hash of the last solve's inputs (pose, pins, keys)


_BINDINGS = {}  # object name -> Binding


def clear():
    _BINDINGS.clear()


def binding(obj):
    return _BINDINGS.get(obj.name_full)


def forget(obj_name):
    _BINDINGS.pop(obj_name, None)


@dataclass
class PinSet:
    group: str
    target: str  # 'BONE', 'REST' or 'OBJECT'
    target_object: object  # bpy Object or None
    holder: object  # the PropertyGroup whose rest matrix this set records


def pin_sets(obj):
    """The main pin group and the hooks, in order (a vertex in several belongs to the first)."""
    s = obj.simplex_deform
    sets = [PinSet(s.pin_group, s.pin_target, s.pin_object, s)] if s.pin_group else []
    sets += [PinSet(h.group, "OBJECT", h.object, h) for h in s.hooks if h.group]
    return sets


def _pin_members(obj):
    """Members (original vertex indices) of each pin set."""
    return [meshdata.vertex_group_members(obj, p.group) for p in pin_sets(obj)]


def _rest_attribute(holder):
    return "pin_object_rest" if hasattr(holder, "pin_object_rest") else "rest_matrix"


def fingerprint(obj, pin_members=None):
    """Hash of what a bind depends on: topology, rest shape, ownership, rig rest pose, settings,
    pins (`pin_members`, when the caller already read them), shape keys."""
    s = obj.simplex_deform
    h = hashlib.blake2b(digest_size=16)
    mesh = obj.data
    h.update(meshdata.vertex_positions(mesh).tobytes())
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
                   s.force_3d)).encode())
    members_of = _pin_members(obj) if pin_members is None else pin_members
    for pin_set, members in zip(pin_sets(obj), members_of, strict=True):
        target = pin_set.target_object.name if pin_set.target_object else ""
        h.update(repr((pin_set.group, pin_set.target, target)).encode() + members.tobytes())
    if mesh.shape_keys is not None:
        for block in mesh.shape_keys.key_blocks:
            h.update(repr((block.name, block.relative_key.name, block.vertex_group)).encode())
            h.update(shape_keys.block_positions(block, len(mesh.vertices)).tobytes())
    return h.hexdigest()


def check_bindable(obj):
    if obj is None or obj.type != "MESH":
        raise BindError("select a mesh object to bind")
    if obj.mode == "EDIT":
        raise BindError(f"'{obj.name}' is in Edit Mode: leave Edit Mode to bind")
    if len(obj.data.polygons) == 0:
        raise BindError(f"'{obj.name}' has no faces to deform")


BIND_COUNT = [0]  # binds done in this session (tests check settings re-factorise only once)


def _pins(obj, arrays, members_of, has_armature, record_rest):
    """Pinned welded vertices, their drivers, and the external drivers (kind, object, rest)."""
    pins, drivers, externals, taken = [], [], [], set()
    rest_driver = None
    for pin_set, members in zip(pin_sets(obj), members_of, strict=True):
        welded = [int(v) for v in np.unique(arrays.weld_index[members]) if int(v) not in taken]
        if not welded:
            continue
        taken.update(welded)
        if pin_set.target == "BONE":
            if not has_armature:
                raise BindError(f"pins in '{pin_set.group}' follow their bone, but no armature "
                                "is set: choose an armature or another Pin Target")
            driver = PIN_FOLLOWS_BONE
        elif pin_set.target == "REST":
            if rest_driver is None:
                rest_driver = len(externals)
                externals.append(("REST", None, None))
            driver = rest_driver
        else:
            target = pin_set.target_object
            if target is None:
                raise BindError(f"pins in '{pin_set.group}' follow an object, but none is set")
            name = _rest_attribute(pin_set.holder)
            rest = np.array(getattr(pin_set.holder, name), dtype=np.float64).reshape(4, 4)
            if record_rest or not rest.any():
                rest = np.array(target.matrix_world, dtype=np.float64)
                setattr(pin_set.holder, name, rest.ravel().tolist())
            driver = len(externals)
            externals.append(("OBJECT", target.name, rest))
        pins += welded
        drivers += [driver] * len(welded)
    return np.array(pins, dtype=np.int64), np.array(drivers, dtype=np.int64), externals


def bind_object(obj, progress=None, record_rest=False):
    """Bind (segmenting first when the mesh has no ownership); returns the BindReport.
    record_rest: take the hook objects' current placement as their rest (an explicit bind)."""
    say = progress or (lambda fraction, text: None)
    check_bindable(obj)
    s = obj.simplex_deform
    arm = s.armature
    say(0.0, "reading the mesh")
    arrays = scene_data.mesh_arrays(obj)
    members = _pin_members(obj)
    pins, pin_driver, externals = _pins(obj, arrays, members, arm is not None, record_rest)
    if arm is None and not externals:
        raise BindError(
            f"'{obj.name}' has no armature set: choose an armature, or pin vertices "
            f"(group '{s.pin_group}') to a target object"
        )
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
    keys = shape_keys.read_shape_keys(obj)  # checks they can be carried (raises BindError)
    dim = 3 if s.force_3d or not is_planar_xy(arrays.vertices) else 2
    say(0.1, "factorising")
    t0 = time.perf_counter()
    deformer = bind(
        arrays.vertices, arrays.polygons, owner,
        rig_arrays.skeleton if rig_arrays is not None else None,
        energy=s.energy.lower(), beta=s.beta, pins=pins, pin_drivers=pin_driver,
        external_drivers=len(externals), twist=s.twist, joint_blend=s.joint_blend, dim=dim,
        phi_dtype="float32",  # the output attribute is float32 (DESIGN.md §2)
        progress=lambda f, text: say(0.1 + 0.85 * f, text),
    )
    seconds = time.perf_counter() - t0
    BIND_COUNT[0] += 1
    _BINDINGS[obj.name_full] = Binding(
        deformer=deformer, weld_index=arrays.weld_index, bone_names=names,
        armature=arm.name if arm else None, externals=externals,
        bone_mode=s.bone_mode, fingerprint=fingerprint(obj, members),
        n_vertices=len(obj.data.vertices), n_polygons=len(obj.data.polygons),
        shape_keys=keys,
        vertex_bone=shape_keys.vertex_bones(deformer, arrays.weld_index, owner)
        if keys is not None else None,
    )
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
    """(E, 3, 4) pin-target maps in the mesh's local space, or None."""
    if not b.externals:
        return None
    import bpy

    mesh_world = np.array(_evaluated(obj, depsgraph).matrix_world, dtype=np.float64)
    maps = []
    for kind, name, rest in b.externals:
        if kind == "REST":
            maps.append(np.eye(3, 4))
            continue
        target = bpy.data.objects.get(name)
        if target is None:
            raise BindError(f"the pin object '{name}' is gone: set the pin object and bind again")
        world = np.array(_evaluated(target, depsgraph).matrix_world, dtype=np.float64)
        maps.append(skel.object_motion(mesh_world, rest, world))
    return np.stack(maps)


def solve_object(obj, depsgraph=None):
    """Deform one bound object for the current pose and write the output. Returns seconds, or
    None when nothing it reads changed since the last solve (nothing is written). Binds first
    when there is no binding in memory (after load or undo) or the topology changed."""
    if obj.mode == "EDIT":
        return None  # the output is not shown in Edit Mode; solve after it
    b = binding(obj)
    if b is None or len(obj.data.vertices) != b.n_vertices or \
            len(obj.data.polygons) != b.n_polygons:
        bind_object(obj)
        b = binding(obj)
    t0 = time.perf_counter()
    bones = bone_transforms(obj, b, depsgraph) if b.armature else None
    externals = external_transforms(obj, b, depsgraph)
    weights = shape_keys.key_weights(b.shape_keys, obj, depsgraph)
    inputs = hashlib.blake2b(b"".join(
        a.tobytes() for a in (bones, externals, weights) if a is not None)).digest()
    if inputs == b.last_inputs and output.has_positions(obj.data):
        return None
    x = b.deformer.deform(bones, externals)[b.weld_index]
    if weights is not None and weights.any() and bones is not None:
        x += shape_keys.carried_offsets(b.shape_keys, weights, bones, b.vertex_bone)
    b.last_inputs = inputs
    output.write_positions(obj.data, x)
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
    from . import bake

    bake.remove_bake(obj)
    if s.bind_added_ownership:
        ownership.remove_ownership(obj)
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
