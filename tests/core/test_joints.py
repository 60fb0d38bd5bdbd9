"""Joint bands set by the limb (DESIGN.md §1.2) on the procedural quadruped and thick tubes:
the extension's defaults (the limb band, 2.5 radii, one map per band face, 0.8 of the bend
stretch, Joint Follow 0.3) against linear blend skinning with the same weights (README,
"Defaults and why")."""

import numpy as np
import pytest

from simplex_deform.core import mesh, metrics, shapes
from simplex_deform.core.deformer import bind
from simplex_deform.core.errors import InvalidInputError
from simplex_deform.core.joint_follow import DEFAULT_JOINT_FOLLOW
from simplex_deform.core.skeleton import Skeleton
from simplex_deform.core.targets import (
    DEFAULT_BEND_STRETCH,
    DEFAULT_BEND_VOLUME,
    DEFAULT_JOINT_BLEND,
    DEFAULT_TWIST,
)

from helpers import creature_owner, joint_rotation, rigid_placement

DEFAULTS = dict(twist=DEFAULT_TWIST, joint_blend=DEFAULT_JOINT_BLEND, band="limb",
                blend_map="face", bend_stretch=DEFAULT_BEND_STRETCH,
                bend_volume=DEFAULT_BEND_VOLUME, joint_follow=DEFAULT_JOINT_FOLLOW)
