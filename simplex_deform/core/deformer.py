"""Binding a mesh to a skeleton once, then deforming it per frame (DESIGN.md §1.3).

Per frame the solution is linear in the drivers' transforms θ (targets.py): x = Φ θ. The solve
path builds the right-hand side N θ and back-substitutes through the cached factor; the Φ path
multiplies by the precomputed dense Φ = S_ff^-1 N. Both give the same answer to round-off; which
is used is measured at bind.
"""

import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from . import mesh as meshlib
from .errors import (
    EmptyMeshError,
    InvalidInputError,
    OwnershipError,
    SingularSystemError,
    UnusedBoneWarning,
)
from .factor import SparseFactor
from .skeleton import as_transforms, bone_depths
from .system import CORNERS, assemble, build_simplices
from .targets import TargetSettings, build_drivers, driver_transforms

ENERGIES = ("anchor", "beta")
PATHS = ("auto", "solve", "phi")
PIN_FOLLOWS_BONE = -1  # a pin driver value: the pin follows its owning bone
PHI_BIND_BUDGET = 2.0  # seconds of estimated extra bind time the auto rule may spend on Φ
TIMING_REPEATS = 3


@dataclass
class BindTimings:
    """Seconds spent in each stage of a bind."""

    assembly: float = 0.0
    elimination: float = 0.0
    factorisation: float = 0.0
    phi: float = 0.0
    total: float = 0.0


@dataclass
class BindReport:
    faces: int = 0
    triangles: int = 0
    skipped_triangles: int = 0
    orphan_vertices: int = 0
    anchors: list = field(default_factory=list)
    unused_bones: list = field(default_factory=list)
    drivers: int = 0
    system_nnz: int = 0
    factor_nnz: int | None = 0  # None when the backend does not say
    backend: str = ""
    path: str = "solve"
    frame_seconds: dict = field(default_factory=dict)
    timings: BindTimings = field(default_factory=BindTimings)

    @property
    def fill(self):
        if self.factor_nnz is None:
            return None
        return self.factor_nnz / max(self.system_nnz, 1)


def _faces_to_triangles(faces, n_vertices):
    """(triangles, triangle_face) from (m, 3) triangles or (corners, loop_starts, loop_totals)."""
    if isinstance(faces, tuple) and len(faces) == 3:
        corners, starts, totals = (np.asarray(a) for a in faces)
        if len(starts) == 0:
            raise EmptyMeshError("the mesh has no faces")
        if len(corners) and (corners.min() < 0 or corners.max() >= n_vertices):
            raise InvalidInputError(f"a face refers to a vertex outside 0..{n_vertices - 1}")
        return meshlib.triangulate_polygons(corners, starts, totals)
    tris = meshlib.as_triangles(faces, n_vertices)
    return tris, np.arange(len(tris))


