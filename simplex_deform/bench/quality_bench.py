"""`bench --quality`: Simplex Deform against Blender's Armature modifier (linear blend skinning
and "Preserve Volume"), same mesh, same pose (DESIGN.md §3). Needs the bpy module."""

import json
import os

import numpy as np

from ..core import metrics
from ..core.mesh import triangulate_polygons

VARIANTS = {  # name: (energy, twist, joint_blend)
    "SD anchor": ("ANCHOR", False, 0.0),
    "SD anchor +twist": ("ANCHOR", True, 0.0),
    "SD anchor +blend": ("ANCHOR", False, 0.3),
    "SD anchor +twist +blend": ("ANCHOR", True, 0.3),
    "SD anchor +twist +blend 0.5": ("ANCHOR", True, 0.5),
    "SD β": ("BETA", False, 0.0),
    "SD β +twist": ("BETA", True, 0.0),
    "SD β +blend": ("BETA", False, 0.3),
    "SD β +twist +blend": ("BETA", True, 0.3),
}
LBS = {"LBS": False, "DQS (Preserve Volume)": True}
POSES = {"bend 90°": ("bend", 90.0), "bend 135°": ("bend", 135.0),
         "twist 90°": ("twist", 90.0), "twist 180°": ("twist", 180.0)}
ANIMATED = ("RiggedFigure", "CesiumMan", "Fox")
PICTURE_METHOD = "SD anchor +twist +blend 0.5"  # the defaults


class Case:
    """One mesh object with an armature, its welded triangles and the ways to deform it."""

    def __init__(self, obj, arm):
        from ..blender import inputs

        self.obj, self.arm = obj, arm
        arrays = inputs.read_mesh(obj)
        corners, starts, totals = arrays.polygons
        self.tris, _ = triangulate_polygons(corners, starts, totals)
        self.weld = arrays.weld_index
        first = np.full(len(arrays.vertices), -1)
        first[self.weld[::-1]] = np.arange(len(self.weld))[::-1]
        self.representative = first  # one original vertex per welded vertex
        self.rest = arrays.vertices

    def welded(self, positions):
        return positions[self.representative]

    def use_lbs(self, preserve_volume):
        from ..blender import output

        for mod in self.obj.modifiers:
            if mod.type == "ARMATURE":
                mod.show_viewport = mod.show_render = True
                mod.use_deform_preserve_volume = preserve_volume
        live = output.find_modifier(self.obj)
        if live is not None:
            live.show_viewport = live.show_render = False

    def use_simplex(self, energy, twist, joint_blend):
        from ..blender.commands import bind_meshes

        settings = {"energy": energy, "twist": twist, "joint_blend": joint_blend, "beta": 1.0}
        bind_meshes([self.obj], self.arm, settings, say=lambda line: None)

    def positions(self):
        import bpy

        from ..blender.mesh_io import vertex_positions

        depsgraph = bpy.context.evaluated_depsgraph_get()
        return self.welded(vertex_positions(self.obj.evaluated_get(depsgraph).data))


def measure(case, x, joint=None):
    from ..blender.raycast import self_intersections

    rest, tris = case.rest, case.tris
    row = {"volume": metrics.volume_ratio(rest, x, tris),
           "distortion": metrics.distortion(rest, x, tris),
           "min_area": float(metrics.area_ratios(rest, x, tris).min()),
           "folds": metrics.fold_overs(rest, x, tris),
           "intersections": self_intersections(x, tris)}
    if joint is not None:
        row["ring"] = ring_radius(rest, x, joint)
    return row


def ring_radius(rest, x, joint):
    """Mean distance of the vertices in a thin slab at the joint plane (the 2% of vertices
    nearest it, at least 8) from their centroid, posed over rest."""
    point, axis = joint
    height = np.abs((rest - point) @ axis)
    ring = np.argsort(height)[: max(8, len(rest) // 50)]
    r0 = np.linalg.norm(rest[ring] - rest[ring].mean(axis=0), axis=1).mean()
    r1 = np.linalg.norm(x[ring] - x[ring].mean(axis=0), axis=1).mean()
    return float(r1 / r0)


def two_bone_tube():
    """A capped tube along Z in [0, 2] (radius 0.25, 40 rings of 32), two connected bones,
    Blender's automatic weights for the Armature modifier."""
    import bmesh
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    mesh = bpy.data.meshes.new("Tube")
    bm = bmesh.new()
    bmesh.ops.create_cone(bm, cap_ends=True, cap_tris=True, segments=32, radius1=0.25,
                          radius2=0.25, depth=2.0)
    bmesh.ops.translate(bm, vec=(0, 0, 1), verts=bm.verts)
    for z in np.linspace(0.05, 1.95, 39):
        geom = bm.verts[:] + bm.edges[:] + bm.faces[:]
        bmesh.ops.bisect_plane(bm, geom=geom, plane_co=(0, 0, z), plane_no=(0, 0, 1))
    bmesh.ops.triangulate(bm, faces=bm.faces[:])
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new("Tube", mesh)
    bpy.context.scene.collection.objects.link(obj)
    data = bpy.data.armatures.new("TubeRig")
    arm = bpy.data.objects.new("TubeRig", data)
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    lower = data.edit_bones.new("lower")
    lower.head, lower.tail = (0, 0, 0), (0, 0, 1)
    upper = data.edit_bones.new("upper")
    upper.head, upper.tail, upper.parent, upper.use_connect = (0, 0, 1), (0, 0, 2), lower, True
    bpy.ops.object.mode_set(mode="OBJECT")
    for o in bpy.context.view_layer.objects:
        o.select_set(o in (obj, arm))
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    return obj, arm, "upper", (np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0])), \
        np.array([0.0, 0.0, 1.0])


