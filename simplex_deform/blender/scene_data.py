"""Blender objects to the arrays core works on: the welded rest mesh and the deform skeleton."""

from dataclasses import dataclass

import numpy as np

from ..core import mesh as meshlib
from ..core import skeleton as skel
from . import meshdata, rig

WELD_TOLERANCE = 1e-6  # relative to the mesh's bounding-box diagonal


@dataclass
class MeshArrays:
    vertices: np.ndarray  # (n_welded, 3) rest positions, mesh local space
    polygons: tuple  # (corners into the welded vertices, loop_starts, loop_totals)
    weld_index: np.ndarray  # (n,) original vertex -> welded vertex


def mesh_arrays(obj):
    """The rest mesh of a mesh object, welded along UV seams (DESIGN.md §2)."""
    mesh = obj.data
    vertices = meshdata.vertex_positions(mesh)
    corners, starts, totals = meshdata.polygons(mesh)
    size = meshlib.bounding_diagonal(vertices) if len(vertices) else 0.0
    welded, index = meshlib.weld(vertices, WELD_TOLERANCE * max(size, 1e-12))
    return MeshArrays(welded, (index[corners], starts, totals), index)


@dataclass
class RigArrays:
    names: list
    skeleton: skel.Skeleton  # segments in the mesh's local space
    active: np.ndarray  # bones that may own faces


def rig_arrays(mesh_obj, armature_obj, points=None, weights_hint=True):
    """Deform bones as segments in the mesh's local space (skeleton_from_joints). With
    `weights_hint`, a bone whose vertex group on this mesh exists but holds no weight is left
    out of segmentation (imported rigs: glTF root joints, unweighted helpers)."""
    names, parents = rig.deform_bones(armature_obj)
    if not names:
        return RigArrays([], None, np.zeros(0, bool))
    to_mesh = skel.space_map(*rig.world_matrices(mesh_obj, armature_obj))
    heads, tails = rig.rest_joints(armature_obj, names)
    hint = ~_empty_groups(mesh_obj, names) if weights_hint else None
    skeleton, active = skel.skeleton_from_joints(
        skel.apply_transform(to_mesh, heads), skel.apply_transform(to_mesh, tails), parents,
        points=points, active=hint,
    )
    return RigArrays(names, skeleton, active)


def _empty_groups(obj, names):
    groups = {g.name for g in obj.vertex_groups}
    present = [n in groups for n in names]
    if not any(present):
        return np.zeros(len(names), bool)
    used = meshdata.weighted_groups(obj, [n for n, p in zip(names, present, strict=True) if p])
    return np.array([p and n not in used for n, p in zip(names, present, strict=True)])
