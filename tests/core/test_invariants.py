"""Correctness invariants of the solver (DESIGN.md §3): rigid invariance, scale, Φ = solve."""

import numpy as np
import pytest

from simplex_deform.core import shapes
from simplex_deform.core.deformer import bind
from simplex_deform.core.factor import available_backends
from simplex_deform.core.skeleton import Skeleton

from helpers import joint_rotation, random_rigid

MODES = {
    "anchor": {"energy": "anchor"},
    "beta": {"energy": "beta", "beta": 1.0},
    "pinned": {"energy": "anchor", "pins": [0, 5, 17]},
}
TARGETS = {
    "plain": {},
    "twist+blend": {"twist": True, "joint_blend": 0.3},
    "exact": {"twist": True, "joint_blend": 0.3, "levels": None},
    # The extension's defaults, Joint Follow's correction included.
    "defaults": {"twist": True, "joint_blend": 2.5, "band": "limb", "blend_map": "face",
                 "bend_stretch": 0.8, "bend_volume": 0.75, "joint_follow": 0.3},
}


def _tube():
    v, t = shapes.tube(rings=12, sides=10)
    sk = shapes.chain_skeleton(2)
    return v, t, sk, shapes.nearest_bone_owner(v, t, sk)


def _grid():
    v, t = shapes.grid(nx=16, ny=8)
    v[:, 2] = 0.4  # a flat mesh at constant z: the 2D mode must keep it
    sk = Skeleton([[0.0, 0, 0.4], [1.0, 0, 0.4]], [[1.0, 0, 0.4], [2.0, 0, 0.4]], [-1, 0])
    return v, t, sk, shapes.nearest_bone_owner(v, t, sk)


