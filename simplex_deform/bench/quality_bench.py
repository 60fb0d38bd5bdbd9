"""`bench --quality`: Simplex Deform against Blender's Armature modifier (linear blend skinning,
"Preserve Volume" dual quaternions) and the Armature modifier followed by Corrective Smooth,
same mesh, same pose (DESIGN.md §3). Needs the bpy module.

Rows: a two-bone tube and RiggedSimple (bends, twists), a procedural quadruped (core/shapes.py:
thick body, a short ankle bone between long ones, joints with three and four children, bends of
60–120° at several joints at once), a procedural finger (short phalanges curled up to 90° at
every joint), a hand (a palm with five three-bone fingers: one curled, the thumb, a fist, a
spread), five rigs of a held-out study (core/shapes.py: snake, thick limb, arm, hexapod, U
tube), three of a second (octopus, stocky biped, long-necked bird) and five of a third (spider,
dragon tail, low-poly arm, hunched torso, gapped shoulder), the animations of CesiumMan, Fox and
RiggedFigure, RobotExpressive's skinned hands, the procedural character of the real-character
tests (bench/characters.py: an arm's skin holding an elbow ball and nine finger segments, and a
torso), three characters built from Blender's Rigify metarigs (bench/rigify_characters.py: a
human, a wolf, a bird), and the layered character a new user built (bench/layered_character.py:
a body and an open shirt). Simplex Deform is bound through `core.deformer.bind` on the arrays the
extension reads (blender/inputs.py), with ownership from the rig's weights (DESIGN.md §1.4), so
every variant (also ones the UI does not offer, like the legacy band) is measured the same way.
"""

import json
import os

import numpy as np

from ..core import deformer as deformer_module
from ..core import metrics, shapes
from ..core import skeleton as skel
from ..core.joint_follow import DEFAULT_JOINT_FOLLOW
from ..core.mesh import triangulate_polygons
from ..core.ownership import owners_from_weights
from ..core.targets import DEFAULT_BEND_STRETCH, DEFAULT_BEND_VOLUME, DEFAULT_JOINT_BLEND

DEFAULTS = "SD defaults"
BONE_BAND = "SD bone band"
_LIMB = dict(energy="anchor", twist=True, joint_blend=DEFAULT_JOINT_BLEND,
             bend_stretch=DEFAULT_BEND_STRETCH, bend_volume=DEFAULT_BEND_VOLUME, band="limb",
             blend_map="face", joint_follow=DEFAULT_JOINT_FOLLOW)
SD_VARIANTS = {  # name: core.deformer.bind options
    # The extension's defaults: anchored, twist spreading, Joint Band Limb Radius: 2.5 radii,
    # 0.8 of the bend stretch, three quarters of the volume it takes given back (bend
    # volume 0.75), Joint Follow 0.3.
    DEFAULTS: _LIMB,
    "SD limb, no joint follow": {**_LIMB, "joint_follow": 0.0},
    "SD joint follow 1": {**_LIMB, "joint_follow": 1.0},
    # Joint Band Bone Length (the earlier default): 0.5 bone lengths, each point turning
    # about the joint.
    BONE_BAND: dict(energy="anchor", twist=True, joint_blend=0.5, band="bone",
                    blend_map="joint"),
    "SD limb, no bend stretch": {**_LIMB, "bend_stretch": 0.0},
    "SD limb, no bend volume": {**_LIMB, "bend_volume": 0.0},
    "SD limb, bend stretch 0.6": {**_LIMB, "bend_stretch": 0.6},
    "SD limb, bend stretch 1": {**_LIMB, "bend_stretch": 1.0},
    "SD limb band 2": {**_LIMB, "joint_blend": 2.0},
    "SD limb band 3": {**_LIMB, "joint_blend": 3.0},
    "SD limb, no twist": {**_LIMB, "twist": False},
    "SD limb, β 10": {**_LIMB, "energy": "beta", "beta": 10.0},
    # The defaults with Bone Follow (README, "Bone Follow").
    "SD bone follow 10": {**_LIMB, "bone_follow": 10.0},
    "SD bone follow 30": {**_LIMB, "bone_follow": 30.0},
    "SD paper": dict(energy="anchor", twist=False, joint_blend=0.0),
}
LBS, DQS, CS = "LBS", "DQS", "LBS + CS"
BLENDER_METHODS = (LBS, DQS, CS)
CORRECTIVE_SMOOTH = dict(iterations=10, smooth_type="LENGTH_WEIGHTED", factor=0.5, scale=1.0,
                         rest_source="ORCO", use_only_smooth=False, use_pin_boundary=False)
