"""The bindings in memory (DESIGN.md §2), keyed by object name, and the one place that decides a
binding is stale: `refresh` compares the parts of the fingerprint a change may have touched
(mesh, rig, settings) with the ones the bind was made from, and drops the binding when one
differs, or when a bone it reads is gone. A dropped binding is rebuilt lazily by the next
solve (after a load, an undo, an edit).
"""

from dataclasses import dataclass

from . import inputs

PARTS = ("mesh", "rig", "settings")


@dataclass
class Binding:
    core: object  # core.binding.MeshBinding
    bone_names: list
    armature: str | None
    targets: list  # per external driver: ('REST', None) or ('OBJECT', object name)
    key_names: list  # carried shape keys
    fingerprints: dict  # part -> digest, from the bind's own read
    n_vertices: int
    n_polygons: int
    last_inputs: bytes | None = None  # digest of the last solve's FramePose

    @property
    def deformer(self):
        return self.core.deformer


_BINDINGS = {}


def get(obj):
    return _BINDINGS.get(obj.name_full)


def store(obj, binding):
    _BINDINGS[obj.name_full] = binding


def forget(name):
    _BINDINGS.pop(name, None)


def clear():
    _BINDINGS.clear()


def _bones_gone(binding):
    """Whether a bone the binding reads is no longer in its armature (renamed: bind follows it;
    or deleted). Checked on every refresh, whatever `parts`: a name lookup per bone."""
    import bpy

    arm = bpy.data.objects.get(binding.armature) if binding.armature is not None else None
    if arm is None or arm.type != "ARMATURE":
        return False  # read_pose says the armature is gone
    bones = arm.pose.bones
    return any(name not in bones for name in binding.bone_names)


def refresh(obj, parts=PARTS):
    """Drop obj's binding when any of `parts` of what it was bound from changed. Returns True
    when it was dropped (the next solve binds again)."""
    b = get(obj)
    if b is None or obj.mode == "EDIT":
        return False  # edit-mode data is not the mesh's; leaving Edit Mode refreshes it
    mesh = obj.data
    changed = len(mesh.vertices) != b.n_vertices or len(mesh.polygons) != b.n_polygons \
        or _bones_gone(b)
    for part in parts:
        if changed:
            break
        changed = inputs.current_digest(obj, part) != b.fingerprints.get(part)
    if changed:
        forget(obj.name_full)
    return changed
