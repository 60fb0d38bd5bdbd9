"""Bad input raises a clear, typed error; n-gons and zero-area faces are handled."""

import warnings

import numpy as np
import pytest

from simplex_deform.core import shapes
from simplex_deform.core.deformer import bind
from simplex_deform.core.errors import (
    EmptyMeshError,
    InvalidInputError,
    OwnershipError,
    SingularSystemError,
    SingularTransformError,
)
from simplex_deform.core.factor import SparseFactor, available_backends
from simplex_deform.core.skeleton import Skeleton, identity_transforms, object_motion, space_map

from helpers import joint_rotation


@pytest.fixture
def tube():
    v, t = shapes.tube(rings=8, sides=8)
    sk = shapes.chain_skeleton(2)
    return v, t, sk, shapes.nearest_bone_owner(v, t, sk)


def test_empty_mesh():
    with pytest.raises(EmptyMeshError, match="no vertices"):
        bind(np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros(0, int))


def test_no_owned_faces(tube):
    v, t, sk, owner = tube
    with pytest.raises(OwnershipError, match="run segmentation"):
        bind(v, t, np.full(len(t), -1), sk)


def test_a_bone_that_owns_nothing_is_reported_not_warned(tube, recwarn):
    # The Blender layer names such bones once per bind (issue: Real characters, item 7).
    v, t, sk, _ = tube
    report = bind(v, t, np.zeros(len(t), int), sk).report
    assert report.unused_bones == [1]
    assert len(recwarn) == 0


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input(tube, bad):
    v, t, sk, owner = tube
    broken = v.copy()
    broken[3, 1] = bad
    with pytest.raises(InvalidInputError, match="NaN or infinite"):
        bind(broken, t, owner, sk)
    deformer = bind(v, t, owner, sk)
    pose = identity_transforms(2)
    pose[1, 0, 3] = bad
    with pytest.raises(InvalidInputError, match="NaN or infinite"):
        deformer.deform(pose)


def test_pin_out_of_range(tube):
    v, t, sk, owner = tube
    with pytest.raises(InvalidInputError, match=f"pin vertex {len(v)} is outside"):
        bind(v, t, owner, sk, pins=[0, len(v)])


def test_singular_system_without_anchor_pins_or_beta(tube):
    v, t, sk, owner = tube
    with pytest.raises(SingularSystemError, match="set beta > 0"):
        bind(v, t, owner, sk, energy="beta", beta=0.0)


def test_wrong_pose_shape(tube):
    v, t, sk, owner = tube
    with pytest.raises(InvalidInputError, match=r"\(2, 3, 4\)"):
        bind(v, t, owner, sk).deform(np.zeros((3, 4, 4)))


def test_zero_length_bone():
    with pytest.raises(InvalidInputError, match="zero length"):
        Skeleton([[0, 0, 0]], [[0, 0, 0]], [-1])


def test_ngons_are_triangulated_and_zero_area_faces_skipped():
    # A 3x1 strip of quads in the XY plane plus one degenerate triangle (collinear points).
    v = np.array([[x, y, 0.0] for y in (0.0, 1.0) for x in range(4)] + [[4.0, 0, 0], [5.0, 0, 0]])
    corners = np.array([0, 1, 5, 4, 1, 2, 6, 5, 2, 3, 7, 6, 3, 8, 9])
    starts = np.array([0, 4, 8, 12])
    totals = np.array([4, 4, 4, 3])
    sk = Skeleton([[0.0, 0.5, 0]], [[3.0, 0.5, 0]], [-1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        deformer = bind(v, (corners, starts, totals), np.zeros(4, int), sk)
    report = deformer.report
    assert (report.faces, report.triangles, report.skipped_triangles) == (4, 6, 1)
    assert report.orphan_vertices == 2  # the degenerate face's own vertices 8, 9 ride along
    pose = joint_rotation(1, 0, (0, 0, 1), 30.0, (0, 0, 0))
    x = deformer.deform(pose)
    expected = v @ pose[0, :, :3].T
    assert np.abs(x - expected).max() < 1e-9


def test_a_transform_scaled_to_zero_says_what_to_do():
    """Issue 15 item 6: not numpy's "Singular matrix" but what is wrong and what to do."""
    flat = np.diag([1.0, 0.0, 1.0, 1.0])
    for mesh_world, armature_world, who in ((flat, np.eye(4), "mesh"),
                                            (np.eye(4), flat, "armature")):
        with pytest.raises(SingularTransformError, match=f"the {who} object is scaled to zero.*"
                                                         "non-zero scale"):
            space_map(mesh_world, armature_world)
    # A mesh parented to a flattened armature is flattened with it: the armature is named.
    with pytest.raises(SingularTransformError, match="the armature object is scaled to zero"):
        space_map(flat, flat)
    with pytest.raises(SingularTransformError, match="pin object.*bind again"):
        object_motion(np.eye(4), flat, np.eye(4))
    tiny = np.diag([1e-4, 1e-4, 1e-4, 1.0])  # small but not flat: fine
    assert np.allclose(space_map(tiny, np.eye(4)), np.diag([1e4, 1e4, 1e4, 1.0]))


@pytest.mark.parametrize("backend", available_backends())
def test_a_system_that_cannot_be_factorised_says_what_to_do(backend):
    """A new user's Bone Follow of 1e22 made cholespy raise a bare ValueError ("Matrix is not
    positive definite!") from inside an update handler; now it is a SimplexDeformError with
    what to do, which the Blender layer reports (and Bone Follow is capped well below it)."""
    import scipy.sparse as sp

    not_definite = sp.csr_matrix(np.array([[1.0, 2.0], [2.0, 1.0]]))
    singular = sp.csr_matrix(np.array([[1.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(SingularSystemError, match="smaller β or Bone Follow"):
        SparseFactor(not_definite if backend == "cholespy" else singular, backend)
    tube = shapes.tube(rings=6, sides=6)
    skeleton = shapes.chain_skeleton(2)
    owner = shapes.nearest_bone_owner(*tube, skeleton)
    with pytest.raises(InvalidInputError, match="bone_follow must be in"):
        bind(*tube, owner, skeleton, joint_blend=0.3, bone_follow=1e22)
