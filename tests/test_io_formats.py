import numpy as np
import pytest

from slam_core.errors import FormatError
from slam_core.io.exr import read_exr, write_exr
from slam_core.io.ply import read_ply, write_ply
from slam_core.io.tum import read_tum, write_tum
from slam_core.geometry import look_at_rotation, make_pose


def test_ply_roundtrip_and_errors(tmp_path):
    v = np.zeros(100, [("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("instance", "u2")])
    rng = np.random.default_rng(0)
    v["x"], v["y"], v["z"] = rng.normal(size=(3, 100))
    v["red"] = rng.integers(0, 255, 100)
    v["instance"] = rng.integers(0, 60000, 100)
    p = tmp_path / "a.ply"
    write_ply(p, v, comments=["test"])
    back = read_ply(p)
    assert back.dtype.names == v.dtype.names
    for n in v.dtype.names:
        np.testing.assert_array_equal(back[n], v[n])
    raw = p.read_bytes()
    (tmp_path / "trunc.ply").write_bytes(raw[:-7])
    with pytest.raises(FormatError, match="truncated"):
        read_ply(tmp_path / "trunc.ply")
    (tmp_path / "foreign.ply").write_bytes(b"solid cube\nfacet normal 0 0 1\n")
    with pytest.raises(FormatError, match="not a PLY"):
        read_ply(tmp_path / "foreign.ply")
    with pytest.raises(FormatError, match="not found"):
        read_ply(tmp_path / "missing.ply")


def test_ply_ascii_reader(tmp_path):
    p = tmp_path / "ascii.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty uchar red\nend_header\n1.5 3\n-2 250\n")
    v = read_ply(p)
    np.testing.assert_allclose(v["x"], [1.5, -2])
    np.testing.assert_array_equal(v["red"], [3, 250])


def test_exr_roundtrip_and_corrupt(tmp_path):
    z = np.random.default_rng(0).uniform(0, 100, (12, 17)).astype(np.float32)
    n = np.random.default_rng(1).normal(size=(12, 17, 3)).astype(np.float32)
    write_exr(tmp_path / "z.exr", {"Z": z})
    write_exr(tmp_path / "n.exr", {"N": n})
    np.testing.assert_array_equal(read_exr(tmp_path / "z.exr", "Z"), z)
    np.testing.assert_array_equal(read_exr(tmp_path / "n.exr", "N"), n)
    (tmp_path / "bad.exr").write_bytes((tmp_path / "z.exr").read_bytes()[:40])
    with pytest.raises(FormatError, match="unreadable EXR"):
        read_exr(tmp_path / "bad.exr", "Z")
    with pytest.raises(FormatError, match="no channel"):
        read_exr(tmp_path / "z.exr", "Q")


def test_tum_roundtrip_quaternion_w_last_in_file(tmp_path):
    T = np.stack([make_pose(look_at_rotation([i, 0, 1], [i + 1, 2, 0]), [i, 0, 1]) for i in range(5)])
    ts = np.arange(5) / 10.0
    write_tum(tmp_path / "t.txt", ts, T)
    line = (tmp_path / "t.txt").read_text().splitlines()[0].split()
    assert len(line) == 8
    ts2, T2 = read_tum(tmp_path / "t.txt")
    np.testing.assert_allclose(ts2, ts)
    np.testing.assert_allclose(T2, T, atol=1e-8)
    (tmp_path / "bad.txt").write_text("0.0 1 2 3\n")
    with pytest.raises(FormatError, match="expected 8 numbers"):
        read_tum(tmp_path / "bad.txt")


_READ_BY_LIBRARIES = r"""
import json, os, sys
import numpy as np
import cv2
import imageio.v3 as iio
import OpenEXR

depth, normal = sys.argv[1], sys.argv[2]
out = {}
out["cv2_depth"] = cv2.imread(depth, cv2.IMREAD_UNCHANGED).tolist()
out["cv2_normal_bgr"] = cv2.imread(normal, cv2.IMREAD_UNCHANGED).tolist()
out["imageio_depth"] = iio.imread(depth, plugin="opencv", flags=cv2.IMREAD_UNCHANGED).tolist()
out["imageio_normal"] = iio.imread(normal, plugin="opencv", flags=cv2.IMREAD_UNCHANGED).tolist()
if os.environ.get("IMAGEIO_FREEIMAGE_LIB"):
    out["freeimage_depth"] = iio.imread(depth, plugin="EXR-FI").tolist()
    out["freeimage_normal"] = iio.imread(normal, plugin="EXR-FI").tolist()
d, n = OpenEXR.File(depth).channels(), OpenEXR.File(normal, separate_channels=True).channels()
out["openexr_depth_Y"], out["openexr_depth_Z"] = d["Y"].pixels.tolist(), d["Z"].pixels.tolist()
out["openexr_normal"] = np.stack([n[c].pixels for c in "RGB"], -1).tolist()
print(json.dumps(out))
"""


def test_sequence_exrs_read_correctly_by_opencv_imageio_and_openexr(tmp_path):
    """The depth and normal EXRs a sequence holds, read by each library the way its users call it:
    every one gets the metric depth and the normal's x y z (OpenCV in its B G R order)."""
    import glob
    import json
    import os
    import subprocess
    import sys

    from slam_core.io.exr import read_depth_exr, read_normal_exr, write_depth_exr, write_normal_exr

    rng = np.random.default_rng(2)
    depth = rng.uniform(0.2, 80, (12, 17)).astype(np.float32)
    depth[0, :4] = 0  # invalid (sky)
    normal = rng.normal(size=(12, 17, 3)).astype(np.float32)
    write_depth_exr(tmp_path / "d.exr", depth)
    write_normal_exr(tmp_path / "n.exr", normal)
    np.testing.assert_array_equal(read_depth_exr(tmp_path / "d.exr"), depth)
    np.testing.assert_array_equal(read_normal_exr(tmp_path / "n.exr"), normal)
    env = {**os.environ, "OPENCV_IO_ENABLE_OPENEXR": "1"}
    fi = sorted(glob.glob("/usr/lib/*/libfreeimage.so*") + glob.glob("/usr/lib/libfreeimage.so*"))
    if fi:  # the system FreeImage (libfreeimage3; the Makefile installs it)
        env["IMAGEIO_FREEIMAGE_LIB"] = fi[0]
    r = subprocess.run([sys.executable, "-c", _READ_BY_LIBRARIES, str(tmp_path / "d.exr"), str(tmp_path / "n.exr")],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    got = {k: np.array(v, np.float32) for k, v in json.loads(r.stdout.strip().splitlines()[-1]).items()}
    for k in ("cv2_depth", "imageio_depth", "openexr_depth_Y", "openexr_depth_Z") + (("freeimage_depth",) if fi else ()):
        np.testing.assert_array_equal(got[k], depth, err_msg=k)
    np.testing.assert_array_equal(got["cv2_normal_bgr"][..., ::-1], normal)
    for k in ("imageio_normal", "openexr_normal") + (("freeimage_normal",) if fi else ()):
        np.testing.assert_array_equal(got[k], normal, err_msg=k)
    assert fi or not os.environ.get("CI"), "libfreeimage3 is missing: make's system packages were not installed"


def test_exrs_of_older_sequences_still_read(tmp_path):
    from slam_core.io.exr import read_depth_exr, read_normal_exr

    z = np.random.default_rng(0).uniform(0, 9, (6, 7)).astype(np.float32)
    n = np.random.default_rng(1).normal(size=(6, 7, 3)).astype(np.float32)
    write_exr(tmp_path / "z.exr", {"Z": z})
    write_exr(tmp_path / "n.exr", {"N": n})
    np.testing.assert_array_equal(read_depth_exr(tmp_path / "z.exr"), z)
    np.testing.assert_array_equal(read_normal_exr(tmp_path / "n.exr"), n)
    write_exr(tmp_path / "x.exr", {"D": z})
    with pytest.raises(FormatError, match=r"x.exr: EXR has no channel 'Z' \(or 'Y'\)"):
        read_depth_exr(tmp_path / "x.exr")


def test_read_concurrently_keeps_order_and_the_first_failure(tmp_path):
    """Two threads decode a frame's images: results in argument order, the first failure in argument order
    raised (as a serial read would), corrupt files quiet on both threads and the descriptors restored."""
    import os

    from slam_core.io.images import read_concurrently, read_png, write_png

    imgs = [np.full((4, 5), k, np.uint16) for k in range(5)]
    paths = [tmp_path / f"{k}.png" for k in range(5)]
    for p, im in zip(paths, imgs):
        write_png(p, im)
    got = read_concurrently(*(lambda p=p: read_png(p) for p in paths))
    assert [g.tolist() for g in got] == [im.tolist() for im in imgs]
    bad = [tmp_path / "bad1.png", tmp_path / "bad2.png"]
    for p in bad:
        p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)  # corrupt: libpng would complain on fd 2
    before = os.fstat(2)
    with pytest.raises(FormatError, match="bad1.png"):
        read_concurrently(lambda: read_png(paths[0]), lambda: read_png(bad[0]), lambda: read_png(bad[1]))
    after = os.fstat(2)
    assert (before.st_dev, before.st_ino) == (after.st_dev, after.st_ino)  # fd 2 is what it was
    assert read_concurrently() == [] and read_concurrently(lambda: 7) == [7]
