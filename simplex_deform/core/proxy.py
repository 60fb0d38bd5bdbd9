"""Solving a dense mesh on a decimated copy, the full mesh carried by an embedding (issue 14;
README, "Solve Vertices").

A mesh with COPY_FACTOR times more vertices than `solve_vertices` is decimated (by the caller's
`decimate`, which keeps every vertex where faces of two owners meet, and the pins), bound on
that copy, and each full-mesh vertex follows the copy's surface: its closest point there
(barycentric in a copy triangle of the same connected piece) plus its offset from that point,
held in the triangle's two edges and the interpolated vertex normal (an Embedding). Per frame
that is one sparse product, exact for any rigid motion of the copy; the ownership boundaries,
on which the joint bands depend (bands.py), are the full mesh's own, and the bands measure
their surface distances on the full mesh (FinerSurface). The decimation's last pass rotates
its slivers' edges (mesh.sliver_edges). Small pieces (a joint ball, an eye) are not
decimated: their vertices are the copy's.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from . import bands as bandlib
from . import deformer
from . import mesh as meshlib
from .errors import InvalidInputError

DEFAULT_SOLVE_VERTICES = 20000  # README, "Solve Vertices": within 0.5% on every mesh measured
SMALL_PIECE = 1000  # a piece with fewer vertices is solved as it is
# A copy only for a mesh at least this many times larger: below, the embedding's and the
# decimation's cost eat what the smaller solve saves. At about 2 both lost: CesiumMan 37k on a
# 20k copy, 12.2 ms a frame against 11.8 ms for every vertex (bench --blender; the plain
# settings 5.6 against 2.4 ms), and 150k on a 75k copy, a 6.8 s bind against 5.5 s (a new
# user's check). At 3 both won: 150k on a 50k copy, 25.8 against 36.9 ms a frame in the core,
# a 3.5 against 3.8 s bind (script).
COPY_FACTOR = 3.0
CANDIDATES = 4  # copy triangles tried per vertex for its closest point (closest_on)
# The mesh around a pin that follows an object or its rest place, not its bone, is kept at
# full resolution within this fraction of the mesh's size: such pins can hold the mesh
# against the pose, and the strain they make is sampled too coarsely on the copy. A new
# user's check: CesiumMan at 150k, its soles pinned at rest through its walk, 1.07% off
# solving every vertex; 0.20% keeping 2% around them (1,957 vertices), 0.19% at 5%, but
# 2.9% at 10% (17,898 kept of the copy's 20,000). Fox's paws so: 0.13 -> 0.18%.
PIN_NEIGHBOURHOOD = 0.02


MIXED = -2  # vertex_owners: a vertex whose faces have several owners


def vertex_owners(n_vertices, triangles, triangle_owner):
    """(n,) the one owner of each vertex's faces (no owner, -1, counts as one), MIXED where
    faces of different owners meet there."""
    lo, hi = meshlib.owner_range(triangles.ravel(),
                                 np.repeat(np.asarray(triangle_owner, np.int64), 3), n_vertices)
    return np.where(lo < hi, MIXED, lo)


def kept_vertices(n_vertices, triangles, triangle_owner, pins=()):
    """(n,) bool: the vertices a decimation must keep: where faces of different owners meet,
    and the pins."""
    keep = vertex_owners(n_vertices, triangles, triangle_owner) == MIXED
    keep[np.asarray(pins, np.int64)] = True
    return keep


def closest_barycentrics(p, a, b, c):
    """(k, 3) barycentric coordinates of the closest point to each p on triangle (a, b, c)
    (Ericson, Real-Time Collision Detection §5.1.5), every region at once."""
    ab, ac = b - a, c - a
    d1, d2 = (ab * (p - a)).sum(1), (ac * (p - a)).sum(1)
    d3, d4 = (ab * (p - b)).sum(1), (ac * (p - b)).sum(1)
    d5, d6 = (ab * (p - c)).sum(1), (ac * (p - c)).sum(1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v, w = vb / denom, vc / denom
        out = np.stack([1.0 - v - w, v, w], axis=1)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        t_ac = d2 / (d2 - d6)
        t_ab = d1 / (d1 - d3)
    zero = np.zeros(len(p))
    regions = [  # later regions win (vertices last), as in Ericson's order of tests
        ((va <= 0) & (d4 >= d3) & (d5 >= d6), (zero, 1.0 - t_bc, t_bc)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), (1.0 - t_ac, zero, t_ac)),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), (1.0 - t_ab, t_ab, zero)),
        ((d6 >= 0) & (d5 <= d6), (zero, zero, zero + 1.0)),
        ((d3 >= 0) & (d4 <= d3), (zero, zero + 1.0, zero)),
        ((d1 <= 0) & (d2 <= 0), (zero + 1.0, zero, zero)),
    ]
    for mask, coords in regions:
        out[mask] = np.stack(coords, axis=1)[mask]
    return np.nan_to_num(out, nan=1.0 / 3.0)


# A host triangle's corners' vertex normals must lean this much (cosine) toward its own
# normal. A point held by the interpolated normal of a triangle folded across the surface
# (a decimation's sliver, its corners' normals at cosines -0.22 / -0.03 / 0.94) took offset
# coefficients 1000 times its offset: on the smoothed 150k mesh's 20k copy one vertex went
# 2.6% of the size off the full solve (0.33% with this; README, Solve Vertices).
SOUND_NORMAL = 0.25


def _sound(vertices, triangles, vertex_normals):
    """(m,) the triangles whose corners' vertex normals all lean toward their own normal by at
    least SOUND_NORMAL: the ones the embedding's offsets can be held in."""
    face = meshlib.triangle_normals(vertices, triangles)
    face /= np.maximum(np.linalg.norm(face, axis=1, keepdims=True), 1e-300)
    lean = np.einsum("kic,kc->ki", vertex_normals[triangles], face)
    return lean.min(axis=1) >= SOUND_NORMAL


