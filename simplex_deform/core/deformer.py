"""Binding a mesh to a skeleton once, then deforming it per frame (DESIGN.md §1.3).

Per frame the solution is linear in the drivers' transforms θ (targets.py): x = Φ θ. The solve
path builds the right-hand side N θ and back-substitutes through the cached factor; the Φ path
multiplies by the precomputed dense Φ = S_ff^-1 N. Both give the same answer to round-off; which
is used is measured at bind. θ ends with the bend stretch's terms, 4 per (driver, joint) pair,
each a joint's frame coefficient times the pair's vector: the solve path applies N's columns for
them as one column per pair with its coefficients summed first (StretchMap).
"""

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from . import mesh as meshlib
from .bands import groups
from .constrained import precompute
from .errors import EmptyMeshError, InvalidInputError, OwnershipError, SingularSystemError
from .joint_follow import JointFollow, joint_slabs
from .skeleton import as_transforms, bone_depths
from .system import CORNERS, assemble, build_simplices
from .targets import TargetSettings, build_drivers, driver_transforms, stretch_axes

ENERGIES = ("anchor", "beta")
PATHS = ("auto", "solve", "phi")
PIN_FOLLOWS_BONE = -1  # a pin driver value: the pin follows its owning bone
# Bone Follow's largest weight: 100 already holds limb ends within 0.1-4.5% of their bones
# (README, "Bone Follow"); far above, the system loses definiteness in double precision.
FOLLOW_MAX = 1000.0
NOT_FIXED = -2  # _constraints: the vertex is a free unknown
# Joint Follow's largest weight: 3 already loses three of the quality bench's rows on
# distortion (README, "Joint Follow"); 10 leaves room to hold a slab closer.
JOINT_FOLLOW_MAX = 10.0
PHI_MEMORY = 256 * 2**20  # bytes Φ may take (bind's phi_memory)
PHI_BIND_BUDGET = 2.0  # seconds of estimated extra bind time the auto rule may spend on Φ
TIMING_REPEATS = 3
PHI_BLOCK_COLUMNS = 16  # Φ is solved this many columns at a time (build_phi)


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
    unused_bones: list = field(default_factory=list)  # bones that own no face (no effect)
    pieces: int = 0  # connected pieces with faces
    rigid_pieces: int = 0  # pieces owned by one bone: they move exactly with it
    drivers: int = 0
    system_nnz: int = 0
    factor_nnz: int | None = 0  # None when the backend does not say
    backend: str = ""
    path: str = "solve"
    frame_seconds: dict = field(default_factory=dict)
    timings: BindTimings = field(default_factory=BindTimings)
    solve_vertices: int = 0  # vertices of the decimated copy solved instead (0: the mesh's own)

    @property
    def fill(self):
        if self.factor_nnz is None:
            return None
        return self.factor_nnz / max(self.system_nnz, 1)


def faces_to_triangles(faces, n_vertices):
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


@dataclass
class RestMesh:
    """The rest mesh as the solve sees it: non-degenerate triangles, their faces, owners and
    connected pieces."""

    vertices: np.ndarray  # (n, 3)
    triangles: np.ndarray  # (m, 3)
    triangle_face: np.ndarray  # (m,) source face of each triangle
    owner: np.ndarray  # (m,) owner bone of each triangle (-1: none)
    piece: np.ndarray  # (n,) connected piece of each vertex
    dim: int
    rigid_bone: np.ndarray | None = None  # (n,) bone of the vertex's rigid piece, -1: none

    @property
    def triangle_piece(self):
        return self.piece[self.triangles[:, 0]]

    @property
    def areas(self):
        """(m,) rest triangle areas, computed once per bind."""
        if getattr(self, "_areas", None) is None:
            self._areas = meshlib.triangle_areas(self.vertices, self.triangles)
        return self._areas

    @property
    def centroids(self):
        """(m, 3) rest triangle centroids, computed once per bind."""
        if getattr(self, "_centroids", None) is None:
            self._centroids = self.vertices[self.triangles].mean(axis=1)
        return self._centroids