POSES = {"bend 90°": ("bend", 90.0), "bend 135°": ("bend", 135.0),
         "twist 90°": ("twist", 90.0), "twist 180°": ("twist", 180.0)}
ANIMATED = (("CesiumMan", None), ("Fox", None), ("RiggedFigure", None))
ROBOT_HANDS = ("Hand.L", "Hand.R")
ROBOT_ACTION = "ThumbsUp"
FRAME_STEP = 5
PICTURE_METHODS = (LBS, CS, BONE_BAND, DEFAULTS)
# More pictures of a creature's pose, methods side by side: file name -> (creature, pose, view
# direction, methods). Bone Follow's (README, Quality, "Bone Follow") and the stocky biped
# with and without Joint Follow (README, Quality, "Joint Follow").
MORE_PICTURES = {
    "quality_bone_follow_hexapod.png": ("hexapod", "legs curled 30/60/90°", (-1.0, -0.3, -0.2),
                                        (LBS, DEFAULTS, "SD bone follow 10",
                                         "SD bone follow 30")),
    "quality_biped_joint_follow.png": ("biped", "sit: hips 90°, knees 90°", (-1.0, 0.0, 0.0),
                                       (LBS, "SD limb, no joint follow", DEFAULTS,
                                        "SD joint follow 1")),
}
RIGIFY = ("human", "wolf", "bird", "human, generated rig")  # bench/rigify_characters.py


# ---- the Blender layer: every bpy-facing call of the bench is in this section -------------

def _read_case(obj, arm):
    """(welded mesh arrays, rig arrays, welded weights) of a mesh skinned to an armature."""
    from ..blender import inputs, mesh_io

    arrays = inputs.read_mesh(obj)
    rig = inputs.mesh_rig(obj, arm, arrays.vertices)
    weights = mesh_io.vertex_group_weights(obj, rig.names).astype(np.float64)
    return arrays, rig, weights


def _pose_maps(obj, arm, names):
    """(B, 3, 4) bone maps in the mesh's local space for the current pose (as the extension)."""
    from ..blender import armature_io

    to_mesh = skel.space_map(armature_io.world_matrix(obj), armature_io.world_matrix(arm))
    return skel.blender_transforms(armature_io.pose_matrices(arm, names),
                                   skel.rest_inverses(armature_io.rest_matrices(arm, names)),
                                   to_mesh)


def _evaluated_positions(obj):
    import bpy

    from ..blender.mesh_io import vertex_positions

    depsgraph = bpy.context.evaluated_depsgraph_get()
    return vertex_positions(obj.evaluated_get(depsgraph).data)


def _animation_range(arm, scene):
    from ..blender.commands import animation_range

    return animation_range(arm, scene)


def _mesh_and_rig_in_edit_mode(name, mesh):
    """A new object `name` for `mesh` and an armature `name`Rig, both linked; the armature
    active in Edit Mode. Returns (object, armature object, armature data)."""
    import bpy

    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    data = bpy.data.armatures.new(name + "Rig")
    arm = bpy.data.objects.new(name + "Rig", data)
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    return obj, arm, data


