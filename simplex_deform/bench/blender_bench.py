"""`bench --blender`: frame_set time with Simplex Deform against Blender's Armature modifier on
the same mesh (its own weights), side by side in one run, on CesiumMan as shipped and subdivided;
bind time, the bind's peak memory and the resident size of the binding. Needs the bpy module."""

import ctypes
import gc
import time

import numpy as np
import scipy.sparse as sp

FRAMES = 24
PASSES = 3  # frame_set passes over the frames; the median over all of them
BIND_REPEATS = 3  # timed binds per row, each from scratch; the median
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


def time_frames(scene, frames, passes=PASSES):
    """Median seconds per frame_set over `passes` passes over the frames (after one warm-up)."""
    for f in frames[:3]:
        scene.frame_set(f)
    times = []
    for _ in range(passes):
        for f in frames:
            t0 = time.perf_counter()
            scene.frame_set(f)
            times.append(time.perf_counter() - t0)
    return float(np.median(times))


# ---- memory (Linux /proc; None elsewhere) ---------------------------------------------------

def _status_mb(key):
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _settle():
    """Collect garbage and hand freed heap back to the system, so resident sizes compare."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _reset_peak():
    """Restart the process's peak resident size (VmHWM) from its current size."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def timed_bind(run):
    """Seconds of run()."""
    gc.collect()
    t0 = time.perf_counter()
    run()
    return time.perf_counter() - t0


def peak_of(run):
    """Peak resident MB of run() above the live size before it (the freed heap handed back
    first, so that what the run reuses is not hidden). Run after the frames are timed:
    handing the heap back made frames timed just after it slower (page faults)."""
    _settle()
    before = _status_mb("VmRSS")
    reset = _reset_peak()
    run()
    peak = _status_mb("VmHWM")
    return None if not reset or before is None or peak is None else peak - before


def _nbytes(value):
    if isinstance(value, np.ndarray):
        return value.nbytes
    if sp.issparse(value):
        if not hasattr(value, "indptr"):
            value = value.tocsr()
        return value.data.nbytes + value.indices.nbytes + value.indptr.nbytes
    return 0


def _factor_mb(deformer):
    """Resident size of the deformer's factor, measured by building it again (cholespy does not
    report its size)."""
    from ..core.factor import SparseFactor

    if deformer.split.factor is None:
        return 0.0
    _settle()
    before = _status_mb("VmRSS")
    again = SparseFactor(deformer.free_matrix, deformer.split.factor.backend)
    _settle()
    after = _status_mb("VmRSS")
    del again
    return None if before is None else max(after - before, 0.0)


def binding_mb(core_bindings):
    """MB held by bindings (core.binding.MeshBinding): their arrays and sparse maps (Φ, the
    per-frame maps, K_ff, index arrays) plus each factor; and Φ's share."""
    seen, arrays, phi, factor = set(), 0, 0, 0.0

    def add(value):
        nonlocal arrays
        if id(value) in seen:
            return
        seen.add(id(value))
        arrays += _nbytes(value)

    for b in core_bindings:
        d = b.deformer
        embedding = getattr(d, "embedding", None)  # a decimated copy's (core.proxy)
        follow = getattr(getattr(d, "copy", d), "joint_follow", None)  # core/joint_follow.py
        for owner in (b, d, getattr(d, "copy", d), d.split, d.drivers, embedding, follow,
                      getattr(follow, "slabs", None)):
            for value in vars(owner).values() if hasattr(owner, "__dict__") else ():
                add(value)
        phi += _nbytes(d.phi) if d.phi is not None else 0
        factor += _factor_mb(d) or 0.0
    return {"binding_mb": arrays / 2**20 + factor, "phi_mb": phi / 2**20, "factor_mb": factor}


SETTINGS = {"defaults": {}, "no joint follow": {"joint_follow": 0.0},
            "every vertex": {"solve_vertices": 0}, "bone band": {"band": "BONE"},
            "plain": {"twist": False, "joint_blend": 0.0, "limb_blend": 0.0}}