@dataclass
class Embedding:
    """Full-mesh positions from the copy's: x = [L | diag(c) B] [x_copy; n_copy] (module
    docstring), n_copy the copy's unit area-weighted vertex normals."""

    matrix: sp.csr_matrix  # (n_full, 2 n_copy)
    triangles: np.ndarray  # (m, 3) the copy's
    incidence: sp.csr_matrix  # (n_copy, m): vertex normals from the faces'

    def __post_init__(self):
        self._corners = [np.ascontiguousarray(self.triangles[:, k]) for k in range(3)]

    def normals(self, x):
        """(n_copy, 3) unit area-weighted vertex normals of the copy at positions x: corners
        gathered coordinate by coordinate, the cross product in place (4.8 -> 2.7 ms for 40k
        triangles, measured alone)."""
        xt = np.ascontiguousarray(x.T)
        a, b, c = (xt.take(corner, axis=1) for corner in self._corners)
        b -= a
        c -= a
        face = np.empty((len(self.triangles), 3))
        face[:, 0] = b[1] * c[2]
        face[:, 0] -= b[2] * c[1]
        face[:, 1] = b[2] * c[0]
        face[:, 1] -= b[0] * c[2]
        face[:, 2] = b[0] * c[1]
        face[:, 2] -= b[1] * c[0]
        n = self.incidence @ face
        length = np.sqrt(np.einsum("ij,ij->i", n, n))
        length[length == 0] = np.inf  # a vertex of no area: no normal
        return n / length[:, None]

    def apply(self, x):
        """(n_full, 3) positions for the copy's (n_copy, 3)."""
        return self.matrix @ np.concatenate([x, self.normals(x)])


