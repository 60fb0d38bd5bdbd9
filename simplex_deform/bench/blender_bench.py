"""`bench --blender`: frame_set time with Simplex Deform against Blender's Armature modifier on
the same mesh (its own weights), side by side in one run, on CesiumMan as shipped and subdivided;
and bind time. Needs the bpy module."""

import time

import numpy as np

FRAMES = 24
LEVELS = {"as shipped": 0, "~40k": 2, "~150k": 3}  # times each triangle is split in four


def prepare(path, level):
    """Import CesiumMan; merge seam duplicates and split each triangle in four `level` times
    (weights follow) when level > 0."""
    import bpy

    from ..blender.commands import import_skinned

    obj, arm = import_skinned(path)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    if level:
        import bmesh

        bm = bmesh.new()
        bm.from_mesh(obj.data)
        bmesh.ops.remove_doubles(bm, verts=bm.verts, dist=1e-4)
        for _ in range(level):  # each triangle into four; weights are interpolated
            bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=1, use_grid_fill=True)
        bm.to_mesh(obj.data)
        bm.free()
    return obj, arm


def time_frames(scene, frames):
    """Median seconds per frame_set over the frames (after one warm-up pass)."""
    for f in frames[:3]:
        scene.frame_set(f)
    times = []
    for f in frames:
        t0 = time.perf_counter()
        scene.frame_set(f)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


SETTINGS = {"defaults": {}, "plain": {"twist": False, "joint_blend": 0.0}}


def measure(path, name, level, setting):
    import bpy

    obj, arm = prepare(path, level)
    from ..blender import registry
    from ..blender.commands import animation_range, bind_meshes

    scene = bpy.context.scene
    start, end = animation_range(arm, scene)
    frames = [int(f) for f in np.linspace(start, end, FRAMES)]  # every frame a new pose
    armature_s = time_frames(scene, frames)
    t0 = time.perf_counter()
    bind_meshes([obj], arm, SETTINGS[setting], say=lambda line: None)
    bind_s = time.perf_counter() - t0
    s = obj.simplex_deform

    report = registry.get(obj).deformer.report
    simplex_s = time_frames(scene, frames)
    return {"mesh": name, "setting": setting, "vertices": len(obj.data.vertices),
            "faces": len(obj.data.polygons), "armature_ms": 1e3 * armature_s,
            "simplex_ms": 1e3 * simplex_s, "ratio": simplex_s / armature_s,
            "solve_ms": s.frame_ms, "bind_s": bind_s, "path": report.path,
            "drivers": report.drivers, "backend": report.backend}


def main(path, levels=LEVELS, settings=tuple(SETTINGS), say=print):
    say("| mesh | settings | vertices | Armature modifier ms/frame | Simplex Deform ms/frame "
        "| ratio | of which solve+write ms | bind s (incl. segmentation) | path | drivers |")
    say("|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    for name, level in levels.items():
        for setting in settings:
            row = measure(path, name, level, setting)
            rows.append(row)
            say(f"| CesiumMan {row['mesh']} | {setting} | {row['vertices']} "
                f"| {row['armature_ms']:.2f} | {row['simplex_ms']:.2f} | {row['ratio']:.2f} "
                f"| {row['solve_ms']:.2f} | {row['bind_s']:.2f} | {row['path']} "
                f"| {row['drivers']} |")
    return rows


def _robot(data_dir):
    import os

    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=os.path.join(data_dir, "RobotExpressive.glb"))
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    arm.animation_data.action = bpy.data.actions["Dance"]
    return arm


def _procedural(_data_dir):
    import bpy

    from . import characters

    bpy.ops.wm.read_homefile(use_empty=True)
    return characters.build()["armature"]


def _parts_robot(_data_dir):
    import bpy

    from . import characters

    bpy.ops.wm.read_homefile(use_empty=True)
    return characters.build_parts_robot()


CHARACTERS = {"RobotExpressive (Dance)": _robot, "procedural character": _procedural,
              "59-part robot": _parts_robot}


def measure_character(name, data_dir, setting="defaults"):
    """A whole character file: frame_set with Blender's Armature modifiers, then with every mesh
    the rig deforms bound (the rest of the file as it is)."""
    import bpy

    from ..blender import actions
    from ..blender.commands import animation_range

    arm = CHARACTERS[name](data_dir)
    scene = bpy.context.scene
    start, end = animation_range(arm, scene)
    frames = [int(f) for f in np.linspace(start, end, FRAMES)]
    armature_s = time_frames(scene, frames)
    meshes, left = actions.rig_meshes(arm, scene)
    t0 = time.perf_counter()
    actions.bind_meshes(meshes, arm, SETTINGS[setting], say=lambda line: None)
    bind_s = time.perf_counter() - t0
    simplex_s = time_frames(scene, frames)
    return {"mesh": name, "setting": setting, "meshes": len(meshes), "left_out": len(left),
            "vertices": sum(len(o.data.vertices) for o in meshes),
            "armature_ms": 1e3 * armature_s, "simplex_ms": 1e3 * simplex_s,
            "ratio": simplex_s / armature_s, "bind_s": bind_s}


def main_characters(data_dir, settings=tuple(SETTINGS), say=print):
    say("| character | settings | meshes bound (left alone) | vertices bound | Blender ms/frame "
        "| Simplex Deform ms/frame | ratio | bind s |")
    say("|---|---|---|---|---|---|---|---|")
    rows = []
    for name in CHARACTERS:
        for setting in settings:
            row = measure_character(name, data_dir, setting)
            rows.append(row)
            say(f"| {name} | {setting} | {row['meshes']} ({row['left_out']}) "
                f"| {row['vertices']} | {row['armature_ms']:.2f} | {row['simplex_ms']:.2f} "
                f"| {row['ratio']:.1f} | {row['bind_s']:.2f} |")
    return rows
