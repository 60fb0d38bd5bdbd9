"""Settings of a bound mesh: `Object.simplex_deform` (DESIGN.md §2). Saved with the .blend."""

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)
from bpy.types import PropertyGroup

from ..core.deformer import FOLLOW_MAX, JOINT_FOLLOW_MAX
from ..core.joint_follow import DEFAULT_JOINT_FOLLOW
from ..core.proxy import DEFAULT_SOLVE_VERTICES
from ..core.targets import (
    DEFAULT_BEND_STRETCH,
    DEFAULT_BEND_VOLUME,
    DEFAULT_JOINT_BLEND,
    DEFAULT_TWIST,
)

# The group Pin Vertices creates; until then it need not exist (any other name must).
DEFAULT_PIN_GROUP = "simplex_pins"

# A file path that may be relative to the .blend ("//"): an option Blender 4.2 does not have
# (there every path may be), detected by the property flag that comes with it.
_BLEND_RELATIVE = ({"PATH_SUPPORTS_BLEND_RELATIVE"}
                   if "is_path_supports_blend_relative" in bpy.types.Property.bl_rna.properties
                   else set())


def _is_armature(_self, obj):
    return obj.type == "ARMATURE"


def _refresh(settings, parts):
    """A setting a bind depends on changed: the registry drops the binding if it differs and
    the object is tagged, so the next depsgraph update re-factorises once, however many
    settings changed (errors go to last_error)."""
    if not settings.is_bound:
        return
    from . import registry

    obj = settings.id_data
    registry.refresh(obj, parts)
    obj.update_tag()


def _rebind(self, context):
    _refresh(self, ("settings", "rig"))


def _armature_changed(self, context):
    self.bind_adopted_armature = False  # chosen now: unbind keeps it
    _rebind(self, context)


def _pins_changed(self, context):
    _refresh(self, ("mesh",))


def _rebind_owner(self, context):
    """A hook changed: re-factorise the object that owns it."""
    obj = self.id_data
    if obj is not None and getattr(obj, "simplex_deform", None) is not None:
        _refresh(obj.simplex_deform, ("mesh",))


def _ownership_changed(self, context):
    """Owners that bind assigned are assigned again from the new source on the next bind."""
    if self.bind_added_ownership:
        from . import ownership

        ownership.remove_ownership(self.id_data)
        _refresh(self, ("mesh",))


class SIMPLEX_PG_bone(PropertyGroup):
    """One entry of the bone-name table that the `simplex_bone` face attribute indexes."""

    name: StringProperty(name="Bone")
    # The bone's rest head and tail (armature space) when the owners were stored: a bone
    # renamed since is found again by them (ownership.follow_renames).
    rest: FloatVectorProperty(size=6)


class SIMPLEX_PG_hook(PropertyGroup):
    """More pins: the vertices of `group` follow `object` (a hook)."""

    group: StringProperty(name="Group", update=_rebind_owner)
    object: PointerProperty(name="Object", type=bpy.types.Object, update=_rebind_owner)
    rest_matrix: FloatVectorProperty(size=16)  # the object's world matrix at bind