def _overlapping_pairs(x, tris, epsilon=0.0):
    """(k, 2) pairs i < j of triangles whose boxes and faces overlap (BVHTree.overlap), not
    counting neighbours that share a vertex (as blender/raycast.self_intersections)."""
    from mathutils.bvhtree import BVHTree

    tree = BVHTree.FromPolygons(x.tolist(), tris.tolist(), epsilon=epsilon)
    pairs = np.array(tree.overlap(tree), dtype=np.int64).reshape(-1, 2)
    pairs = pairs[pairs[:, 0] < pairs[:, 1]]
    a, b = tris[pairs[:, 0]], tris[pairs[:, 1]]
    shared = (a[:, :, None] == b[:, None, :]).any(axis=(1, 2))
    return pairs[~shared]

# -------------------------------------------------------------------------------------------


class Case:
    """One skinned mesh object: its welded triangles, the rig's weights, a welded copy with
    Corrective Smooth after the Armature modifier, and each method's positions."""

    def __init__(self, obj, arm):
        self.obj, self.arm = obj, arm
        arrays, self.rig, weights = _read_case(obj, arm)
        corners, starts, totals = arrays.polygons
        self.polygons = arrays.polygons
        self.tris, _ = triangulate_polygons(corners, starts, totals)
        self.weld = arrays.weld_index
        first = np.full(len(arrays.vertices), -1)
        first[self.weld[::-1]] = np.arange(len(self.weld))[::-1]
        self.representative = first  # one original vertex per welded vertex
        self.rest = arrays.vertices
        self.weights = weights[first]
        self.owner = owner_from_weights(self.weights, arrays.polygons, self.rest,
                                        self.rig.skeleton)
        self.smooth = None
        self.deformers = {}
        self.size = float(np.linalg.norm(np.ptp(self.rest, axis=0)))

    def follow_error(self, x):
        """How far the vertices the rig gives wholly to one bone (weight > 0.99) are from that
        bone's rigid placement, mean, in % of the mesh size: does the mesh follow the pose?"""
        rigid, placed = self.rigid_placement()
        if not rigid.any():
            return float("nan")
        return float(100 * np.linalg.norm(x[rigid] - placed, axis=1).mean() / self.size)

    def rigid_placement(self):
        """The vertices the rig gives wholly to one bone (weight > 0.99), and where that bone
        puts them in the current pose."""
        rigid = self.weights.max(axis=1) > 0.99
        maps = _pose_maps(self.obj, self.arm, self.rig.names)
        bone = np.argmax(self.weights[rigid], axis=1)
        placed = np.einsum("kij,kj->ki", maps[bone, :, :3], self.rest[rigid]) + maps[bone, :, 3]
        return rigid, placed

    def self_intersections(self, x):
        """Self-intersecting face pairs of positions x (DESIGN.md §3). Positions are snapped
        to 1e-9 of the mesh size first: BVHTree.overlap reported faces 0.05 apart on the tube
        as crossing when a coordinate that is 0 at rest came out of the solve as 4e-14."""
        step = 1e-9 * self.size
        return len(_overlapping_pairs(np.round(x / step) * step, self.tris))

    def welded(self, positions):
        return positions[self.representative]

    def corrective_smooth_copy(self):
        """A welded copy (remove doubles: Corrective Smooth breaks on split seams) with the
        Armature modifier and Corrective Smooth (CORRECTIVE_SMOOTH settings) after it."""
        import bmesh
        import bpy
        from scipy.spatial import cKDTree

        if self.smooth is not None:
            return self.smooth
        copy = self.obj.copy()
        copy.data = self.obj.data.copy()
        copy.name = self.obj.name + " (CS)"
        bpy.context.scene.collection.objects.link(copy)
        bm = bmesh.new()
        bm.from_mesh(copy.data)
        size = float(np.linalg.norm(np.ptp(self.rest, axis=0)))
        bmesh.ops.remove_doubles(bm, verts=bm.verts, dist=1e-6 * size)
        bm.to_mesh(copy.data)
        bm.free()
        for mod in list(copy.modifiers):
            if mod.type != "ARMATURE":
                copy.modifiers.remove(mod)
        mod = copy.modifiers.new("Corrective Smooth", "CORRECTIVE_SMOOTH")
        for key, value in CORRECTIVE_SMOOTH.items():
            setattr(mod, key, value)
        from ..blender.mesh_io import vertex_positions

        rest = vertex_positions(copy.data)
        self.smooth = copy
        self.smooth_index = cKDTree(rest).query(self.rest)[1]
        return copy

    def show(self, method):
        """Make the object that shows `method` the only visible one (pictures)."""
        objects = [self.obj] + ([self.smooth] if self.smooth else [])
        for o in objects:
            o.hide_render = o.hide_viewport = True
        if method in (LBS, DQS):
            self.obj.hide_render = self.obj.hide_viewport = False
        elif method == CS:
            self.smooth.hide_render = self.smooth.hide_viewport = False

    def use_blender(self, method):
        for obj in (self.obj, self.corrective_smooth_copy()):
            for mod in obj.modifiers:
                if mod.type == "ARMATURE":
                    mod.show_viewport = mod.show_render = True
                    mod.use_deform_preserve_volume = method == DQS

    def bind(self, name):
        if name not in self.deformers:
            self.deformers[name] = deformer_module.bind(
                self.rest, self.polygons, self.owner, self.rig.skeleton, **SD_VARIANTS[name])
        return self.deformers[name]

    def positions(self, method):
        if method in (LBS, DQS):
            return self.welded(_evaluated_positions(self.obj))
        if method == CS:
            return _evaluated_positions(self.smooth)[self.smooth_index]
        return self.bind(method).deform(_pose_maps(self.obj, self.arm, self.rig.names))


