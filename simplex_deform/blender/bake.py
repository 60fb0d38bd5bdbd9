"""Baking (DESIGN.md §2): the scene's frame range to a PC2 point cache read by Blender's own
Mesh Cache modifier, so a file renders and exports without the extension."""

import os

import bpy
import numpy as np

from ..core.errors import BakeError
from . import output

CACHE_MODIFIER = "Simplex Deform Cache"
PC2_MAGIC = b"POINTCACHE2\0"


def default_path(obj):
    if not bpy.data.filepath:
        raise BakeError("save the .blend first, or give a file path for the point cache")
    blend = bpy.path.clean_name(bpy.path.display_name_from_filepath(bpy.data.filepath))
    return bpy.path.abspath(f"//{blend}_{bpy.path.clean_name(obj.name)}.pc2")


PC2_HEADER = np.dtype([("magic", "S12"), ("version", "<i4"), ("points", "<i4"),
                       ("start", "<f4"), ("rate", "<f4"), ("samples", "<i4")])


def write_pc2(path, frames, start, step):
    """PC2: a 32-byte header, then float32 (x, y, z) per point per sample."""
    frames = np.ascontiguousarray(frames, dtype="<f4")
    samples, points, _ = frames.shape
    header = np.array([(PC2_MAGIC, 1, points, float(start), float(step), samples)],
                      dtype=PC2_HEADER)
    with open(path, "wb") as f:
        f.write(header.tobytes())
        f.write(frames.tobytes())


def bake_object(scene, obj, filepath=None, progress=None):
    """Solve every frame of the scene's range, write the PC2, add the Mesh Cache modifier and
    turn the live output off. Returns (path, frame count)."""
    say = progress or (lambda fraction, text: None)
    path = bpy.path.abspath(filepath) if filepath else default_path(obj)
    folder = os.path.dirname(path) or "."
    if not os.path.isdir(folder):
        raise BakeError(f"the folder {folder} does not exist")
    live = output.find_modifier(obj)
    remove_bake(obj)  # baking again: evaluate the live result, not the old cache
    if live is not None:
        live.show_viewport = live.show_render = True
    frames = list(range(scene.frame_start, scene.frame_end + 1, scene.frame_step))
    current = scene.frame_current
    positions = np.empty((len(frames), len(obj.data.vertices), 3), dtype=np.float32)
    for k, frame in enumerate(frames):
        scene.frame_set(frame)
        error = obj.simplex_deform.last_error
        if error:
            raise BakeError(f"frame {frame}: {error}")
        attr = obj.data.attributes[output.POSITIONS]
        attr.data.foreach_get("vector", positions[k].ravel())
        say((k + 1) / len(frames), f"frame {frame}")
    write_pc2(path, positions, frames[0], scene.frame_step)
    cache = obj.modifiers.new(CACHE_MODIFIER, "MESH_CACHE")
    cache.cache_format = "PC2"
    cache.filepath = bpy.path.relpath(path) if bpy.data.filepath else path
    cache.time_mode = "FRAME"
    cache.play_mode = "SCENE"
    # Mesh Cache reads sample `frame * frame_scale - frame_start` (its frame_start is in samples,
    # not scene frames, and the PC2 header's start and rate are ignored in FRAME mode; measured),
    # so sample k = (frame - start) / step plays on the frame it was solved for.
    cache.frame_scale = 1.0 / scene.frame_step
    cache.frame_start = frames[0] / scene.frame_step
    cache.deform_mode = "OVERWRITE"
    cache.interpolation = "LINEAR"
    cache.forward_axis, cache.up_axis = "POS_Y", "POS_Z"
    obj.modifiers.move(list(obj.modifiers).index(cache), 0)
    if live is not None:
        live.show_viewport = live.show_render = False
    obj.simplex_deform.baked = True
    obj.simplex_deform.bake_path = cache.filepath
    scene.frame_set(current)
    return path, len(frames)


def remove_bake(obj):
    cache = obj.modifiers.get(CACHE_MODIFIER)
    if cache is not None:
        obj.modifiers.remove(cache)
    obj.simplex_deform.baked = False
    obj.simplex_deform.bake_path = ""


def baked_range(obj):
    """(first, last) scene frame of obj's point cache, or None when it has none (or the file is
    missing or not a PC2 written by bake_object)."""
    cache = obj.modifiers.get(CACHE_MODIFIER)
    if cache is None or cache.frame_scale <= 0:
        return None
    try:
        with open(bpy.path.abspath(cache.filepath), "rb") as f:
            header = np.frombuffer(f.read(PC2_HEADER.itemsize), dtype=PC2_HEADER)
    except OSError:
        return None
    if len(header) != 1 or header["magic"][0] != PC2_MAGIC.rstrip(b"\0"):
        return None
    step = 1.0 / cache.frame_scale
    first = cache.frame_start * step
    return round(first), round(first + (int(header["samples"][0]) - 1) * step)