def rigged_simple(path):
    """RiggedSimple with each triangle split in four twice (its weights interpolated)."""
    import bmesh

    from ..blender.commands import import_skinned

    obj, arm = import_skinned(path)
    if arm.animation_data is not None:
        arm.animation_data.action = None  # the poses are set by hand
    for pb in arm.pose.bones:
        pb.matrix_basis.identity()
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.remove_doubles(bm, verts=bm.verts, dist=1e-4)
    bmesh.ops.triangulate(bm, faces=bm.faces[:])
    for _ in range(2):
        bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=1, use_grid_fill=True)
    bm.to_mesh(obj.data)
    bm.free()
    child = next(b for b in arm.data.bones if b.parent is not None)
    along_arm = np.array(child.head_local - child.parent.head_local)  # the limb, joint to joint
    to_mesh = np.array(obj.matrix_world.inverted() @ arm.matrix_world)
    head = to_mesh[:3, :3] @ np.array(child.head_local) + to_mesh[:3, 3]
    axis = to_mesh[:3, :3] @ along_arm
    return obj, arm, child.name, (head, axis / np.linalg.norm(axis)), along_arm


def set_pose(arm, bone, kind, degrees, segment_axis):
    """Rotate `bone` about the limb's own axis (twist) or a perpendicular one (bend), given in
    armature space: imported bones' local axes need not follow the limb."""
    import bpy
    from mathutils import Quaternion, Vector

    pb = arm.pose.bones[bone]
    pb.rotation_mode = "QUATERNION"
    along = Vector(segment_axis).normalized()
    side = along.orthogonal().normalized()
    axis_arm = along if kind == "twist" else side
    local = pb.bone.matrix_local.to_3x3().inverted() @ axis_arm
    pb.rotation_quaternion = Quaternion(local.normalized(), np.radians(degrees))
    bpy.context.view_layer.update()


def methods(case):
    """(name, activate) for every method; activate() puts the object in that state."""
    out = [(name, (lambda p=p: case.use_lbs(p))) for name, p in LBS.items()]
    out += [(name, (lambda v=v: case.use_simplex(*v))) for name, v in VARIANTS.items()]
    return out


def pose_cases(data_dir):
    yield "tube", two_bone_tube()
    yield "RiggedSimple", rigged_simple(os.path.join(data_dir, "RiggedSimple.glb"))


def run_poses(data_dir, out_dir, say):
    rows = []
    for mesh_name, (obj, arm, bone, joint, along) in pose_cases(data_dir):
        case = Case(obj, arm)
        for method, activate in methods(case):
            activate()
            for pose_name, (kind, degrees) in POSES.items():
                set_pose(arm, bone, kind, degrees, along)
                row = measure(case, case.positions(), joint if kind == "twist" else None)
                row.update(case=mesh_name, pose=pose_name, method=method)
                rows.append(row)
            set_pose(arm, bone, "bend", 0.0, along)
        if out_dir and mesh_name == "RiggedSimple":
            pose_pictures(case, bone, along, out_dir, say)
    return rows


def pose_pictures(case, bone, along, out_dir, say):
    for pose_name, (kind, degrees) in (("bend135", ("bend", 135.0)),
                                      ("twist180", ("twist", 180.0))):
        path = os.path.join(out_dir, f"quality_{pose_name}.png")
        triptych(case, lambda k=kind, d=degrees: set_pose(case.arm, bone, k, d, along), path)
        say(f"picture: {path}")
    set_pose(case.arm, bone, "bend", 0.0, along)


def triptych(case, pose, path):
    """LBS | DQS | Simplex Deform of the same pose, rendered with Workbench side by side."""
    import bpy

    from ..blender import render

    scene = bpy.context.scene
    render.workbench(scene, resolution=(360, 480))
    parts = []
    for k, activate in enumerate((lambda: case.use_lbs(False), lambda: case.use_lbs(True),
                                  lambda: case.use_simplex(*VARIANTS[PICTURE_METHOD]))):
        activate()
        pose()
        if k == 0:
            render.frame_camera(scene, [case.obj], direction=(-1.0, 0.0, 0.0), margin=1.05)
        parts.append(render.render_still(scene, path.replace(".png", f"_{k}.png")))
    render.side_by_side(parts, path)
    for p in parts:
        os.remove(p)