class SIMPLEX_PG_settings(PropertyGroup):
    armature: PointerProperty(
        update=_armature_changed,
        name="Armature", type=bpy.types.Object, poll=_is_armature,
        description="The armature whose deform bones drive this mesh",
    )
    energy: EnumProperty(
        update=_rebind,
        name="Energy",
        items=[
            ("ANCHOR", "Anchored", "Rotations only; one vertex per part follows its bone"),
            ("BETA", "Translation (β)", "Also pull each face toward its bone's translation"),
        ],
        default="ANCHOR",
    )
    beta: FloatProperty(
        update=_rebind,
        name="β", min=0.0, soft_max=100.0, default=1.0,
        description="Weight of the translation term (dimensionless, scaled by the mesh size)",
    )
    bone_follow: FloatProperty(
        update=_rebind,
        name="Bone Follow", min=0.0, max=FOLLOW_MAX, soft_max=100.0, default=0.0,
        description="Pull the skin away from the joints onto its bones' placement "
                    "(dimensionless, scaled by the mesh size; 0 = off): 10-30 keep hands, feet "
                    "and bodies nearer their bones in strong bends, at the cost of creases inside "
                    "tight bends of thin limbs",
    )
    bone_mode: EnumProperty(
        update=_rebind,
        name="Bone Mode",
        items=[
            ("MATRIX", "Pose Matrices", "Bones' full pose transforms (rotation, roll, scale)"),
            ("SEGMENT", "Joint Segments", "Only joint positions (the paper's mode)"),
        ],
        default="MATRIX",
    )
    twist: BoolProperty(
        update=_rebind,
        name="Twist Spreading", default=DEFAULT_TWIST,
        description="Spread each bone's twist along it instead of at its head (no candy wrapper)",
    )
    band: EnumProperty(
        update=_rebind,
        name="Joint Band",
        items=[
            ("LIMB", "Limb Radius", "Blend over limb radii on the surface about each joint, "
                                    "spilling past short bones, stretched as a bent limb is "
                                    "(Bend Stretch): fewest folds on thick limbs"),
            ("BONE", "Bone Length", "Blend over a fraction of each bone's length at a joint "
                                    "(the earlier default): limbs land exactly where their "
                                    "bones put them and frames cost less, but thick limbs and "
                                    "short bones fold"),
        ],
        default="LIMB",
    )
    joint_blend: FloatProperty(
        update=_rebind,
        name="Joint Blend", min=0.0, max=0.5, default=0.5, subtype="FACTOR",
        description="Joint Band Bone Length: blend rotations across each joint over this "
                    "fraction of the bone length (0 = the paper's hard boundaries)",
    )
    limb_blend: FloatProperty(
        update=_rebind,
        name="Limb Blend", min=0.0, max=4.0, default=DEFAULT_JOINT_BLEND,
        description="Joint Band Limb Radius: half-width of the blend band at each joint, in "
                    "radii of the limb there (0 = the paper's hard boundaries)",
    )
    bend_stretch: FloatProperty(
        update=_rebind,
        name="Bend Stretch", min=0.0, max=1.0, default=DEFAULT_BEND_STRETCH,
        subtype="FACTOR",
        description="Joint Band Limb Radius: how much of a bent limb's stretch the band takes "
                    "(inside of a bend shortened, outside lengthened) so that the limb's end "
                    "lands nearer its bone: 0 lets a wide band round the bend and carry the end "
                    "off the bone (Bone Follow holds it on)",
    )
    bend_volume: FloatProperty(
        update=_rebind,
        name="Bend Volume", min=0.0, max=1.0, default=DEFAULT_BEND_VOLUME,
        subtype="FACTOR",
        description="Joint Band Limb Radius: how much of the volume the bend stretch takes "
                    "(the band shortened along the limb) the band gives back by widening the "
                    "limb there: 1 keeps it, 0 lets a bent limb thin at the joint",
    )
    joint_follow: FloatProperty(
        update=_rebind,
        name="Joint Follow", min=0.0, max=JOINT_FOLLOW_MAX, soft_max=3.0,
        default=DEFAULT_JOINT_FOLLOW,
        description="Joint Band Limb Radius: pull the skin at each joint toward where the "
                    "rig's bent limb passes, and place each part by its joints, so chains of "
                    "joints land on their bones (0 = off; more holds them closer at some "
                    "distortion). Off while Bone Follow is on",
    )
    solve_vertices: IntProperty(
        update=_rebind,
        name="Solve Vertices", min=0, soft_max=100000, default=DEFAULT_SOLVE_VERTICES,
        description="A mesh with at least three times this many vertices is solved on a copy "
                    "decimated to about this many (every vertex where two bones' faces meet "
                    "kept) and follows that copy's surface: frames and binds faster, within "
                    "0.5% of the mesh's size of solving every vertex on the meshes measured. "
                    "0 = always solve every vertex",
    )
    force_3d: BoolProperty(
        update=_rebind,
        name="Force 3D", default=False,
        description="Use 3D simplices even for a flat mesh in its local XY plane",
    )
    pin_group: StringProperty(
        update=_pins_changed,
        name="Pin Group", default=DEFAULT_PIN_GROUP,
        description="Vertex group whose vertices are pinned",
    )
    pin_target: EnumProperty(
        update=_pins_changed,
        name="Pin Target",
        items=[
            ("BONE", "Bone", "A pin moves with the bone that owns it"),
            ("REST", "Rest", "A pin stays at its rest position"),
            ("OBJECT", "Object", "Pins follow an object's motion, like a hook"),
        ],
        default="BONE",
    )
    pin_object: PointerProperty(
        update=_pins_changed, name="Pin Object", type=bpy.types.Object)
    ownership: EnumProperty(
        update=_ownership_changed,
        name="Ownership",
        items=[
            ("AUTO", "Auto", "The rig's skin weights where a face's vertices carry weight on "
                             "deform bones, the geometric segmentation elsewhere"),
            ("WEIGHTS", "Weights", "The deform bone with the largest summed weight over each "
                                   "face's vertices (faces without weight: the owner around "
                                   "them)"),
            ("GEOMETRY", "Geometry", "The paper's segmentation for every face"),
        ],
        default="AUTO",
        description="Where each face's owning bone comes from",
    )
    delta: FloatProperty(
        name="δ", min=0.0, default=0.0, subtype="DISTANCE",
        description="Segmentation penalty per surface crossing and threshold "
                    "(0 = automatic: twice the median face-to-skeleton distance)",
    )
    hooks: CollectionProperty(type=SIMPLEX_PG_hook)
    bones: CollectionProperty(type=SIMPLEX_PG_bone)
    # Status (written by the extension, shown read-only).
    is_bound: BoolProperty(name="Bound", default=False)
    status_faces: IntProperty(name="Faces", default=0)
    status_bones: IntProperty(name="Bones", default=0)
    status_solve_vertices: IntProperty(name="Solved Vertices", default=0)  # 0: every vertex
    bind_seconds: FloatProperty(name="Bind Time", default=0.0, unit="TIME_ABSOLUTE")
    frame_ms: FloatProperty(name="Frame Time (ms)", default=0.0)
    last_error: StringProperty(name="Last Error", default="")
    # Armature modifiers bind turned off, "\t"-joined.
    disabled_modifiers: StringProperty(default="")
    baked: BoolProperty(default=False)  # a Mesh Cache modifier plays the baked result
    # Every piece moves with one bone and weighs on it alone: Blender's Armature modifier gives
    # exactly the bound result (DESIGN.md §1.5), so it stays on and nothing is solved.
    rig_exact: BoolProperty(default=False)
    bake_path: StringProperty(name="Point Cache", subtype="FILE_PATH", default="",
                              options=_BLEND_RELATIVE)
    bind_added_ownership: BoolProperty(default=False)  # bind ran segmentation: unbind removes it
    # The Ownership source the stored owners were computed from ("" in files from before it
    # was kept): bind computes them again when the setting changed since (hand-assigned
    # faces keep their bone).
    owners_source: StringProperty(default="")
    # Bind took the armature from the mesh's Armature modifier: unbind leaves it unset again.
    bind_adopted_armature: BoolProperty(default=False)
    pin_object_rest: FloatVectorProperty(size=16)  # the pin object's world matrix at bind


CLASSES = (SIMPLEX_PG_bone, SIMPLEX_PG_hook, SIMPLEX_PG_settings)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.simplex_deform = PointerProperty(type=SIMPLEX_PG_settings)


def unregister():
    del bpy.types.Object.simplex_deform
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
