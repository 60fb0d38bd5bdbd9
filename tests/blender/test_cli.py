"""The command line (python -m simplex_deform), run as a user would, in fresh processes."""

import pathlib
import subprocess
import sys
import time

import bpy
import numpy as np
import pytest

from blender_helpers import DATA

ROOT = pathlib.Path(__file__).resolve().parents[2]


def run(*args, cwd=None):
    done = subprocess.run([sys.executable, "-m", "simplex_deform", *map(str, args)],
                          cwd=cwd or ROOT, capture_output=True, text=True, timeout=600)
    return done.returncode, done.stdout, done.stderr


def pixels(path):
    img = bpy.data.images.load(str(path), check_existing=False)
    try:
        px = np.empty(len(img.pixels), dtype=np.float32)
        img.pixels.foreach_get(px)
        return px
    finally:
        bpy.data.images.remove(img)


def test_demo_writes_posed_frames_and_a_blend_in_under_a_minute(tmp_path, extension):
    t0 = time.perf_counter()
    code, out, err = run("demo", "--out", tmp_path / "demo")
    assert code == 0, err
    assert time.perf_counter() - t0 < 60
    frames = sorted((tmp_path / "demo").glob("frame_*.png"))
    assert len(frames) == 6 and (tmp_path / "demo" / "demo_strip.png").exists()
    assert (tmp_path / "demo" / "demo.blend").exists()
    assert "demo_strip.png" in out and "demo.blend" in out
    first = pixels(frames[0])
    assert all(np.abs(pixels(f) - first).max() > 0.2 for f in frames[1:])


def test_bind_a_gltf_then_render_three_different_frames(tmp_path, extension):
    blend = tmp_path / "cesium.blend"
    code, out, err = run("bind", DATA / "CesiumMan.glb", "--out", blend)
    assert code == 0, err
    assert "bound 'Cesium_Man': 4672 faces, 19 bones" in out
    code, out, err = run("render", blend, "--frames", "1:3", "--out", tmp_path / "frames")
    assert code == 0, err
    frames = sorted((tmp_path / "frames").glob("frame_*.png"))
    assert [f.name for f in frames] == ["frame_0001.png", "frame_0002.png", "frame_0003.png"]
    a, b, c = (pixels(f) for f in frames)
    assert np.abs(a - b).max() > 0.2 and np.abs(b - c).max() > 0.2 and np.abs(a - c).max() > 0.2


def test_bake_writes_a_point_cache_and_saves(tmp_path, extension):
    blend = tmp_path / "simple.blend"
    assert run("bind", DATA / "RiggedSimple.glb", "--out", blend)[0] == 0
    code, out, err = run("bake", blend, "--frames", "1:20")
    assert code == 0, err
    assert "20 frames" in out
    progress = [line for line in out.splitlines() if line.startswith("bake ")]
    assert 2 <= len(progress) <= 11, out  # about every tenth of the frames, not every frame
    caches = list(tmp_path.glob("*.pc2"))
    assert len(caches) == 1 and caches[0].stat().st_size == 32 + 20 * 160 * 12


@pytest.mark.parametrize("args, message", [
    (("bind", "missing.glb", "--out", "x.blend"), "no such file: missing.glb"),
    (("bind", DATA / "ATTRIBUTION.md", "--out", "x.blend"), "unsupported format '.md'"),
    (("bind", DATA / "RiggedSimple.glb", "--mesh", "Nope", "--out", "x.blend"),
     "no mesh named 'Nope'"),
    (("bind", DATA / "RiggedSimple.glb", "--armature", "Nope", "--out", "x.blend"),
     "no armature named 'Nope'"),
    (("bind", DATA / "RiggedSimple.glb", "--out", "x.txt"), "--out must be a .blend file"),
    (("render", "missing.blend", "--out", "frames"), "no such file: missing.blend"),
    (("bake", DATA / "RiggedSimple.glb"), "bake needs a .blend file"),
    (("bind", DATA / "RiggedSimple.glb", "--pins", "feet", "--out", "x.blend"),
     "has no vertex group 'feet' to pin"),  # a typo pinned nothing, silently
])
def test_bad_input_exits_non_zero_with_one_line(tmp_path, args, message, extension):
    code, _, err = run(*args, cwd=tmp_path)
    assert code == 1
    lines = err.strip().splitlines()
    assert lines[-1].startswith("simplex_deform: error:") and message in lines[-1]


def test_a_file_with_nothing_bound_is_an_error(tmp_path, extension):
    bpy.ops.wm.read_homefile(use_empty=True)
    path = tmp_path / "empty.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    code, _, err = run("render", path, "--out", tmp_path / "frames")
    assert code == 1 and "no mesh in this file is bound" in err


def test_the_blender_command_is_the_same_implementation(extension, capsys):
    from importlib import import_module

    cli = import_module(extension.__name__ + ".simplex_deform.cli")
    blender_layer = import_module(extension.__name__ + ".simplex_deform.blender")
    assert blender_layer._cli  # registered as `blender -c simplex_deform`
    assert cli.blender_command(["render", "missing.blend", "--out", "x"]) == 1
    assert "no such file: missing.blend" in capsys.readouterr().err


def test_the_command_line_ranges_are_the_settings_ranges(extension):
    from importlib import import_module

    cli = import_module(extension.__name__ + ".simplex_deform.cli")
    settings = bpy.types.Object.bl_rna.properties["simplex_deform"].fixed_type.properties
    for name, (low, high) in cli.RANGES.items():
        prop = settings[name]
        assert prop.hard_min == low, name
        unbounded = 2**31 - 1 if prop.type == "INT" else 1e30  # an IntProperty's largest
        assert prop.hard_max == high if high is not None else prop.hard_max >= unbounded, name