def run_animations(data_dir, out_dir, say):
    import bpy

    rows, curves = [], {}
    from ..blender.commands import animation_range, import_skinned

    for rig in ANIMATED:
        obj, arm = import_skinned(os.path.join(data_dir, f"{rig}.glb"))
        scene = bpy.context.scene
        action = arm.animation_data.action if arm.animation_data else None
        start, end = animation_range(arm, scene)
        frames = list(range(start, end + 1, 5))
        case = Case(obj, arm)
        for method, activate in methods(case):
            activate()
            per_frame = []
            for f in frames:
                scene.frame_set(f)
                per_frame.append(measure(case, case.positions()))
            label = f"{action.name if action else 'animation'}, {len(frames)} frames"
            rows.append({"case": rig, "pose": label, "method": method,
                         "volume": float(np.mean([r["volume"] for r in per_frame])),
                         "volume_min": float(np.min([r["volume"] for r in per_frame])),
                         "distortion": float(np.mean([r["distortion"] for r in per_frame])),
                         "min_area": float(np.min([r["min_area"] for r in per_frame])),
                         "folds": int(np.sum([r["folds"] for r in per_frame])),
                         "intersections": int(np.sum([r["intersections"] for r in per_frame]))})
            if rig == "CesiumMan":
                curves[method] = (frames, [r["volume"] for r in per_frame])
        if rig == "CesiumMan" and out_dir:
            middle = frames[len(frames) // 2]
            path = os.path.join(out_dir, "quality_cesiumman.png")
            triptych(case, lambda f=middle, s=scene: s.frame_set(f), path)
            say(f"picture: {path}")
            plot = os.path.join(out_dir, "quality_cesiumman_volume.png")
            volume_plot(curves, plot)
            say(f"picture: {plot} (volume ratio over the walk; legend in the README)")
    return rows


PLOT_COLOURS = {"LBS": (0.85, 0.2, 0.2), "DQS (Preserve Volume)": (0.95, 0.6, 0.1),
                "SD anchor +twist +blend 0.5": (0.1, 0.45, 0.9), "SD anchor": (0.55, 0.75, 1.0),
                "SD β +twist +blend": (0.1, 0.65, 0.3)}


def volume_plot(curves, path, size=(640, 320)):
    """A minimal line plot (no plotting library): volume ratio per frame, one colour per method
    (PLOT_COLOURS), grey lines at 0.9, 0.95 and 1.0."""
    import bpy

    w, h = size
    img = np.ones((h, w, 4), dtype=np.float32)
    lo, hi = 0.85, 1.02
    frames = next(iter(curves.values()))[0]

    def to_px(f, v):
        x = 40 + (f - frames[0]) / max(frames[-1] - frames[0], 1) * (w - 60)
        y = 20 + (v - lo) / (hi - lo) * (h - 40)
        return x, y

    for level in (0.9, 0.95, 1.0):
        _, y = to_px(frames[0], level)
        img[int(y), 40:w - 20, :3] = 0.75
    for name, colour in PLOT_COLOURS.items():
        if name not in curves:
            continue
        fs, vs = curves[name]
        for (f0, v0), (f1, v1) in zip(zip(fs, vs, strict=True), zip(fs[1:], vs[1:], strict=True),
                                      strict=False):
            (x0, y0), (x1, y1) = to_px(f0, np.clip(v0, lo, hi)), to_px(f1, np.clip(v1, lo, hi))
            for t in np.linspace(0, 1, 200):
                x, y = int(x0 + t * (x1 - x0)), int(y0 + t * (y1 - y0))
                img[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2, :3] = colour
    out = bpy.data.images.new("simplex_plot", w, h, alpha=True)
    out.pixels.foreach_set(img.ravel())
    out.filepath_raw = path
    out.file_format = "PNG"
    out.save()
    bpy.data.images.remove(out)


COLUMNS = ("volume", "distortion", "min_area", "folds", "intersections", "ring")


def table(rows):
    lines = ["| case | pose | method | volume | distortion | min area | fold-overs "
             "| self-intersections | ring radius |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cells = [f"{r[c]:.3f}" if isinstance(r.get(c), float) else str(r.get(c, "—"))
                 for c in COLUMNS]
        lines.append(f"| {r['case']} | {r['pose']} | {r['method']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(data_dir, out_dir="out", json_path=None, say=print):
    if out_dir:
        os.makedirs(out_dir, exist_ok=True)
    rows = run_poses(data_dir, out_dir, say)
    rows += run_animations(data_dir, out_dir, say)
    say(table(rows))
    if json_path:
        with open(json_path, "w") as f:
            json.dump(rows, f, indent=1)
    return rows
