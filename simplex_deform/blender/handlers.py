"""Persistent handlers (DESIGN.md §2): frame changes (playback and `blender -b ... -a`), live
posing, edits of a bound mesh, and file load / undo / redo rebuilding the in-memory state."""

import bpy
from bpy.app.handlers import persistent

from ..core.errors import SimplexDeformError
from . import actions, registry

_self_written = set()  # objects whose geometry update we caused by writing the output
_render_lock = {}  # scene name -> use_lock_interface before the render started


def bound_objects(scene):
    """Bound meshes the live solve drives (a baked one plays its point cache instead)."""
    return [o for o in scene.objects if o.type == "MESH" and o.simplex_deform.is_bound
            and not o.simplex_deform.baked and not o.simplex_deform.rig_exact]


def solve(objects, depsgraph=None):
    for obj in actions.solve(objects, depsgraph):
        _self_written.add(obj.name_full)


@persistent
def on_frame_change(scene, depsgraph=None):
    objects = bound_objects(scene)
    solve(objects, depsgraph)
    if objects and depsgraph is not None and depsgraph.mode == "RENDER":
        # A render evaluates its own depsgraph before this handler: re-evaluate what we wrote.
        depsgraph.update()


@persistent
def on_depsgraph_update(scene, depsgraph):
    """Re-solve meshes whose armature, pin objects, shape keys or own transform changed
    (posing, moving; a solve whose inputs did not change writes nothing). An edit of a bound
    mesh's rest data or of its armature's rest pose goes through registry.refresh, the one
    place that decides a binding is stale."""
    if bpy.app.is_job_running("RENDER"):
        return
    updated = set()
    edited = set()
    for update in depsgraph.updates:
        id_ = update.id
        original = getattr(id_, "original", None) or id_
        updated.add(original.name_full)
        if isinstance(id_, bpy.types.Object) and id_.type == "MESH" and \
                update.is_updated_geometry:
            if original.name_full in _self_written:
                _self_written.discard(original.name_full)
            else:
                edited.add(original.name_full)
        elif isinstance(id_, bpy.types.Armature):
            edited.add(original.name_full)
    if not updated:
        return
    todo = []
    for obj in bound_objects(scene):
        if not (_inputs_of(obj) & updated):
            continue
        if obj.mode != "EDIT":
            parts = []
            if obj.name_full in edited:
                parts += ["mesh", "settings"]
            arm = obj.simplex_deform.armature
            if arm is not None and arm.data.name_full in edited:
                parts.append("rig")
            try:
                registry.refresh(obj, parts)
            except SimplexDeformError as error:
                actions.report_failure(obj, error)
                continue
        todo.append(obj)
    solve(todo, depsgraph)


def _inputs_of(obj):
    """Names of the data-blocks a bound object's solve reads."""
    s = obj.simplex_deform
    names = {obj.name_full, obj.data.name_full}
    if obj.data.shape_keys is not None:
        names.add(obj.data.shape_keys.name_full)
    for other in (s.armature, s.pin_object, *(h.object for h in s.hooks)):
        if other is not None:
            names.add(other.name_full)
    if s.armature is not None:
        names.add(s.armature.data.name_full)
    return names


@persistent
def on_load(*_args):
    registry.clear()
    _self_written.clear()


@persistent
def on_undo_redo(*_args):
    registry.clear()
    _self_written.clear()


@persistent
def on_render_init(scene, *_args):
    """Lock the interface while rendering: writing mesh data from a handler during a render
    crashes Blender otherwise (DESIGN.md §2)."""
    _render_lock[scene.name] = scene.render.use_lock_interface
    scene.render.use_lock_interface = True


@persistent
def on_render_end(scene, *_args):
    if scene.name in _render_lock:
        scene.render.use_lock_interface = _render_lock.pop(scene.name)


HANDLERS = (
    ("frame_change_post", on_frame_change),
    ("depsgraph_update_post", on_depsgraph_update),
    ("load_post", on_load),
    ("undo_post", on_undo_redo),
    ("redo_post", on_undo_redo),
    ("render_init", on_render_init),
    ("render_complete", on_render_end),
    ("render_cancel", on_render_end),
)


def remove_handler(name, function):
    """Drop every version of `function` from a handler list (reload-safe: a reloaded module's
    function is a different object with the same name and module)."""
    handlers = getattr(bpy.app.handlers, name)
    for h in [h for h in handlers if getattr(h, "__name__", "") == function.__name__
              and getattr(h, "__module__", "") == function.__module__]:
        handlers.remove(h)
    return handlers


def register():
    for name, function in HANDLERS:
        remove_handler(name, function).append(function)


def unregister():
    for name, function in HANDLERS:
        remove_handler(name, function)
    registry.clear()