def embed(points, point_piece, copy, copy_triangles, copy_piece, exact=None, live=None,
          point_owner=None, copy_owner=None):
    """The Embedding of `points` (n, 3) on the copy's surface: each point's closest point on a
    triangle of its own piece (point_piece, copy_piece (m,) per copy triangle) and, given
    point_owner (n,) and copy_owner (m,), of its own owner where it has one (not MIXED) and
    the copy has such triangles. exact: (n,) the copy vertex each point is (-1: none), taken as
    it is; live: (m,) the copy triangles that are not degenerate, if known."""
    n, n_copy = len(points), len(copy)
    exact = np.full(n, -1, np.int64) if exact is None else np.asarray(exact, np.int64)
    host = np.zeros(n, np.int64)
    bary = np.zeros((n, 3))
    if live is None:
        live = ~meshlib.degenerate_triangles(copy, copy_triangles)
    incidence = sp.csr_matrix(
        (np.ones(copy_triangles.size), (copy_triangles.ravel(),
                                         np.repeat(np.arange(len(copy_triangles)), 3))),
        shape=(n_copy, len(copy_triangles)))
    embedding = Embedding(None, copy_triangles, incidence)
    vertex_normals = embedding.normals(copy)
    sound = live & _sound(copy, copy_triangles, vertex_normals)
    if point_owner is None:
        point_owner, copy_owner = np.full(n, MIXED), np.full(len(copy_triangles), MIXED)
    todo = exact < 0
    for piece, owner in np.unique(np.stack([point_piece[todo], point_owner[todo]], axis=1),
                                  axis=0):
        these = np.nonzero(todo & (point_piece == piece) & (point_owner == owner))[0]
        in_piece = copy_piece == piece
        # The point's own owner's triangles first: hosted on a neighbouring owner's surface
        # (an arm's underside near the body), a point moves with that owner (RiggedFigure
        # smoothed to 131k vertices: 5.2 -> 2.3% of its size off the full solve).
        tiers = [in_piece & sound, in_piece & live]
        if owner != MIXED:
            tiers.insert(0, in_piece & (copy_owner == owner) & sound)
        for among in tiers:
            faces = np.nonzero(among)[0]
            if len(faces):
                break
        else:
            raise InvalidInputError(f"the decimated copy lost a piece of the mesh ({len(these)} "
                                    "vertices): solve it at full resolution")
        host[these], bary[these] = closest_on(points[these], copy, copy_triangles, faces)
    tri = copy_triangles[host]
    normal = np.einsum("ki,kic->kc", bary, vertex_normals[tri])
    e1, e2 = copy[tri[:, 1]] - copy[tri[:, 0]], copy[tri[:, 2]] - copy[tri[:, 0]]
    offset = points - np.einsum("ki,kic->kc", bary, copy[tri])
    # offset = s e1 + t e2 + h n, at rest; where the frame is flat (n lost), the normal only.
    frame = np.stack([e1, e2, normal], axis=2)
    solvable = np.abs(np.linalg.det(frame)) > 1e-12 * np.linalg.norm(e1, axis=1) ** 3
    coef = np.zeros((n, 3))
    coef[solvable] = np.linalg.solve(frame[solvable], offset[solvable][:, :, None])[:, :, 0]
    coef[~solvable, 2] = (offset[~solvable] * normal[~solvable]).sum(axis=1)
    # L: bary + s (x1 - x0) + t (x2 - x0) on the host's corners; then h times the normals.
    weights = bary + np.stack([-coef[:, 0] - coef[:, 1], coef[:, 0], coef[:, 1]], axis=1)
    rows = np.repeat(np.arange(n), 3)
    data = [weights.ravel(), (bary * coef[:, 2:]).ravel()]
    cols = [tri.ravel(), n_copy + tri.ravel()]
    fixed = exact >= 0  # the copy's own vertices: one 1 each, no normal term
    keep = np.repeat(~fixed, 3)
    matrix = sp.csr_matrix(
        (np.concatenate([data[0][keep], data[1][keep], np.ones(int(fixed.sum()))]),
         (np.concatenate([rows[keep], rows[keep], np.nonzero(fixed)[0]]),
          np.concatenate([cols[0][keep], cols[1][keep], exact[fixed]]))),
        shape=(n, 2 * n_copy))
    matrix.eliminate_zeros()
    embedding.matrix = matrix
    return embedding


