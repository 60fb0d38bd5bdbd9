"""A bound mesh of a scene, and one frame of it as one call (DESIGN.md §2).

The Blender layer reads a frame as plain arrays (a `FramePose`: the armature's pose matrices and
world matrix, the mesh's world matrix, the pin objects' world matrices, the shape-key values) and
calls `MeshBinding.deform` once; this composes the space maps (§1.2; a mesh whose local space is
no similarity of its armature's is solved in a `SolveSpace`), segment mode, hooks and the
carried shape-key offsets, and returns the positions of the mesh's own (unwelded) vertices.
"""

from dataclasses import dataclass

import numpy as np

from . import skeleton as skel
from .errors import InvalidInputError, SingularTransformError
from .mesh import triangle_areas

BONE_MODES = ("MATRIX", "SEGMENT")


@dataclass(frozen=True)
class FramePose:
    """Everything a frame reads, for one mesh."""

    mesh_world: np.ndarray  # (4, 4)
    armature_world: np.ndarray | None = None  # (4, 4)
    pose_matrices: np.ndarray | None = None  # (B, 4, 4) pose_bone.matrix, armature space
    target_worlds: tuple = ()  # per external driver: (4, 4) world matrix, None for a REST pin
    key_weights: np.ndarray | None = None  # (K,) current shape-key values

    def digest_parts(self):
        parts = [self.mesh_world, self.armature_world, self.pose_matrices, self.key_weights,
                 *self.target_worlds]
        return [np.asarray(p, dtype=np.float64).tobytes() for p in parts if p is not None]


@dataclass(frozen=True)
class CarriedKeys:
    """Shape-key offsets from the basis (K, n, 3), each vertex carried by the linear part of one
    bone (its largest incident face's owner, -1: none), outside the solve."""

    offsets: np.ndarray
    vertex_bone: np.ndarray  # (n,) per original vertex

    def offsets_for(self, weights, bone_maps):
        """sum_k w_k offset_k, each vertex's turned and scaled by its bone's linear part."""
        offset = np.einsum("k,knc->nc", weights, self.offsets)
        linear = np.concatenate([bone_maps[:, :, :3], np.eye(3)[None]], axis=0)
        return np.einsum("nij,nj->ni", linear[self.vertex_bone], offset)


# A mesh-to-armature map whose singular values spread by less than this (relative) is taken as
# a similarity: the mesh is solved in its own local space.
SIMILARITY_TOLERANCE = 1e-6


@dataclass(frozen=True)
class SolveSpace:
    """Coordinates y = K x for the solve of a mesh whose local space x is not a similarity of
    its armature's (an object's unapplied non-uniform scale, or a shear from a parent's): the
    method measures lengths, angles and turns (DESIGN.md §1), which such a map distorts, and
    the bone maps there are not rotations. K is the stretch P of the polar decomposition U P
    of the mesh-to-armature map's linear part, so y is the armature's space up to a rotation
    (or reflection) U, in which the rig's bones turn rigidly. Fixed at bind."""

    to_solve: np.ndarray  # (3, 3) K
    to_local: np.ndarray  # (3, 3) K^-1

    def points(self, x):
        """Points or vectors (..., 3), local to solve space (K has no translation)."""
        return np.asarray(x, dtype=np.float64) @ self.to_solve.T

    def local(self, y):
        return y @ self.to_local.T

    def maps(self, maps):
        """(k, 3, 4) affine maps of local space as maps of solve space: K M K^-1."""
        out = np.empty_like(maps)
        out[:, :, :3] = self.to_solve @ maps[:, :, :3] @ self.to_local
        out[:, :, 3] = maps[:, :, 3] @ self.to_solve.T
        return out


def solve_space(mesh_world, armature_world):
    """The SolveSpace of a mesh bound to an armature, from both world matrices at bind, or
    None when the mesh's local space is a similarity of the armature's (it is solved there)."""
    linear = skel.space_maps(mesh_world, armature_world)[1][:3, :3]  # mesh local -> armature
    _, sigma, vt = np.linalg.svd(linear)
    if sigma.max() - sigma.min() <= SIMILARITY_TOLERANCE * sigma.max():
        return None
    stretch = (vt.T * sigma) @ vt
    return SolveSpace(stretch, (vt.T / sigma) @ vt)