def bind(
    vertices,
    faces,
    owner,
    skeleton=None,
    *,
    energy="anchor",
    beta=1.0,
    bone_follow=0.0,
    joint_follow=0.0,
    pins=None,
    pin_drivers=None,
    external_drivers=0,
    anchors=None,
    twist=False,
    joint_blend=0.0,
    band="bone",
    blend_map="joint",
    bend_stretch=0.0,
    bend_volume=0.0,
    levels=16,
    dim=None,
    path="auto",
    solver="auto",
    phi_memory=PHI_MEMORY,
    phi_dtype="float64",
    progress=None,
    band_distance=None,
):
    """Bind a rest mesh to a skeleton; returns a SimplexDeformer.

    vertices (n, 3) rest positions; faces (m, 3) triangles or (corners, loop_starts, loop_totals)
    polygons (fan-triangulated); owner (faces,) bone index per face, -1 = no bone (the face keeps
    its rest shape); skeleton a Skeleton or None (pins only). energy 'anchor' (one vertex per
    piece fixed to its bone) or 'beta' (translation term, dimensionless `beta` scaled by the
    bounding-box diagonal squared). bone_follow: the bone follow term's weight, dimensionless
    and scaled like beta, 0 = off (follow_weights). joint_follow: the joint follow term's weight
    on each joint's cross-section, relative to its compliance, 0 = off (joint_follow.py; the
    limb band only). pins (p,) vertex indices with pin_drivers (p,):
    PIN_FOLLOWS_BONE or an external driver index below `external_drivers`. anchors: vertices
    to anchor the free pieces at (anchored energy; each piece without one gets its own,
    _piece_anchors): core.proxy gives a decimated copy the mesh's own. dim 2 or 3 (None: 2
    for a mesh in a z-plane). solver: the factorisation backend (factor.py), 'auto' = the
    fastest installed. phi_dtype: 'float64', or 'float32' to halve Φ's memory traffic when the
    result is only displayed in float32 (Blender's output attribute); the solve path is always
    float64. band / blend_map: the joint bands (targets.TargetSettings: 'bone', a fraction
    joint_blend of the bone length, each point turning about the joint; or 'limb', joint_blend
    limb radii on the surface, one map per band face; bend_stretch, bend_volume: the limb band's
    stretch along a bent limb and the share of the volume it takes given back by widening the
    limb; band_distance: where the limb band measures its surface distances, bands.limb_bands'
    distance, None: along this mesh's edges). A connected piece whose faces all belong to one
    bone (and holds no pin) moves exactly with that bone (DESIGN.md §1.5). The keyword
    defaults are the paper's method (no twist spreading, hard boundaries); the extension's are
    targets.DEFAULT_TWIST, DEFAULT_JOINT_BLEND, DEFAULT_BEND_STRETCH, DEFAULT_BEND_VOLUME and
    joint_follow.DEFAULT_JOINT_FOLLOW with band="limb", blend_map="face" (README, "Defaults
    and why").
    """
    t_start = time.perf_counter()
    report = BindReport()
    say = progress or (lambda fraction, text: None)
    _check_options(energy, beta, path, phi_dtype, bone_follow, joint_follow)
    settings = TargetSettings(twist=bool(twist), joint_blend=float(joint_blend), band=band,
                              blend_map=blend_map, bend_stretch=float(bend_stretch),
                              bend_volume=float(bend_volume), levels=levels)
    mesh = _rest_mesh(vertices, faces, owner, skeleton, dim, report)
    pins, pin_drivers = check_pins(pins, pin_drivers, len(mesh.vertices), external_drivers)
    if (mesh.owner < 0).all() and not (pin_drivers >= 0).any():
        raise OwnershipError(
            "no face is owned by a bone and no pin follows an object: run segmentation "
            "(or assign faces to bones), or pin vertices to target objects"
        )
    say(0.05, "targets")
    t0 = time.perf_counter()
    pieces = _piece_roles(mesh, pins)
    anchors = _given_anchors(mesh, mesh.areas, pieces.free, skeleton, anchors) \
        if energy == "anchor" and pieces.free else np.zeros(0, np.int64)
    targets = _target_points(mesh, skeleton, settings, pins[pin_drivers == PIN_FOLLOWS_BONE],
                             anchors, band_distance)
    report.drivers = targets.drivers.count
    report.orphan_vertices = len(targets.orphans)
    constrained = _constraints(mesh, targets, pieces, anchors, pins, pin_drivers, energy, beta,
                               report)
    say(0.2, "assembly")
    length2 = meshlib.bounding_diagonal(mesh.vertices) ** 2
    beta_eff = float(beta) / length2 if energy == "beta" else 0.0
    if bone_follow > 0:
        beta_eff = beta_eff + float(bone_follow) / length2 * follow_weights(
            targets.drivers, len(mesh.triangles))
    system = assemble(build_simplices(mesh.vertices, mesh.triangles, mesh.dim, mesh.areas),
                      len(mesh.vertices), beta_eff)
    report.timings.assembly = time.perf_counter() - t0
    say(0.3, "factorisation")
    t0 = time.perf_counter()
    fixed = np.flatnonzero(constrained != NOT_FIXED)
    split = precompute(system.matrix, fixed, solver)
    report.timings.factorisation = time.perf_counter() - t0
    report.system_nnz = int(split.free_matrix.nnz)
    if split.factor is not None:
        report.factor_nnz = split.factor.factor_nnz
        report.backend = split.factor.backend
    t0 = time.perf_counter()
    fixed_driver = constrained[split.fixed]
    deformer = SimplexDeformer(mesh, skeleton, settings, targets, int(external_drivers),
                               system, split, fixed_driver, report)
    if joint_follow > 0 and bone_follow == 0:
        # Not with Bone Follow: its pull makes the energy see translation, so the anchors
        # would hold the pieces and a slab's pull spike at them (the quadruped's branching
        # chest at Bone Follow 100: 16 fold-overs, against 1).
        deformer.joint_follow = _joint_follow(mesh, skeleton, settings, targets.drivers, split,
                                              anchors, pins, float(joint_follow))
    report.timings.elimination = time.perf_counter() - t0
    say(0.7, "choosing the per-frame path")
    deformer.phi_dtype = np.dtype(phi_dtype)
    deformer.choose_path(path, phi_memory)
    report.timings.total = time.perf_counter() - t_start
    say(1.0, "bound")
    return deformer


def _joint_follow(mesh, skeleton, settings, drivers, split, anchors, pins, follow):
    """The bound Joint Follow correction (joint_follow.py), or None where nothing takes it:
    the limb band's joints of pieces that span them and hold no pin (a pin places its piece as
    the user asks: CesiumMan's soles pinned at rest through its walk, pulled at its joints too,
    came out 1.2% of its size apart on a decimated copy and solving every vertex, against
    0.2%), and each anchored piece's root region."""
    if skeleton is None or mesh.dim != 3 or settings.band != "limb" or \
            settings.joint_blend <= 0 or not drivers.count or drivers.band_radius is None:
        return None
    slabs = joint_slabs(mesh.vertices, mesh.triangles, mesh.owner, mesh.triangle_piece,
                        skeleton, drivers.joint_parent, drivers.joint_child,
                        drivers.band_radius, anchors, follow_weights(drivers, len(mesh.triangles)))
    if slabs is None:
        return None
    # Slabs wholly on fixed vertices (a rigid piece's, an anchor's) pull nothing.
    on_fixed = np.asarray(slabs.weights[:, split.fixed].sum(axis=1)).ravel()
    live = (on_fixed < 0.5) & ~np.isin(slabs.piece, mesh.piece[pins])
    if not (live & (slabs.joint >= 0)).any():
        return None
    slabs = slabs.take(live)
    return JointFollow(slabs, follow, skeleton, drivers.band_width, split.free, split.solve_free,
                       mesh.piece[anchors], mesh.piece)


