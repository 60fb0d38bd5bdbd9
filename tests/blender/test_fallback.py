"""A file saved while bound, opened where the extension is not running, plays the rig's own
Armature result instead of one frozen pose (DESIGN.md §2, issue 15 item 3); with the extension
the live result is unchanged by saving and loading."""

import json
import os
import subprocess
import sys

import bpy
import numpy as np

from blender_helpers import bind, evaluated_positions, import_rig, rest_positions

FRAMES = range(1, 31, 3)
SAVED_AT = 7

# Runs in a fresh process with the plain bpy module, the extension never enabled.
PLAIN = """
import json, sys
import bpy, numpy as np
path, name, frames, out = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), sys.argv[4]
bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
loaded = [m for m in sys.modules if "simplex_deform" in m.split(".")]
assert not loaded, loaded
obj = bpy.data.objects[name]
def positions():
    mesh = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    co = np.empty(3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)
stack = [(m.type, m.show_viewport, m.show_render) for m in obj.modifiers]
played = []
for f in frames:
    bpy.context.scene.frame_set(f)
    played.append(positions())
for m in obj.modifiers:
    if m.type == "NODES":
        m.show_viewport = False  # what the Armature modifier alone gives
armature = []
for f in frames:
    bpy.context.scene.frame_set(f)
    armature.append(positions())
np.savez(out, played=np.array(played), armature=np.array(armature))
print(json.dumps(stack))
"""


def _armature_flags(obj):
    return [(m.show_viewport, m.show_render) for m in obj.modifiers if m.type == "ARMATURE"]


def _play(obj):
    out = {}
    for f in FRAMES:
        bpy.context.scene.frame_set(f)
        out[f] = evaluated_positions(obj)
    return out


def test_a_saved_file_plays_the_armature_result_without_the_extension(empty_scene, tmp_path):
    obj, arm = import_rig("RiggedSimple")
    name = obj.name
    assert bind(obj, arm) == {"FINISHED"}
    assert _armature_flags(obj) == [(False, False)]
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 30
    live = _play(obj)
    scene.frame_set(SAVED_AT)
    path = str(tmp_path / "bound.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    size = np.linalg.norm(np.ptp(rest_positions(obj), axis=0))

    # With the extension: saving changed nothing it shows, nor does loading the file again.
    assert _armature_flags(obj) == [(False, False)]
    after_save = _play(obj)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects[name]
    assert _armature_flags(obj) == [(False, False)]
    after_load = _play(obj)
    for f in FRAMES:
        assert np.abs(after_save[f] - live[f]).max() < 1e-6 * size
        assert np.abs(after_load[f] - live[f]).max() < 1e-6 * size

    # Without it: Blender's own Armature result on every frame but the one the file was saved
    # at, where the stored solution belongs.
    env = dict(os.environ, BLENDER_USER_CONFIG=str(tmp_path / "config"),
               BLENDER_USER_SCRIPTS=str(tmp_path / "scripts"),
               BLENDER_USER_EXTENSIONS=str(tmp_path / "extensions"))
    out = tmp_path / "plain.npz"
    run = subprocess.run([sys.executable, "-c", PLAIN, path, name, json.dumps(list(FRAMES)),
                          str(out)], capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr[-3000:]
    stack = json.loads(run.stdout.strip().splitlines()[-1])
    assert [t for t, *_ in stack][:2] == ["ARMATURE", "NODES"], stack
    assert stack[0][1:] == [True, True]
    result = np.load(out)
    moved = 0.0
    for k, f in enumerate(FRAMES):
        played, armature = result["played"][k], result["armature"][k]
        expected = live[f] if f == SAVED_AT else armature
        assert np.abs(played - expected).max() < 1e-5 * size, f
        moved = max(moved, np.abs(armature - result["armature"][0]).max())
    assert moved > 0.05 * size  # the rig does move over these frames


def test_an_older_output_group_is_rebuilt_on_load(empty_scene, tmp_path):
    obj, arm = import_rig("RiggedSimple")
    name = obj.name
    assert bind(obj, arm) == {"FINISHED"}
    group = bpy.data.node_groups["Simplex Deform Output"]
    group.nodes.remove(next(n for n in group.nodes if n.bl_idname == "GeometryNodeInputSceneTime"))
    group["simplex_deform_version"] = 1
    path = str(tmp_path / "old.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    group = bpy.data.node_groups["Simplex Deform Output"]
    assert group["simplex_deform_version"] == 3
    assert any(n.bl_idname == "GeometryNodeInputSceneTime" for n in group.nodes)
    obj = bpy.data.objects[name]
    bpy.context.scene.frame_set(12)
    assert np.abs(evaluated_positions(obj) - rest_positions(obj)).max() > 0.05
