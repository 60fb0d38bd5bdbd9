"""The quality targets (DESIGN.md §3) on RiggedSimple, subdivided: the defaults against
Blender's Armature modifier on the same poses."""

import pytest

from blender_helpers import DATA

TARGET_METHOD = "SD anchor +twist +blend 0.5"  # the extension's defaults


@pytest.fixture(scope="module")
def rows(extension):
    from importlib import import_module

    quality = import_module(extension.__name__ + ".simplex_deform.bench.quality_bench")
    obj, arm, bone, joint, along = quality.rigged_simple(str(DATA / "RiggedSimple.glb"))
    case = quality.Case(obj, arm)
    out = {}
    for method, activate in quality.methods(case):
        if method not in ("LBS", "DQS (Preserve Volume)", TARGET_METHOD):
            continue
        activate()
        for pose, (kind, degrees) in quality.POSES.items():
            quality.set_pose(arm, bone, kind, degrees, along)
            out[method, pose] = quality.measure(case, case.positions(),
                                                joint if kind == "twist" else None)
        quality.set_pose(arm, bone, "bend", 0.0, along)
    return out


@pytest.mark.parametrize("pose", ["bend 90°", "bend 135°"])
def test_bends_keep_volume_and_area_without_folding(rows, pose):
    ours, lbs = rows[TARGET_METHOD, pose], rows["LBS", pose]
    assert ours["volume"] >= 0.95
    assert ours["min_area"] >= 0.5
    assert ours["folds"] == 0
    assert ours["distortion"] <= lbs["distortion"]
    assert ours["volume"] > lbs["volume"]


def test_a_180_degree_twist_keeps_its_cross_section(rows):
    ours, lbs = rows[TARGET_METHOD, "twist 180°"], rows["LBS", "twist 180°"]
    assert ours["ring"] >= 0.9 and ours["volume"] >= 0.95
    assert ours["min_area"] >= 0.3 and ours["folds"] == 0
    assert lbs["ring"] < 0.6 and lbs["folds"] > 0  # the candy wrapper we avoid
