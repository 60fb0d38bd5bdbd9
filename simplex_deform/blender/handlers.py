"""Persistent handlers (DESIGN.md §2): frame changes (playback and `blender -b ... -a`), live
posing, edits of a bound mesh, and file load / undo / redo rebuilding the in-memory state."""

import bpy
from bpy.app.handlers import persistent

from ..core.errors import SimplexDeformError
from . import output, state

_self_written = set()  # objects whose geometry update we caused by writing the output
_render_lock = {}  # scene name -> use_lock_interface before the render started


def bound_objects(scene):
    """Bound meshes the live solve drives (a baked one plays its point cache instead)."""
    return [o for o in scene.objects if o.type == "MESH" and o.simplex_deform.is_bound
            and not o.simplex_deform.baked]


def solve(obj, depsgraph=None):
    """Solve one object; failures go to last_error and show the rest mesh, never raise."""
    try:
        if state.solve_object(obj, depsgraph) is not None:
            _self_written.add(obj.name_full)
        if obj.simplex_deform.last_error:
            obj.simplex_deform.last_error = ""
    except (SimplexDeformError, ValueError) as error:
        report_failure(obj, error)


def report_failure(obj, error):
    message = str(error)
    if obj.simplex_deform.last_error != message:
        obj.simplex_deform.last_error = message
        print(f"Simplex Deform: {obj.name}: {message}")
    state.forget(obj.name_full)
    if obj.mode != "EDIT":
        output.clear_positions(obj.data)


@persistent
def on_frame_change(scene, depsgraph=None):
    objects = bound_objects(scene)
    for obj in objects:
        solve(obj, depsgraph)
    if objects and depsgraph is not None and depsgraph.mode == "RENDER":
        # A render evaluates its own depsgraph before this handler: re-evaluate what we wrote.
        depsgraph.update()


@persistent
def on_depsgraph_update(scene, depsgraph):
    """Re-solve meshes whose armature, pin objects, shape keys or own transform changed
    (posing, moving; a solve whose inputs did not change writes nothing); re-bind a mesh whose
    rest data or settings changed (checked by fingerprint)."""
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
    if not updated:
        return
    for obj in bound_objects(scene):
        if not (_inputs_of(obj) & updated):
            continue
        if obj.name_full in edited and obj.mode != "EDIT":
            try:
                if state.is_stale(obj):
                    state.forget(obj.name_full)
            except (SimplexDeformError, ValueError) as error:
                report_failure(obj, error)
                continue
        solve(obj, depsgraph)


def _inputs_of(obj):
    """Names of the data-blocks a bound object's solve reads."""
    s = obj.simplex_deform
    names = {obj.name_full, obj.data.name_full}
    if obj.data.shape_keys is not None:
        names.add(obj.data.shape_keys.name_full)
    for other in (s.armature, s.pin_object, *(h.object for h in s.hooks)):
        if other is not None:
            names.add(other.name_full)
    return names


@persistent
def on_load(*_args):
    state.clear()
    _self_written.clear()


@persistent
def on_undo_redo(*_args):
    state.clear()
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


def _remove(name, function):
    """Drop every version of `function` from a handler list (reload-safe: a reloaded module's
    function is a different object with the same name and module)."""
    handlers = getattr(bpy.app.handlers, name)
    for h in [h for h in handlers if getattr(h, "__name__", "") == function.__name__
              and getattr(h, "__module__", "") == function.__module__]:
        handlers.remove(h)
    return handlers


def register():
    for name, function in HANDLERS:
        _remove(name, function).append(function)


def unregister():
    for name, function in HANDLERS:
        _remove(name, function)
    state.clear()