def owner_from_weights(weights, polygons, rest, skeleton):
    """Each face's owner: the bone with the largest summed weight over its corners (DESIGN.md
    §1.4); faces without weight go to the bone nearest their centroid."""
    corners, starts, totals = polygons
    owner = owners_from_weights(weights, corners, starts, totals)
    none = owner < 0
    if none.any():
        centre = np.add.reduceat(rest[corners], starts, axis=0) / totals[:, None]
        dist = np.stack([skel.segment_distance(centre[none], h, t)
                         for h, t in zip(skeleton.heads, skeleton.tails, strict=True)], 1)
        owner[none] = np.argmin(dist, axis=1)
    return owner.astype(np.int64)


def measure(case, x, joint=None):
    rest, tris = case.rest, case.tris
    row = {"follow": case.follow_error(x), "volume": metrics.volume_ratio(rest, x, tris),
           "distortion": metrics.distortion(rest, x, tris),
           "min_area": float(metrics.area_ratios(rest, x, tris).min()),
           "folds": metrics.fold_overs(rest, x, tris),
           "intersections": case.self_intersections(x)}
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


def methods():
    return list(BLENDER_METHODS) + list(SD_VARIANTS)


def evaluate(case, groups, method_names, say=None):
    """Rows per (group, method): groups are (label, [pose setters], joint or None); a group's
    row sums fold-overs and self-intersections over its poses and averages the rest."""
    rows = []
    for method in method_names:
        if method in BLENDER_METHODS:
            case.use_blender(method)
        for label, setters, joint in groups:
            per = []
            for set_pose in setters:
                set_pose()
                per.append(measure(case, case.positions(method), joint))
            row = {"pose": label, "method": method, "frames": len(per),
                   "volume": float(np.mean([r["volume"] for r in per])),
                   "volume_min": float(np.min([r["volume"] for r in per])),
                   "distortion": float(np.mean([r["distortion"] for r in per])),
                   "min_area": float(np.min([r["min_area"] for r in per])),
                   "follow": float(np.mean([r["follow"] for r in per])),
                   "folds": int(np.sum([r["folds"] for r in per])),
                   "intersections": int(np.sum([r["intersections"] for r in per]))}
            if joint is not None:
                row["ring"] = float(np.mean([r["ring"] for r in per]))
            row["per_frame_volume"] = [r["volume"] for r in per]
            rows.append(row)
        if say:
            say(f"  {method}: done")
    return rows