def _check_options(energy, beta, path, phi_dtype, bone_follow=0.0, joint_follow=0.0):
    if energy not in ENERGIES:
        raise InvalidInputError(f"energy must be one of {ENERGIES}, got {energy!r}")
    if path not in PATHS:
        raise InvalidInputError(f"path must be one of {PATHS}, got {path!r}")
    if phi_dtype not in ("float64", "float32"):
        raise InvalidInputError(f"phi_dtype must be 'float64' or 'float32', got {phi_dtype!r}")
    if not np.isfinite(beta) or beta < 0:
        raise InvalidInputError(f"beta must be a finite number >= 0, got {beta}")
    if not np.isfinite(bone_follow) or not 0 <= bone_follow <= FOLLOW_MAX:
        raise InvalidInputError(f"bone_follow must be in [0, {FOLLOW_MAX:g}], got {bone_follow}")
    if not np.isfinite(joint_follow) or not 0 <= joint_follow <= JOINT_FOLLOW_MAX:
        raise InvalidInputError(
            f"joint_follow must be in [0, {JOINT_FOLLOW_MAX:g}], got {joint_follow}")


def _rest_mesh(vertices, faces, owner, skeleton, dim, report):
    """Validate the inputs; drop degenerate triangles (counted); label connected pieces."""
    rest = meshlib.as_vertices(vertices, "rest vertices")
    n = len(rest)
    tris, tri_face = faces_to_triangles(faces, n)
    n_faces = int(tri_face.max()) + 1
    owner = np.asarray(owner)
    if owner.shape != (n_faces,) or not np.issubdtype(owner.dtype, np.integer):
        raise InvalidInputError(f"owner must hold one integer bone index per face ({n_faces})")
    n_bones = skeleton.count if skeleton is not None else 0
    if owner.max() >= n_bones or owner.min() < -1:
        raise InvalidInputError(
            f"owner refers to bone {int(owner.max())}, but the skeleton has {n_bones} bones"
        )
    if dim is None:
        dim = 2 if meshlib.is_planar_xy(rest) else 3
    if dim not in (2, 3):
        raise InvalidInputError(f"dim must be 2 or 3, got {dim}")
    if dim == 2 and not meshlib.is_planar_xy(rest):
        raise InvalidInputError("the 2D mode needs a mesh in its local XY plane (constant z)")
    # Twice the areas, from the normals computed once (the areas of the kept triangles).
    twice_area = np.linalg.norm(meshlib.triangle_normals(rest, tris), axis=1)
    degenerate = meshlib.degenerate_triangles(rest, tris, twice_area)
    report.faces = n_faces
    report.skipped_triangles = int(degenerate.sum())
    tris, tri_face = tris[~degenerate], tri_face[~degenerate]
    if len(tris) == 0:
        raise EmptyMeshError("every triangle of the mesh has zero area; nothing to deform")
    report.triangles = len(tris)
    tri_owner = owner[tri_face].astype(np.int64)
    if n_bones:
        used = np.bincount(tri_owner[tri_owner >= 0], minlength=n_bones) > 0
        report.unused_bones = [int(b) for b in np.nonzero(~used)[0]]
    _, piece = meshlib.connected_components(n, tris)
    mesh = RestMesh(rest, tris, tri_face, tri_owner, piece, dim)
    mesh._areas = 0.5 * twice_area[~degenerate]  # mesh.triangle_areas of the kept triangles
    return mesh


@dataclass
class TargetPoints:
    """The points whose drivers' maps define the targets: each triangle's corners, then one
    point per orphan vertex; and the point each vertex follows when it is constrained."""

    drivers: object  # targets.Drivers
    points: np.ndarray  # (P, 3)
    follow_point: np.ndarray  # (n,) point followed by each vertex
    orphans: np.ndarray  # vertices no valid triangle touches


