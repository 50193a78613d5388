"""Triangle meshes of simple solids, in numpy (no bpy).

The same triangles are handed to Blender for rendering and sampled for ``scene_points.ply``, so the
ground-truth surface is exactly the rendered one. Every solid is closed with outward-facing triangles
(counter-clockwise seen from outside); shading is flat.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_core.geometry.poses import transform_points


@dataclass
class TriMesh:
    vertices: np.ndarray   # [V, 3] float64
    triangles: np.ndarray  # [T, 3] int64
    material: np.ndarray   # [T] int64, index into the owner's material list

    @staticmethod
    def empty() -> "TriMesh":
        return TriMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64))

    def transformed(self, T: np.ndarray) -> "TriMesh":
        v = transform_points(T, self.vertices)
        return TriMesh(v, self.triangles.copy(), self.material.copy())

    @staticmethod
    def concat(meshes: list["TriMesh"]) -> "TriMesh":
        meshes = [m for m in meshes if len(m.triangles)]
        if not meshes:
            return TriMesh.empty()
        offs = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return TriMesh(
            np.concatenate([m.vertices for m in meshes]),
            np.concatenate([m.triangles + o for m, o in zip(meshes, offs)]),
            np.concatenate([m.material for m in meshes]),
        )

    def face_normals_and_areas(self) -> tuple[np.ndarray, np.ndarray]:
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        cr = np.cross(b - a, c - a)
        area2 = np.linalg.norm(cr, axis=1)
        n = cr / np.maximum(area2, 1e-300)[:, None]
        return n, 0.5 * area2


def box(size, center=(0.0, 0.0, 0.0), material: int = 0) -> TriMesh:
    """Axis-aligned box of full extents ``size`` centred at ``center``."""
    sx, sy, sz = np.asarray(size, float) / 2.0
    c = np.asarray(center, float)
    v = np.array([[x, y, z] for z in (-sz, sz) for y in (-sy, sy) for x in (-sx, sx)]) + c
    # vertex index = 4*zi + 2*yi + xi
    quads = [
        (0, 2, 3, 1),  # bottom (-z)
        (4, 5, 7, 6),  # top (+z)
        (0, 1, 5, 4),  # -y
        (2, 6, 7, 3),  # +y
        (0, 4, 6, 2),  # -x
        (1, 3, 7, 5),  # +x
    ]
    tris = []
    for a, b, cc, d in quads:
        tris += [(a, b, cc), (a, cc, d)]
    t = np.array(tris, np.int64)
    return TriMesh(v, t, np.full(len(t), material, np.int64))


def quad(corners, material: int = 0) -> TriMesh:
    """A single-sided planar quad; corners [4, 3] counter-clockwise seen from the front side."""
    v = np.asarray(corners, float).reshape(4, 3)
    t = np.array([(0, 1, 2), (0, 2, 3)], np.int64)
    return TriMesh(v, t, np.full(2, material, np.int64))


def frustum(r_bottom: float, r_top: float, height: float, base=(0.0, 0.0, 0.0), segments: int = 16,
            material: int = 0, caps: bool = True) -> TriMesh:
    """Closed cone frustum (a cylinder when the radii match) standing on ``base`` along +z."""
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)
    bot = ring * r_bottom
    top = ring * r_top + [0, 0, height]
    v = [bot, top]
    tris = []
    n = segments
    for i in range(n):
        j = (i + 1) % n
        tris += [(i, j, n + j), (i, n + j, n + i)]
    if caps:
        v.append(np.array([[0, 0, 0], [0, 0, height]], float))
        cb, ct = 2 * n, 2 * n + 1
        for i in range(n):
            j = (i + 1) % n
            tris += [(cb, j, i), (ct, n + i, n + j)]
    v = np.concatenate(v) + np.asarray(base, float)
    t = np.array(tris, np.int64)
    return TriMesh(v, t, np.full(len(t), material, np.int64))


def cylinder(radius: float, height: float, base=(0.0, 0.0, 0.0), segments: int = 16, material: int = 0) -> TriMesh:
    return frustum(radius, radius, height, base, segments, material)


def sphere(radius, center=(0.0, 0.0, 0.0), rings: int = 8, segments: int = 16, material: int = 0) -> TriMesh:
    """UV sphere; ``radius`` may be a 3-vector for an axis-aligned ellipsoid."""
    r = np.broadcast_to(np.asarray(radius, float), (3,))
    verts = [[0.0, 0.0, -1.0]]
    for k in range(1, rings):
        phi = -np.pi / 2 + np.pi * k / rings
        for s in range(segments):
            th = 2 * np.pi * s / segments
            verts.append([np.cos(phi) * np.cos(th), np.cos(phi) * np.sin(th), np.sin(phi)])
    verts.append([0.0, 0.0, 1.0])
    v = np.array(verts) * r + np.asarray(center, float)
    tris = []
    top = len(verts) - 1
    for s in range(segments):
        tris.append((0, 1 + (s + 1) % segments, 1 + s))
    for k in range(rings - 2):
        b0, b1 = 1 + k * segments, 1 + (k + 1) * segments
        for s in range(segments):
            s1 = (s + 1) % segments
            tris += [(b0 + s, b0 + s1, b1 + s1), (b0 + s, b1 + s1, b1 + s)]
    last = 1 + (rings - 2) * segments
    for s in range(segments):
        tris.append((last + s, last + (s + 1) % segments, top))
    t = np.array(tris, np.int64)
    return TriMesh(v, t, np.full(len(t), material, np.int64))


def yaw_matrix(yaw: float, translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = translation
    return T


def sample_surface(mesh: TriMesh, density: float, rng: np.random.Generator, max_points: int | None = None):
    """Area-uniform samples on the mesh: (points [M, 3], normals [M, 3], triangle index [M]).

    ``density`` is points per square metre; the count is Poisson-free: round(area * density).
    """
    if len(mesh.triangles) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
    n, area = mesh.face_normals_and_areas()
    total = float(area.sum())
    m = int(round(total * density))
    if max_points is not None:
        m = min(m, max_points)
    if m == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
    tri = rng.choice(len(area), size=m, p=area / total)
    r1, r2 = rng.random(m), rng.random(m)
    s = np.sqrt(r1)
    a, b, c = (mesh.vertices[mesh.triangles[tri, k]] for k in range(3))
    pts = (1 - s)[:, None] * a + (s * (1 - r2))[:, None] * b + (s * r2)[:, None] * c
    return pts, n[tri], tri
