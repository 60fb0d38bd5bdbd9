"""The quality targets (DESIGN.md §3, issue 11) in Blender: the defaults (the limb band with the
bend stretch) and the bone band against the Armature modifier (LBS, DQS) and LBS + Corrective
Smooth, on RiggedSimple (subdivided, owners from its weights) and the procedural quadruped, by the
quality bench."""

import numpy as np
import pytest

from blender_helpers import DATA

BLENDER = ("LBS", "DQS", "LBS + CS")
NO_STRETCH = "SD limb, no bend stretch"


@pytest.fixture(scope="module")
def quality(extension):
    from importlib import import_module

    return import_module(extension.__name__ + ".simplex_deform.bench.quality_bench")


@pytest.fixture(scope="module")
def rigged_simple(quality):
    obj, arm, bone, joint, along = quality.rigged_simple(str(DATA / "RiggedSimple.glb"))
    case = quality.Case(obj, arm)
    groups = [(pose, [lambda k=kind, d=degrees: quality.set_pose(arm, bone, k, d, along)],
               joint if kind == "twist" else None)
              for pose, (kind, degrees) in quality.POSES.items()]
    rows = quality.evaluate(case, groups, ["LBS", "DQS", quality.DEFAULTS, quality.BONE_BAND])
    return {(r["method"], r["pose"]): r for r in rows}


@pytest.fixture(scope="module")
def quadruped(quality):
    obj, arm, creature = quality.quadruped_objects()
    case = quality.Case(obj, arm)
    groups = [(name, [lambda p=p: quality.set_creature_pose(arm, creature, p)], None)
              for name, p in creature.poses.items()]
    rows = quality.evaluate(case, groups, list(BLENDER) + [quality.DEFAULTS, NO_STRETCH])
    return {(r["method"], r["pose"]): r for r in rows}, list(creature.poses)


@pytest.mark.parametrize("pose", ["bend 90°", "bend 135°"])
def test_bends_keep_area_and_fold_less_than_lbs(quality, rigged_simple, pose):
    lbs = rigged_simple["LBS", pose]
    for method in (quality.DEFAULTS, quality.BONE_BAND):
        ours = rigged_simple[method, pose]
        assert ours["min_area"] >= 0.5, method
        assert ours["folds"] <= lbs["folds"], method
        assert ours["distortion"] <= lbs["distortion"], method
        assert ours["volume"] > lbs["volume"], method
    assert rigged_simple[quality.DEFAULTS, pose]["folds"] == 0


def test_a_180_degree_twist_keeps_its_cross_section(quality, rigged_simple):
    ours, lbs = rigged_simple[quality.DEFAULTS, "twist 180°"], rigged_simple["LBS", "twist 180°"]
    assert ours["ring"] >= 0.9 and ours["volume"] >= 0.9
    assert ours["min_area"] >= 0.3 and ours["folds"] == 0
    assert lbs["ring"] < 0.6 and lbs["folds"] > 0  # the candy wrapper we avoid


def test_quadruped_defaults_fold_no_more_than_lbs_dqs_and_corrective_smooth(quality, quadruped):
    """Every pose (short ankle bones bent 90°, knees against ankles, a branching chest and pelvis
    at 60–120°, a stride): no more fold-overs and self-intersecting pairs than any of the
    three; the stretch lands the feet nearer their bones than the band without it (off the
    bones: vertices the rig gives wholly to one bone against that bone's placement)."""
    rows, poses = quadruped
    for pose in poses:
        ours = rows[quality.DEFAULTS, pose]
        for other in BLENDER:
            theirs = rows[other, pose]
            assert ours["folds"] <= theirs["folds"], (pose, other)
            assert ours["intersections"] <= theirs["intersections"], (pose, other)
    assert sum(rows["LBS", p]["folds"] for p in poses) > 0  # the poses are hard for LBS
    for pose in ("ankles 90°", "knees 90°, ankles -90°"):
        assert rows[quality.DEFAULTS, pose]["follow"] < rows[NO_STRETCH, pose]["follow"], pose


def test_the_procedural_characters_rows_meet_the_targets(quality):
    """The bench's two rows of the real-character tests' character (its arm's skin with an elbow
    ball and nine finger segments in the mesh, and its torso): no more fold-overs and crossing
    pairs than LBS, DQS and LBS + CS, less distortion than LBS; the pieces stay rigid, so the
    skin's crossings with the elbow ball are counted as Blender's are."""
    rows = quality.run_procedural_character(list(BLENDER) + [quality.DEFAULTS], lambda s: None)
    by = {(r["case"], r["method"]): r for r in rows}
    assert sorted({r["case"] for r in rows}) == ["procedural character ArmSkin",
                                                 "procedural character Torso"]
    assert _lost(quality, rows) == []
    assert by["procedural character ArmSkin", "LBS"]["intersections"] > 0  # the ball and skin


