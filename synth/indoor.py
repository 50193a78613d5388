"""Procedural indoor rooms: a closed room with at least 10 furniture classes, placed without overlap.

Room frame: x in [0, W], y in [0, D], z up from the floor (Blender world axes, metres). Furniture is
built in a local frame with its origin on the floor at the footprint centre and its back towards +y,
then turned by a yaw and moved into place.
"""

from __future__ import annotations

import numpy as np

from slam_core.errors import BlendslamError

from synth import materials as M
from synth.layout import Builder, Footprint, LightSpec, SceneLayout, SceneObject
from synth.materials import MaterialSpec
from synth.primitives import box, cylinder, frustum, quad, sphere, yaw_matrix

#: furniture classes a room always gets (10 of them); bed and sofa come when they fit.
MANDATORY = ("door", "shelf", "cabinet", "table", "chair", "monitor", "lamp", "plant", "rug", "picture")
WALL_GAP = 0.01
PLACE_GAP = 0.05
MAX_FLOOR_COVER = 0.42   # fraction of the floor that furniture footprints may take


class _Mats:
    """The room's palette: materials are chosen once per room so objects of a kind look alike."""

    def __init__(self, rng: np.random.Generator, poor: bool):
        self.rng, self.poor = rng, poor

    def __call__(self, spec: MaterialSpec) -> MaterialSpec:
        if not self.poor:
            return spec
        # texture-poor: flat colour (same mean albedo), nothing for photometric tracking to hold
        c = tuple(float(x) for x in spec.mean_color)
        return MaterialSpec(spec.kind, c, c, spec.scale, spec.roughness, spec.metallic, seed=0.0)


# ---------------------------------------------------------------- furniture (local frames)

def _table(rng, mats, w, d, h):
    b = Builder()
    top = mats(M.wood(rng))
    b.add(box((w, d, 0.04), (0, 0, h - 0.02)), top)
    legm = mats(M.wood(rng)) if rng.random() < 0.5 else top
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.add(box((0.05, 0.05, h - 0.04), (sx * (w / 2 - 0.06), sy * (d / 2 - 0.06), (h - 0.04) / 2)), legm)
    return b, (w, d), h


def _chair(rng, mats, seat_mat, leg_mat):
    b = Builder()
    w, d, hs = 0.44, 0.46, 0.46
    b.add(box((w, d, 0.05), (0, 0, hs - 0.025)), seat_mat)
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.add(box((0.04, 0.04, hs - 0.05), (sx * (w / 2 - 0.03), sy * (d / 2 - 0.03), (hs - 0.05) / 2)), leg_mat)
    b.add(box((w, 0.04, 0.42), (0, d / 2 - 0.02, hs + 0.21)), seat_mat)
    return b, (w, d), hs + 0.42


def _sofa(rng, mats, w):
    b = Builder()
    f = mats(M.fabric(rng))
    d = rng.uniform(0.85, 0.95)
    b.add(box((w - 0.3, d - 0.2, 0.42), (0, -0.1, 0.21)), f)
    b.add(box((w, 0.2, 0.82), (0, d / 2 - 0.1, 0.41)), f)
    for sx in (-1, 1):
        b.add(box((0.15, d - 0.2, 0.6), (sx * (w / 2 - 0.075), -0.1, 0.3)), f)
    cush = mats(M.fabric(rng))
    n = 2 if w < 1.9 else 3
    cw = (w - 0.3) / n
    for k in range(n):
        b.add(box((cw - 0.04, d - 0.3, 0.12), (-(w - 0.3) / 2 + cw * (k + 0.5), -0.15, 0.48)), cush)
    return b, (w, d), 0.82


def _bed(rng, mats, w):
    b = Builder()
    frame = mats(M.wood(rng))
    L = 2.05
    b.add(box((w, L, 0.3), (0, 0, 0.15)), frame)
    b.add(box((w - 0.06, L - 0.1, 0.2), (0, -0.03, 0.4)), mats(M.fabric(rng)))
    b.add(box((w, 0.06, 1.0), (0, L / 2 - 0.03, 0.5)), frame)
    pil = mats(M.fabric(rng))
    n = 1 if w < 1.3 else 2
    pw = (w - 0.2) / n
    for k in range(n):
        b.add(box((pw - 0.08, 0.4, 0.12), (-(w - 0.2) / 2 + pw * (k + 0.5), L / 2 - 0.3, 0.56)), pil)
    return b, (w, L), 1.0