def vertex_bones(deformer, weld_index, face_owner):
    """Per original vertex, the owner bone of its largest incident face (-1: none)."""
    tris = deformer.triangles
    area = triangle_areas(deformer.rest, tris)
    bone = np.full(len(deformer.rest), -1, dtype=np.int64)
    order = np.argsort(area)  # later (larger) writes win
    bone[tris[order].ravel()] = np.repeat(face_owner[deformer.triangle_face[order]], 3)
    return bone[weld_index]


@dataclass
class MeshBinding:
    """A bound mesh: the core deformer and what turns a FramePose into its inputs."""

    deformer: object  # deformer.SimplexDeformer
    weld_index: np.ndarray  # (n,) original vertex -> welded vertex
    rest_matrices: np.ndarray | None  # (B, 4, 4) bone.matrix_local at bind, armature space
    bone_mode: str = "MATRIX"
    target_rests: tuple = ()  # per external driver: (4, 4) world matrix at bind, None = REST
    keys: CarriedKeys | None = None  # offsets in the solve's space
    space: SolveSpace | None = None  # the deformer's space (None: the mesh's local space)

    def __post_init__(self):
        if self.bone_mode not in BONE_MODES:
            raise InvalidInputError(f"bone_mode must be one of {BONE_MODES}")
        # Nothing was welded: the solve's order is the mesh's (skip a copy per frame).
        self._unwelded = bool(np.array_equal(self.weld_index, np.arange(len(self.weld_index))))
        # Every vertex in a piece owned by one bone (DESIGN.md §1.5), nothing else acting on
        # it: the mesh moves by its bones' maps alone, and meshes like it batch (deform_all).
        bone = self.deformer.rigid_bone
        self.rigid = (self.rest_matrices is not None and bone is not None and bone.min() >= 0
                      and not self.target_rests and self.keys is None
                      and self.bone_mode == "MATRIX")
        self.rest_inverse = None if self.rest_matrices is None else \
            skel.rest_inverses(self.rest_matrices)
        if self.rigid:
            self.vertex_bone = bone[self.weld_index]
            self.vertex_rest = self.deformer.rest[self.weld_index]
            if self.space is not None:
                self.vertex_rest = self.space.local(self.vertex_rest)
        # The last solve (its bone maps and positions), and the bones the mesh reads: a frame
        # whose maps of those bones are the last ones moved by one rigid motion is that motion
        # of the last positions (_moved_rigidly).
        self._last = None
        self._used_bones = _used_bones(self.deformer)
        self._size = float(np.linalg.norm(np.ptp(self.deformer.rest, axis=0))) \
            if len(self.deformer.rest) else 1.0

    def bone_transforms(self, pose):
        """(B, 3, 4) bone maps in the deformer's space (DESIGN.md §1.2; the mesh's local space
        unless `space`), or None."""
        if self.rest_matrices is None:
            return None
        to_mesh, from_mesh = skel.space_maps(pose.mesh_world, pose.armature_world)
        maps = skel.blender_transforms(pose.pose_matrices, self.rest_inverse, to_mesh, from_mesh)
        if self.space is not None:
            maps = self.space.maps(maps)
        if self.bone_mode == "SEGMENT":
            sk = self.deformer.skeleton
            heads = skel.apply_transforms(maps, sk.heads)
            tails = skel.apply_transforms(maps, sk.tails)
            maps = skel.segment_transforms(sk, heads, tails, stretch=True)
        return maps

    def external_transforms(self, pose):
        """(E, 3, 4) pin-target maps in the deformer's space, or None."""
        if not self.target_rests:
            return None
        maps = np.stack([np.eye(3, 4) if rest is None else
                         skel.object_motion(pose.mesh_world, rest, world)
                         for rest, world in zip(self.target_rests, pose.target_worlds,
                                                strict=True)])
        return maps if self.space is None else self.space.maps(maps)

    def _moved_rigidly(self, bones):
        """The last positions moved by M when every used bone's map is M times its map of the
        last solve, M a rigid motion (a hand held still on a swinging arm), else None. Exact
        for such an M: every target is then M times the last one (the joints' relative maps,
        twists and bend stretch do not change; DESIGN.md §1.2) and the least-squares solution
        is linear in the targets, so it is M times the last (§1.3)."""
        if self._last is None or bones is None or not len(self._used_bones):
            return None
        old, x = self._last
        used = self._used_bones
        a, b = old[used], bones[used]
        first, now = np.eye(4), np.eye(4)
        first[:3], now[:3] = a[0], b[0]
        try:
            motion = now @ skel.affine_inverse(first)
        except SingularTransformError:  # that bone was scaled to zero: no motion to read
            return None
        lin, move = motion[:3, :3], motion[:3, 3]
        tol = RIGID_MOTION_TOLERANCE
        if np.abs(lin.T @ lin - np.eye(3)).max() > tol or np.linalg.det(lin) <= 0:
            return None
        predicted = np.einsum("ij,bjk->bik", lin, a)
        predicted[:, :, 3] += move
        error = np.abs(predicted - b)
        if error[:, :, :3].max() > tol or error[:, :, 3].max() > tol * self._size:
            return None
        return x @ lin.T + move

    def deform(self, pose):
        """Positions (n, 3) of the mesh's vertices, local space, for one frame."""
        if self.rigid:
            return deform_all([self], [pose])[0]
        _check_pose(pose)
        bones = self.bone_transforms(pose)
        external = self.external_transforms(pose)
        x = self._moved_rigidly(bones) if external is None else None
        if x is None:
            x = self.deformer.deform(bones, external)
            if not self._unwelded:
                x = x[self.weld_index]
            self._last = (bones, x) if external is None and bones is not None else None
        weights = pose.key_weights
        if self.keys is not None and weights is not None and weights.any() and bones is not None:
            x = x + self.keys.offsets_for(weights, bones)
        if self.space is not None:
            x = self.space.local(x)
        return _finite_positions(x)


