"""Exception types raised by the core. Each message says what went wrong and what to do."""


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