def _shelf(rng, mats, w, h):
    b = Builder()
    wm = mats(M.wood(rng))
    d, t = 0.32, 0.025
    for sx in (-1, 1):
        b.add(box((t, d, h), (sx * (w / 2 - t / 2), 0, h / 2)), wm)
    b.add(box((w - 2 * t, 0.01, h), (0, d / 2 - 0.005, h / 2)), wm)
    n = int(rng.integers(4, 6))
    levels = np.linspace(0.05, h - t, n + 1)
    for z in levels:
        b.add(box((w - 2 * t, d - 0.01, t), (0, -0.005, z + t / 2)), wm)
    for z0, z1 in zip(levels[:-1], levels[1:]):  # books on each shelf, side by side, never overlapping
        x = -w / 2 + t + 0.01
        gap_h = z1 - z0 - t
        while True:
            bw = rng.uniform(0.02, 0.05)
            if x + bw > w / 2 - t - 0.01:
                break
            if rng.random() < 0.8:
                bh = rng.uniform(0.5, 0.9) * gap_h
                bd = rng.uniform(0.15, 0.25)
                book = MaterialSpec("paper", M.hsv(rng.random(), rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.9)),
                                    M.hsv(rng.random(), 0.2, 0.9), scale=30.0, roughness=0.7)
                b.add(box((bw, bd, bh), (x + bw / 2, d / 2 - 0.01 - bd / 2 - 0.005, z0 + t + bh / 2)), mats(book))
            x += bw + 0.002
    return b, (w, d), h


def _cabinet(rng, mats, w, h):
    b = Builder()
    body = mats(M.wood(rng))
    d = 0.45
    b.add(box((w, d, h), (0, 0, h / 2)), body)
    door = mats(M.simple("paint", rng, rng.random(), rng.uniform(0, 0.4), rng.uniform(0.5, 0.9), scale=8, dv=0.15))
    metal = mats(M.simple("metal", rng, 0.1, 0.05, 0.7, metallic=1.0, roughness=0.3, dv=0.1))
    n = 2 if w > 0.8 else 1
    dw = w / n
    for k in range(n):
        cx = -w / 2 + dw * (k + 0.5)
        b.add(box((dw - 0.02, 0.015, h - 0.08), (cx, -d / 2 - 0.0075, h / 2)), door)
        hx = cx + (dw / 2 - 0.08) * (1 if k == n - 1 and n > 1 else -1 if n > 1 else 1)
        b.add(box((0.02, 0.025, 0.12), (hx, -d / 2 - 0.015 - 0.0125, h * 0.6)), metal)
    return b, (w, d + 0.05), h


def _lamp(rng, mats):
    b = Builder()
    metal = mats(M.simple("metal", rng, 0.1, 0.1, 0.3, metallic=1.0, roughness=0.35))
    b.add(cylinder(0.15, 0.03, segments=20), metal)
    hp = rng.uniform(1.35, 1.6)
    b.add(cylinder(0.015, hp, base=(0, 0, 0.03), segments=8), metal)
    b.add(frustum(0.22, 0.14, 0.3, base=(0, 0, hp - 0.05), segments=20, caps=False), mats(M.fabric(rng)))
    return b, (0.44, 0.44), hp + 0.25


def _plant(rng, mats):
    b = Builder()
    rp, hp = rng.uniform(0.14, 0.22), rng.uniform(0.28, 0.4)
    b.add(frustum(rp * 0.75, rp, hp, segments=16), mats(M.simple("plastic", rng, rng.random(), 0.5, 0.6, scale=10)))
    leaf = mats(M.simple("foliage", rng, rng.uniform(0.22, 0.38), 0.7, 0.45, scale=25, roughness=0.7, dv=0.5))
    rf = rng.uniform(0.25, 0.4)
    b.add(sphere((rf, rf, rf * 1.3), (0, 0, hp + rf * 1.1), rings=8, segments=14), leaf)
    for _ in range(int(rng.integers(1, 3))):
        a = rng.uniform(0, 2 * np.pi)
        r2 = rf * rng.uniform(0.5, 0.7)
        c = (np.cos(a) * (rf - r2) * 0.8, np.sin(a) * (rf - r2) * 0.8, hp + rf * 2.0 + r2 * 0.5)
        b.add(sphere(r2, c, rings=6, segments=12), leaf)
    half = rf
    return b, (2 * half, 2 * half), hp + rf * 2.0 + rf * 0.7