def bind(
    vertices,
    faces,
    owner,
    skeleton=None,
    *,
    energy="anchor",
    beta=1.0,
    pins=None,
    pin_drivers=None,
    external_drivers=0,
    twist=False,
    joint_blend=0.0,
    levels=16,
    dim=None,
    path="auto",
    solver="auto",
    phi_memory=256 * 2**20,
    phi_dtype="float64",
    progress=None,
):
    """Bind a rest mesh to a skeleton; returns a SimplexDeformer.

    vertices (n, 3) rest positions; faces (m, 3) triangles or (corners, loop_starts, loop_totals)
    polygons (fan-triangulated); owner (faces,) bone index per face, -1 = no bone (the face keeps
    its rest shape); skeleton a Skeleton or None (pins only). energy 'anchor' (one vertex per part
    fixed to its bone) or 'beta' (translation term, dimensionless `beta` scaled by the bounding-box
    diagonal squared). pins (p,) vertex indices with pin_drivers (p,): PIN_FOLLOWS_BONE or an
    external driver index below `external_drivers`. dim 2 or 3 (None: 2 for a mesh in a z-plane).
    solver: the factorisation backend (factor.py), 'auto' = the fastest installed.
    phi_dtype: 'float64', or 'float32' to halve Φ's memory traffic when the result is only
    displayed in float32 (Blender's output attribute); the solve path is always float64.
    """
    t_start = time.perf_counter()
    report = BindReport()
    say = progress or (lambda fraction, text: None)
    if energy not in ENERGIES:
        raise InvalidInputError(f"energy must be one of {ENERGIES}, got {energy!r}")
    if path not in PATHS:
        raise InvalidInputError(f"path must be one of {PATHS}, got {path!r}")
    if phi_dtype not in ("float64", "float32"):
        raise InvalidInputError(f"phi_dtype must be 'float64' or 'float32', got {phi_dtype!r}")
    if not np.isfinite(beta) or beta < 0:
        raise InvalidInputError(f"beta must be a finite number >= 0, got {beta}")
    settings = TargetSettings(twist=bool(twist), joint_blend=float(joint_blend), levels=levels)
    rest = meshlib.as_vertices(vertices, "rest vertices")
    n = len(rest)
    tris, tri_face = _faces_to_triangles(faces, n)
    n_faces = int(tri_face.max()) + 1
    owner = np.asarray(owner)
    if owner.shape != (n_faces,) or not np.issubdtype(owner.dtype, np.integer):
        raise InvalidInputError(f"owner must hold one integer bone index per face ({n_faces})")
    n_bones = skeleton.count if skeleton is not None else 0
    if owner.max() >= n_bones or owner.min() < -1:
        raise InvalidInputError(
            f"owner refers to bone {int(owner.max())}, but the skeleton has {n_bones} bones"
        )
    pins, pin_drivers = _check_pins(pins, pin_drivers, n, external_drivers)
    if dim is None:
        dim = 2 if meshlib.is_planar_xy(rest) else 3
    if dim not in (2, 3):
        raise InvalidInputError(f"dim must be 2 or 3, got {dim}")
    if dim == 2 and not meshlib.is_planar_xy(rest):
        raise InvalidInputError("the 2D mode needs a mesh in its local XY plane (constant z)")

    degenerate = meshlib.degenerate_triangles(rest, tris)
    report.faces = n_faces
    report.skipped_triangles = int(degenerate.sum())
    tris, tri_face = tris[~degenerate], tri_face[~degenerate]
    if len(tris) == 0:
        raise EmptyMeshError("every triangle of the mesh has zero area; nothing to deform")
    report.triangles = len(tris)
    tri_owner = owner[tri_face]
    if (tri_owner < 0).all() and not (pin_drivers >= 0).any():
        raise OwnershipError(
            "no face is owned by a bone and no pin follows an object: run segmentation "
            "(or assign faces to bones), or pin vertices to target objects"
        )
    if n_bones:
        used = np.bincount(tri_owner[tri_owner >= 0], minlength=n_bones) > 0
        report.unused_bones = [int(b) for b in np.nonzero(~used)[0]]
        if report.unused_bones:
            warnings.warn(
                f"{len(report.unused_bones)} bones own no face and have no effect: "
                f"{report.unused_bones[:10]}",
                UnusedBoneWarning,
                stacklevel=2,
            )
    say(0.05, "simplices")
    t0 = time.perf_counter()
    simplices = build_simplices(rest, tris, dim)
    report.timings.assembly = time.perf_counter() - t0

    # Constrained vertices: pins, vertices no valid triangle touches, and the anchors.
    used_vertex = np.zeros(n, bool)
    used_vertex[tris.ravel()] = True
    orphans = np.nonzero(~used_vertex)[0]
    report.orphan_vertices = len(orphans)
    face_area = meshlib.triangle_areas(rest, tris)
    centroids = rest[tris].mean(axis=1)
    # Each vertex follows the map of one simplex point: its corner in its largest incident
    # face, or (orphans) an extra point of the nearest face.
    n_simplex_points = simplices.n_points
    follow_point = _largest_incident_corner(n, tris, face_area)
    point_face = np.repeat(np.arange(len(tris)), CORNERS)
    points = simplices.points.reshape(-1, 3)
    if len(orphans):
        follow_point[orphans] = n_simplex_points + np.arange(len(orphans))
        point_face = np.concatenate([point_face, cKDTree(centroids).query(rest[orphans])[1]])
        points = np.concatenate([points, rest[orphans]])
    say(0.1, "targets")
    drivers = build_drivers(skeleton, centroids, tri_owner, settings, points, point_face)
    report.drivers = drivers.count

    constrained = {int(v): int(d) for v, d in zip(pins, pin_drivers, strict=True)}
    for v in orphans:
        constrained.setdefault(int(v), PIN_FOLLOWS_BONE)
    n_parts, part = meshlib.connected_components(n, tris)
    pinned_parts = set(part[list(constrained)].tolist()) if constrained else set()
    free_parts = [p for p in np.unique(part[tris[:, 0]]) if p not in pinned_parts]
    if free_parts and (energy == "anchor"):
        anchors = _part_anchors(rest, tris, face_area, part, free_parts, tri_owner, skeleton)
        for v in anchors:
            constrained[int(v)] = PIN_FOLLOWS_BONE
        report.anchors = [int(v) for v in anchors]
    elif free_parts and beta == 0:
        raise SingularSystemError(
            f"{len(free_parts)} part(s) of the mesh have nothing fixing their position: "
            "use the anchored energy, pin at least one vertex of each part, or set beta > 0"
        )

    say(0.2, "assembly")
    t0 = time.perf_counter()
    beta_eff = float(beta) / meshlib.bounding_diagonal(rest) ** 2 if energy == "beta" else 0.0
    system = assemble(simplices, n, beta_eff)
    report.timings.assembly += time.perf_counter() - t0

    fixed = np.array(sorted(constrained), dtype=np.int64)
    free = np.setdiff1d(np.arange(n), fixed)
    fixed_driver = np.array([constrained[int(v)] for v in fixed], dtype=np.int64)
    t0 = time.perf_counter()  # elimination of the constrained vertices (pins, anchors)
    deformer = SimplexDeformer(
        rest=rest, dim=dim, skeleton=skeleton, settings=settings, drivers=drivers,
        external_drivers=int(external_drivers), system=system, free=free, fixed=fixed,
        fixed_driver=fixed_driver, points=points, fixed_point=follow_point[fixed], report=report,
        triangles=tris, triangle_face=tri_face,
    )
    report.timings.elimination = time.perf_counter() - t0
    say(0.3, "factorisation")
    t0 = time.perf_counter()
    deformer._factorise(solver)
    report.timings.factorisation = time.perf_counter() - t0
    say(0.7, "choosing the per-frame path")
    deformer.phi_dtype = np.dtype(phi_dtype)
    deformer._choose_path(path, phi_memory)
    report.timings.total = time.perf_counter() - t_start
    say(1.0, "bound")
    return deformer