class ProxyDeformer:
    """A SimplexDeformer bound on a decimated copy, read through an Embedding: the same calls
    (deform, report, skeleton, drivers), positions of the full mesh."""

    def __init__(self, copy_deformer, embedding, rest, triangles, triangle_face, rigid_bone,
                 copy_owner):
        self.copy = copy_deformer
        self.copy_owner = copy_owner  # (m,) the owner of each copy triangle
        self.embedding = embedding
        self.rest, self.triangles, self.triangle_face = rest, triangles, triangle_face
        self.rigid_bone = rigid_bone
        self.dim = 3
        self.skeleton, self.drivers = copy_deformer.skeleton, copy_deformer.drivers
        self.settings, self.report = copy_deformer.settings, copy_deformer.report
        self.report.solve_vertices = len(copy_deformer.rest)

    @property
    def free_matrix(self):
        return self.copy.free_matrix

    @property
    def phi(self):
        return self.copy.phi

    @property
    def split(self):
        return self.copy.split

    def deform(self, bone_transforms=None, external_transforms=None, path=None):
        return self.embedding.apply(self.copy.deform(bone_transforms, external_transforms, path))


def bind_decimated(vertices, faces, owner, skeleton, decimate, solve_vertices, *, pins=None,
                   pin_drivers=None, progress=None, **options):
    """deformer.bind, on a copy decimated to about `solve_vertices` vertices when the mesh has
    COPY_FACTOR times more and a large piece of it bends (module docstring); else
    deformer.bind itself. decimate(parts, ratio, tidy) -> [(vertices, triangles, label)]:
    each part (vertices, triangles, keep, label) decimated to about `ratio` of its triangles,
    its `keep` vertices left where they are and each triangle's label (m,) that of the
    triangles it was made from; tidy: the copy's last pass, whose slivers the solve would see
    (the Blender layer's Decimate modifier, then its edges rotated toward better triangles
    inside each label)."""
    rest = meshlib.as_vertices(vertices, "rest vertices")
    n = len(rest)
    pins, pin_drivers = deformer.check_pins(pins, pin_drivers, n,
                                            options.get("external_drivers", 0))

    def bind_as_it_is():
        return deformer.bind(vertices, faces, owner, skeleton, pins=pins, pin_drivers=pin_drivers,
                             progress=progress, **options)

    if not solve_vertices or n < COPY_FACTOR * solve_vertices or options.get("dim") == 2 or \
            meshlib.is_planar_xy(rest):
        return bind_as_it_is()
    tris, tri_face = deformer.faces_to_triangles(faces, n)
    tri_owner = np.asarray(owner)[tri_face].astype(np.int64)
    mesh = _Pieces(n, tris, tri_owner, pins)
    in_large = mesh.large[mesh.piece]
    target = max(solve_vertices - int((~in_large).sum()), SMALL_PIECE)
    if not mesh.large.any():
        return bind_as_it_is()
    keep = kept_vertices(n, tris, tri_owner, pins)
    # The copy is anchored where the mesh would be (deformer.piece_anchors): a piece turned
    # about a different point lands elsewhere.
    anchors = deformer.piece_anchors(rest, tris, tri_owner, mesh.piece, skeleton, pins) \
        if options.get("energy", "anchor") == "anchor" else np.zeros(0, np.int64)
    keep[anchors] = True
    external = pins[pin_drivers != deformer.PIN_FOLLOWS_BONE]  # PIN_NEIGHBOURHOOD
    if len(external):
        size = float(np.linalg.norm(np.ptp(rest, axis=0)))
        near = cKDTree(rest[external]).query(rest, distance_upper_bound=PIN_NEIGHBOURHOOD * size)
        keep |= np.isfinite(near[0])
    if COPY_FACTOR * max(target, int(keep[in_large].sum())) > int(in_large.sum()):
        return bind_as_it_is()  # the boundaries alone would keep most of it: no gain
    say = progress or (lambda fraction, text: None)
    say(0.0, "decimating")
    copy = _decimated_copy(rest, tris, tri_owner, mesh, target, keep, decimate)
    held = np.concatenate([pins, anchors])
    if copy is None or not np.all(copy.exact[held] >= 0):
        return bind_as_it_is()  # a piece or a pin did not survive the decimation
    say(0.2, "binding the decimated copy")
    # The embedding needs only the copy: it is found on a second thread while the copy is
    # bound (numpy and cKDTree run without the GIL): at 150k vertices the bind 3.0 -> 2.45 s.
    path = options.pop("path", "auto")
    with ThreadPoolExecutor(max_workers=1) as pool:
        embedding = pool.submit(embed, rest, mesh.piece, copy.vertices, copy.triangles,
                                copy.piece, copy.exact, copy.live,
                                vertex_owners(n, tris, tri_owner), copy.owner)
        copy_deformer = deformer.bind(copy.vertices, copy.triangles, copy.owner, skeleton,
                                      pins=copy.exact[pins], pin_drivers=pin_drivers,
                                      anchors=copy.exact[anchors],
                                      progress=lambda f, text: say(0.2 + 0.7 * f, text),
                                      path="solve", band_distance=FinerSurface(rest, tris),
                                      **options)
        say(0.9, "embedding")
        embedding = embedding.result()
    # The frame path is timed once the embedding's thread is done: timed beside it, Φ read
    # 2.4x slower (150k vertices, hard boundaries: 2.7 against 1.1 ms) and lost to the solve.
    copy_deformer.choose_path(path, options.get("phi_memory", deformer.PHI_MEMORY))
    copy_deformer.report.faces = int(tri_face.max()) + 1
    say(1.0, "bound")
    return ProxyDeformer(copy_deformer, embedding, rest, tris, tri_face, mesh.rigid_bone(),
                         copy.owner)


