"""Tests that fail when the behaviour they name is removed (issue: Reliability, item 9): twist
spreading keeps a 180° twist's joint ring by itself, BONE pins hold vertices that the solve alone
would not put on their bone, and the command line's bake writes the live poses."""

import importlib

import bpy
import numpy as np
import pytest

from blender_helpers import (
    DATA,
    bind,
    blender_bone_maps,
    cylinder_rig,
    evaluated_positions,
    pin_in_edit_mode,
    rest_positions,
)


def _twist(arm, degrees):
    pb = arm.pose.bones["upper"]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.0, np.radians(degrees), 0.0)  # about the bone's own (Y) axis
    bpy.context.view_layer.update()


@pytest.mark.parametrize("twist", [True, False])
def test_a_180_degree_twist_keeps_the_joint_ring_only_with_twist_spreading(empty_scene, twist):
    cyl, arm = cylinder_rig()
    s = cyl.simplex_deform
    s.twist, s.limb_blend = twist, 0.0  # no blending: the ring is twist spreading's alone
    assert bind(cyl, arm) == {"FINISHED"}
    _twist(arm, 179.0)
    rest, x = rest_positions(cyl), evaluated_positions(cyl)
    ring = np.abs(rest[:, 2] - 1.0) < 0.25  # the ring of side vertices around the joint
    ring &= np.linalg.norm(rest[:, :2], axis=1) > 0.29
    radius = np.linalg.norm(x[ring, :2], axis=1).min() / 0.3
    if twist:
        assert radius > 0.9
    else:
        assert radius < 0.5  # the candy wrapper spreading avoids


def test_bone_pins_hold_vertices_the_solve_alone_moves_off_their_bone(empty_scene):
    cyl, arm = cylinder_rig()
    cyl.simplex_deform.pin_target = "BONE"
    assert bind(cyl, arm) == {"FINISHED"}
    rest = rest_positions(cyl)
    ring = np.nonzero((rest[:, 2] > 1.15) & (rest[:, 2] < 1.25))[0]  # inside the blend band

    def off_bone():
        pb = arm.pose.bones["upper"]
        pb.rotation_mode = "XYZ"
        pb.rotation_euler = (np.radians(80.0), 0.0, 0.0)
        bpy.context.view_layer.update()
        m = blender_bone_maps(cyl, arm, ["upper"])[0]
        return np.abs(evaluated_positions(cyl)[ring] - (rest[ring] @ m[:, :3].T + m[:, 3])).max()

    without = off_bone()
    pinned = pin_in_edit_mode(cyl, lambda p: (p[:, 2] > 1.15) & (p[:, 2] < 1.25))
    assert np.array_equal(np.sort(pinned), ring)
    with_pins = off_bone()
    assert without > 1e-2 and with_pins < 1e-5, (without, with_pins)


def _read_pc2(path):
    header = np.fromfile(path, dtype=np.dtype([("magic", "S12"), ("version", "<i4"),
                                               ("points", "<i4"), ("start", "<f4"),
                                               ("rate", "<f4"), ("samples", "<i4")]), count=1)[0]
    data = np.fromfile(path, dtype="<f4", offset=32)
    return header, data.reshape(int(header["samples"]), int(header["points"]), 3)


def test_the_command_line_bake_holds_the_live_poses(tmp_path, extension):
    cli = importlib.import_module(extension.__name__ + ".simplex_deform.cli")
    blend = str(tmp_path / "simple.blend")
    assert cli.main(["bind", str(DATA / "RiggedSimple.glb"), "--out", blend]) == 0
    bpy.ops.wm.open_mainfile(filepath=blend)
    obj = next(o for o in bpy.data.objects if o.simplex_deform.is_bound)
    live = {}
    for frame in (1, 7, 13, 20):
        bpy.context.scene.frame_set(frame)
        live[frame] = evaluated_positions(obj)
    assert cli.main(["bake", blend, "--frames", "1:20"]) == 0
    (cache,) = tmp_path.glob("*.pc2")
    header, samples = _read_pc2(cache)
    assert header["start"] == 1.0 and len(samples) == 20
    size = np.linalg.norm(np.ptp(live[1], axis=0))
    for frame, x in live.items():
        assert np.abs(samples[frame - 1] - x).max() < 1e-5 * size
    assert np.abs(samples[19] - samples[0]).max() > 0.1 * size