def test_bind_checks_the_output_folder_before_any_work(tmp_path, extension):
    """Issue 15 item 8: not after importing and binding everything."""
    code, out, err = run("bind", DATA / "CesiumMan.glb", "--out", tmp_path / "missing" / "x.blend")
    assert code == 1
    assert "bound" not in out
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "missing does not exist" in lines[0], err


def test_output_is_quiet_unless_verbose(tmp_path, extension):
    """Issue 15 item 8: the command's own lines only; Blender's (importer INFO lines, operator
    reports, file and render logs, EGL messages) with --verbose."""
    blend = tmp_path / "simple.blend"
    code, out, err = run("bind", DATA / "RiggedSimple.glb", "--out", blend)
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("bound '") and lines[-1] == f"saved {blend}", out
    assert all(line.startswith(("bound '", "left '")) for line in lines[:-1]), out
    assert err == "", err
    code, out, err = run("render", blend, "--frames", "2:2", "--out", tmp_path / "frames")
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0] == "rendering frames 2..2 with BLENDER_WORKBENCH at 640×480", out
    assert len(lines) == 3, out
    assert lines[1] == "rendered frame 2 (1/1)" and lines[2].startswith("wrote 1 frame to ")
    assert err == "", err
    code, out, err = run("bind", DATA / "RiggedSimple.glb", "--out", blend, "--verbose")
    assert code == 0 and "INFO" in out + err and "Saved" in out + err


def test_bench_output_is_the_table_unless_verbose(tmp_path, extension):
    """bench --segmentation prints its table, picture and speed lines only (the importer's INFO
    lines and the renders' logs go with --verbose)."""
    code, out, err = run("bench", "--segmentation", "--data", DATA, "--out", tmp_path)
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("| mesh |") and lines[-1].startswith("speed: "), out
    assert all(line.startswith(("|", "picture (no weights): ", "speed: ")) for line in lines), out
    assert err == "", err
    from simplex_deform.bench import segmentation_bench

    pictures = sorted(p.name for p in tmp_path.glob("segments_*.png"))
    assert pictures == sorted(f"segments_{label.replace(' ', '_')}.png"
                              for label in segmentation_bench.PICTURES)


def test_named_meshes_bind_alone_and_a_refused_one_is_named_once(tmp_path, extension):
    """--mesh binds the named meshes and reports only them; a named mesh that already moves
    with the rig (bone-parented) is refused with one line naming it once."""
    blend = tmp_path / "robot.blend"
    code, out, err = run("bind", DATA / "RobotExpressive.glb", "--mesh", "Hand.L", "--out", blend)
    assert code == 0, err
    lines = out.splitlines()
    assert len(lines) == 2 and lines[0].startswith("bound 'Hand.L': "), out
    assert lines[1] == f"saved {blend}"
    code, out, err = run("bind", DATA / "RobotExpressive.glb", "--mesh", "Head", "--out", blend)
    assert code == 1 and out == ""
    (line,) = err.strip().splitlines()
    assert "'Head' is parented to bone 'Head'" in line and "'Head': 'Head'" not in line, line


def test_of_several_armatures_bind_takes_the_one_meshes_are_deformed_by(tmp_path, extension):
    """A Rigify file holds the metarig beside the generated rig: the rig the meshes' Armature
    modifiers name is taken; with two such rigs, --armature is asked for."""
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(DATA / "RiggedSimple.glb"))
    rig = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    metarig = bpy.data.objects.new("metarig", bpy.data.armatures.new("metarig"))
    bpy.context.scene.collection.objects.link(metarig)
    path = tmp_path / "two.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    code, out, err = run("bind", path, "--out", tmp_path / "bound.blend")
    assert code == 0, err
    assert out.startswith("bound 'Cylinder'")
    other = bpy.data.objects["Cylinder"].copy()
    bpy.context.scene.collection.objects.link(other)
    next(m for m in other.modifiers if m.type == "ARMATURE").object = metarig
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    code, _, err = run("bind", path, "--out", tmp_path / "bound.blend")
    assert code == 1 and "several armatures" in err and rig.name in err and "metarig" in err
    # --mesh takes its own armature; meshes of two armatures, or a wrong --armature, are refused
    code, out, err = run("bind", path, "--mesh", "Cylinder", "--out", tmp_path / "one.blend")
    assert code == 0 and out.startswith("bound 'Cylinder'"), err
    code, _, err = run("bind", path, "--mesh", f"Cylinder,{other.name}", "--out",
                       tmp_path / "one.blend")
    assert code == 1 and "deformed by different armatures" in err
    code, _, err = run("bind", path, "--mesh", "Cylinder", "--armature", "metarig", "--out",
                       tmp_path / "one.blend")
    assert code == 1 and f"is deformed by armature '{rig.name}'" in err, err


def test_a_reader_that_goes_away_does_not_lose_the_bound_file(tmp_path, extension):
    """`bind ... | head -1`: the pipe closes after the first line, and bind still saves."""
    out = tmp_path / "bound.blend"
    done = subprocess.Popen([sys.executable, "-m", "simplex_deform", "bind",
                             str(DATA / "RobotExpressive.glb"), "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    done.stdout.close()  # nobody reads: every line meets a broken pipe
    err = done.stderr.read().decode()
    assert done.wait(timeout=600) == 0, err
    assert out.exists() and "Broken pipe" not in err


def test_render_with_the_files_engine_warns_of_a_scene_without_light(tmp_path, extension):
    bound = tmp_path / "bound.blend"
    assert run("bind", DATA / "RiggedSimple.glb", "--out", bound)[0] == 0
    code, _, err = run("render", bound, "--frames", "1:1", "--engine", "file", "--out",
                       tmp_path / "frames")
    assert code == 0 and "no light and no world" in err, err