RIGID_MOTION_TOLERANCE = 2e-6  # of the mesh size and of a unit map: float32 poses' noise


def _check_pose(pose):
    """Refuse a frame whose pose holds NaN or infinite values (before anything compares it:
    NaN passes no tolerance test, so a NaN pose read as the last one moved rigidly)."""
    if pose.pose_matrices is not None and not np.isfinite(pose.pose_matrices).all():
        raise InvalidInputError(
            "a bone's pose holds NaN or infinite values (a constraint such as Stretch To with "
            "its target at the bone's head, or a driver, gave no transform): fix that bone")


def _finite_positions(x):
    if not np.isfinite(x).all():
        raise InvalidInputError(
            "this pose puts the mesh beyond the range of floating-point numbers (a bone or "
            "object moved or scaled by about 1e38?): nothing was written")
    return x


def _used_bones(deformer):
    """The bones whose maps a frame of `deformer` reads: its drivers' bases and joints (none
    when a driver is the rest shape, which a rigid motion of the bones does not move)."""
    drivers = deformer.drivers
    if deformer.skeleton is None or not drivers.count or (drivers.owner < 0).any():
        return np.zeros(0, np.int64)
    parts = [drivers.owner[drivers.owner >= 0], drivers.joint_parent, drivers.joint_child]
    return np.unique(np.concatenate(parts).astype(np.int64))


def deform_all(bindings, poses):
    """Positions of several meshes of one armature for one frame: the rigid ones in one batched
    product (each vertex by its bone's map, conjugated into its own mesh's space), the others
    one deform each. Returns a list of (n_i, 3) arrays."""
    out = [None] * len(bindings)
    rigid = [i for i, b in enumerate(bindings) if b.rigid]
    for i, b in enumerate(bindings):
        if not b.rigid:
            out[i] = b.deform(poses[i])
    if not rigid:
        return out
    first = poses[rigid[0]]
    _check_pose(first)
    d = np.asarray(first.pose_matrices, dtype=np.float64) @ bindings[rigid[0]].rest_inverse
    arm_world = np.asarray(first.armature_world, dtype=np.float64)
    mesh_worlds = np.stack([np.asarray(poses[i].mesh_world, dtype=np.float64) for i in rigid])
    to_mesh = skel.affine_inverse(mesh_worlds, "the mesh object") @ \
        skel.check_invertible(arm_world, "the armature object")  # W_mesh^-1 W_arm, §1.2
    maps = to_mesh[:, None] @ d[None] @ skel.affine_inverse(to_mesh)[:, None]  # (M, B, 4, 4)
    sizes = [len(bindings[i].vertex_bone) for i in rigid]
    mesh_of = np.repeat(np.arange(len(rigid)), sizes)
    bone_of = np.concatenate([bindings[i].vertex_bone for i in rigid])
    rest = np.concatenate([bindings[i].vertex_rest for i in rigid])
    m = maps[mesh_of, bone_of]
    x = _finite_positions(np.einsum("kij,kj->ki", m[:, :3, :3], rest) + m[:, :3, 3])
    for i, part in zip(rigid, np.split(x, np.cumsum(sizes)[:-1]), strict=True):
        out[i] = part
    return out
