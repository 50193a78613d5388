"""Scene layouts and camera paths: pure numpy, no rendering."""

import numpy as np
import pytest

from synth.config import GenerateConfig, GenerateError, parse_resolution
from synth.indoor import MANDATORY, build_room
from synth.outdoor import build_street
from synth.trajectory import check_clearance, make_trajectory

FURNITURE = {"door", "table", "chair", "sofa", "bed", "shelf", "cabinet", "lamp", "plant", "monitor", "rug", "picture"}


@pytest.mark.parametrize("seed", range(6))
def test_indoor_room_has_ten_classes_without_interpenetration(seed):
    L = build_room(seed)
    W, D, H = L.info["room_size"]
    assert 3.0 <= W <= 8.0 and 3.0 <= D <= 6.0 and 2.4 <= H <= 3.0
    classes = {o.class_name for o in L.objects}
    assert len(classes & FURNITURE) >= 10 and set(MANDATORY) <= classes
    ids = [o.instance_id for o in L.objects]
    assert len(set(ids)) == len(ids) and min(ids) == 1
    floor = [o for o in L.objects if o.footprint is not None and o.footprint.zmin == 0.0]
    for i, a in enumerate(floor):
        c = a.footprint.corners()
        assert c[:, 0].min() >= -1e-6 and c[:, 0].max() <= W + 1e-6
        assert c[:, 1].min() >= -1e-6 and c[:, 1].max() <= D + 1e-6
        for b in floor[i + 1:]:
            assert not a.footprint.overlaps(b.footprint), (a.name, b.name)
    # every vertex of an object lies inside its own 3D footprint box (so footprints are honest)
    for o in L.objects:
        if o.footprint is None:
            continue
        v = o.mesh.vertices
        assert np.all(o.footprint.distance_to_point(v[:, :2]) < 1e-6), o.name
        assert v[:, 2].min() >= o.footprint.zmin - 1e-6 and v[:, 2].max() <= o.footprint.zmax + 1e-6, o.name


def test_texture_poor_is_flat_and_rooms_are_seeded():
    rich, poor = build_room(4), build_room(4, texture="poor")
    assert [o.name for o in rich.objects] == [o.name for o in poor.objects]
    assert all(m.color_a == m.color_b for o in poor.objects for m in o.materials)
    assert any(m.color_a != m.color_b for o in rich.objects for m in o.materials)
    again = build_room(4)
    assert all(np.array_equal(a.mesh.vertices, b.mesh.vertices) for a, b in zip(rich.objects, again.objects))


@pytest.mark.parametrize("kind", ["handheld", "orbit"])
def test_indoor_trajectories(kind):
    for seed in range(4):
        L = build_room(seed)
        tr = make_trajectory(kind, L, 150, 15.0, seed)
        np.testing.assert_allclose(np.diff(tr.timestamps), 1 / 15.0)
        v = np.linalg.norm(np.diff(tr.positions, axis=0), axis=1) * 15.0
        assert v.min() >= 0.2 - 0.02 and v.max() <= 0.6, (v.min(), v.max())
        assert check_clearance(L, tr) >= 0.25  # never inside (or brushing) an object
        W, D, H = L.info["room_size"]
        p = tr.positions
        assert np.all((p[:, 0] > 0.3) & (p[:, 0] < W - 0.3) & (p[:, 1] > 0.3) & (p[:, 1] < D - 0.3))
        assert np.all((p[:, 2] > 0.5) & (p[:, 2] < H - 0.3))
        R = tr.T_world_cam[:, :3, :3]
        np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
        # smooth: rotation between consecutive frames stays small (< 6 degrees at 15 Hz)
        rel = np.einsum("nji,njk->nik", R[:-1], R[1:])
        ang = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
        assert ang.max() < 6.0
        again = make_trajectory(kind, L, 150, 15.0, seed)
        np.testing.assert_array_equal(again.T_world_cam, tr.T_world_cam)


def test_outdoor_drive_with_sharp_turn():
    L = build_street(0, turn=True, frames=300, fps=10.0)
    classes = {o.class_name for o in L.objects}
    assert {"road", "lane_marking", "sidewalk", "building", "car", "tree", "pole", "sign", "terrain"} <= classes
    tr = make_trajectory("drive-turn", L, 300, 10.0, 0)
    v = np.linalg.norm(np.diff(tr.positions[:, :2], axis=0), axis=1) * 10.0
    assert 5.0 - 0.3 <= v.min() and v.max() <= 12.0
    fwd = tr.T_world_cam[:, :3, 2]
    heading = np.degrees(np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0])))
    assert abs(heading[-1] - heading[0] - 90) < 10  # one left turn of ~90 degrees
    assert np.max(np.abs(np.diff(heading))) * 10 > 25  # sharp: > 25 deg/s at its peak
    assert check_clearance(L, tr) > 1.0
    straight = make_trajectory("drive", build_street(0, turn=False, frames=100, fps=10.0), 100, 10.0, 0)
    fwd = straight.T_world_cam[:, :3, 2]
    assert np.all(fwd[:, 0] > 0.99)


def test_config_validation():
    with pytest.raises(GenerateError, match="unknown scene kind"):
        GenerateConfig("garden").resolved()
    with pytest.raises(GenerateError, match="positive"):
        GenerateConfig("indoor", frames=0).resolved()
    with pytest.raises(GenerateError, match="does not fit"):
        GenerateConfig("indoor", trajectory="drive").resolved()
    for bad in ("320", "x240", "320x0", "abcxdef", "99999x10"):
        with pytest.raises(GenerateError, match="resolution"):
            parse_resolution(bad)
    assert parse_resolution("64x48") == (64, 48)
