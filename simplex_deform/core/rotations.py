"""Vectorised rotation helpers: quaternions (w, x, y, z), slerp, Rodrigues, polar, swing-twist."""

import numpy as np


def polar(a):
    """Polar decomposition a = R @ P of (..., 3, 3) matrices: R a rotation, P symmetric."""
    u, s, vt = np.linalg.svd(a)
    d = np.sign(np.linalg.det(u @ vt))
    d[d == 0] = 1.0
    u[..., :, 2] *= d[..., None]
    s[..., 2] *= d
    r = u @ vt
    p = np.swapaxes(vt, -1, -2) @ (s[..., :, None] * vt)
    return r, p


def quat_from_matrix(r):
    """Unit quaternions (..., 4) of rotation matrices (..., 3, 3) (Shepperd's method)."""
    r = np.asarray(r, dtype=np.float64)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    trace = m00 + m11 + m22
    d21, d02, d10 = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], \
        r[..., 1, 0] - r[..., 0, 1]
    s01, s02, s12 = r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0], \
        r[..., 1, 2] + r[..., 2, 1]
    # The four candidates (rows), each (w, x, y, z) up to scale; filled in place (np.stack's
    # overhead dominated the few joints of a frame).
    cands = np.empty(trace.shape + (4, 4))
    for row, values in enumerate((
            (1 + trace, d21, d02, d10), (d21, 1 + m00 - m11 - m22, s01, s02),
            (d02, s01, 1 - m00 + m11 - m22, s12), (d10, s02, s12, 1 - m00 - m11 + m22))):
        for col, v in enumerate(values):
            cands[..., row, col] = v
    pick = np.argmax(np.stack([trace, m00, m11, m22], axis=-1), axis=-1)
    q = np.take_along_axis(cands, pick[..., None, None], axis=-2)[..., 0, :]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def matrix_from_quat(q):
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def slerp(q0, q1, t):
    """Spherical interpolation from q0 (t=0) to q1 (t=1), along the shorter arc."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = (q0 * q1).sum(axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    near = sin < 1e-9
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1 - t, np.sin((1 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def axis_angle_matrix(axis, angle):
    """Rotations about unit `axis` (..., 3) by `angle` (...) radians (Rodrigues:
    c I + s [k]x + (1 - c) k k^T, filled in place)."""
    axis = np.asarray(axis, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    s, c = np.sin(angle), np.cos(angle)
    t = 1 - c
    out = np.empty(np.broadcast_shapes(x.shape, s.shape) + (3, 3))
    out[..., 0, 0] = c + t * x * x
    out[..., 0, 1] = t * x * y - s * z
    out[..., 0, 2] = t * x * z + s * y
    out[..., 1, 0] = t * x * y + s * z
    out[..., 1, 1] = c + t * y * y
    out[..., 1, 2] = t * y * z - s * x
    out[..., 2, 0] = t * x * z - s * y
    out[..., 2, 1] = t * y * z + s * x
    out[..., 2, 2] = c + t * z * z
    return out


def twist_angle(q, axis):
    """Signed twist angle of rotations q about unit `axis`, from the split q = swing * twist."""
    along = (q[..., 1:] * axis).sum(axis=-1)
    angle = 2.0 * np.arctan2(along, q[..., 0])
    return (angle + np.pi) % (2 * np.pi) - np.pi


def minimal_rotation(a, b):
    """The smallest rotations taking unit vectors a (..., 3) to unit vectors b (..., 3).

    Angle 0 gives the identity; angle pi turns about an axis perpendicular to a.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    cross = np.cross(a, b)
    sin = np.linalg.norm(cross, axis=-1)
    cos = (a * b).sum(axis=-1)
    angle = np.arctan2(sin, cos)
    # Any axis perpendicular to a serves at angle pi; at angle 0 the axis does not matter.
    helper = np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    perp = np.cross(a, helper)
    perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
    small = sin < 1e-12
    axis = np.where(small[..., None], perp, cross / np.where(small, 1.0, sin)[..., None])
    return axis_angle_matrix(axis, angle)