X = (1.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def quadruped():
    c = shapes.quadruped()
    owner = creature_owner(c)  # the rig's weights
    return c, owner, bind(c.vertices, c.triangles, owner, c.skeleton, **DEFAULTS)


def _folds(c, x):
    return metrics.fold_overs(c.vertices, x, c.triangles)


POSES = {
    # A short ankle bone between a long shin and a long foot, bent 90° on all four legs.
    "short bones 90°": {f"{leg}_ankle.{s}": (X, 90.0) for leg in ("hind", "fore") for s in "LR"},
    # The chest joint has three children: the neck and both front legs bend at once.
    "branching joint 90°": {"neck": (X, -90.0), "fore_thigh.L": (X, 90.0),
                            "fore_thigh.R": (X, -90.0)},
}


@pytest.mark.parametrize("pose", list(POSES))
def test_the_limb_band_folds_no_more_than_lbs_on_the_quadruped(quadruped, pose):
    c, owner, ours = quadruped
    transforms = shapes.pose_transforms(c.skeleton, c.names, POSES[pose])
    lbs = shapes.linear_blend(c.vertices, c.weights, transforms)
    x = ours.deform(transforms)
    assert _folds(c, lbs) > 0  # the pose is hard: LBS folds here
    assert _folds(c, x) <= _folds(c, lbs)
    assert metrics.area_ratios(c.vertices, x, c.triangles).min() > \
        metrics.area_ratios(c.vertices, lbs, c.triangles).min()


def test_the_quadruped_is_one_closed_skin(quadruped):
    c, owner, _ = quadruped
    pairs = metrics.edge_face_pairs(c.triangles)
    assert 2 * len(pairs) == 3 * len(c.triangles)  # every edge has two faces
    assert metrics.volume(c.vertices, c.triangles) > 0  # outward normals
    # Consistently wound: each directed edge once (shapes.surface_nets turned its y faces
    # inward once, and the volume summed flipped faces: 0.755 instead of 1.212).
    directed = c.triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    assert len(np.unique(directed, axis=0)) == len(directed)
    chest = c.names.index("chest")
    assert np.count_nonzero(c.skeleton.parents == chest) >= 3
    lengths = dict(zip(c.names, c.skeleton.lengths, strict=True))
    assert lengths["hind_ankle.L"] < 0.5 * min(lengths["hind_shin.L"], lengths["hind_foot.L"])


@pytest.mark.parametrize("build", ["finger", "hand", "snake", "thick_limb", "arm", "hexapod",
                                   "u_tube", "octopus", "biped", "long_necked_bird"])
def test_the_bench_creatures_are_closed_skins_with_sound_weights(build):
    """The quality bench's procedural rigs: one closed surface, each directed edge once (wound
    outward: positive volume), no face of next to no area (surface nets at some cell sizes
    leave two sheets in one cell where parts nearly touch, or a sliver that the distortion's
    frame cannot invert), weights summing to 1 with every bone inside the skin's box."""
    c = getattr(shapes, build)()
    directed = c.triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    assert len(np.unique(directed, axis=0)) == len(directed)
    area = mesh.triangle_areas(c.vertices, c.triangles)
    assert area.min() > 1e-5 * area.mean()
    assert 2 * len(metrics.edge_face_pairs(c.triangles)) == 3 * len(c.triangles)
    assert metrics.volume(c.vertices, c.triangles) > 0
    assert np.allclose(c.weights.sum(axis=1), 1.0) and (c.weights >= 0).all()
    lo, hi = c.vertices.min(axis=0), c.vertices.max(axis=0)
    joints = np.concatenate([c.skeleton.heads, c.skeleton.tails])
    assert ((joints >= lo) & (joints <= hi)).all()
    assert set(n for pose in c.poses.values() for n in pose) <= set(c.names)


def _thick_limb():
    """A tube of radius 0.5 over a long, a short (0.2) and a long bone: thicker than the
    middle bone is long."""
    v, t = shapes.tube(rings=89, sides=32, radius=0.5, length=2.2)
    sk = Skeleton(np.array([[0, 0, 0], [0, 0, 1.0], [0, 0, 1.2]]),
                  np.array([[0, 0, 1.0], [0, 0, 1.2], [0, 0, 2.2]]), np.array([-1, 0, 1]))
    return v, t, sk, shapes.nearest_bone_owner(v, t, sk)


def test_a_band_too_narrow_for_the_limb_is_widened():
    v, t, sk, owner = _thick_limb()
    pose = joint_rotation(3, 2, X, 90.0, (0, 0, 1.2))  # the short bone's far joint, 90°
    limb = bind(v, t, owner, sk, **DEFAULTS)
    # The band follows the radius (0.5), not the short bone (0.2): it spills past the bone.
    assert np.all(limb.drivers.band_radius == pytest.approx(0.5, rel=0.05))
    assert np.all(limb.drivers.band_width >= 0.5)
    assert np.all(limb.drivers.band_width > 2 * sk.lengths[1])
    x = limb.deform(pose)
    assert metrics.fold_overs(v, x, t) == 0
    assert metrics.area_ratios(v, x, t).min() >= 0.2
    # The band measured in bone lengths (before issue 11) is narrower than rΔ and folds.
    bone = bind(v, t, owner, sk, twist=True, joint_blend=0.5, band="bone", blend_map="joint")
    xb = bone.deform(pose)
    assert metrics.fold_overs(v, xb, t) > 0
    assert metrics.area_ratios(v, xb, t).min() < 0.2


def test_a_rigid_piece_spanning_nothing_is_not_twisted():
    skin_v, skin_t = shapes.tube(rings=41, sides=24)
    shell_v, shell_t = shapes.tube(rings=11, sides=12, radius=0.4, length=0.6)
    shell_v = shell_v + [0.0, 0.0, 1.2]  # a rigid shell around the forearm
    v = np.concatenate([skin_v, shell_v])
    t = np.concatenate([skin_t, shell_t + len(skin_v)])
    sk = shapes.chain_skeleton(2)
    owner = shapes.nearest_bone_owner(v, t, sk)
    owner[len(skin_t):] = 1
    pose = joint_rotation(2, 1, (0, 0, 1), 150.0, (0, 0, 1))
    x = bind(v, t, owner, sk, **DEFAULTS).deform(pose)
    shell = x[len(skin_v):]
    rigid = shell_v @ pose[1, :, :3].T + pose[1, :, 3]
    assert np.abs(shell - rigid).max() < 1e-9
    # The skin spanning the joint is twisted progressively (it keeps its cross-section), over
    # both bones: the shell is not part of the skin's share (targets.twist_shares), the two
    # halves of the skin are alike, so the twist turns at one rate from z = 0 to z = 2.
    for ring, z in ((10, 0.5), (30, 1.5)):
        r = x[ring * 24:(ring + 1) * 24]
        angle = np.degrees(np.arctan2(r[0, 1] - r[:, 1].mean(), r[0, 0] - r[:, 0].mean()))
        assert angle == pytest.approx(150.0 * z / 2.0, abs=10.0)


@pytest.mark.parametrize("degrees", [60.0, 90.0])
def test_the_bend_stretch_lands_the_limb_end_on_its_bone(degrees, monkeypatch):
    """A band wide enough not to fold rounds the bend, and the limb's end, integrated from
    rotations only, lands off its bone; the bent-beam stretch (targets._bend_parameters)
    shortens the band's inside so that the end lands where the bone puts it. (The squeeze
    floor, which trades some of that for less squeeze, is off here: its own test follows.)"""
    from simplex_deform.core import targets

    monkeypatch.setattr(targets, "SQUEEZE_FLOOR", -np.inf)
    v, t = shapes.tube(rings=40, sides=16, radius=0.25, length=2.0)
    sk = shapes.chain_skeleton(2, 2.0)
    owner = shapes.nearest_bone_owner(v, t, sk)
    transforms = joint_rotation(2, 1, X, degrees, sk.heads[1])
    end = v[:, 2] > 1.8  # the far end of the child's limb
    placed = v[end] @ transforms[1, :, :3].T + transforms[1, :, 3]
    off = {}
    for stretch in (0.0, 1.0):
        d = bind(v, t, owner, sk, **{**DEFAULTS, "bend_stretch": stretch})
        off[stretch] = np.linalg.norm(d.deform(transforms)[end] - placed, axis=1).mean()
    assert off[0.0] > 0.1  # without it the end lands 5-12% of the tube's length off
    assert off[1.0] < 0.1 * off[0.0], off  # 0.065 and 0.067 of it


@pytest.mark.parametrize(("degrees", "follow"), [(90.0, 30.0), (135.0, 10.0)])
def test_bone_follow_holds_the_limb_end_on_its_bone(degrees, follow):
    """With the squeeze floor the band cannot take the whole bend stretch, and at 135° the
    limb's end lands 14% of the tube's length off its bone. The bone follow term pulls the
    faces away from the band's middle onto their maps' placement (deformer.follow_weights):
    the end lands nearer, without a fold. (Measured: 90° 0.061 -> 0.023 at 30; 135° 0.289 ->
    0.081 at 10, where 30 folds 2 edges and 100 folds 8: README, "Bone Follow".)"""
    v, t = shapes.tube(rings=40, sides=16, radius=0.25, length=2.0)
    sk = shapes.chain_skeleton(2, 2.0)
    owner = shapes.nearest_bone_owner(v, t, sk)
    transforms = joint_rotation(2, 1, X, degrees, sk.heads[1])
    end = v[:, 2] > 1.8
    placed = v[end] @ transforms[1, :, :3].T + transforms[1, :, 3]
    off, folds = {}, {}
    for weight in (0.0, follow):
        x = bind(v, t, owner, sk, **DEFAULTS, bone_follow=weight).deform(transforms)
        off[weight] = np.linalg.norm(x[end] - placed, axis=1).mean()
        folds[weight] = metrics.fold_overs(v, x, t)
    assert off[0.0] > 0.05, off
    assert off[follow] < 0.5 * off[0.0], off
    assert folds[follow] == 0, folds
    with pytest.raises(InvalidInputError, match="bone_follow"):
        bind(v, t, owner, sk, **DEFAULTS, bone_follow=-1.0)


def test_bone_follow_holds_a_body_on_its_bones_at_a_branching_joint(quadruped):
    """The chest's three children bend 90° at once: the bands cover the short chest, and the
    parts the rig gives wholly to one bone sit 5.3% of the size off their bones with the
    bands alone (Joint Follow 0); at Bone Follow 100 (which turns Joint Follow off), 2.7% with
    no fold where LBS folds 75 edges. The defaults (Joint Follow 0.3) fold no more either."""
    c, owner, ours = quadruped
    transforms = shapes.pose_transforms(c.skeleton, c.names, POSES["branching joint 90°"])
    lbs = shapes.linear_blend(c.vertices, c.weights, transforms)
    rigid, placed = rigid_placement(c, transforms)
    options = {**DEFAULTS, "joint_follow": 0.0}
    bands = bind(c.vertices, c.triangles, owner, c.skeleton, **options)
    followed = bind(c.vertices, c.triangles, owner, c.skeleton, **options, bone_follow=100.0)
    assert followed.joint_follow is None
    off = {}
    for name, d in (("defaults", ours), ("bands", bands), ("follow", followed)):
        x = d.deform(transforms)
        off[name] = np.linalg.norm(x[rigid] - placed, axis=1).mean()
        assert _folds(c, x) <= 1 < _folds(c, lbs)
    assert off["follow"] < 0.6 * off["bands"], off
    assert off["defaults"] < off["bands"], off


@pytest.mark.parametrize("degrees", [60.0, 90.0])
def test_the_bend_volume_gives_back_the_volume_the_stretch_takes(degrees):
    """The stretch shortens the band along the limb; the bend volume widens its cross-section
    by 1/sqrt of that (targets._widenings), so the tube keeps its volume (without it: 0.95 at
    60°, 0.89 at 90°), and its end lands where the stretch put it, at no extra θ term."""
    v, t = shapes.tube(rings=40, sides=16, radius=0.25, length=2.0)
    sk = shapes.chain_skeleton(2, 2.0)
    owner = shapes.nearest_bone_owner(v, t, sk)
    transforms = joint_rotation(2, 1, X, degrees, sk.heads[1])
    end = v[:, 2] > 1.8
    out = {}
    for share in (0.0, 1.0):
        d = bind(v, t, owner, sk, **{**DEFAULTS, "bend_volume": share})
        out[share] = d.deform(transforms), d.drivers.count, d.drivers.stretch_terms
    volume = {k: metrics.volume_ratio(v, x, t) for k, (x, *_) in out.items()}
    assert volume[0.0] < 0.96 and abs(volume[1.0] - 1.0) < 0.025, volume
    assert metrics.fold_overs(v, out[1.0][0], t) == 0
    moved = out[1.0][0][end].mean(axis=0) - out[0.0][0][end].mean(axis=0)
    assert np.linalg.norm(moved) < 0.005  # 0.25% of its length: the end stays where it was
    assert out[1.0][1:] == out[0.0][1:]  # the same drivers and stretch terms
    with pytest.raises(InvalidInputError, match="bend_volume"):
        bind(v, t, owner, sk, **{**DEFAULTS, "bend_volume": 1.5})


def test_a_bend_too_strong_for_its_band_is_squeezed_no_further_than_the_floor(monkeypatch):
    """At 135° a thin tube's band (2.5 radii) cannot take the whole bend stretch: its inside
    would be asked to shrink past zero and turn inside out. The share is capped per joint and
    frame (targets._stretch_share) so no face shrinks along the limb below SQUEEZE_FLOOR."""
    from simplex_deform.core import targets

    v, t = shapes.tube(rings=40, sides=16, radius=0.25, length=2.0)
    sk = shapes.chain_skeleton(2, 2.0)
    owner = shapes.nearest_bone_owner(v, t, sk)
    transforms = joint_rotation(2, 1, X, 135.0, sk.heads[1])
    floor = targets.SQUEEZE_FLOOR
    folds = {}
    for value in (floor, -np.inf):
        monkeypatch.setattr(targets, "SQUEEZE_FLOOR", value)
        x = bind(v, t, owner, sk, **DEFAULTS).deform(transforms)
        folds[value] = metrics.fold_overs(v, x, t)
    assert folds[-np.inf] > 0, folds  # the full share folds the inside of the bend
    assert folds[floor] == 0, folds


def _twisted(v, t, sk, pose, monkeypatch, rule=None):
    """Deformed positions with the defaults, the parent's share of the twist replaced by
    rule(share) (None: as built)."""
    from simplex_deform.core import targets

    built = targets.twist_shares

    def replaced(*args):
        share, tail = built(*args)
        return rule(share), np.where(rule(share) > 0, tail, -1)

    monkeypatch.setattr(targets, "twist_shares", built if rule is None else replaced)
    return bind(v, t, shapes.nearest_bone_owner(v, t, sk), sk, **DEFAULTS).deform(pose)


def test_a_twist_spread_over_both_bones_shears_half_as_much(monkeypatch):
    """Turned at one rate over parent and child (targets.twist_shares), a 180° twist of a
    tube shears about half as much as over the child alone: the distortion of a twist φ
    over a length L goes as φ²/L."""
    v, t = shapes.tube(rings=41, sides=24)
    sk = shapes.chain_skeleton(2)
    pose = joint_rotation(2, 1, (0, 0, 1), 180.0, (0, 0, 1))
    x = _twisted(v, t, sk, pose, monkeypatch)
    child = _twisted(v, t, sk, pose, monkeypatch, rule=np.zeros_like)
    ours, alone = metrics.distortion(v, x, t), metrics.distortion(v, child, t)
    assert ours == pytest.approx(0.5 * alone, rel=0.1), (ours, alone)
    assert metrics.volume_ratio(v, x, t) == pytest.approx(1.0, abs=0.01)
    assert metrics.area_ratios(v, x, t).min() > 0.95
    assert metrics.fold_overs(v, x, t) == 0


def test_a_thick_parent_takes_a_smaller_share_of_the_twist(monkeypatch):
    """A limb thicker on the parent's side (radius 0.44 at its head, 0.19 at the child's
    tail) is stiffer there: the share by torsional compliance (L²/Σ A r²) puts most of the
    twist on the child, and shears less than an even split or the child alone."""
    from simplex_deform.core import targets

    v, t = shapes.tube(rings=41, sides=24)
    v[:, :2] *= (1.75 - 0.5 * v[:, 2])[:, None]
    sk = shapes.chain_skeleton(2)
    pose = joint_rotation(2, 1, (0, 0, 1), 180.0, (0, 0, 1))
    shares = []
    built = targets.twist_shares

    def spy(*args):
        shares.append(built(*args)[0])
        return built(*args)

    monkeypatch.setattr(targets, "twist_shares", spy)
    bind(v, t, shapes.nearest_bone_owner(v, t, sk), sk, **DEFAULTS)
    monkeypatch.undo()
    assert 0.1 < shares[0][0] < 0.35
    ours = metrics.distortion(v, _twisted(v, t, sk, pose, monkeypatch), t)
    even = _twisted(v, t, sk, pose, monkeypatch, rule=lambda s: np.where(s > 0, 0.5, 0.0))
    child = _twisted(v, t, sk, pose, monkeypatch, rule=np.zeros_like)
    assert ours < 0.85 * metrics.distortion(v, even, t)
    assert ours < 0.85 * metrics.distortion(v, child, t)


def _palm():
    """A tube over a root bone, two sibling bones side by side (a palm's two halves) and a
    finger on one of them; owners by position."""
    v, t = shapes.tube(rings=41, sides=24)
    sk = Skeleton(np.array([[0, 0, 0], [0.1, 0, 1.0], [-0.1, 0, 1.0], [0.1, 0, 1.5]]),
                  np.array([[0, 0, 1.0], [0.1, 0, 1.5], [-0.1, 0, 1.5], [0.1, 0, 2.0]]),
                  np.array([-1, 0, 0, 1]))
    c = v[t].mean(axis=1)
    owner = np.where(c[:, 2] < 1.0, 0, np.where(c[:, 2] >= 1.5, 3, np.where(c[:, 0] >= 0, 1, 2)))
    return v, t, sk, owner


def test_a_branch_takes_none_of_its_childrens_twists():
    """The root has two children (a branch, like a palm or a pelvis): it keeps none of their
    twists; the palm half with one finger (a limb segment) takes a share of the finger's."""
    from simplex_deform.core import bands, targets

    v, t, sk, owner = _palm()
    piece = np.zeros(len(t), np.int64)
    joints = bands.face_joints(sk.parents, owner, piece)
    settings = targets.TargetSettings(twist=True, joint_blend=DEFAULT_JOINT_BLEND)
    share, tail = targets.twist_shares(sk, joints, owner, piece, settings,
                                       v[t].reshape(-1, 3), v[t].mean(axis=1))
    by_child = dict(zip(joints.child.tolist(), share.tolist(), strict=True))
    assert by_child[1] == by_child[2] == 0.0
    assert 0.0 < by_child[3] < 1.0
    finger = int(np.nonzero(joints.child == 3)[0][0])
    assert np.all(tail[owner == 1] == finger) and np.all(tail[owner != 1] == -1)


def test_a_band_holds_only_its_joints_own_bones():
    """The finger's band takes the finger's and its own palm half's faces, not the other
    half's (a cousin, at another joint); the palm's joint takes both halves (siblings meet
    there)."""
    from simplex_deform.core import bands

    v, t, sk, owner = _palm()
    piece = np.zeros(len(t), np.int64)
    joints = bands.face_joints(sk.parents, owner, piece)
    point_face = np.repeat(np.arange(len(t)), 3)
    s = bands.limb_bands(v, t, owner, piece, sk, joints, DEFAULT_JOINT_BLEND)
    by_joint = {(int(a), int(b)): set(owner[point_face[s.point[s.joint == j]]].tolist())
                for j, (a, b) in enumerate(zip(joints.parent, joints.child, strict=True))}
    assert by_joint[(1, 3)] >= {1, 3}
    assert 2 not in by_joint[(1, 3)]
    assert by_joint[(0, 1)] >= {0, 1, 2}


def test_two_bends_at_the_ends_of_a_short_bone_keep_the_floor_together(monkeypatch):
    """A short bone (2.4 radii) bent 90° at both ends, as a curled finger or a U: its two
    joints' bands share its faces, where their squeezes add up. Both shares shrink until the
    sum keeps SQUEEZE_FLOOR (targets._stretch_share); capped per joint only, the inside of the
    U folds."""
    from simplex_deform.core import targets

    v, t = shapes.tube(rings=52, sides=16, radius=0.25, length=2.6)
    sk = Skeleton(np.array([[0, 0, 0], [0, 0, 1.0], [0, 0, 1.6]]),
                  np.array([[0, 0, 1.0], [0, 0, 1.6], [0, 0, 2.6]]), np.array([-1, 0, 1]))
    owner = shapes.nearest_bone_owner(v, t, sk)
    first = joint_rotation(3, 1, X, 90.0, (0, 0, 1.0))
    second = joint_rotation(3, 2, X, 90.0, (0, 0, 1.6))
    pose = np.einsum("bij,bjk->bik", first[:, :, :3], second[:, :, :3])
    pose = np.concatenate([pose, (np.einsum("bij,bj->bi", first[:, :, :3], second[:, :, 3])
                                  + first[:, :, 3])[:, :, None]], axis=2)
    ours = bind(v, t, owner, sk, **DEFAULTS)
    assert len(ours.drivers.overlap_joints) == 1  # the two joints' bands meet on bone 1
    built = targets._overlap_limits
    monkeypatch.setattr(targets, "_overlap_limits",
                        lambda *a: (np.zeros((0, 2), np.int64), np.zeros((0, 4))))
    per_joint = bind(v, t, owner, sk, **DEFAULTS).deform(pose)
    monkeypatch.setattr(targets, "_overlap_limits", built)
    x = ours.deform(pose)
    assert metrics.fold_overs(v, per_joint, t) > 0  # the squeezes added up fold the inside
    assert metrics.fold_overs(v, x, t) == 0
    assert metrics.area_ratios(v, x, t).min() > 0


@pytest.mark.parametrize("pose", ["fist 90° each", "hook 0/90/90"])
def test_a_finger_curled_at_every_joint_folds_no_more_than_lbs(pose):
    """Short phalanges (2–3.6 radii) curled 90° at each joint: both joints' bands cover a
    phalanx, so the bend stretch keeps the squeeze floor over their sum (with the floor per
    joint only the fist folded 28 edges where LBS folds none)."""
    c = shapes.finger()
    owner = creature_owner(c)
    transforms = shapes.pose_transforms(c.skeleton, c.names, c.poses[pose])
    lbs = shapes.linear_blend(c.vertices, c.weights, transforms)
    x = bind(c.vertices, c.triangles, owner, c.skeleton, **DEFAULTS).deform(transforms)
    assert _folds(c, x) <= _folds(c, lbs)
    assert metrics.distortion(c.vertices, x, c.triangles) < \
        metrics.distortion(c.vertices, lbs, c.triangles)
    assert metrics.area_ratios(c.vertices, x, c.triangles).min() > 0


def test_a_part_hidden_by_a_zero_bone_scale_collapses_as_the_rig_does():
    """Scaling a bone to zero hides what it carries (an animation trick): the joint below it
    has no relative map (F_a^-1 does not exist), which raised LinAlgError out of the frame
    handler. Its faces now collapse to the bone's head, and the bone above stays, within 2% of the
    size."""
    v, t = shapes.tube(rings=30, sides=16, radius=0.25, length=3.0)
    sk = shapes.chain_skeleton(bones=3, length=3.0)
    owner = shapes.nearest_bone_owner(v, t, sk)
    d = bind(v, t, owner, sk, **DEFAULTS)
    m = np.tile(np.eye(3, 4), (3, 1, 1))
    head = sk.heads[1]
    m[1:, :, :3] = 0.0  # the middle bone, and its child with it, scaled to zero at its head
    m[1:, :, 3] = head
    x = d.deform(m)
    assert np.isfinite(x).all()
    vertex_owner = np.zeros(len(v), int)
    vertex_owner[t.ravel()] = np.repeat(owner, 3)
    tip, base = vertex_owner == 2, v[:, 2] < 0.5  # the child's faces; the base, past the band
    assert np.linalg.norm(x[tip] - head, axis=1).max() < 0.01 * 3.0
    assert np.abs(x[base] - v[base]).max() < 0.02 * 3.0  # the solve pulls it in a little


def _face_turn(ours, owner, transforms, bone):
    """Degrees between each of `bone`'s faces' target normal and the normal its bone gives
    (owner: per input face)."""
    rest = ours.rest[ours.triangles]
    target = ours.target_points(transforms)
    n0, n1 = (np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]) for p in (rest, target))
    mine = owner[ours.triangle_face] == bone
    ref = n0[mine] @ transforms[bone, :, :3].T
    cos = (ref * n1[mine]).sum(axis=1) / np.linalg.norm(ref, axis=1) / np.linalg.norm(
        n1[mine], axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_a_face_at_a_branching_joint_blends_toward_the_child_it_sits_next_to(quadruped):
    """The pelvis has four children (spine, tail, both hind legs) and is shorter than its
    bands are wide: every pelvis face lies in several of them. Turning three of the children
    the same way, a face takes a share of each in proportion to its h (bands.sibling_shares),
    so it turns by no more than half the largest turn (the tail's 90°, with h rounded to
    1/16: 48°); composed whole, the three half-turns added up to 105° (median 78°; now 35°
    and 25°)."""
    c, owner, ours = quadruped
    pose = {"spine": (X, 60.0), "tail": (X, 90.0), "hind_thigh.R": (X, 60.0)}
    transforms = shapes.pose_transforms(c.skeleton, c.names, pose)
    turn = _face_turn(ours, owner, transforms, c.names.index("pelvis"))
    assert turn.max() <= 45.0 + 90.0 / 32
    assert np.median(turn) < 35.0