class FinerSurface:
    """The copy's joint bands measured on the mesh it was made from (bands.limb_bands'
    distance): the distances along the mesh's edges from the copy's boundary vertices (the
    mesh's own: kept), read at each copy vertex's nearest mesh vertex. Measured along the
    copy's own longer, irregular edges they were up to 7-15% of a band's half-width off
    (the procedural hand), and its solve with them: RiggedFigure split to 131k vertices 0.38 ->
    0.08% of its size off solving every vertex, the Fox's Run split to 74k 0.56 -> 0.45%
    (README, Solve Vertices)."""

    def __init__(self, vertices, triangles):
        self.graph = bandlib.surface_graph(vertices, triangles)
        self.tree = cKDTree(vertices)

    def __call__(self, vertices):
        nearest = self.tree.query(vertices)[1]

        def measure(sources, limit):
            return dijkstra(self.graph, directed=True, indices=nearest[sources], min_only=True,
                            limit=limit)[nearest]
        return measure


class _Pieces:
    """The connected pieces of a triangle mesh: which bend (more than one owner, or a pin) and
    are large enough to decimate; the rest move exactly with their one bone or stay as they
    are."""

    def __init__(self, n, tris, tri_owner, pins):
        _, self.piece = meshlib.connected_components(n, tris)
        self.tri_piece = self.piece[tris[:, 0]]
        self.lo, hi, pinned, self.rigid = deformer.piece_owners(self.piece, self.tri_piece,
                                                                tri_owner, pins)
        sizes = np.bincount(self.piece)
        self.large = (sizes >= SMALL_PIECE) & ((self.lo < hi) | pinned)

    def rigid_bone(self):
        """(n,) the one bone of each vertex's piece when it moves exactly with it, else -1."""
        return np.where(self.rigid[self.piece], self.lo[self.piece], -1)


@dataclass
class _Copy:
    vertices: np.ndarray
    triangles: np.ndarray
    owner: np.ndarray  # (m,) per copy triangle
    piece: np.ndarray  # (m,) the full mesh's piece of each copy triangle
    exact: np.ndarray  # (n,) the copy vertex each full-mesh vertex is, -1: none
    live: np.ndarray  # (m,) the copy triangles that are not degenerate


