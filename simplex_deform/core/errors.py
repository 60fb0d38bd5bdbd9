"""Every exception type of Simplex Deform. Each message says what went wrong and what to do."""


class SimplexDeformError(Exception):
    """Base class of every error the core raises on bad input."""


class InvalidInputError(SimplexDeformError, ValueError):
    """An array has the wrong shape, holds NaN/inf, or an index is out of range."""


class EmptyMeshError(SimplexDeformError):
    """The mesh has no vertices or no usable (non-degenerate) triangles."""


class OwnershipError(SimplexDeformError):
    """No face is owned by a bone and nothing else drives the mesh."""


class SingularSystemError(SimplexDeformError):
    """The energy has no unique minimiser (nothing fixes the mesh's position)."""


class SingularTransformError(SimplexDeformError, ValueError):
    """An object's transform cannot be inverted (scaled to zero on an axis)."""


# Raised by the Blender layer and the command line (one error module, DESIGN.md §2).


class BindError(SimplexDeformError):
    """The object cannot be bound as it is; the message says why and what to do."""


class BoneTableError(BindError):
    """The stored ownership names a bone the armature no longer has."""


class ShapeKeyError(BindError):
    """The mesh's shape keys cannot be carried through the deformation."""


class BakeError(SimplexDeformError):
    """The bake cannot be written (no file path, missing folder)."""


class CommandError(SimplexDeformError):
    """A bad command-line input (missing file, unknown object, unsupported format)."""
