"""Reading an armature's deform bones into arrays (DESIGN.md §2). The maps between spaces are
composed in core (core/binding.py); this module only reads."""

import numpy as np


def deform_bones(armature_obj):
    """The armature's deform bones in order: (names, parent index per bone (-1 = none)).

    A bone's parent is its nearest deform ancestor (non-deform bones in between are skipped).
    """
    bones = [b for b in armature_obj.data.bones if b.use_deform]
    index = {b.name: i for i, b in enumerate(bones)}
    parents = []
    for b in bones:
        p = b.parent
        while p is not None and p.name not in index:
            p = p.parent
        parents.append(index[p.name] if p is not None else -1)
    return [b.name for b in bones], np.array(parents, dtype=np.int64)


def _matrix(m):
    return np.array(m, dtype=np.float64)


def world_matrix(obj):
    return _matrix(obj.matrix_world)


def rest_joints(armature_obj, names):
    """Rest heads and tails (B, 3) of the named bones, in armature space."""
    bones = armature_obj.data.bones
    heads = np.array([bones[n].head_local for n in names], dtype=np.float64).reshape(-1, 3)
    tails = np.array([bones[n].tail_local for n in names], dtype=np.float64).reshape(-1, 3)
    return heads, tails


def rest_matrices(armature_obj, names):
    """(B, 4, 4) bone.matrix_local (rest, armature space)."""
    bones = armature_obj.data.bones
    return np.array([_matrix(bones[n].matrix_local) for n in names]).reshape(-1, 4, 4)


def pose_matrices(armature_obj, names):
    """(B, 4, 4) pose_bone.matrix (posed, armature space)."""
    pose = armature_obj.pose.bones
    return np.array([_matrix(pose[n].matrix) for n in names]).reshape(-1, 4, 4)
