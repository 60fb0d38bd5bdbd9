"""Which bone owns each face, from the rig's skin weights, and completing an ownership so that
every face has an owner (DESIGN.md §1.4, §1.5)."""

import numpy as np
import scipy.sparse as sp

from .skeleton import segment_distance

SOURCES = ("AUTO", "WEIGHTS", "GEOMETRY")


def face_weights(weights, corners, starts, totals):
    """(faces, B) float32: each face's weights summed over its vertices. weights (n, B); faces
    as Blender stores them."""
    weights = np.asarray(weights, dtype=np.float32)
    corners, starts, totals = (np.asarray(x, dtype=np.int64) for x in (corners, starts, totals))
    summed = np.zeros((len(starts), weights.shape[1]), dtype=np.float32)
    for k in range(int(totals.max(initial=0))):  # the k-th corner of every face that has one
        has = np.nonzero(totals > k)[0] if k >= int(totals.min()) else slice(None)
        summed[has] += weights[corners[starts[has] + k]]
    return summed


def owners_from_weights(weights, corners, starts, totals):
    """Each face's owner: the bone with the largest summed weight over its vertices, -1 where
    its vertices carry no weight on any bone. weights (n, B); faces as Blender stores them."""
    return owners_from_face_weights(face_weights(weights, corners, starts, totals))


def owners_from_face_weights(summed):
    """owners_from_weights from the faces' summed weights (face_weights)."""
    owner = np.argmax(summed, axis=1).astype(np.int64) if summed.shape[1] else \
        np.zeros(len(summed), np.int64)
    owner[summed.max(axis=1, initial=0.0) <= 0] = -1
    return owner


def spread_to_unowned(owner, adjacency, max_rounds=10_000):
    """Faces with owner -1 take the owner of an owned neighbour, repeatedly, so an unowned patch
    of a piece joins the bone around it (the most common owner among its owned neighbours).
    adjacency (faces, faces) sparse. Faces of pieces with no owned face stay -1."""
    owner = np.asarray(owner, dtype=np.int64).copy()
    adjacency = sp.csr_matrix(adjacency)
    for _ in range(max_rounds):
        todo = np.nonzero(owner < 0)[0]
        if len(todo) == 0:
            break
        sub = adjacency[todo].tocoo()
        neighbour_owner = owner[sub.col]
        ok = neighbour_owner >= 0
        if not ok.any():
            break
        rows, bones = sub.row[ok], neighbour_owner[ok]
        # The most common owned neighbour per face: count (face, bone) pairs, keep the largest.
        keys, counts = np.unique(rows * (owner.max() + 1) + bones, return_counts=True)
        face_of, bone_of = keys // (owner.max() + 1), keys % (owner.max() + 1)
        order = np.lexsort((-counts, face_of))
        first = np.r_[True, face_of[order][1:] != face_of[order][:-1]]
        owner[todo[face_of[order][first]]] = bone_of[order][first]
    return owner


def nearest_bones(points, skeleton, active=None):
    """The active bone whose segment is nearest each point."""
    bones = np.arange(skeleton.count) if active is None else np.nonzero(active)[0]
    dist = np.stack([segment_distance(points, skeleton.heads[b], skeleton.tails[b])
                     for b in bones], axis=1)
    return bones[np.argmin(dist, axis=1)]


def complete(owner, adjacency, piece_of_face, centroids, areas, skeleton, active=None):
    """Every face owned (DESIGN.md §1.5): unowned faces join the owners around them in their
    piece; a piece with no owned face at all goes, as a whole, to the bone nearest its
    area-weighted centroid. Returns (owner, faces spread, faces given to a whole piece)."""
    before = owner < 0
    owner = spread_to_unowned(owner, adjacency)
    spread = int((before & (owner >= 0)).sum())
    left = owner < 0
    whole = int(left.sum())
    if whole:
        pieces = np.unique(piece_of_face[left])
        lookup = np.searchsorted(pieces, piece_of_face[left])
        weight = np.maximum(areas[left], 1e-300)
        centre = np.stack([np.bincount(lookup, weights=centroids[left, k] * weight,
                                       minlength=len(pieces)) for k in range(3)], axis=1)
        centre /= np.bincount(lookup, weights=weight, minlength=len(pieces))[:, None]
        owner[np.nonzero(left)[0]] = nearest_bones(centre, skeleton, active)[lookup]
    return owner, spread, whole


def single_bone_weights(weights, vertex_bone):
    """True when every vertex weighs on exactly one bone, its piece's owner `vertex_bone`: then
    linear blend skinning moves it by that bone's map alone, as the rigid piece does."""
    weights = np.asarray(weights)
    if len(weights) != len(vertex_bone) or not len(weights):
        return False
    nonzero = weights > 0
    return bool((nonzero.sum(axis=1) == 1).all()
                and (np.argmax(weights, axis=1) == vertex_bone).all())


def renamed_bones(old_names, old_joints, names, joints, tolerance):
    """{old name: new name} for the bones of a stored owner table that are renamed in the rig:
    an entry whose name is gone, or now names a bone standing elsewhere, is the one bone of
    the rig whose rest head and tail (`joints` (B, 6)) lie within `tolerance` of the entry's
    (two bones that swapped names swap back). Entries stored without joints (all zero) are
    not matched; nor is anything when two entries would land on one bone."""
    old_joints, joints = np.asarray(old_joints, float), np.asarray(joints, float)
    index = {n: i for i, n in enumerate(names)}
    renamed = {}
    for name, rest in zip(old_names, old_joints, strict=True):
        if not rest.any():
            continue
        i = index.get(name)
        if i is not None and np.abs(joints[i] - rest).max() <= tolerance:
            continue  # where it was
        near = np.flatnonzero(np.abs(joints - rest).max(axis=1) <= tolerance) \
            if len(joints) else np.zeros(0, np.int64)
        if len(near) == 1:
            renamed[name] = names[int(near[0])]
    kept = [n for n in old_names if n not in renamed]
    if len(set(renamed.values())) < len(renamed) or set(renamed.values()) & set(kept):
        return {}
    return renamed