def _decimated_copy(rest, tris, tri_owner, mesh, target, keep, decimate):
    """The copy: the large pieces decimated to about `target` vertices, keeping `keep`; the
    small pieces as they are. Each decimated triangle keeps the owner and piece of the
    triangles it was made from (a face attribute through Blender's decimation: the kept
    boundaries leave every face on one side of each). A mesh more than PRESPLIT times the
    target is decimated in parts first (_presplit)."""
    large = np.nonzero(mesh.large[mesh.tri_piece])[0]
    part_tris = tris[large]
    # Each triangle's (piece, owner) pair, numbered: the label the decimation carries.
    key = mesh.tri_piece[large] * (int(tri_owner.max()) + 2) + tri_owner[large] + 1
    first, label = np.unique(key, return_index=True, return_inverse=True)[1:]
    label_piece, label_owner = mesh.tri_piece[large][first], tri_owner[large][first]
    in_large = mesh.large[mesh.piece]
    n_large = int(in_large.sum())
    vertices, source = rest, np.arange(len(rest))  # source: the full-mesh vertex, or -1
    if n_large > PRESPLIT * target:
        split = _presplit(rest, part_tris, label.ravel(), keep & in_large, PRESPLIT * target,
                          decimate)
        if split is not None:
            vertices, part_tris, label, source = split
            n_large = len(vertices)
    kept = np.zeros(len(vertices), bool)
    kept[source >= 0] = keep[source[source >= 0]]
    dec_v, dec_t, dec_label, dec_source, _ = _decimate_regions(
        vertices, part_tris, np.zeros(len(part_tris), np.int64), label.ravel(), kept,
        min(1.0, target / max(n_large, 1)), decimate, tidy=True)
    if not len(dec_t):
        return None
    dec_source = np.where(dec_source >= 0, source[np.maximum(dec_source, 0)], -1)
    exact = np.full(len(rest), -1, np.int64)
    exact[dec_source[dec_source >= 0]] = np.nonzero(dec_source >= 0)[0]
    small_vertices = np.nonzero(~in_large)[0]
    exact[small_vertices] = len(dec_v) + np.arange(len(small_vertices))
    small_tris = ~mesh.large[mesh.tri_piece]
    copy_vertices = np.concatenate([dec_v, rest[small_vertices]])
    copy_triangles = np.concatenate([dec_t, exact[tris[small_tris]]])
    piece = np.concatenate([label_piece[dec_label], mesh.tri_piece[small_tris]])
    live = ~meshlib.degenerate_triangles(copy_vertices, copy_triangles)
    if not np.isin(np.nonzero(mesh.large)[0], piece[live]).all():
        return None  # a piece lost to the decimation: nothing to carry it
    return _Copy(copy_vertices, copy_triangles,
                 np.concatenate([label_owner[dec_label], tri_owner[small_tris]]), piece, exact,
                 live)


# The first pass of a dense mesh's decimation (_presplit): for a mesh more than PRESPLIT
# times the copy's target, to PRESPLIT times the target in about PARTS parts. Measured at
# 150k vertices on a 20k copy (bench --blender's mesh, and smoothed: README, Solve
# Vertices): Decimate 1.6 -> 0.75 s (the parts 0.35 s, the whole 0.40 s), the copy 0.20%
# (flat split) and 0.30% (smoothed) of the size off the full solve; PRESPLIT 2: 0.26 s for
# the whole but 0.46% smoothed; 32 parts: no faster (their cuts keep more for the whole pass).
PRESPLIT = 3.0
PARTS = 16