def _check_pins(pins, pin_drivers, n, external):
    if pins is None:
        pins = np.zeros(0, dtype=np.int64)
    pins = np.asarray(pins).reshape(-1)
    if len(pins) and not np.issubdtype(pins.dtype, np.integer):
        raise InvalidInputError("pins must be integer vertex indices")
    pins = pins.astype(np.int64)
    if len(pins) and (pins.min() < 0 or pins.max() >= n):
        bad = pins[(pins < 0) | (pins >= n)]
        raise InvalidInputError(f"pin vertex {int(bad[0])} is outside 0..{n - 1}")
    if len(np.unique(pins)) != len(pins):
        raise InvalidInputError("a vertex is pinned twice")
    if pin_drivers is None:
        pin_drivers = np.full(len(pins), PIN_FOLLOWS_BONE, dtype=np.int64)
    pin_drivers = np.asarray(pin_drivers, dtype=np.int64).reshape(-1)
    if len(pin_drivers) != len(pins):
        raise InvalidInputError("pin_drivers needs one entry per pin")
    if len(pins) and (pin_drivers.min() < -1 or pin_drivers.max() >= external):
        raise InvalidInputError(
            f"a pin names external driver {int(pin_drivers.max())}, but only {external} exist"
        )
    return pins, pin_drivers