def test_the_hand_meets_the_targets(quality):
    """The bench's hand (a palm with five three-bone fingers, bands sharing the short
    phalanges): one finger curled, the thumb alone, a fist and a spread. With the single
    squeeze floor on both shares of a short bone, the thumb curled 90° at each joint crossed
    itself in 53 face pairs (DQS 9, LBS + CS 5): targets.OVERLAP_SQUEEZE_FLOOR."""
    rows = quality.run_creature("hand", None, list(BLENDER) + [quality.DEFAULTS],
                                lambda s: None)
    by = {(r["pose"], r["method"]): r for r in rows}
    assert len({r["pose"] for r in rows}) == 4
    assert _lost(quality, rows) == []
    assert by["fist 90° ×3", "LBS"]["folds"] > 0  # the fist is hard for LBS


def _lost(quality, rows):
    """The rows where the defaults miss a target, as the bench says (check_defaults): more
    fold-overs or crossing pairs than LBS, DQS or LBS + CS, or no less distortion than LBS."""
    return [line for line in quality.check_defaults(rows).splitlines()
            if not line.endswith(": wins")]


def test_a_human_built_from_blenders_metarig_bends_its_legs_without_folding(quality):
    """A character made as a Blender user might (bench/rigify_characters.py: Rigify's human
    metarig, a Skin modifier, automatic weights), which the defaults were not chosen on: one
    closed skin, every vertex weighted; a hip raised 80° over a knee bent 110° (the other leg
    30° / 60°, the neck 60°), the defaults fold no face over, cross themselves less than LBS
    and distort less. (The wolf's skin comes out in several pieces under Blender 5.2.)"""
    from importlib import import_module

    package = quality.__name__.rsplit(".", 2)[0]  # ...simplex_deform
    rigify = import_module(package + ".bench.rigify_characters")
    mesh = import_module(package + ".core.mesh")
    obj, arm = rigify.build("human")
    case = quality.Case(obj, arm)
    assert case.weights.sum(axis=1).min() > 0  # bone heat reached every vertex
    assert mesh.connected_components(len(case.rest), case.tris)[0] == 1
    pose = "legs: hips 80°/30°, knees 110°/60°, neck 60°"
    groups = [(pose, [lambda: rigify.set_pose(arm, rigify.poses("human")[pose])], None)]
    rows = {r["method"]: r for r in quality.evaluate(case, groups, ["LBS", quality.DEFAULTS])}
    ours, lbs = rows[quality.DEFAULTS], rows["LBS"]
    assert lbs["folds"] > 0 and ours["folds"] == 0
    assert ours["intersections"] < lbs["intersections"]
    assert ours["distortion"] < lbs["distortion"]


def test_the_tubes_bends_ask_for_another_elbow_or_a_rig_that_does_not_cross(quality):
    """bench --least-distortion (README, Quality): with the vertices the rig gives wholly to one
    bone held on it, smooth-rotation iterations bend the bench tube 90° with less distortion
    than LBS and the defaults, no fold-over and no crossing pair; at 135° the faces the rig
    itself puts wholly on one bone already cross."""
    from importlib import import_module

    package = quality.__name__.rsplit(".", 2)[0]  # ...simplex_deform
    least = import_module(package + ".bench.least_distortion")
    metrics = import_module(package + ".core.metrics")
    obj, arm, bone, _, along = quality.two_bone_tube()
    case = quality.Case(obj, arm)
    quality.set_pose(arm, bone, "bend", 90.0, along)
    case.use_blender("LBS")
    lbs = case.positions("LBS")
    rigid, placed = case.rigid_placement()
    start = case.positions(quality.DEFAULTS)
    start[rigid] = placed
    x = least.least_distortion(case.rest, case.tris, start, rigid, smoothness=16.0,
                               volume=metrics.volume(lbs, case.tris))
    ours, theirs = quality.measure(case, x), quality.measure(case, lbs)
    assert ours["folds"] == 0 and ours["intersections"] == 0 and ours["follow"] < 1e-6
    assert ours["distortion"] < theirs["distortion"]  # 0.0365 against 0.0382
    quality.set_pose(arm, bone, "bend", 135.0, along)
    lbs = case.positions("LBS")
    pairs = quality._overlapping_pairs(lbs, case.tris)
    on_bones = rigid[case.tris].all(axis=1)
    assert np.count_nonzero(on_bones[pairs[:, 0]] & on_bones[pairs[:, 1]]) > 0  # 36