# ---- cases ---------------------------------------------------------------------------------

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
    obj, arm, data = _mesh_and_rig_in_edit_mode("Tube", mesh)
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
    axis_arm = along if kind == "twist" else Vector(bend_axis(segment_axis))
    local = pb.bone.matrix_local.to_3x3().inverted() @ axis_arm
    pb.rotation_quaternion = Quaternion(local.normalized(), np.radians(degrees))
    bpy.context.view_layer.update()


def bend_axis(segment_axis):
    """The axis set_pose bends about: one perpendicular to the limb (mathutils' orthogonal)."""
    from mathutils import Vector

    return np.array(Vector(segment_axis).normalized().orthogonal().normalized())


def creature_objects(creature, name):
    """A procedural creature (core/shapes.capsule_creature) as a Blender mesh with its weights
    as vertex groups, an Armature modifier, and an armature of its bones."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    c = creature
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(c.vertices.tolist(), [], c.triangles.tolist())
    mesh.update()
    obj, arm, data = _mesh_and_rig_in_edit_mode(name, mesh)
    sk = c.skeleton
    edit = []
    for b, bone in enumerate(c.names):
        eb = data.edit_bones.new(bone)
        eb.head, eb.tail = sk.heads[b].tolist(), sk.tails[b].tolist()
        p = sk.parents[b]
        if p >= 0:
            eb.parent = edit[p]
            eb.use_connect = bool(np.allclose(sk.heads[b], sk.tails[p]))
        edit.append(eb)
    bpy.ops.object.mode_set(mode="OBJECT")
    for b, bone in enumerate(c.names):
        group = obj.vertex_groups.new(name=bone)
        for v in np.nonzero(c.weights[:, b] > 0)[0]:  # bench setup, not a hot path
            group.add([int(v)], float(c.weights[v, b]), "REPLACE")
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm
    return obj, arm


def quadruped_objects():
    """The procedural quadruped (core/shapes.quadruped) as creature_objects, and the creature."""
    c = shapes.quadruped()
    return (*creature_objects(c, "Quadruped"), c)


def set_creature_pose(arm, creature, pose):
    """Pose the armature so each bone's rest-to-pose map is core's pose_transforms."""
    import bpy
    from mathutils import Matrix

    maps = shapes.pose_transforms(creature.skeleton, creature.names, pose)
    full = np.tile(np.eye(4), (len(maps), 1, 1))
    full[:, :3, :] = maps
    for b, name in enumerate(creature.names):
        pb = arm.pose.bones[name]
        rest = np.array(pb.bone.matrix_local)
        p = creature.skeleton.parents[b]
        relative = full[b] if p < 0 else np.linalg.inv(full[p]) @ full[b]
        pb.matrix_basis = Matrix((np.linalg.inv(rest) @ relative @ rest).tolist())
    bpy.context.view_layer.update()


def pose_cases(data_dir):
    yield "tube", two_bone_tube()
    yield "RiggedSimple ×16", rigged_simple(os.path.join(data_dir, "RiggedSimple.glb"))


def run_poses(data_dir, out_dir, method_names, say):
    rows = []
    for mesh_name, (obj, arm, bone, joint, along) in pose_cases(data_dir):
        say(f"{mesh_name}:")
        case = Case(obj, arm)
        groups = [(pose_name, [lambda k=kind, d=degrees, a=arm, b=bone, s=along:
                               set_pose(a, b, k, d, s)],
                   joint if kind == "twist" else None)
                  for pose_name, (kind, degrees) in POSES.items()]
        for row in evaluate(case, groups, method_names, say):
            row["case"] = mesh_name
            rows.append(row)
        set_pose(arm, bone, "bend", 0.0, along)
    return rows


CREATURES = {  # case: (build, the picture's pose and view direction, or None: no picture)
    "quadruped": (shapes.quadruped, ("stride", (-1.0, -0.35, -0.1))),
    "finger": (shapes.finger, None),
    "hand": (shapes.hand, ("fist 90° ×3", (1.0, -0.15, -0.25))),
    # From the held-out study (README, Quality): rigs the defaults were not chosen on.
    "snake": (shapes.snake, None),
    "thick limb": (shapes.thick_limb, None),
    "arm": (shapes.arm, None),
    "hexapod": (shapes.hexapod, None),
    "U tube": (shapes.u_tube, None),
    # A second held-out study (README, Quality), after the defaults were fixed.
    "octopus": (shapes.octopus, None),
    "biped": (shapes.biped, ("sit: hips 90°, knees 90°", (-1.0, 0.0, 0.0))),
    "long-necked bird": (shapes.long_necked_bird, None),
    # A third held-out study (README, Quality), after Joint Follow was chosen.
    "spider": (shapes.spider, None),
    "dragon tail": (shapes.dragon_tail, None),
    "low-poly arm": (shapes.low_poly_arm, None),
    "hunched torso": (shapes.hunched_torso, None),
    "gapped shoulder": (shapes.gapped_shoulder, None),
}


def run_creature(name, out_dir, method_names, say):
    """The rows of one procedural creature (CREATURES) in every one of its poses."""
    say(f"{name}:")
    build, picture = CREATURES[name]
    creature = build()
    obj, arm = creature_objects(creature, name.title().replace(" ", ""))
    case = Case(obj, arm)
    groups = [(pose, [lambda p=p: set_creature_pose(arm, creature, p)], None)
              for pose, p in creature.poses.items()]
    rows = evaluate(case, groups, method_names, say)
    for row in rows:
        row["case"] = name
    if out_dir and picture:
        pose, direction = picture
        path = os.path.join(out_dir, f"quality_{name}.png")
        triptych(case, lambda: set_creature_pose(arm, creature, creature.poses[pose]),
                 path, direction=direction)
        say(f"picture: {path}")
    for file_name, (shown, pose, direction, methods) in MORE_PICTURES.items():
        # Drawn when the run measures the methods.
        if out_dir and name == shown and set(methods) <= set(method_names):
            path = os.path.join(out_dir, file_name)
            triptych(case, lambda pose=pose: set_creature_pose(arm, creature, creature.poses[pose]),
                     path, direction=direction, methods=methods)
            say(f"picture: {path}")
    return rows


def run_rigify(name, out_dir, method_names, say):
    """The rows of one character built from a Rigify metarig (bench/rigify_characters.py)."""
    from . import rigify_characters

    label = f"Rigify {name}"
    say(f"{label}:")
    obj, arm = rigify_characters.build(name)
    case = Case(obj, arm)
    say(f"  {len(case.rest)} vertices, {case.self_intersections(case.rest)} crossing pairs at "
        "rest")
    poses = rigify_characters.poses(name)
    groups = [(pose, [lambda s=spec: rigify_characters.set_pose(arm, s)], None)
              for pose, spec in poses.items()]
    rows = evaluate(case, groups, method_names, say)
    for row in rows:
        row["case"] = label
    if out_dir and name in rigify_characters.PICTURES:
        pose, direction = rigify_characters.PICTURES[name]
        path = os.path.join(out_dir, f"quality_rigify_{name}.png")
        triptych(case, lambda: rigify_characters.set_pose(arm, poses[pose]), path,
                 direction=direction)
        say(f"picture: {path}")
    return rows


def run_animations(data_dir, out_dir, method_names, say, rigs=ANIMATED):
    import bpy

    from ..blender.commands import import_skinned

    rows, curves = [], {}
    for rig, mesh_name in rigs:
        say(f"{rig}:")
        obj, arm = import_skinned(os.path.join(data_dir, f"{rig}.glb"), mesh_name)
        rows += _animated_rows(rig, obj, arm, None, method_names, say, out_dir, curves)
    for hand in ROBOT_HANDS:
        say(f"RobotExpressive {hand}:")
        obj, arm = import_skinned(os.path.join(data_dir, "RobotExpressive.glb"), hand)
        arm.animation_data.action = bpy.data.actions[ROBOT_ACTION]
        rows += _animated_rows(f"RobotExpressive {hand}", obj, arm, ROBOT_ACTION, method_names,
                               say, None, curves)
    rows += run_procedural_character(method_names, say)
    if out_dir and "CesiumMan" in curves:
        plot = os.path.join(out_dir, "quality_cesiumman_volume.png")
        volume_plot(curves["CesiumMan"], plot)
        say(f"picture: {plot} (volume ratio over the walk; legend in the README)")
    return rows


def run_procedural_character(method_names, say):
    """The procedural character of the real-character tests (bench/characters.py): its two
    skinned meshes, the arm's skin with its elbow ball and nine finger segments (rigid pieces),
    and the torso, over its 20-frame animation."""
    import bpy

    from . import characters

    bpy.ops.wm.read_homefile(use_empty=True)
    parts = characters.build()
    rows = []
    for obj in parts["skinned"]:
        say(f"procedural character {obj.name}:")
        rows += _animated_rows(f"procedural character {obj.name}", obj, parts["armature"],
                               None, method_names, say, None, {})
    return rows


def run_layered_character(method_names, say):
    """The layered character a new user built (bench/layered_character.py): its body and its
    open shirt, each bound with its own automatic weights, over its 40-frame action (arms
    raised 70°, elbows and knees 90°, spine 30°, head turned 45°)."""
    import bpy

    from . import layered_character

    bpy.ops.wm.read_homefile(use_empty=True)
    parts = layered_character.build()
    rows = []
    for obj in parts["skinned"]:
        say(f"layered character {obj.name}:")
        rows += _animated_rows(f"layered character {obj.name}", obj, parts["armature"], None,
                               method_names, say, None, {})
    return rows


def _animated_rows(label, obj, arm, action_name, method_names, say, out_dir, curves):
    import bpy

    scene = bpy.context.scene
    action = arm.animation_data.action if arm.animation_data else None
    start, end = (int(action.frame_range[0]), int(action.frame_range[1])) if action_name \
        else _animation_range(arm, scene)
    frames = list(range(start, end + 1, FRAME_STEP))
    case = Case(obj, arm)
    name = f"{action.name if action else 'animation'}, every {FRAME_STEP}th frame"
    groups = [(name, [lambda f=f: scene.frame_set(f) for f in frames], None)]
    rows = evaluate(case, groups, method_names, say)
    for row in rows:
        row["case"] = label
    if label == "CesiumMan":
        curves["CesiumMan"] = {r["method"]: (frames, r["per_frame_volume"]) for r in rows}
        if out_dir:
            path = os.path.join(out_dir, "quality_cesiumman.png")
            middle = frames[len(frames) // 2]
            triptych(case, lambda: scene.frame_set(middle), path)
            say(f"picture: {path}")
    return rows


def triptych(case, pose, path, direction=(-1.0, 0.0, 0.0), methods=PICTURE_METHODS):
    """Side by side, of one pose, Workbench: LBS | LBS + Corrective Smooth | Simplex Deform
    with the bone band | Simplex Deform (defaults), or the given methods."""
    pose()
    positions_picture(case, [m if m in BLENDER_METHODS else case.positions(m) for m in methods],
                      path, direction)


def positions_picture(case, shown_items, path, direction):
    """Side by side, Workbench: each item either a Blender method (LBS, DQS, LBS + CS: the
    case's objects as the current pose leaves them) or positions of the welded mesh; the
    camera framed on the first."""
    import bpy

    from ..blender import render

    scene = bpy.context.scene
    render.workbench(scene, resolution=(360, 480))
    shown = _display_copy(case)
    parts = []
    for k, item in enumerate(shown_items):
        if isinstance(item, str):
            case.use_blender(item)
            case.show(item)
            shown.hide_render = shown.hide_viewport = True
        else:
            case.show(None)
            shown.data.vertices.foreach_set("co", np.asarray(item, np.float32).ravel())
            shown.data.update()
            shown.hide_render = shown.hide_viewport = False
        bpy.context.view_layer.update()
        if k == 0:
            render.frame_camera(scene, [case.obj], direction=direction, margin=1.05)
        parts.append(render.render_still(scene, path.replace(".png", f"_{k}.png")))
    render.side_by_side(parts, path)
    for p in parts:
        os.remove(p)
    case.show(LBS)
    bpy.data.objects.remove(shown)


def _display_copy(case):
    """A plain mesh object of the welded rest mesh (no modifiers), placed like the case's
    object, to show Simplex Deform's positions."""
    import bpy

    corners, starts, totals = case.polygons
    faces = [corners[s:s + n].tolist() for s, n in zip(starts, totals, strict=True)]
    mesh = bpy.data.meshes.new("SD display")
    mesh.from_pydata(case.rest.tolist(), [], faces)
    mesh.update()
    smooth = np.zeros(len(mesh.polygons), bool)  # shaded like the original (same faces)
    case.obj.data.polygons.foreach_get("use_smooth", smooth)
    mesh.polygons.foreach_set("use_smooth", smooth)
    obj = bpy.data.objects.new("SD display", mesh)
    obj.matrix_world = case.obj.matrix_world.copy()
    for slot in case.obj.material_slots:
        if slot.material is not None:
            mesh.materials.append(slot.material)
    bpy.context.scene.collection.objects.link(obj)
    return obj


PLOT_COLOURS = {LBS: (0.85, 0.2, 0.2), DQS: (0.95, 0.6, 0.1), CS: (0.6, 0.3, 0.7),
                DEFAULTS: (0.1, 0.45, 0.9), "SD paper": (0.55, 0.75, 1.0),
                "SD β": (0.1, 0.65, 0.3)}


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


COLUMNS = ("volume", "distortion", "min_area", "folds", "intersections", "follow", "ring")


def table(rows):
    lines = ["| case | pose | method | volume | distortion | min area | fold-overs "
             "| self-intersections | off the bones (%) | ring radius |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cells = [f"{r[c]:.3f}" if isinstance(r.get(c), float) else str(r.get(c, "—"))
                 for c in COLUMNS]
        lines.append(f"| {r['case']} | {r['pose']} | {r['method']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def check_defaults(rows):
    """The targets of issue 11 per row: the defaults have no more fold-overs and no more
    self-intersecting pairs than LBS, DQS and LBS + CS, and lower distortion than LBS."""
    by = {(r["case"], r["pose"], r["method"]): r for r in rows}
    lines = []
    for (case, pose, method), ours in by.items():
        if method != DEFAULTS:
            continue
        lost = []
        for other in BLENDER_METHODS:
            r = by.get((case, pose, other))
            if r is None:
                continue
            if ours["folds"] > r["folds"]:
                lost.append(f"folds {ours['folds']} > {other} {r['folds']}")
            if ours["intersections"] > r["intersections"]:
                lost.append(f"self-x {ours['intersections']} > {other} {r['intersections']}")
        lbs = by.get((case, pose, LBS))
        if lbs and ours["distortion"] >= lbs["distortion"]:
            lost.append(f"distortion {ours['distortion']:.4f} >= LBS {lbs['distortion']:.4f}")
        lines.append(f"{case} / {pose}: " + ("; ".join(lost) if lost else "wins"))
    return "\n".join(lines)


def main(data_dir, out_dir="out", json_path=None, say=print, only=None):
    """only: a subset of "poses", "animations", "rigify", "layered" and CREATURES' names (None:
    all)."""
    if out_dir:
        os.makedirs(out_dir, exist_ok=True)
    names = methods()
    rows = []
    if only is None or "poses" in only:
        rows += run_poses(data_dir, out_dir, names, say)
    for name in CREATURES:
        if only is None or name in only:
            rows += run_creature(name, out_dir, names, say)
    if only is None or "animations" in only:
        rows += run_animations(data_dir, out_dir, names, say)
    for name in RIGIFY:
        if only is None or "rigify" in only:
            rows += run_rigify(name, out_dir, names, say)
    if only is None or "layered" in only:
        rows += run_layered_character(names, say)
    for r in rows:
        r.pop("per_frame_volume", None)
    say(table(rows))
    say(check_defaults(rows))
    if json_path:
        with open(json_path, "w") as f:
            json.dump(rows, f, indent=1)
    return rows
