"""Shape keys on a bound mesh (issue: pins, β and baking). The solve works on the basis shape;
each vertex's shape-key offset from the basis is carried by the linear part of the bone that owns
it (the bone of its largest incident face), then added to the solved position:

    x_i = solve_i + M'_b(i) · sum_k w_k (key_k,i - basis_i)

This is an approximation (the offsets do not take part in the least-squares solve, so a key that
moves a joint region is rotated rigidly with one bone), which keeps corrective and facial keys
working under posing. Keys relative to another key than the basis, or absolute keys, are
rejected at bind with a message."""

from dataclasses import dataclass

import numpy as np

from ..core.errors import SimplexDeformError
from . import meshdata


class ShapeKeyError(SimplexDeformError):
    """The mesh's shape keys cannot be carried through the deformation."""


@dataclass
class ShapeKeys:
    names: list  # key blocks after the basis
    offsets: np.ndarray  # (K, n, 3) key - basis, scaled by each key's vertex group


def block_positions(block, n):
    co = np.empty(3 * n, dtype=np.float64)
    block.data.foreach_get("co", co)
    return co.reshape(n, 3)


def read_shape_keys(obj):
    """The mesh's relative shape keys as offsets from the basis, or None without keys."""
    key = obj.data.shape_keys
    if key is None or len(key.key_blocks) <= 1:
        return None
    if not key.use_relative:
        raise ShapeKeyError(f"'{obj.name}' uses absolute shape keys, which Simplex Deform "
                            "cannot carry: switch them to Relative")
    n = len(obj.data.vertices)
    basis = key.reference_key
    base = block_positions(basis, n)
    names, offsets = [], []
    for block in key.key_blocks:
        if block == basis:
            continue
        if block.relative_key != basis:
            raise ShapeKeyError(f"shape key '{block.name}' is relative to "
                                f"'{block.relative_key.name}', not to the basis "
                                f"'{basis.name}': make it relative to the basis")
        offset = block_positions(block, n) - base
        if block.vertex_group:
            offset *= meshdata.vertex_group_weights(obj, [block.vertex_group])
        names.append(block.name)
        offsets.append(offset)
    return ShapeKeys(names, np.stack(offsets))


def vertex_bones(deformer, weld_index, owner):
    """Per original vertex, the owner bone of its largest incident face (-1: none)."""
    tris = deformer.triangles
    u = deformer.rest[tris]
    area = np.linalg.norm(np.cross(u[:, 1] - u[:, 0], u[:, 2] - u[:, 0]), axis=1)
    bone = np.full(len(deformer.rest), -1, dtype=np.int64)
    order = np.argsort(area)
    bone[tris[order].ravel()] = np.repeat(owner[deformer.triangle_face[order]], 3)
    return bone[weld_index]


def key_weights(keys, obj, depsgraph=None):
    """The current value of each carried key (0 when muted), or None without keys."""
    key = obj.data.shape_keys
    if keys is None or key is None:
        return None
    if depsgraph is not None:
        key = key.evaluated_get(depsgraph)  # animated values, also in a render
    blocks = key.key_blocks
    return np.array([0.0 if name not in blocks or blocks[name].mute else blocks[name].value
                     for name in keys.names])


def carried_offsets(keys, weights, bone_maps, vertex_bone):
    """sum_k w_k offset_k, each vertex's rotated/scaled by its bone's linear part."""
    offset = np.einsum("k,knc->nc", weights, keys.offsets)
    linear = np.concatenate([bone_maps[:, :, :3], np.eye(3)[None]], axis=0)
    return np.einsum("nij,nj->ni", linear[vertex_bone], offset)