def _monitor(rng, mats):
    b = Builder()
    plastic = mats(M.simple("plastic", rng, 0.0, 0.0, 0.08, scale=10, dv=0.3))
    w, hgt = rng.uniform(0.45, 0.62), rng.uniform(0.28, 0.36)
    b.add(box((0.22, 0.16, 0.015), (0, 0.02, 0.0075)), plastic)
    b.add(box((0.04, 0.03, 0.12), (0, 0.04, 0.075)), plastic)
    b.add(box((w, 0.03, hgt), (0, 0.02, 0.12 + hgt / 2)), plastic)
    b.add(box((w - 0.03, 0.004, hgt - 0.03), (0, 0.02 - 0.017, 0.12 + hgt / 2)), mats(M.poster(rng)))
    return b, (w, 0.2), 0.12 + hgt


def _rug(rng, mats, w, d):
    b = Builder()
    b.add(box((w, d, 0.008), (0, 0, 0.004)), mats(M.fabric(rng)))
    return b, (w, d), 0.008


def _picture(rng, mats, w, h):
    """Built standing up: local y is the wall normal (back at +y), z up; base at z = 0."""
    b = Builder()
    b.add(box((w, 0.03, h), (0, 0, h / 2)), mats(M.wood(rng)))
    b.add(box((w - 0.08, 0.004, h - 0.08), (0, -0.017, h / 2)), mats(M.poster(rng)))
    return b, (w, 0.03), h


def _door(rng, mats):
    b = Builder()
    w, h = 0.9, 2.05
    b.add(box((w, 0.04, h), (0, 0, h / 2)), mats(M.wood(rng)))
    metal = mats(M.simple("metal", rng, 0.12, 0.3, 0.7, metallic=1.0, roughness=0.25, dv=0.1))
    b.add(box((0.12, 0.05, 0.025), (w / 2 - 0.12, -0.045, 1.0)), metal)
    return b, (w, 0.04), h


def _fit(made):
    """Recentre a built object on its true footprint: returns (builder, (w, d), height) with the mesh's
    local x/y bounding box centred on the origin, so footprints are exactly the space an object takes."""
    b, _, _ = made
    m = b.mesh()
    lo, hi = m.vertices.min(0), m.vertices.max(0)
    c = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
    for part in b.parts:
        part.vertices = part.vertices - c
    return b, (float(hi[0] - lo[0]), float(hi[1] - lo[1])), float(hi[2])


# ---------------------------------------------------------------- placement

class _Room:
    def __init__(self, W, D, H):
        self.W, self.D, self.H = W, D, H
        self.placed: list[Footprint] = []      # floor footprints that block placement
        self.reserved: list[Footprint] = []    # keep-out zones (door swing)

    def wall_pose(self, wall: int, along: float, depth: float):
        """Centre and yaw of a footprint of depth ``depth`` with its back (+y) against ``wall``."""
        W, D = self.W, self.D
        off = depth / 2 + WALL_GAP
        if wall == 0:   # south, y = 0
            return np.array([along, off]), np.pi
        if wall == 1:   # east, x = W
            return np.array([W - off, along]), -np.pi / 2
        if wall == 2:   # north, y = D
            return np.array([along, D - off]), 0.0
        return np.array([off, along]), np.pi / 2   # west, x = 0

    def wall_length(self, wall: int) -> float:
        return self.W if wall in (0, 2) else self.D

    def inside(self, fp: Footprint) -> bool:
        c = fp.corners()
        return bool(np.all(c[:, 0] >= -1e-9) and np.all(c[:, 0] <= self.W + 1e-9)
                    and np.all(c[:, 1] >= -1e-9) and np.all(c[:, 1] <= self.D + 1e-9))

    def free(self, fp: Footprint, gap=PLACE_GAP) -> bool:
        return self.inside(fp) and not any(fp.overlaps(o, gap) for o in self.placed + self.reserved)

    def cover(self) -> float:
        return sum(4 * f.half[0] * f.half[1] for f in self.placed) / (self.W * self.D)


def _fp(center, size, yaw, zmin, zmax) -> Footprint:
    return Footprint(np.asarray(center, float), np.asarray(size, float) / 2, float(yaw), zmin, zmax)


class _Scene:
    def __init__(self):
        self.objects: list[SceneObject] = []

    def add(self, name, cls, builder: Builder, T, fp: Footprint | None, blocks=True) -> SceneObject:
        o = SceneObject(len(self.objects) + 1, name, cls, builder.mesh(T), builder.materials, fp, blocks)
        self.objects.append(o)
        return o