def _largest_incident_corner(n, tris, area):
    """For each vertex, its corner (3 * face + j) in the incident triangle of largest area
    (-1 where none)."""
    best = np.full(n, -1, dtype=np.int64)
    order = np.argsort(area)  # later (larger) writes win
    best[tris[order].ravel()] = (CORNERS * order[:, None] + np.arange(CORNERS)).ravel()
    return best


def _part_anchors(rest, tris, area, part, parts, tri_owner, skeleton):
    """One anchor per part (choice): the vertex nearest the area centroid of the part's faces
    owned by its root-most bone, so posing a limb leaves the body where it is."""
    centroids = rest[tris].mean(axis=1)
    tri_part = part[tris[:, 0]]
    depth = bone_depths(skeleton.parents) if skeleton is not None else None
    anchors = []
    for p in parts:
        sel = tri_part == p
        owned = sel & (tri_owner >= 0)
        if depth is not None and owned.any():
            root_depth = depth[tri_owner[owned]].min()
            roots = np.unique(tri_owner[owned][depth[tri_owner[owned]] == root_depth])
            sel = owned & np.isin(tri_owner, roots)
        c = (centroids[sel] * area[sel, None]).sum(axis=0) / area[sel].sum()
        verts = np.unique(tris[sel])
        dist = np.linalg.norm(rest[verts] - c, axis=1)
        # Ties (symmetric meshes) go to the lowest index, so the choice survives scaling.
        anchors.append(verts[np.nonzero(dist <= dist.min() * (1 + 1e-9))[0][0]])
    return np.array(anchors, dtype=np.int64)