def _target_points(mesh, skeleton, settings, bone_pins=(), anchors=(), band_distance=None):
    """Target points, and which each vertex follows when constrained. A pin that follows its
    bone, and a piece's anchor, follow their owner's own map (never a joint band's blend)."""
    n, tris = len(mesh.vertices), mesh.triangles
    area = mesh.areas
    centroids = mesh.centroids
    used = np.zeros(n, bool)
    used[tris.ravel()] = True
    orphans = np.nonzero(~used)[0]
    # Each vertex follows the map of one simplex point: its corner in its largest incident
    # face, or (orphans) an extra point of the nearest face.
    largest = _largest_incident_corner(n, tris, area)
    follow = largest.copy()
    point_face = np.repeat(np.arange(len(tris)), CORNERS)
    points = mesh.vertices[tris].reshape(-1, 3)
    if len(orphans):
        follow[orphans] = CORNERS * len(tris) + np.arange(len(orphans))
        nearest = cKDTree(centroids).query(mesh.vertices[orphans])[1]
        point_face = np.concatenate([point_face, nearest])
        points = np.concatenate([points, mesh.vertices[orphans]])
    # Extra points after the corners follow their face owner's own map, never a joint band's
    # blend: a pin on its bone, and each piece's anchor (a band reaching the anchor would move
    # the whole piece: issue 11, the quadruped shifted by 0.3).
    bone_pins = np.asarray([v for v in bone_pins if follow[v] < CORNERS * len(tris)], np.int64)
    if skeleton is not None and not settings.is_plain:
        bone_pins = np.union1d(bone_pins, anchors)
    if len(bone_pins):
        # Their largest incident face.
        point_face = np.concatenate([point_face, largest[bone_pins] // CORNERS])
        follow[bone_pins] = len(points) + np.arange(len(bone_pins))
        points = np.concatenate([points, mesh.vertices[bone_pins]])
    drivers = build_drivers(skeleton, centroids, mesh.owner, settings, points, point_face,
                            piece=mesh.triangle_piece, corner_vertex=tris.ravel(),
                            areas=area, band_distance=band_distance)
    return TargetPoints(drivers, points, follow, orphans)


@dataclass
class PieceRoles:
    count: int  # pieces with faces
    rigid: np.ndarray  # (n_pieces,) owned by one bone, no pin: it moves exactly with its bone
    bone: np.ndarray  # (n_pieces,) the owner of a rigid piece
    free: list  # pieces with faces, neither pinned nor rigid: each needs an anchor or β


def piece_owners(piece, triangle_piece, triangle_owner, pins):
    """Per connected piece (piece: (n,) of each vertex): (lo, hi) its faces' owner range, pinned
    (it holds a pin), and rigid: one owner and no pin, so it moves exactly with that bone
    (DESIGN.md §1.5)."""
    n_pieces = int(piece.max()) + 1
    lo, hi = meshlib.owner_range(triangle_piece, triangle_owner, n_pieces)
    pinned = np.zeros(n_pieces, bool)
    pinned[piece[pins]] = True
    return lo, hi, pinned, (lo == hi) & (lo >= 0) & ~pinned


def _piece_roles(mesh, pins):
    """Which connected pieces are rigid (DESIGN.md §1.5) and which are free."""
    tri_piece = mesh.triangle_piece
    lo, _, pinned, rigid = piece_owners(mesh.piece, tri_piece, mesh.owner, pins)
    with_faces = np.unique(tri_piece)
    free = [p for p in with_faces if not pinned[p] and not rigid[p]]
    return PieceRoles(len(with_faces), rigid, lo, free)


def _constraints(mesh, targets, pieces, anchors, pins, pin_drivers, energy, beta, report):
    """(n,) the driver of each constrained vertex (PIN_FOLLOWS_BONE or an external driver),
    NOT_FIXED elsewhere: pins, orphan vertices, every vertex of a rigid piece, and the
    anchors of the free pieces (anchored energy)."""
    constrained = np.full(len(mesh.vertices), NOT_FIXED, dtype=np.int64)
    constrained[targets.orphans] = PIN_FOLLOWS_BONE
    constrained[pins] = pin_drivers  # a pinned orphan keeps its pin's driver
    rigid_vertex = pieces.rigid[mesh.piece]
    constrained[rigid_vertex] = PIN_FOLLOWS_BONE
    mesh.rigid_bone = np.where(rigid_vertex, pieces.bone[mesh.piece], -1)
    report.pieces = pieces.count
    report.rigid_pieces = int(pieces.rigid.sum())
    if pieces.free and energy == "anchor":
        constrained[anchors] = PIN_FOLLOWS_BONE
        report.anchors = [int(v) for v in anchors]
    elif pieces.free and beta == 0:
        raise SingularSystemError(
            f"{len(pieces.free)} part(s) of the mesh have nothing fixing their position: "
            "use the anchored energy, pin at least one vertex of each part, or set beta > 0"
        )
    return constrained


def piece_anchors(vertices, triangles, triangle_owner, piece, skeleton, pins):
    """The anchors bind chooses with the anchored energy (one vertex per piece that is
    neither rigid nor pinned; _piece_anchors), from the triangles and each vertex's connected
    piece. core.proxy pins a decimated copy at these: the copy's own choice may fall
    elsewhere (the procedural hand's palm, symmetric, put it on the other face), and a piece
    turned about a different point lands elsewhere (the hand split to 45k, in a fist on a 15k
    copy: 0.60% of its size off solving every vertex, 0.15% pinned at the mesh's own anchor)."""
    mesh = RestMesh(vertices, triangles, np.arange(len(triangles)), triangle_owner, piece, 3)
    pieces = _piece_roles(mesh, np.asarray(pins, np.int64))
    if not pieces.free:
        return np.zeros(0, np.int64)
    return _piece_anchors(mesh, mesh.areas, pieces.free, skeleton)


def check_pins(pins, pin_drivers, n, external):
    """(pins, pin_drivers) as int64 arrays, checked (pin_drivers None: every pin follows its
    bone)."""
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


def _given_anchors(mesh, area, pieces, skeleton, given):
    """One anchor per free piece: the first of `given` in it, else its own (_piece_anchors)."""
    given = np.zeros(0, np.int64) if given is None else np.asarray(given, np.int64).reshape(-1)
    if len(given) and (given.min() < 0 or given.max() >= len(mesh.vertices)):
        raise InvalidInputError(f"an anchor is outside 0..{len(mesh.vertices) - 1}")
    first = {}
    for v in given[::-1]:
        first[int(mesh.piece[v])] = int(v)
    missing = [p for p in pieces if p not in first]
    own = dict(zip(missing, _piece_anchors(mesh, area, missing, skeleton), strict=True)) \
        if missing else {}
    return np.array([first.get(p, own.get(p)) for p in pieces], dtype=np.int64)


def _piece_anchors(mesh, area, pieces, skeleton):
    """One anchor per piece (choice): a vertex of the piece's faces owned by its root-most
    bone, so posing a limb leaves the body where it is: of those at least 0.9 of the farthest
    from the joints to the piece's other bones (where a joint band reaches least: a band 2.5
    limb radii wide covered a short cylinder's whole base bone and, anchored at its middle,
    the base moved 0.8% of the size), the one nearest their area centroid."""
    rest, tris, tri_owner = mesh.vertices, mesh.triangles, mesh.owner
    centroids = mesh.centroids
    tri_piece = mesh.triangle_piece
    depth = bone_depths(skeleton.parents) if skeleton is not None else None
    anchors = []
    # Each piece's faces (ascending), from one sort, not a scan of every face per piece.
    piece_faces = groups(tri_piece, int(tri_piece.max()) + 1)
    for p in pieces:
        faces = piece_faces[p]
        sel = faces[tri_owner[faces] >= 0]  # owned
        if depth is not None and len(sel):
            root_depth = depth[tri_owner[sel]].min()
            roots = np.unique(tri_owner[sel][depth[tri_owner[sel]] == root_depth])
            sel = sel[np.isin(tri_owner[sel], roots)]
        else:
            sel = faces
        rest_of_piece = np.setdiff1d(faces, sel, assume_unique=True)
        c = (centroids[sel] * area[sel, None]).sum(axis=0) / area[sel].sum()
        verts = np.unique(tris[sel])
        others = np.unique(tri_owner[rest_of_piece][tri_owner[rest_of_piece] >= 0])
        if len(others):
            joint = np.linalg.norm(rest[verts][:, None] - skeleton.heads[others][None], axis=2)
            clear = joint.min(axis=1)
            verts = verts[clear >= 0.9 * clear.max()]
        dist = np.linalg.norm(rest[verts] - c, axis=1)
        # Ties (symmetric meshes) go to the lowest index, so the choice survives scaling.
        anchors.append(verts[np.nonzero(dist <= dist.min() * (1 + 1e-9))[0][0]])
    return np.array(anchors, dtype=np.int64)


class SimplexDeformer:
    """A bound mesh: the cached factorisation, the driver maps and (maybe) Φ."""

    def __init__(self, mesh, skeleton, settings, targets, external_drivers, system, split,
                 fixed_driver, report):
        self.rest = mesh.vertices
        self.dim = mesh.dim
        self.skeleton = skeleton
        self.settings = settings
        self.drivers = targets.drivers
        self.external_drivers = external_drivers
        self.triangles = mesh.triangles
        self.triangle_face = mesh.triangle_face
        self.split = split
        self.report = report
        self.rigid_bone = mesh.rigid_bone  # a piece owned by one bone moves exactly with it
        self.joint_follow = None  # the Joint Follow correction (joint_follow.JointFollow)
        self.phi = None
        self.phi_dtype = np.dtype(np.float64)
        self._stride = self.dim + 1
        self._k_total = self.drivers.count + external_drivers
        # θ: a block per driver and external driver, then the bend stretch terms (theta).
        self._theta_rows = self._stride * self._k_total + self.drivers.stretch_terms
        self._stretch_axis = None
        if self.drivers.stretch_terms:
            d, offset = stretch_axes(skeleton, self.drivers)
            self._stretch_axis = np.concatenate([d[:, :self.dim], -offset[:, None]], axis=1)
        # Positions of points under their drivers' maps are linear in θ: p = point_map @ θ,
        # held as its drivers' columns and its bend stretch's (never stacked, then split).
        point_map, point_stretch = self._point_maps(targets.points, self.drivers.point_weights,
                                                    self.drivers.stretch_weights)
        if point_stretch is None:
            point_stretch = sp.csr_matrix((point_map.shape[0], 0))
        fixed = split.fixed
        # Constrained vertices: x_c = L θ, the map of their point, or an external driver's.
        follow = fixed_driver < 0
        external = sp.coo_matrix(
            (np.ones(int((~follow).sum())),
             (np.nonzero(~follow)[0], self.drivers.count + fixed_driver[~follow])),
            shape=(len(fixed), self._k_total),
        )
        selector = sp.csr_matrix(
            (np.ones(int(follow.sum())),
             (np.nonzero(follow)[0], targets.follow_point[fixed][follow])),
            shape=(len(fixed), point_map.shape[0]),
        )
        fixed_map = (selector @ point_map + self._point_maps(self.rest[fixed], external)[0])
        # The right-hand side of the free vertices: to_rhs's columns are the simplex points,
        # the first of the points (an empty column for each point after them).
        to_rhs = system.to_rhs[split.free]
        to_rhs = sp.csr_matrix((to_rhs.data, to_rhs.indices, to_rhs.indptr),
                               shape=(len(split.free), point_map.shape[0]))
        self._fixed_map = fixed_map.tocsr()
        rhs_map = split.reduce_free(to_rhs @ point_map, self._fixed_map).tocsr()
        # θ rows no vertex sees (_unseen_translations): their right-hand side is round-off
        # (CesiumMan at 37k, hard boundaries: 18 of 76 rows, 3e-15 of the largest entry).
        unseen = _unseen_translations(self.drivers.point_weights, len(self.triangles),
                                      self._fixed_map, self._stride, system.beta)
        if len(unseen):
            keep = np.ones(rhs_map.shape[1])
            keep[unseen] = 0.0
            rhs_map = rhs_map @ sp.diags(keep)
            rhs_map.eliminate_zeros()
        self._rhs_map = rhs_map.tocsr()
        self._seen_rows = np.setdiff1d(np.arange(self._theta_rows), unseen)
        # A frame applies the drivers' columns as they are and the bend stretch's through
        # StretchMap (its terms are 4 frame coefficients times one vector per pair).
        n_joints = len(self.drivers.joint_child)
        fixed_stretch = selector @ point_stretch
        self._fixed_stretch = StretchMap(fixed_stretch, self.drivers.stretch_joint, n_joints)
        self._rhs_stretch = StretchMap(split.reduce_free(to_rhs @ point_stretch, fixed_stretch),
                                       self.drivers.stretch_joint, n_joints)

    @property
    def fixed(self):
        return self.split.fixed

    @property
    def free(self):
        return self.split.free

    @property
    def free_matrix(self):
        """K_ff, the matrix that is factorised (benchmarks report its fill)."""
        return self.split.free_matrix

    def _point_map(self, points, weights, stretch_weights=None):
        """Sparse (P, rows of θ) map from θ to the points' positions: row p holds
        w_pk [u_p, 1] in driver k's block (θ stacks each driver's [M'^T; T']), then
        w_pe (d_j·u_p − d_j·J_j) on the 4 bend stretch terms of each pair e = (driver, joint j)
        (targets.driver_transforms). `weights` a (P, K) sparse matrix, `stretch_weights`
        (P, 4E) (None: no stretch)."""
        blocks, stretch = self._point_maps(points, weights, stretch_weights)
        return blocks if stretch is None else sp.hstack([blocks, stretch], format="csr")

    def _point_maps(self, points, weights, stretch_weights=None):
        """_point_map as its drivers' columns and its bend stretch's (None without bend
        stretch), both built as CSR directly from their CSR rows (no COO sort)."""
        d, stride = self.dim, self._stride
        weights = sp.csr_matrix(weights)
        weights.sum_duplicates()  # canonical: sorted columns, so the blocks come out sorted
        row = np.repeat(np.arange(weights.shape[0]), np.diff(weights.indptr))
        # w_pk [u_p, 1], coordinate by coordinate from contiguous columns.
        vals = np.empty((weights.nnz, stride))
        for c in range(d):
            vals[:, c] = weights.data * np.ascontiguousarray(points[:, c]).take(row)
        vals[:, d] = weights.data  # w_pk * 1
        index = np.int32 if stride * self._k_total < 2**31 and vals.size < 2**31 else np.int64
        cols = (stride * weights.indices.astype(index)[:, None] +
                np.arange(stride, dtype=index)).ravel()
        out = sp.csr_matrix((vals.ravel(), cols, stride * weights.indptr.astype(index)),
                            shape=(len(points), stride * self._k_total))
        if not self.drivers.stretch_terms:
            return out, None
        if stretch_weights is None:
            return out, sp.csr_matrix((len(points), self.drivers.stretch_terms))
        stretch = sp.csr_matrix(stretch_weights, copy=True)
        # d_j·u_p − d_j·J_j once per (point, pair), for its 4 adjacent terms (Drivers'
        # stretch_weights): a sum over the (entries, 4) of every term took 1.3 s at 150k.
        terms = stretch.data.reshape(-1, 4)
        row = np.repeat(np.arange(stretch.shape[0]), np.diff(stretch.indptr) // 4)
        pair = stretch.indices[::4] // 4
        # Σ_c u_pc axis_ec, summed in order by coordinate over contiguous columns (3x
        # faster than rows of u: 0.2 s at 150k vertices).
        axis = np.ascontiguousarray(self._stretch_axis.T)
        along = np.ascontiguousarray(points[:, 0]).take(row) * axis[0].take(pair)
        for c in range(1, d):
            along += np.ascontiguousarray(points[:, c]).take(row) * axis[c].take(pair)
        along += axis[d].take(pair)  # u_pd = 1
        terms *= along[:, None]
        return out, stretch

    # ---- per frame -------------------------------------------------------------------------

    def _frame(self, bone_transforms=None, external_transforms=None):
        """One pose's parameters: the stacked blocks [M'^T; T'] ((d+1) rows, d) of every
        driver and external driver, the bend stretch's (E, d) vectors and (J, 4)
        coefficients (targets.driver_transforms), and the bone maps (B, 3, 4) (Joint Follow's
        targets; None without drivers)."""
        d = self.dim
        parts = []
        vectors, coef = np.zeros((0, 3)), np.zeros((0, 4))
        bones = None
        if self.drivers.count:
            if self.skeleton is not None:
                bones = as_transforms(bone_transforms, self.skeleton.count)
            else:
                bones = np.zeros((0, 3, 4))
            chains, vectors, coef = driver_transforms(self.skeleton, bones, self.drivers,
                                                      self.settings)
            parts.append(chains)
        if self.external_drivers:
            parts.append(as_transforms(external_transforms, self.external_drivers,
                                       "pin target transforms"))
        blocks = np.empty((self._k_total, d + 1, d))
        start = 0
        for maps in parts:
            blocks[start:start + len(maps), :d] = np.swapaxes(maps[:, :d, :d], 1, 2)
            blocks[start:start + len(maps), d] = maps[:, :d, 3]
            start += len(maps)
        return blocks.reshape(-1, d), vectors[:, :d], coef, bones

    def _theta(self, frame):
        """θ of a frame: its blocks, then the 4E bend stretch terms c_jk v_e."""
        blocks, vectors, coef, _ = frame
        terms = np.einsum("ek,er->ekr", coef[self.drivers.stretch_joint], vectors) \
            if self.drivers.stretch_terms else np.zeros((0, self.dim))
        return np.concatenate([blocks, terms.reshape(-1, self.dim)])

    def theta(self, bone_transforms=None, external_transforms=None):
        """Stacked driver parameters θ for one pose, (rows, d): each driver's and external
        driver's block [M'^T; T'] (d+1 rows), then the 4E bend stretch terms: every frame
        is linear in θ (x = Φ θ, DESIGN.md §1.3)."""
        return self._theta(self._frame(bone_transforms, external_transforms))

    def target_points(self, bone_transforms=None, external_transforms=None):
        """Ideal positions (m, d+1, d) of every simplex point under its face's map: the targets
        the energy compares each simplex against (system.py)."""
        theta = self.theta(bone_transforms, external_transforms)
        # The simplex points' map is rebuilt here rather than held by every binding (45 MB of
        # the 150k-vertex CesiumMan's): frames never need it.
        n_simplex = CORNERS * len(self.triangles)
        stretch = self.drivers.stretch_weights
        point_map = self._point_map(self.rest[self.triangles].reshape(-1, 3),
                                    self.drivers.point_weights[:n_simplex],
                                    None if stretch is None else stretch[:n_simplex])
        return (point_map @ theta).reshape(len(self.triangles), CORNERS, -1)

    def deform(self, bone_transforms=None, external_transforms=None, path=None):
        """Deformed vertex positions (n, 3) for one pose (bone transforms (B, 3|4, 4))."""
        frame = self._frame(bone_transforms, external_transforms)
        return self._positions(frame, path or self.report.path)

    def _positions(self, frame, path):
        if path == "phi":
            if self.phi is None:
                raise InvalidInputError("the Φ path was not prepared for this bind")
            theta = self._theta(frame)
            if len(self._seen_rows) < len(theta):
                theta = theta[self._seen_rows]
            xy = self.phi @ theta.astype(self.phi.dtype, copy=False)
        else:
            blocks, vectors, coef, _ = frame
            xy = np.empty((len(self.rest), self.dim))
            if len(self.fixed):
                xy[self.fixed] = self._fixed_map @ blocks + \
                    self._fixed_stretch.apply(coef, vectors)
            if len(self.free):
                rhs = self._rhs_map @ blocks + self._rhs_stretch.apply(coef, vectors)
                _scatter_free(xy, self.split.solve_free(rhs), self.fixed, self.free)
        if self.joint_follow is not None:
            self.joint_follow.apply(xy, frame[3], frame[2][:, 0])
        if self.dim == 3:
            return xy
        return np.concatenate([xy, self.rest[:, 2:]], axis=1)

    # ---- path choice ------------------------------------------------------------------------

    def phi_bytes(self):
        return self.phi_dtype.itemsize * len(self.rest) * len(self._seen_rows)

    def build_phi(self):
        """Precompute Φ = the solution for each column of θ (DESIGN.md §1.3) that a vertex
        sees, a block of columns at a time straight into Φ's dtype: the bind's peak holds Φ
        plus one block, not Φ in float64 and the dense right-hand sides besides."""
        seen = self._seen_rows
        columns = len(seen)
        phi = np.empty((len(self.rest), columns), dtype=self.phi_dtype)
        fixed_map = sp.hstack([self._fixed_map, self._fixed_stretch.linear()], format="csc")
        rhs_map = sp.hstack([self._rhs_map, self._rhs_stretch.linear()], format="csc")
        if columns < self._theta_rows:
            fixed_map, rhs_map = fixed_map[:, seen], rhs_map[:, seen]
        for start in range(0, columns, PHI_BLOCK_COLUMNS):
            block = slice(start, min(columns, start + PHI_BLOCK_COLUMNS))
            if len(self.fixed):
                phi[self.fixed, block] = fixed_map[:, block].toarray()
            if len(self.free):
                phi[self.free, block] = self.split.solve_free(rhs_map[:, block].toarray())
        self.phi = phi

    def choose_path(self, path, phi_memory):
        """Prepare Φ when asked, or when it fits the memory budget and the measured bind cost
        is modest; then time one frame on each path and keep the faster (DESIGN.md §1.3).
        Where Φ cannot be chosen (it does not fit, or the path is given), the solve path's
        frame is timed once, for the report, not TIMING_REPEATS times."""
        report = self.report
        frame = (np.tile(np.eye(self._stride, self.dim), (self._k_total, 1)),
                 np.zeros((len(self.drivers.stretch_joint), self.dim)),
                 np.zeros((len(self.drivers.joint_child), 4)),
                 None if self.skeleton is None else
                 np.tile(np.eye(3, 4), (self.skeleton.count, 1, 1)))
        choice = path == "auto" and self.phi_bytes() <= phi_memory
        solve_time = _best_time(lambda: self._positions(frame, "solve"),
                                TIMING_REPEATS if choice else 1)
        report.frame_seconds["solve"] = solve_time
        est_phi_bind = solve_time * len(self._seen_rows) / self.dim
        want_phi = path == "phi" or (choice and est_phi_bind <= PHI_BIND_BUDGET)
        if want_phi:
            t0 = time.perf_counter()
            self.build_phi()
            report.timings.phi = time.perf_counter() - t0
            report.frame_seconds["phi"] = _best_time(lambda: self._positions(frame, "phi"))
        if path == "auto":
            faster = want_phi and report.frame_seconds["phi"] < solve_time
            report.path = "phi" if faster else "solve"
            if report.path == "solve":
                self.phi = None
        else:
            report.path = path


SCATTER_RUNS = 64  # up to this many fixed vertices, the free ones are copied in runs


def _scatter_free(xy, values, fixed, free):
    """xy[free] = values, free the sorted complement of the sorted `fixed`: with a few fixed
    vertices (a piece's anchor, some pins) as the runs between them, slices instead of a
    fancy index (37k vertices, one anchor: 0.44 -> 0.03 ms a frame)."""
    if len(fixed) > SCATTER_RUNS:
        xy[free] = values
        return
    start = src = 0
    for stop in list(fixed) + [len(xy)]:
        xy[start:stop] = values[src:src + stop - start]
        src += stop - start
        start = stop + 1


def follow_weights(drivers, n_triangles):
    """Per triangle the bone follow term's weight: (1 - depth)², depth the triangle's deepest
    corner in a joint band, 1 - |2h - 1| (1 on the joint's plane, 0 at the band's edges and
    outside every band). The term pulls each triangle's centroid onto its target map's
    placement (the β energy's translation term, DESIGN.md §1.3), so the skin away from the
    joints lands on its bones while the bands keep their shape (README, "Bone Follow")."""
    used = drivers.step_joint >= 0
    h = np.clip(drivers.step_h, 0.0, 1.0)
    depth = np.where(used, 1.0 - np.abs(2.0 * h - 1.0), 0.0).max(axis=1, initial=0.0)
    corner_depth = drivers.point_weights[:CORNERS * n_triangles] @ depth
    return (1.0 - corner_depth.reshape(-1, CORNERS).max(axis=1)) ** 2


def _unseen_translations(point_weights, n_triangles, fixed_map, stride, beta):
    """θ rows (drivers' translations T') that move no vertex: without the translation term
    the energy compares each triangle's deformation gradient (system.py), blind to a
    translation its three corners share, so a driver that weighs all three corners of each of
    its triangles equally, and that no fixed vertex follows, moves nothing by its T' (a plain
    bone's map; a blended or twisted band face's corners differ). point_weights: (P, K), the
    triangles' corners first (3 per triangle)."""
    k = point_weights.shape[1]
    if beta > 0 or k == 0:
        return np.zeros(0, np.int64)
    w = sp.coo_matrix(point_weights)
    corner = w.row < 3 * n_triangles
    key = (w.row[corner] // 3).astype(np.int64) * k + w.col[corner]
    order = np.argsort(key, kind="stable")
    key, value = key[order], w.data[corner][order]
    start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    count = np.diff(np.r_[start, len(key)])
    equal = (count == 3) & (np.maximum.reduceat(value, start) == np.minimum.reduceat(value, start))
    seen = np.zeros(k, bool)
    seen[key[start[~equal]] % k] = True
    rows = stride * np.flatnonzero(~seen) + stride - 1  # each driver's T' row
    followed = np.diff(sp.csc_matrix(fixed_map).indptr)[rows] > 0
    return rows[~followed]


class StretchMap:
    """A sparse (rows, 4E) map of the bend stretch terms θ_ek = c_jk v_e (pair e of joint j,
    targets.driver_transforms) held as (rows, E) with 4 values per entry: a frame first sums
    each entry's values with its joint's coefficients c_j, then multiplies by the E vectors,
    4x fewer products than on the 4E terms (DESIGN.md §1.3). Pairs come sorted by joint."""

    def __init__(self, linear, pair_joint, n_joints):
        linear = sp.csc_matrix(linear)
        linear.sum_duplicates()  # each column's rows sorted, once
        rows, pairs = linear.shape[0], linear.shape[1] // 4
        got = _same_rows_per_pair(linear)
        if got is not None:  # each pair's 4 columns hold the same rows (the usual case)
            self.values, row, indptr = got
        else:
            col = np.repeat(np.arange(linear.shape[1]), np.diff(linear.indptr))
            key, entry = np.unique(col // 4 * rows + linear.indices, return_inverse=True)
            self.values = np.zeros((len(key), 4))
            self.values[entry, col % 4] = linear.data  # one per (entry, term): summed above
            row, indptr = key % rows, np.searchsorted(key // rows, np.arange(pairs + 1))
        # CSC: joint j's entries are one run of the data (pairs sorted by joint).
        self.matrix = sp.csc_matrix((np.zeros(len(row)), row, indptr), shape=(rows, pairs))
        self.joint_start = self.matrix.indptr[np.searchsorted(pair_joint,
                                                               np.arange(n_joints + 1))]

    def apply(self, coef, vectors):
        """(rows, d) the map applied to one frame's terms c (J, 4), v (E, d)."""
        if not len(self.values):
            return 0.0
        data = self.matrix.data
        for j in np.nonzero(np.diff(self.joint_start))[0]:
            run = slice(self.joint_start[j], self.joint_start[j + 1])
            data[run] = self.values[run] @ coef[j]
        return self.matrix @ vectors

    def linear(self):
        """The (rows, 4E) map itself, as CSC."""
        m = self.matrix
        pair = np.repeat(np.arange(m.shape[1]), np.diff(m.indptr))
        cols = (4 * pair[:, None] + np.arange(4)).ravel()
        return sp.csc_matrix((self.values.ravel(), (np.repeat(m.indices, 4), cols)),
                             shape=(m.shape[0], 4 * m.shape[1]))


def _same_rows_per_pair(linear):
    """StretchMap's (values (entries, 4), rows, indptr) read off a canonical CSC (rows, 4E)
    whose 4 columns of each pair hold the same rows, without sorting; None otherwise."""
    count = np.diff(linear.indptr).reshape(-1, 4)
    if not (count == count[:, :1]).all():
        return None
    count = count[:, 0]
    indptr = np.concatenate([[0], np.cumsum(count)])
    # Entry r of pair e, term k, is at linear.indptr[4e] + k count_e + r.
    first = np.repeat(linear.indptr[:-1:4] - indptr[:-1], count) + np.arange(indptr[-1])
    step = np.repeat(count, count)
    row = linear.indices[first]
    values = np.empty((len(first), 4))
    values[:, 0] = linear.data[first]
    for k in range(1, 4):
        at = first + k * step
        if not np.array_equal(linear.indices[at], row):
            return None
        values[:, k] = linear.data[at]
    return values, row, indptr


def _best_time(run, repeats=TIMING_REPEATS):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - t0)
    return best