def _try_wall(rng, room: _Room, size, height, walls=(0, 1, 2, 3), tries=80):
    w, d = size
    for _ in range(tries):
        wall = int(rng.choice(walls))
        L = room.wall_length(wall)
        if L < w + 0.1:
            continue
        along = rng.uniform(w / 2 + 0.05, L - w / 2 - 0.05)
        c, yaw = room.wall_pose(wall, along, d)
        fp = _fp(c, (w, d), yaw, 0.0, height)
        if room.free(fp):
            return fp, wall, along
    return None


def _try_free(rng, room: _Room, size, height, margin=0.3, tries=120, yaws=None):
    w, d = size
    for _ in range(tries):
        yaw = float(rng.choice(yaws)) if yaws is not None else rng.uniform(0, 2 * np.pi)
        c = np.array([rng.uniform(margin, room.W - margin), rng.uniform(margin, room.D - margin)])
        fp = _fp(c, (w, d), yaw, 0.0, height)
        if room.free(fp):
            return fp
    return None


class LayoutError(BlendslamError):
    pass


def build_room(seed: int, texture: str = "rich", size: tuple | None = None) -> SceneLayout:
    """A seeded room. ``texture``: "rich" (procedural textures) or "poor" (flat colours)."""
    if texture not in ("rich", "poor"):
        raise ValueError(f"texture must be 'rich' or 'poor', got {texture!r}")
    root = np.random.default_rng(np.random.SeedSequence([seed, 1001]))
    for attempt in range(25):
        rng = np.random.default_rng(root.integers(2**63))
        layout = _build_room_once(rng, texture, size)
        if layout is not None:
            layout.info["layout_attempts"] = attempt + 1
            return layout
    raise LayoutError(f"could not lay out a room with all furniture classes for seed {seed}; try another --seed")