def _presplit(vertices, triangles, label, keep, target, decimate):
    """The first pass: each label's triangles (a (piece, owner) pair), cut in slabs where they
    are many (_regions), decimated as their own part, which Blender does in parallel, to
    about `target` vertices besides the kept ones; the parts keep `keep` and their cuts, so
    they join again where they were cut. Then the caller decimates the whole once more to the
    copy's size, so that where its vertices go is chosen over the whole surface (the regions
    decimated apart to the copy's size, each to the same share of its own, put the smoothed
    150k copy 0.43% off the full solve, against 0.33%; 0.61% before the sound hosts and the
    owners carried through). (vertices, triangles, label per triangle, source: the input
    vertex each vertex is, -1 for new ones), or None where a part lost a vertex it had to keep
    (the parts would not join there)."""
    region = _regions(vertices, triangles, label, PARTS)
    lo, hi = meshlib.owner_range(triangles.ravel(), np.repeat(region, 3), len(vertices))
    hold = keep | (lo < hi)  # where a region was cut in slabs: kept, so they join there
    used = np.count_nonzero(np.bincount(triangles.ravel(), minlength=len(vertices)))
    ratio = (target + int(hold.sum())) / used
    out_v, out_t, out_label, source, lost = _decimate_regions(
        vertices, triangles, region, label, hold, ratio, decimate, tidy=False)
    if lost or not len(out_t):
        return None
    return out_v, out_t, out_label, source


def _regions(vertices, triangles, label, parts):
    """(m,) a part per triangle, numbered from 0, about `parts` of them: the labels'
    triangles, each cut in slabs of about 1/parts of the triangles along the longest side of
    its bounding box where it has more, and the small ones packed together up to that size
    (their borders are owner boundaries, kept either way: a rig with hundreds of bones makes
    a few dozen objects, not hundreds)."""
    size = len(triangles) / parts
    counts = np.bincount(label)
    out = label * parts  # room for each label's slabs
    for r in np.nonzero(counts > 1.5 * size)[0]:
        at = np.nonzero(label == r)[0]
        corners = vertices[triangles[at]]
        axis = int(np.argmax(np.ptp(corners.reshape(-1, 3), axis=0)))
        slabs = min(parts, int(round(len(at) / size)))
        rank = np.empty(len(at), np.int64)
        rank[np.argsort(corners[:, :, axis].mean(axis=1), kind="stable")] = np.arange(len(at))
        out[at] += rank * slabs // len(at)
    region = np.unique(out, return_inverse=True)[1].ravel()
    # Pack: regions in order of size, each into the first part it fits (or a new one).
    counts = np.bincount(region)
    part = np.empty(len(counts), np.int64)
    filled = []
    for r in np.argsort(-counts, kind="stable"):
        fits = next((p for p, n in enumerate(filled) if n + counts[r] <= 1.5 * size), None)
        if fits is None:
            fits = len(filled)
            filled.append(0)
        filled[fits] += counts[r]
        part[r] = fits
    return part[region]


