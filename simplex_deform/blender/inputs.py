"""Reading the scene into the arrays core works on (DESIGN.md §2): the welded rest mesh, the
deform skeleton, everything a bind depends on (`BindInputs`, whose fingerprint is computed from
the same read) and one frame's pose (`core.binding.FramePose`). No linear algebra here."""

import hashlib
from dataclasses import dataclass, field

import numpy as np

from ..core import mesh as meshlib
from ..core import skeleton as skel
from ..core.binding import FramePose, SolveSpace, solve_space
from ..core.errors import BindError, ShapeKeyError
from . import armature_io, mesh_io
from .properties import DEFAULT_PIN_GROUP

WELD_TOLERANCE = 1e-6  # relative to the mesh's bounding-box diagonal
OWNER = "simplex_bone"  # FACE INT: index into Object.simplex_deform.bones
LOCKED = "simplex_locked"  # FACE BOOLEAN: assigned by hand, kept by segmentation
OWNED = "simplex_owned"  # FACE BOOLEAN: the owner was assigned (a face added later is not)


@dataclass
class MeshArrays:
    vertices: np.ndarray  # (n_welded, 3) rest positions, mesh local space
    polygons: tuple  # (corners into the welded vertices, loop_starts, loop_totals)
    weld_index: np.ndarray  # (n,) original vertex -> welded vertex
    corners: np.ndarray  # corners into the original vertices


def read_mesh(obj):
    """The rest mesh of a mesh object, welded along UV seams (DESIGN.md §2)."""
    mesh = obj.data
    vertices = mesh_io.vertex_positions(mesh)
    corners, starts, totals = mesh_io.polygons(mesh)
    size = meshlib.bounding_diagonal(vertices) if len(vertices) else 0.0
    welded, index = meshlib.weld(vertices, WELD_TOLERANCE * max(size, 1e-12))
    return MeshArrays(welded, (index[corners], starts, totals), index, corners)


@dataclass
class RigArrays:
    names: list
    parents: np.ndarray
    heads: np.ndarray  # (B, 3) rest, armature space
    tails: np.ndarray
    rest_matrices: np.ndarray  # (B, 4, 4) bone.matrix_local

    def digest(self):
        h = hashlib.blake2b(digest_size=16)
        h.update("\t".join(self.names).encode())
        for a in (self.parents, self.heads, self.tails, self.rest_matrices):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()


def read_rig(armature):
    names, parents = armature_io.deform_bones(armature)
    heads, tails = armature_io.rest_joints(armature, names)
    return RigArrays(names, parents, heads, tails, armature_io.rest_matrices(armature, names))


@dataclass
class MeshRig:
    names: list
    skeleton: skel.Skeleton  # segments in the solve's space (the mesh's local space, or `space`)
    active: np.ndarray  # (B,) bones that may own faces
    space: SolveSpace | None = None  # where an unapplied non-uniform scale is undone
    weighted: np.ndarray | None = None  # (B,) bones whose vertex group here holds weight

    def points(self, local):
        """The mesh's local points (n, 3) in the skeleton's space."""
        return _in_space(self.space, local)


def _in_space(space, local):
    return local if space is None else space.points(local)


def mesh_rig(obj, armature, points, rig=None, weights_hint=True, weights=None):
    """Deform bones as segments (skeleton_from_joints) in the space the mesh is segmented and
    solved in: its local space, or core.binding.SolveSpace where that is not a similarity of
    the armature's; and which bones may own faces. With `weights_hint`, a bone whose vertex
    group on this mesh exists but holds no weight takes no part (imported rigs: glTF root
    joints, unweighted helpers). `weights` the (n, B) vertex-group weights of the rig's bones
    when the caller has read them already. `points`: the mesh's, local."""
    rig = rig or read_rig(armature)
    mesh_world, armature_world = armature_io.world_matrix(obj), armature_io.world_matrix(armature)
    to_mesh = skel.space_map(mesh_world, armature_world)
    space = solve_space(mesh_world, armature_world)
    present, weighted = _group_weights(obj, rig.names, weights)
    hint = ~(present & ~weighted) if weights_hint else None
    skeleton, active = skel.skeleton_from_joints(
        _in_space(space, skel.apply_transform(to_mesh, rig.heads)),
        _in_space(space, skel.apply_transform(to_mesh, rig.tails)),
        rig.parents, points=None if points is None else _in_space(space, points), active=hint,
    )
    return MeshRig(rig.names, skeleton, active, space, weighted)


def _group_weights(obj, names, weights=None):
    """(B,) whether each bone has a vertex group on obj, and whether it holds weight."""
    groups = {g.name for g in obj.vertex_groups}
    present = np.array([n in groups for n in names], dtype=bool)
    if not present.any() or not len(obj.data.vertices):
        return present, np.zeros(len(names), bool)
    if weights is None:
        weights = mesh_io.vertex_group_weights(obj, names)
    return present, present & (weights.max(axis=0) > 0)