# The defaults on a decimated copy (Solve Vertices) against every vertex solved: the largest
# distance of a vertex on any timed frame, in % of the mesh's size (the bound: 0.5%).
COPY_CHECK = ("defaults", "every vertex")
# The characters are far below Solve Vertices: "every vertex" would be the defaults again.
CHARACTER_SETTINGS = tuple(s for s in SETTINGS if s != "every vertex")


def _header(first, settings, rest):
    """A table header: `first` columns, ms (ratio) per setting, then `rest` columns, each
    naming the settings in order."""
    names = " / ".join(settings)
    cells = first + [f"{s} ms (ratio)" for s in settings] + [c.format(names) for c in rest]
    return "| " + " | ".join(cells) + " |\n|" + "---|" * len(cells)


def _bind_repeated(bind, unbind, repeats=BIND_REPEATS):
    """Bind `repeats` times from scratch (unbinding between); the median seconds."""
    seconds = []
    for i in range(repeats):
        if i:
            unbind()
        seconds.append(timed_bind(bind))
    return float(np.median(seconds))


def _bind_memory(bind, unbind, bindings):
    """After the timings: bind once more from scratch for the peak, then what it holds."""
    unbind()
    peak = peak_of(bind)
    return {"peak_mb": peak, **binding_mb(bindings())}


def measure(path, name, level, setting):
    import bpy

    obj, arm = prepare(path, level)
    from ..blender import actions, registry
    from ..blender.commands import animation_range, bind_meshes

    scene = bpy.context.scene
    start, end = animation_range(arm, scene)
    frames = [int(f) for f in np.linspace(start, end, FRAMES)]  # every frame a new pose
    armature_s = time_frames(scene, frames)
    def bind():
        bind_meshes([obj], arm, SETTINGS[setting], say=lambda line: None)

    bind_s = _bind_repeated(bind, lambda: actions.unbind(obj))
    s = obj.simplex_deform

    report = registry.get(obj).deformer.report
    simplex_s = time_frames(scene, frames)
    solve_ms = s.frame_ms
    positions = _frame_positions(obj, scene, frames) if setting in COPY_CHECK else None
    memory = _bind_memory(bind, lambda: actions.unbind(obj), lambda: [registry.get(obj).core])
    return {"mesh": name, "setting": setting, "vertices": len(obj.data.vertices),
            "copy_vertices": report.solve_vertices, "positions": positions,
            "faces": len(obj.data.polygons), "armature_ms": 1e3 * armature_s,
            "simplex_ms": 1e3 * simplex_s, "ratio": simplex_s / armature_s,
            "solve_ms": solve_ms, "bind_s": bind_s, **memory, "path": report.path,
            "drivers": report.drivers, "backend": report.backend}


def _frame_positions(obj, scene, frames):
    """(frames, n, 3) the evaluated mesh's positions on each frame."""
    import bpy

    out = []
    for f in frames:
        scene.frame_set(f)
        mesh = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
        co = np.empty(3 * len(mesh.vertices), np.float32)
        mesh.vertices.foreach_get("co", co)
        out.append(co.reshape(-1, 3).astype(np.float64))
    return np.stack(out)


def copy_deviation(by):
    """% of the mesh's size: the largest distance between the defaults on a decimated copy and
    every vertex solved, over the timed frames (None when the defaults solved every vertex)."""
    copy, full = (by.get(setting) for setting in COPY_CHECK)
    if copy is None or full is None or not copy["copy_vertices"]:
        return None
    size = float(np.linalg.norm(np.ptp(full["positions"][0], axis=0)))
    return 100.0 * float(np.linalg.norm(copy["positions"] - full["positions"], axis=2).max()) / size


def _mb(x):
    return "—" if x is None else f"{x:.0f}"