def _decimate_regions(vertices, triangles, region, label, keep, ratio, decimate, tidy):
    """Each region (region (m,) per triangle) decimated to about `ratio` of its triangles as
    its own part, then joined again at their kept vertices, which the decimation leaves where
    they were: (vertices, triangles, label per triangle, source, lost) of the result, label
    (m,) carried from the triangles each was made from, source the input vertex each output
    vertex is (kept ones), -1 for the decimation's own, lost the number of kept vertices the
    decimation moved after all (none measured on any mesh)."""
    # Each region's vertices numbered from 0, by one sort of (region, vertex) over the corners.
    n = len(vertices)
    order = np.argsort(region, kind="stable")
    corner_key = np.repeat(region[order], 3) * n + triangles[order].ravel()
    key, local = np.unique(corner_key, return_inverse=True)
    key_region, key_vertex = key // n, key % n
    starts = np.searchsorted(key_region, np.arange(int(region.max()) + 2))
    tri_bounds = np.searchsorted(region[order], np.arange(int(region.max()) + 2))
    parts, used_of = [], []
    for r in range(len(starts) - 1):
        used = key_vertex[starts[r]:starts[r + 1]]
        part = local[3 * tri_bounds[r]:3 * tri_bounds[r + 1]].reshape(-1, 3) - starts[r]
        parts.append((vertices[used], part, keep[used],
                      label[order[tri_bounds[r]:tri_bounds[r + 1]]]))
        used_of.append(used)
    tolerance = 1e-7 * meshlib.bounding_diagonal(vertices)
    copy_of = np.full(len(vertices), -1, np.int64)  # the output vertex of each kept input one
    out_vertices, out_triangles, out_label, out_source = [], [], [], []
    count = lost = 0
    for r, (dec_v, dec_t, dec_label) in enumerate(decimate(parts, min(1.0, ratio), tidy)):
        dec_v, dec_t = np.asarray(dec_v, np.float64), np.asarray(dec_t, np.int64)
        used = used_of[r]
        kept = used[keep[used]]
        index = np.full(len(dec_v), -1, np.int64)
        if len(kept) and len(dec_v):
            dist, at = cKDTree(dec_v).query(vertices[kept])
            found = dist <= tolerance
            lost += int((~found).sum())
            kept, at = kept[found], at[found]
            known = copy_of[kept] >= 0  # met before, in a neighbouring region
            index[at[known]] = copy_of[kept[known]]
            first = kept[~known]
            copy_of[first] = count + np.arange(len(first))
            index[at[~known]] = copy_of[first]
            out_vertices.append(vertices[first])
            out_source.append(first)
            count += len(first)
        new = np.nonzero(index < 0)[0]
        index[new] = count + np.arange(len(new))
        out_vertices.append(dec_v[new])
        out_source.append(np.full(len(new), -1, np.int64))
        count += len(new)
        out_triangles.append(index[dec_t])
        out_label.append(np.asarray(dec_label, np.int64))
    if not count:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64), \
            np.zeros(0, np.int64), lost
    return (np.concatenate(out_vertices), np.concatenate(out_triangles),
            np.concatenate(out_label), np.concatenate(out_source), lost)


def closest_on(points, vertices, triangles, among):
    """(host, barycentrics): per point, the triangle of `among` (indices into triangles) whose
    surface is nearest, of the CANDIDATES nearest to it by sample points, and the closest
    point's barycentric coordinates there. A triangle is sampled at the centroids of its
    split into L^2 (L its longest edge over the median one, at most SAMPLE_SPLIT): by
    centroids alone, a flat face's long triangle was not among the 32 nearest of points it
    contains, which small triangles beside it then held by extrapolation."""
    sample, sample_tri = _samples(vertices, triangles, among)
    k = min(CANDIDATES, len(sample))
    _, near = cKDTree(sample).query(points, k=k)
    near = sample_tri[near.reshape(len(points), k)]
    best = np.full(len(points), np.inf)
    host, bary = near[:, 0].copy(), np.zeros((len(points), 3))
    for j in range(k):
        tri = triangles[near[:, j]]
        b = closest_barycentrics(points, *(vertices[tri[:, i]] for i in range(3)))
        dist = np.linalg.norm(points - np.einsum("ki,kic->kc", b, vertices[tri]), axis=1)
        better = dist < best
        best[better] = dist[better]
        host[better], bary[better] = near[better, j], b[better]
    return host, bary


SAMPLE_SPLIT = 8


def _samples(vertices, triangles, among):
    """(points, triangle of each): the centroids of each triangle of `among` split in L^2."""
    corners = vertices[triangles[among]]
    longest = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1)
    split = np.clip(np.ceil(longest / max(np.median(longest), 1e-300)), 1,
                    SAMPLE_SPLIT).astype(np.int64)
    points, owners = [], []
    for level in np.unique(split):
        at = np.nonzero(split == level)[0]
        i, j = np.meshgrid(np.arange(level), np.arange(level), indexing="ij")
        up = (i + j <= level - 1)
        down = (i + j <= level - 2)
        bary = np.concatenate([
            np.stack([i[up] + 1 / 3, j[up] + 1 / 3], axis=1),
            np.stack([i[down] + 2 / 3, j[down] + 2 / 3], axis=1)]) / level
        weights = np.column_stack([1.0 - bary.sum(axis=1), bary])  # (s, 3)
        points.append(np.einsum("sc,kcd->ksd", weights, corners[at]).reshape(-1, 3))
        owners.append(np.repeat(among[at], len(weights)))
    return np.concatenate(points), np.concatenate(owners)