class SimplexDeformer:
    """A bound mesh: the cached factorisation, the driver maps and (maybe) Φ."""

    def __init__(self, *, rest, dim, skeleton, settings, drivers, external_drivers, system, free,
                 fixed, fixed_driver, points, fixed_point, report, triangles, triangle_face):
        self.rest = rest
        self.dim = dim
        self.skeleton = skeleton
        self.settings = settings
        self.drivers = drivers
        self.external_drivers = external_drivers
        self.free = free
        self.fixed = fixed
        self.report = report
        self.triangles = triangles
        self.triangle_face = triangle_face
        self.phi = None
        self.phi_dtype = np.dtype(np.float64)
        self._stride = dim + 1
        self._k_total = drivers.count + external_drivers
        # Positions of points under their drivers' maps are linear in θ: p = point_map @ θ.
        point_map = self._point_map(points, drivers.point_weights.tocoo())
        n_simplex = system.to_rhs.shape[1]
        self._simplex_point_map = point_map[:n_simplex]
        rhs_of_theta = system.to_rhs @ self._simplex_point_map
        # Constrained vertices: x_c = L θ, the map of their point, or an external driver's.
        follow = fixed_driver < 0
        external = sp.coo_matrix(
            (np.ones(int((~follow).sum())),
             (np.nonzero(~follow)[0], drivers.count + fixed_driver[~follow])),
            shape=(len(fixed), self._k_total),
        )
        selector = sp.csr_matrix(
            (np.ones(int(follow.sum())), (np.nonzero(follow)[0], fixed_point[follow])),
            shape=(len(fixed), point_map.shape[0]),
        )
        self._fixed_map = (selector @ point_map
                           + self._point_map(rest[fixed], external.tocoo())).tocsr()
        k = system.matrix
        self._k_ff = k[free][:, free].tocsc()
        self._rhs_map = (rhs_of_theta[free] - k[free][:, fixed] @ self._fixed_map).tocsr()
        report.system_nnz = int(self._k_ff.nnz)
        self._factor = None

    def _point_map(self, points, weights):
        """Sparse (P, stride K) map from θ to the points' positions: row p holds
        w_pk [u_p, 1] in driver k's block (θ stacks each driver's [M'^T; T'])."""
        d, stride = self.dim, self._stride
        u = np.concatenate([points[:, :d], np.ones((len(points), 1))], axis=1)
        vals = (weights.data[:, None] * u[weights.row]).ravel()
        rows = np.repeat(weights.row, stride)
        cols = (stride * weights.col[:, None] + np.arange(stride)).ravel()
        return sp.csr_matrix((vals, (rows, cols)), shape=(len(points), stride * self._k_total))

    def _factorise(self, backend):
        if len(self.free):
            self._factor = SparseFactor(self._k_ff, backend)
            self.report.factor_nnz = self._factor.factor_nnz
            self.report.backend = self._factor.backend

    # ---- per frame -------------------------------------------------------------------------

    def theta(self, bone_transforms=None, external_transforms=None):
        """Stacked driver parameters θ ((d+1) K, d) for one pose."""
        d = self.dim
        parts = []
        if self.drivers.count:
            if self.skeleton is not None:
                bones = as_transforms(bone_transforms, self.skeleton.count)
            else:
                bones = np.zeros((0, 3, 4))
            parts.append(driver_transforms(self.skeleton, bones, self.drivers, self.settings))
        if self.external_drivers:
            parts.append(as_transforms(external_transforms, self.external_drivers,
                                       "pin target transforms"))
        maps = np.concatenate(parts, axis=0)
        block = np.concatenate([np.swapaxes(maps[:, :d, :d], 1, 2), maps[:, None, :d, 3]], axis=1)
        return block.reshape(-1, d)

    def target_points(self, bone_transforms=None, external_transforms=None):
        """Ideal positions (m, d+1, d) of every simplex point under its face's map: the targets
        the energy compares each simplex against (system.py)."""
        theta = self.theta(bone_transforms, external_transforms)
        return (self._simplex_point_map @ theta).reshape(len(self.triangles), CORNERS, -1)

    def deform(self, bone_transforms=None, external_transforms=None, path=None):
        """Deformed vertex positions (n, 3) for one pose (bone transforms (B, 3|4, 4))."""
        theta = self.theta(bone_transforms, external_transforms)
        return self._positions(theta, path or self.report.path)

    def _positions(self, theta, path):
        if path == "phi":
            if self.phi is None:
                raise InvalidInputError("the Φ path was not prepared for this bind")
            xy = self.phi @ theta.astype(self.phi.dtype, copy=False)
        else:
            xy = np.empty((len(self.rest), self.dim))
            if len(self.fixed):
                xy[self.fixed] = self._fixed_map @ theta
            if len(self.free):
                xy[self.free] = self._factor.solve(self._rhs_map @ theta)
        if self.dim == 3:
            return xy
        return np.concatenate([xy, self.rest[:, 2:]], axis=1)

    # ---- path choice ------------------------------------------------------------------------

    def phi_bytes(self):
        return self.phi_dtype.itemsize * len(self.rest) * self._stride * self._k_total

    def _build_phi(self):
        phi = np.empty((len(self.rest), self._stride * self._k_total))
        if len(self.fixed):
            phi[self.fixed] = self._fixed_map.toarray()
        if len(self.free):
            phi[self.free] = self._factor.solve(self._rhs_map.toarray())
        self.phi = phi.astype(self.phi_dtype, copy=False)

    def _choose_path(self, path, phi_memory):
        """Prepare Φ when asked, or when it fits the memory budget and the measured bind cost
        is modest; then time one frame on each path and keep the faster (DESIGN.md §1.3)."""
        report = self.report
        theta = np.tile(np.eye(self._stride, self.dim), (self._k_total, 1))
        solve_time = _best_time(lambda: self._positions(theta, "solve"))
        report.frame_seconds["solve"] = solve_time
        est_phi_bind = solve_time * self._stride * self._k_total / self.dim
        want_phi = path == "phi" or (
            path == "auto" and self.phi_bytes() <= phi_memory and est_phi_bind <= PHI_BIND_BUDGET
        )
        if want_phi:
            t0 = time.perf_counter()
            self._build_phi()
            report.timings.phi = time.perf_counter() - t0
            report.frame_seconds["phi"] = _best_time(lambda: self._positions(theta, "phi"))
        if path == "auto":
            faster = want_phi and report.frame_seconds["phi"] < solve_time
            report.path = "phi" if faster else "solve"
            if report.path == "solve":
                self.phi = None
        else:
            report.path = path


def _best_time(run, repeats=TIMING_REPEATS):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - t0)
    return best