@dataclass
class PinSet:
    group: str
    target: str  # 'BONE', 'REST' or 'OBJECT'
    target_object: object  # bpy Object or None
    holder: object  # the PropertyGroup whose rest matrix this set records


def pin_sets(obj):
    """The main pin group and the hooks, in order (a vertex in several belongs to the first)."""
    s = obj.simplex_deform
    # The default group is what Pin Vertices creates: until it does, nothing is pinned.
    main = s.pin_group and (s.pin_group != DEFAULT_PIN_GROUP or s.pin_group in obj.vertex_groups)
    sets = [PinSet(s.pin_group, s.pin_target, s.pin_object, s)] if main else []
    sets += [PinSet(h.group, "OBJECT", h.object, h) for h in s.hooks if h.group]
    return sets


def _rest_attribute(holder):
    return "pin_object_rest" if hasattr(holder, "pin_object_rest") else "rest_matrix"


@dataclass
class ShapeKeyArrays:
    names: list  # key blocks after the basis
    offsets: np.ndarray  # (K, n, 3) key - basis, scaled by each key's vertex group


def read_shape_keys(obj):
    """The mesh's relative shape keys as offsets from the basis, or None without keys.
    Keys relative to another key, or absolute keys, cannot be carried (ShapeKeyError)."""
    key = obj.data.shape_keys
    if key is None or len(key.key_blocks) <= 1:
        return None
    if not key.use_relative:
        raise ShapeKeyError(f"'{obj.name}' uses absolute shape keys, which Simplex Deform "
                            "cannot carry: switch them to Relative")
    n = len(obj.data.vertices)
    basis = key.reference_key
    base = mesh_io.block_positions(basis, n)
    names, offsets = [], []
    for block in key.key_blocks:
        if block == basis:
            continue
        if block.relative_key != basis:
            raise ShapeKeyError(f"shape key '{block.name}' is relative to "
                                f"'{block.relative_key.name}', not to the basis "
                                f"'{basis.name}': make it relative to the basis")
        offset = mesh_io.block_positions(block, n) - base
        if block.vertex_group:
            offset *= mesh_io.vertex_group_weights(obj, [block.vertex_group], bulk=False)
        names.append(block.name)
        offsets.append(offset)
    return ShapeKeyArrays(names, np.stack(offsets))


@dataclass
class BindInputs:
    """Everything a bind depends on, read once (DESIGN.md §2)."""

    name: str
    mesh: MeshArrays
    owner_values: np.ndarray | None  # the stored FACE attribute, or None
    owned: np.ndarray | None  # FACE: the owner was assigned
    bone_table: list  # names the stored owners index
    rig: RigArrays | None
    armature: str | None
    settings: tuple  # the SETTINGS values at bind (settings_of)
    pins: np.ndarray  # welded vertex indices
    pin_drivers: np.ndarray
    targets: list  # per external driver: ('REST', None) or ('OBJECT', object name)
    target_rests: list  # per external driver: (4, 4) world matrix at bind, None for REST
    shape_keys: ShapeKeyArrays | None
    fingerprints: dict = field(default_factory=dict)  # part -> digest (registry.py)


SETTINGS = ("energy", "beta", "bone_follow", "bone_mode", "twist", "band", "joint_blend",
            "limb_blend", "bend_stretch", "bend_volume", "joint_follow", "solve_vertices",
            "force_3d")


def settings_of(obj):
    s = obj.simplex_deform
    return tuple(round(v, 12) if isinstance(v, float) else v
                 for v in (getattr(s, k) for k in SETTINGS))


def _pins(obj, weld_index, has_armature, record_rest):
    """Pinned welded vertices, their drivers, and the external drivers."""
    from ..core.deformer import PIN_FOLLOWS_BONE

    pins, drivers, targets, rests, taken = [], [], [], [], set()
    rest_driver = None
    for pin_set in pin_sets(obj):
        if obj.vertex_groups.get(pin_set.group) is None:
            raise BindError(f"'{obj.name}' has no vertex group '{pin_set.group}' to pin: create "
                            "it, or name another group")
        members = mesh_io.vertex_group_members(obj, pin_set.group)
        welded = [int(v) for v in np.unique(weld_index[members]) if int(v) not in taken]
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
                rest_driver = len(targets)
                targets.append(("REST", None))
                rests.append(None)
            driver = rest_driver
        else:
            target = pin_set.target_object
            if target is None:
                raise BindError(f"pins in '{pin_set.group}' follow an object, but none is set")
            name = _rest_attribute(pin_set.holder)
            rest = np.array(getattr(pin_set.holder, name), dtype=np.float64).reshape(4, 4)
            if record_rest or not rest.any():
                rest = armature_io.world_matrix(target)
                setattr(pin_set.holder, name, rest.ravel().tolist())
            driver = len(targets)
            targets.append(("OBJECT", target.name))
            rests.append(rest)
        pins += welded
        drivers += [driver] * len(welded)
    return np.array(pins, dtype=np.int64), np.array(drivers, dtype=np.int64), targets, rests