def main(path, levels=LEVELS, settings=tuple(SETTINGS), say=print):
    """One line per mesh size: the defaults, the bone band and the plain settings (twist
    spreading and joint blending off), each measured side by side with its own
    Armature-modifier run."""
    say(_header(["CesiumMan", "vertices", "Armature modifier ms"], settings,
                ["bind s ({})", "peak MB in bind", "binding MB (of which Φ)", "path, drivers",
                 "defaults: copy vertices, % off every vertex"]))
    rows = []
    for name, level in levels.items():
        by = {setting: measure(path, name, level, setting) for setting in settings}
        deviation = copy_deviation(by)
        for r in by.values():
            r.pop("positions")
            r["copy_deviation_percent"] = deviation
        rows += list(by.values())
        first = next(iter(by.values()))
        arm_ms = float(np.median([r["armature_ms"] for r in by.values()]))
        cells = [f"{r['simplex_ms']:.2f} ({r['ratio']:.1f}×)" for r in by.values()]
        copy = by.get("defaults", first)
        check = "—" if deviation is None else f"{copy['copy_vertices']:,}, {deviation:.2f}%"
        say(f"| {name} | {first['vertices']:,} | {arm_ms:.2f} | " + " | ".join(cells)
            + " | " + " / ".join(f"{r['bind_s']:.2f}" for r in by.values())
            + " | " + " / ".join(_mb(r["peak_mb"]) for r in by.values())
            + " | " + " / ".join(f"{r['binding_mb']:.0f} ({r['phi_mb']:.0f})"
                                 for r in by.values())
            + " | " + ", ".join(f"{r['path']} {r['drivers']}" for r in by.values())
            + f" | {check} |")
    return rows


def _robot(data_dir, action="Dance"):
    import os

    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=os.path.join(data_dir, "RobotExpressive.glb"))
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    arm.animation_data.action = bpy.data.actions[action]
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


# Dance holds the hands still on swinging arms (each frame one rigid motion of the last solve,
# core.binding); in ThumbsUp the fingers move (a solve every frame).
CHARACTERS = {"RobotExpressive (Dance)": _robot,
              "RobotExpressive (ThumbsUp)": lambda data_dir: _robot(data_dir, "ThumbsUp"),
              "procedural character": _procedural, "59-part robot": _parts_robot}


def measure_character(name, data_dir, setting="defaults"):
    """A whole character file: frame_set with Blender's Armature modifiers, then with every mesh
    the rig deforms bound (the rest of the file as it is)."""
    import bpy

    from ..blender import actions, registry
    from ..blender.commands import animation_range

    arm = CHARACTERS[name](data_dir)
    scene = bpy.context.scene
    start, end = animation_range(arm, scene)
    frames = [int(f) for f in np.linspace(start, end, FRAMES)]
    armature_s = time_frames(scene, frames)
    meshes, left = actions.rig_meshes(arm, scene)
    def bind():
        actions.bind_meshes(meshes, arm, SETTINGS[setting], say=lambda line: None)

    def unbind():
        for o in meshes:
            actions.unbind(o)

    bind_s = _bind_repeated(bind, unbind)
    simplex_s = time_frames(scene, frames)
    memory = _bind_memory(bind, unbind, lambda: [registry.get(o).core for o in meshes
                                                 if registry.get(o) is not None])
    return {"mesh": name, "setting": setting, "meshes": len(meshes), "left_out": len(left),
            "vertices": sum(len(o.data.vertices) for o in meshes),
            "armature_ms": 1e3 * armature_s, "simplex_ms": 1e3 * simplex_s,
            "ratio": simplex_s / armature_s, "bind_s": bind_s, **memory}


def main_characters(data_dir, settings=CHARACTER_SETTINGS, say=print):
    say(_header(["character", "meshes bound (left alone)", "vertices bound", "Blender ms/frame"],
                settings, ["bind s ({})", "peak MB in bind", "binding MB"]))
    rows = []
    for name in CHARACTERS:
        by = {setting: measure_character(name, data_dir, setting) for setting in settings}
        rows += list(by.values())
        first = next(iter(by.values()))
        arm_ms = float(np.median([r["armature_ms"] for r in by.values()]))
        cells = [f"{r['simplex_ms']:.2f} ({r['ratio']:.1f}×)" for r in by.values()]
        say(f"| {name} | {first['meshes']} ({first['left_out']}) | {first['vertices']:,} "
            f"| {arm_ms:.2f} | " + " | ".join(cells)
            + " | " + " / ".join(f"{r['bind_s']:.2f}" for r in by.values())
            + " | " + " / ".join(_mb(r["peak_mb"]) for r in by.values())
            + " | " + " / ".join(f"{r['binding_mb']:.0f}" for r in by.values()) + " |")
    return rows