def _build_room_once(rng, texture, size):
    mats = _Mats(rng, texture == "poor")
    if size is None:
        W, D = rng.uniform(3.0, 8.0), rng.uniform(3.0, 6.0)
    else:
        W, D = size
    H = rng.uniform(2.4, 3.0)
    room = _Room(W, D, H)
    scene = _Scene()
    small = W * D < 16

    # ---- structure: floor, ceiling, four walls (single-sided, facing into the room)
    floor_spec = mats(M.tiles(rng) if rng.random() < 0.4 else
                      M.MaterialSpec("wood", *M._pair(rng, 0.08, 0.55, 0.55, dv=0.45), scale=2.0, roughness=0.4,
                                     seed=rng.uniform(0, 100)))
    wall_spec = mats(M.plaster(rng))
    ceil_spec = mats(M.MaterialSpec("plaster", M.hsv(0.1, 0.03, 0.92), M.hsv(0.1, 0.03, 0.85), scale=2.0,
                                    roughness=0.9, seed=rng.uniform(0, 100)))
    b = Builder(); b.add(quad([(0, 0, 0), (W, 0, 0), (W, D, 0), (0, D, 0)]), floor_spec)
    scene.add("floor", "floor", b, None, None, blocks=False)
    b = Builder(); b.add(quad([(0, 0, H), (0, D, H), (W, D, H), (W, 0, H)]), ceil_spec)
    scene.add("ceiling", "ceiling", b, None, None, blocks=False)
    walls = {
        "wall_south": [(0, 0, 0), (0, 0, H), (W, 0, H), (W, 0, 0)],
        "wall_east": [(W, 0, 0), (W, 0, H), (W, D, H), (W, D, 0)],
        "wall_north": [(W, D, 0), (W, D, H), (0, D, H), (0, D, 0)],
        "wall_west": [(0, D, 0), (0, D, H), (0, 0, H), (0, 0, 0)],
    }
    accent = int(rng.integers(4))
    for k, (name, corners) in enumerate(walls.items()):
        b = Builder()
        b.add(quad(corners), mats(M.tiles(rng)) if (k == accent and rng.random() < 0.3) else wall_spec)
        scene.add(name, "wall", b, None, None, blocks=False)

    def place(name, cls, builder, size, height, fp, z=0.0):
        T = yaw_matrix(fp.yaw, (fp.center[0], fp.center[1], z))
        return scene.add(name, cls, builder, T, fp)

    # ---- door with its swing zone kept free
    bdoor, dsize, dh = _fit(_door(rng, mats))
    r = _try_wall(rng, room, dsize, dh)
    if r is None:
        return None
    fp, wall, along = r
    place("door", "door", bdoor, dsize, dh, fp)
    room.placed.append(fp)
    c, yaw = room.wall_pose(wall, along, 0.9 * 2 + 0.04)
    room.reserved.append(_fp(c, (1.0, 1.8), yaw, 0, 0))

    counts: dict[str, int] = {}

    def nm(cls):
        counts[cls] = counts.get(cls, 0) + 1
        return f"{cls}_{counts[cls]:02d}"

    # ---- wall furniture
    for cls, maker in (("shelf", lambda: _shelf(rng, mats, rng.uniform(0.6, 1.1), rng.uniform(1.6, min(2.1, H - 0.3)))),
                       ("cabinet", lambda: _cabinet(rng, mats, rng.uniform(0.6, 1.3), rng.uniform(0.7, 1.0)))):
        bb, sz, h = _fit(maker())
        r = _try_wall(rng, room, sz, h)
        if r is None:
            return None
        place(nm(cls), cls, bb, sz, h, r[0])
        room.placed.append(r[0])

    # ---- table with chairs and a monitor: a desk against a wall in small rooms, else free-standing
    tw = rng.uniform(0.9, 1.2) if small else rng.uniform(1.1, 1.8)
    td = rng.uniform(0.6, 0.75) if small else rng.uniform(0.75, 1.0)
    bt, tsz, th = _fit(_table(rng, mats, tw, td, rng.uniform(0.72, 0.77)))
    seat = mats(M.fabric(rng)); legs = mats(M.wood(rng))
    chair_sets = [[(0.0, -1)]] if small else [[(0.0, -1), (0.0, 1)], [(-0.25, -1), (0.25, -1), (0.0, 1)], [(0.0, -1)]]
    placed_table = None
    for _ in range(60):
        if small:
            r = _try_wall(rng, room, tsz, th, tries=1)
            fp = r[0] if r else None
        else:
            fp = _try_free(rng, room, tsz, th, margin=0.9, tries=1)
        if fp is None:
            continue
        offs = chair_sets[int(rng.integers(len(chair_sets)))]
        chairs = []
        ok = True
        for ox, side in offs:
            if small and side == 1:
                continue
            # chair in front (side -1: local -y of the table) or behind, its back away from the table
            local = np.array([ox * tw, side * (td / 2 + 0.30)])
            ax = fp.axes()
            cc = fp.center + local @ ax
            cyaw = fp.yaw + (0.0 if side == 1 else np.pi)
            cfp = _fp(cc, (0.44, 0.46), cyaw, 0.0, 0.88)
            if not room.free(cfp) or cfp.overlaps(fp, PLACE_GAP) or any(cfp.overlaps(o, PLACE_GAP) for o in chairs):
                ok = False
                break
            chairs.append(cfp)
        if ok and chairs:
            placed_table = (fp, chairs)
            break
    if placed_table is None:
        return None
    fp, chairs = placed_table
    place(nm("table"), "table", bt, tsz, th, fp)
    room.placed.append(fp)
    for cfp in chairs:
        bc, csz, ch = _fit(_chair(rng, mats, seat, legs))
        place(nm("chair"), "chair", bc, csz, ch, cfp)
        room.placed.append(cfp)
    bm, msz, mh = _fit(_monitor(rng, mats))
    # on the table top, towards the table's back edge, facing the table's front
    local = np.array([rng.uniform(-0.2, 0.2) * tw, td / 2 - 0.15])
    mc = fp.center + local @ fp.axes()
    mfp = _fp(mc, msz, fp.yaw, th, th + mh)
    if not fp.contains_footprint(mfp):
        return None
    scene.add(nm("monitor"), "monitor", bm, yaw_matrix(fp.yaw, (mc[0], mc[1], th)), mfp)

    # ---- lamp and plant near the walls
    for cls, maker in (("lamp", lambda: _lamp(rng, mats)), ("plant", lambda: _plant(rng, mats))):
        bb, sz, h = _fit(maker())
        r = _try_wall(rng, room, sz, h, tries=120)
        if r is None:
            return None
        place(nm(cls), cls, bb, sz, h, r[0])
        room.placed.append(r[0])
        if cls == "lamp":
            top = r[0].center
            lamp_light = LightSpec("POINT", (float(top[0]), float(top[1]), h - 0.2), energy=float(rng.uniform(25, 45)),
                                   color=(1.0, 0.85, 0.65), size=0.08)

    # ---- rug on free floor (the camera may pass over it), shrinking until it fits
    for k in range(10):
        f = 0.88 ** k
        rw = max(0.6, f * rng.uniform(1.0, min(2.5, W * 0.45)))
        rd = max(0.5, f * rng.uniform(0.7, min(1.8, D * 0.45)))
        bb, sz, h = _fit(_rug(rng, mats, rw, rd))
        fp = _try_free(rng, room, sz, h, margin=0.2, yaws=[0.0, np.pi / 2], tries=60)
        if fp is not None:
            o = place(nm("rug"), "rug", bb, sz, h, fp)
            o.blocks_camera = False
            room.placed.append(fp)
            break
    else:
        return None

    # ---- optional big pieces while the floor is not too full
    for cls in ("sofa", "bed", "shelf", "cabinet", "plant", "chair"):
        if room.cover() > MAX_FLOOR_COVER:
            break
        if cls == "sofa":
            bb, sz, h = _fit(_sofa(rng, mats, rng.uniform(1.5, 2.2 if not small else 1.7)))
        elif cls == "bed":
            bb, sz, h = _fit(_bed(rng, mats, rng.uniform(0.95, 1.1) if small else rng.uniform(1.0, 1.8)))
        elif cls == "shelf":
            bb, sz, h = _fit(_shelf(rng, mats, rng.uniform(0.5, 1.0), rng.uniform(1.2, min(2.0, H - 0.3))))
        elif cls == "cabinet":
            bb, sz, h = _fit(_cabinet(rng, mats, rng.uniform(0.5, 1.0), rng.uniform(0.6, 0.9)))
        elif cls == "plant":
            bb, sz, h = _fit(_plant(rng, mats))
        else:
            bb, sz, h = _fit(_chair(rng, mats, seat, legs))
        if room.cover() + sz[0] * sz[1] / (W * D) > MAX_FLOOR_COVER + 0.05:
            continue
        r = _try_wall(rng, room, sz, h)
        if r is None:
            continue
        place(nm(cls), cls, bb, sz, h, r[0])
        room.placed.append(r[0])

    # ---- pictures on walls, where nothing tall stands in front
    n_pic = 0
    for _ in range(80):
        if n_pic >= (2 if small else 3):
            break
        pw, ph = rng.uniform(0.35, 0.9), rng.uniform(0.3, 0.7)
        zc = rng.uniform(1.35, min(1.75, H - 0.5))
        wall = int(rng.integers(4))
        L = room.wall_length(wall)
        if L < pw + 0.4:
            continue
        along = rng.uniform(pw / 2 + 0.2, L - pw / 2 - 0.2)
        bb, sz, h = _fit(_picture(rng, mats, pw, ph))
        c, yaw = room.wall_pose(wall, along, sz[1])
        pfp = _fp(c, sz, yaw, zc - ph / 2, zc + ph / 2)
        # probe footprint reaching 0.6 m into the room: nothing taller than the picture's bottom there
        cp, _ = room.wall_pose(wall, along, 0.6)
        probe = _fp(cp, (pw + 0.1, 0.6), yaw, 0, 0)
        blocked = [o for o in room.placed if o.zmax > pfp.zmin - 0.05 and probe.overlaps(o)]
        if blocked or any(probe.overlaps(o) for o in room.reserved):
            continue
        if any(pfp.overlaps(o.footprint, 0.05) for o in scene.objects
               if o.class_name == "picture" and o.footprint is not None):
            continue
        scene.add(nm("picture"), "picture", bb, yaw_matrix(yaw, (c[0], c[1], zc - ph / 2)), pfp)
        n_pic += 1
    if n_pic == 0:
        return None

    classes = {o.class_name for o in scene.objects} - {"wall", "floor", "ceiling"}
    if not set(MANDATORY) <= classes:
        return None

    # ---- lights: one or two ceiling area lights (facing down) and the lamp's bulb
    lights = []
    n_area = 1 if W * D < 20 else 2
    for k in range(n_area):
        x = W * (k + 1) / (n_area + 1) if W >= D else W / 2
        y = D / 2 if W >= D else D * (k + 1) / (n_area + 1)
        lights.append(LightSpec("AREA", (x, y, H - 0.02), energy=float(rng.uniform(140, 220)) * W * D / (12 * n_area),
                                color=(1.0, 0.97, 0.92), size=float(rng.uniform(0.6, 1.0))))
    lights.append(lamp_light)
    return SceneLayout("indoor", scene.objects, lights, world_color=(0.35, 0.33, 0.3), world_strength=1.0,
                       sky=False, info={"room_size": [float(W), float(D), float(H)]})