def _planar_rigid(rng):
    a = rng.uniform(0, 2 * np.pi)
    m = np.eye(3, 4)
    m[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    m[:2, 3] = rng.normal(size=2)
    return m


@pytest.mark.parametrize("targets", TARGETS)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("dim", [3, 2])
def test_one_rigid_motion_of_every_bone_moves_the_mesh_rigidly(dim, mode, targets, rng):
    v, t, sk, owner = _tube() if dim == 3 else _grid()
    deformer = bind(v, t, owner, sk, **MODES[mode], **TARGETS[targets])
    assert deformer.dim == dim
    size = np.ptp(v, axis=0).max()
    for _ in range(3):
        motion = random_rigid(rng) if dim == 3 else _planar_rigid(rng)
        x = deformer.deform(np.stack([motion, motion]))
        expected = v @ motion[:, :3].T + motion[:, 3]
        assert np.abs(x - expected).max() < 1e-9 * size
    if dim == 2:
        assert np.array_equal(x[:, 2], v[:, 2])


@pytest.mark.parametrize("mode", ["anchor", "beta"])
def test_scaling_the_scene_by_ten_scales_the_result_by_ten(mode, rng):
    v, t, sk, owner = _tube()
    pose = joint_rotation(2, 1, (1, 0, 0), 70, (0, 0, 1))
    pose[:, :, 3] += [0.3, -0.2, 0.1]
    settings = dict(energy=mode, twist=True, joint_blend=0.3)
    x = bind(v, t, owner, sk, **settings).deform(pose)
    scaled_pose = pose.copy()
    scaled_pose[:, :, 3] *= 10
    x10 = bind(10 * v, t, owner, sk.scaled(10), **settings).deform(scaled_pose)
    assert np.abs(x10 - 10 * x).max() < 1e-9 * 10 * np.ptp(v)
    assert np.abs(x - v).max() > 0.1  # the pose really deforms


@pytest.mark.parametrize("targets", ["plain", "twist+blend"])
def test_phi_path_equals_solve_path(targets, rng):
    v, t, sk, owner = _tube()
    deformer = bind(v, t, owner, sk, path="phi", **TARGETS[targets])
    assert deformer.phi is not None
    for _ in range(4):
        pose = np.stack([random_rigid(rng), random_rigid(rng)])
        pose[:, :, :3] *= rng.uniform(0.8, 1.2, size=(2, 1, 3))  # non-rigid too
        a = deformer.deform(pose, path="phi")
        b = deformer.deform(pose, path="solve")
        assert np.abs(a - b).max() <= 1e-10 * np.abs(b).max()
        assert np.abs(a - v).max() > 0.1


@pytest.mark.parametrize("dim", [3, 2])
def test_phi_leaves_out_the_translations_no_vertex_sees(dim, rng):
    """Anchored, with hard boundaries, the energy sees each bone's rotation but only the
    anchor's bone's translation: Φ holds the other bone's T' row no more, and still equals the
    solve; the β term sees every translation."""
    v, t, sk, owner = _tube() if dim == 3 else _grid()
    rows = (dim + 1) * sk.count
    plain = bind(v, t, owner, sk, path="phi")
    assert plain.phi.shape[1] == rows - (sk.count - 1)
    assert bind(v, t, owner, sk, path="phi", energy="beta").phi.shape[1] == rows
    for _ in range(3):
        pose = np.stack([random_rigid(rng), random_rigid(rng)]) if dim == 3 else \
            np.stack([_planar_rigid(rng), _planar_rigid(rng)])
        pose[:, :, 3] *= 50.0  # far translations: a dropped row that mattered would show
        a, b = plain.deform(pose, path="phi"), plain.deform(pose, path="solve")
        assert np.abs(a - b).max() <= 1e-10 * np.abs(b).max()
        moved = pose.copy()
        moved[1, :, 3] += 7.0  # the child's translation alone: it moves nothing
        assert np.abs(plain.deform(moved, path="phi") - a).max() <= 1e-10 * np.abs(a).max()


def test_auto_path_measures_both_and_keeps_the_faster():
    v, t, sk, owner = _tube()
    report = bind(v, t, owner, sk).report
    assert set(report.frame_seconds) == {"solve", "phi"}
    assert report.path == min(report.frame_seconds, key=report.frame_seconds.get)


@pytest.mark.parametrize("mode", ["anchor", "beta"])
def test_moving_the_rest_scene_only_moves_the_result(mode):
    """The energy does not depend on where the origin is (the β term compares centroids)."""
    v, t, sk, owner = _tube()
    pose = joint_rotation(2, 1, (1, 0, 0), 90, (0, 0, 1))
    x = bind(v, t, owner, sk, energy=mode).deform(pose)
    shift = np.array([30.0, -12.0, 5.0])
    moved = Skeleton(sk.heads + shift, sk.tails + shift, sk.parents)
    moved_pose = pose.copy()
    moved_pose[:, :, 3] += shift - np.einsum("bij,j->bi", pose[:, :, :3], shift)
    x_moved = bind(v + shift, t, owner, moved, energy=mode).deform(moved_pose)
    assert np.abs(x_moved - shift - x).max() < 1e-9 * np.abs(shift).max()


@pytest.mark.parametrize("solver", available_backends())
def test_every_factorisation_backend_gives_the_same_result(solver, rng):
    v, t, sk, owner = _tube()
    pose = np.stack([random_rigid(rng), random_rigid(rng)])
    reference = bind(v, t, owner, sk, solver="superlu", path="solve").deform(pose)
    deformer = bind(v, t, owner, sk, solver=solver, path="solve")
    assert deformer.report.backend == solver
    assert np.abs(deformer.deform(pose) - reference).max() <= 1e-10 * np.abs(reference).max()


def test_float32_phi_is_within_display_precision(rng):
    v, t, sk, owner = _tube()
    pose = np.stack([random_rigid(rng), random_rigid(rng)])
    exact = bind(v, t, owner, sk, path="solve").deform(pose)
    fast = bind(v, t, owner, sk, path="phi", phi_dtype="float32")
    assert fast.phi.dtype == np.float32
    assert np.abs(fast.deform(pose) - exact).max() < 1e-5 * np.abs(exact).max()


def test_a_rigid_motion_of_the_last_pose_reuses_the_last_solve(rng, monkeypatch):
    """core.binding.MeshBinding: when every bone the mesh reads moved by one rigid motion since
    the last solve (a hand held still on a swinging arm), a frame is that motion of the last
    positions, not a solve, and equal to solving; any other change solves."""
    from simplex_deform.core.binding import FramePose, MeshBinding

    v, t = shapes.tube(rings=30, sides=12)
    sk = shapes.chain_skeleton(2)
    owner = shapes.nearest_bone_owner(v, t, sk)
    d = bind(v, t, owner, sk, twist=True, joint_blend=2.5, band="limb", blend_map="face",
             bend_stretch=0.8, bend_volume=0.75, joint_follow=0.3)
    assert d.joint_follow is not None  # its correction moves with the rig too
    rest = np.tile(np.eye(4), (2, 1, 1))  # bone.matrix_local = I: pose matrices are the maps

    def frame(maps):
        pose = np.tile(np.eye(4), (2, 1, 1))
        pose[:, :3] = maps
        return FramePose(mesh_world=np.eye(4), armature_world=np.eye(4), pose_matrices=pose)

    def moved(motion, maps):
        out = np.einsum("ij,bjk->bik", motion[:, :3], maps)
        out[:, :, 3] += motion[:, 3]
        return out

    solves = []
    deform = d.deform
    monkeypatch.setattr(d, "deform", lambda *a: solves.append(1) or deform(*a))
    live = MeshBinding(d, np.arange(len(v)), rest)
    bent = joint_rotation(2, 1, (1, 0, 0), 70.0, (0, 0, 1))
    live.deform(frame(bent))
    size = np.linalg.norm(np.ptp(v, axis=0))
    for _ in range(3):
        pose = frame(moved(random_rigid(rng), bent))
        x = live.deform(pose)
        assert np.abs(x - MeshBinding(d, np.arange(len(v)), rest).deform(pose)).max() \
            < 1e-9 * size
    assert len(solves) == 1 + 3  # the first frame and each fresh binding's
    other = frame(moved(random_rigid(rng), joint_rotation(2, 1, (1, 0, 0), 40.0, (0, 0, 1))))
    x = live.deform(other)
    assert len(solves) == 5  # the joint bent further: solved
    assert np.abs(x - MeshBinding(d, np.arange(len(v)), rest).deform(other)).max() < 1e-9 * size


@pytest.mark.parametrize("pieces", ["one skin", "rigid pieces"])
def test_a_nan_pose_is_refused_on_every_path(pieces):
    """NaN passes no tolerance test: the rigid-motion reuse took a NaN pose for a rigid motion
    of the last one and returned NaN (or the old positions), and the rigid pieces' batch
    never looked; both now raise the frame's clear error."""
    from simplex_deform.core.binding import FramePose, MeshBinding
    from simplex_deform.core.errors import InvalidInputError

    v, t = shapes.tube(rings=10, sides=8, length=2.0)
    sk = shapes.chain_skeleton(2)
    if pieces == "one skin":
        owner = shapes.nearest_bone_owner(v, t, sk)
    else:  # two tubes, one on each bone
        v = np.vstack([v * [1, 1, 0.45], v * [1, 1, 0.45] + [0, 0, 1.05]])
        t = np.vstack([t, t + len(v) // 2])
        owner = np.repeat([0, 1], len(t) // 2)
    binding = MeshBinding(bind(v, t, owner, sk), np.arange(len(v)), np.tile(np.eye(4), (2, 1, 1)))
    assert binding.rigid == (pieces == "rigid pieces")
    pose = np.tile(np.eye(4), (2, 1, 1))
    binding.deform(FramePose(np.eye(4), np.eye(4), pose))
    pose[1, 0, 3] = np.nan
    with pytest.raises(InvalidInputError, match="NaN or infinite"):
        binding.deform(FramePose(np.eye(4), np.eye(4), pose))


def test_a_pose_beyond_float_range_is_refused_not_written():
    """Bones scaled and moved by about 1e308 (Blender clamps an infinite location to 3.4e38,
    and products of such values overflow): the solve's positions come out infinite, and the
    frame says so instead of writing them (inf reached 36 of RiggedSimple's vertices)."""
    from simplex_deform.core.binding import FramePose, MeshBinding
    from simplex_deform.core.errors import InvalidInputError

    v, t = shapes.tube(rings=10, sides=8, length=2.0)
    sk = shapes.chain_skeleton(2)
    binding = MeshBinding(bind(v, t, shapes.nearest_bone_owner(v, t, sk), sk),
                          np.arange(len(v)), np.tile(np.eye(4), (2, 1, 1)))
    pose = np.tile(np.eye(4), (2, 1, 1))
    pose[:, :3, :3] *= 1e308  # finite, but the moved points overflow
    pose[:, :3, 3] = 1.79e308
    with np.errstate(over="ignore", invalid="ignore"), \
            pytest.raises(InvalidInputError, match="beyond the range"):
        binding.deform(FramePose(np.eye(4), np.eye(4), pose))