def read_bind_inputs(obj, record_rest=False, mesh=None, rig=None):
    """One read of everything `obj`'s bind depends on, with its fingerprint. record_rest: take
    the hook objects' current placement as their rest (an explicit bind); mesh / rig: the rest
    mesh and rig when the caller just read them."""
    s = obj.simplex_deform
    arm = s.armature
    mesh = mesh or read_mesh(obj)
    pins, pin_drivers, targets, rests = _pins(obj, mesh.weld_index, arm is not None, record_rest)
    rig = rig or (read_rig(arm) if arm is not None else None)
    inputs = BindInputs(
        name=obj.name_full, mesh=mesh,
        owner_values=mesh_io.read_face_int(obj.data, OWNER),
        owned=mesh_io.read_face_bool(obj.data, OWNED),
        bone_table=[item.name for item in s.bones],
        rig=rig, armature=arm.name if arm is not None else None,
        settings=settings_of(obj), pins=pins, pin_drivers=pin_drivers, targets=targets,
        target_rests=rests, shape_keys=read_shape_keys(obj),
    )
    inputs.fingerprints = {"mesh": mesh_digest(inputs), "rig": rig_digest(arm, rig),
                           "settings": repr(inputs.settings)}
    return inputs


def mesh_digest(inputs):
    """What a bind reads from the mesh: rest shape, topology, ownership, pins, shape keys."""
    h = hashlib.blake2b(digest_size=16)
    m = inputs.mesh
    for a in (m.vertices, m.weld_index, m.corners, *m.polygons[1:], inputs.pins,
              inputs.pin_drivers):
        h.update(np.ascontiguousarray(a).tobytes())
    for a in (inputs.owner_values, inputs.owned):
        h.update(b"-" if a is None else a.tobytes())
    h.update("\t".join(inputs.bone_table).encode())
    h.update(repr(inputs.targets).encode())
    if inputs.shape_keys is not None:
        h.update("\t".join(inputs.shape_keys.names).encode())
        h.update(inputs.shape_keys.offsets.tobytes())
    return h.hexdigest()


def rig_digest(armature, rig=None):
    if armature is None:
        return "none"
    return armature.name_full + (rig or read_rig(armature)).digest()


def current_digest(obj, part):
    """The fingerprint part `part` as the scene is now (registry.py compares it)."""
    if part == "mesh":
        return read_bind_inputs(obj).fingerprints["mesh"]
    if part == "rig":
        return rig_digest(obj.simplex_deform.armature)
    return repr(settings_of(obj))


def _evaluated(obj, depsgraph):
    """The object as `depsgraph` evaluated it (a render evaluates its own copies and does not
    write the pose back to the original objects)."""
    return obj.evaluated_get(depsgraph) if depsgraph is not None else obj


def read_pose(armature_name, names, depsgraph=None):
    """(armature world (4, 4), pose matrices (B, 4, 4)) of the named deform bones: one read for
    every mesh bound to that armature."""
    import bpy

    arm = bpy.data.objects.get(armature_name)
    if arm is None or arm.type != "ARMATURE":
        raise BindError(f"the armature '{armature_name}' this mesh was bound to is gone")
    missing = [n for n in names if n not in arm.pose.bones]
    if missing:
        raise BindError(f"bone '{missing[0]}' of armature '{arm.name}' was renamed or deleted: "
                        "bind again (it follows a renamed bone), or run Segment again if the "
                        "bone was deleted")
    arm = _evaluated(arm, depsgraph)
    matrices = armature_io.pose_matrices(arm, names)
    broken = ~np.isfinite(matrices).all(axis=(1, 2))
    if broken.any():
        raise BindError(
            f"the pose of bone '{names[int(np.argmax(broken))]}' of armature '{arm.name}' holds "
            "NaN or infinite values (a constraint such as Stretch To with its target at the "
            "bone's head, or a driver, gave no transform): fix that bone")
    return armature_io.world_matrix(arm), matrices


def read_frame(obj, binding, pose=None, depsgraph=None):
    """The FramePose of one bound mesh; `pose` the (world, matrices) of its armature."""
    import bpy

    worlds = []
    for kind, name in binding.targets:
        if kind == "REST":
            worlds.append(None)
            continue
        target = bpy.data.objects.get(name)
        if target is None:
            raise BindError(f"the pin object '{name}' is gone: set the pin object and bind again")
        worlds.append(armature_io.world_matrix(_evaluated(target, depsgraph)))
    weights = None
    if binding.key_names:
        key = obj.data.shape_keys
        if key is not None:
            if depsgraph is not None:
                key = key.evaluated_get(depsgraph)  # animated values, also in a render
            blocks = key.key_blocks
            weights = np.array([0.0 if n not in blocks or blocks[n].mute else blocks[n].value
                                for n in binding.key_names])
    world, matrices = pose if pose is not None else (None, None)
    return FramePose(mesh_world=armature_io.world_matrix(_evaluated(obj, depsgraph)),
                     armature_world=world, pose_matrices=matrices,
                     target_worlds=tuple(worlds), key_weights=weights)
