import numpy as np
import pytest

from covis_lightning.data import overlap as ov
from covis_lightning.data.reader import OverlapSettings, load_index


def test_default_convention_axes():
    conv = ov.PoseConvention()
    # yaw 0 looks along world -z, yaw 90 along world -x (counter-clockwise seen from above)
    for yaw, point in [(0.0, [0.0, 1.5, -2.0]), (90.0, [-2.0, 1.5, 0.0]), (180.0, [0.0, 1.5, 2.0])]:
        u, v, z = ov.project(np.array([point]), ov.pose_row([0.0, 1.5, 0.0], yaw), 64, 48, conv)
        assert (u[0], v[0], z[0]) == pytest.approx((32.0, 24.0, 2.0))
    # +y is up: a point above the optical axis lands in the upper half (smaller v); hfov 90
    u, v, _ = ov.project(np.array([[1.0, 2.5, -1.0]]), ov.pose_row([0, 1.5, 0], 0.0), 64, 64, conv)
    assert (u[0], v[0]) == pytest.approx((64.0, 0.0))


def test_configurable_convention_changes_the_geometry():
    depth = np.full((16, 16), 2.0, dtype=np.float32)
    pose_a, pose_b = ov.pose_row([0, 0, 0], 0.0), ov.pose_row([0, 0, 0], 0.0)
    assert ov.covisible_fraction(depth, pose_a, depth, pose_b) == 1.0
    # a camera height offset moves both cameras alike: still identical views
    high = ov.PoseConvention(camera_height=1.5)
    assert ov.covisible_fraction(depth, pose_a, depth, pose_b, high) == 1.0
    # depth stored in units of 10 m, rescaled by depth_scale, gives the same answer as metres
    scaled = ov.PoseConvention(depth_scale=10.0)
    assert ov.covisible_fraction(
        depth / 10, pose_a, depth / 10, ov.pose_row([0.5, 0, 0], 0.0), scaled
    ) == pytest.approx(ov.covisible_fraction(depth, pose_a, depth, ov.pose_row([0.5, 0, 0], 0.0)))
    # yaw in radians vs degrees
    rad = ov.PoseConvention(yaw_in_degrees=False)
    r1, _ = ov.camera_to_world(ov.pose_row([0, 0, 0], np.pi / 2), rad)
    r2, _ = ov.camera_to_world(ov.pose_row([0, 0, 0], 90.0), ov.PoseConvention())
    assert np.allclose(r1, r2)


def test_occlusion_and_label_rule():
    # a wall 2 m away seen by a camera turned 180 degrees: nothing in common
    depth = np.full((16, 16), 2.0, dtype=np.float32)
    assert ov.covisible_fraction(depth, ov.pose_row([0, 0, 0], 0), depth, ov.pose_row([0, 0, 0], 180)) == 0.0
    # the target view sees a nearer surface (1 m) where the source point is (2 m): occluded
    near = np.full((16, 16), 1.0, dtype=np.float32)
    assert ov.covisible_fraction(depth, ov.pose_row([0, 0, 0], 0), near, ov.pose_row([0, 0, 0], 0)) == 0.0
    fr = np.array([[0.2, 0.06], [0.2, 0.04], [0.0, 1.0]])
    assert ov.benchmark_label(fr).tolist() == [1, 0, 0]
    assert ov.reduce_fractions(fr, "mean").tolist() == pytest.approx([0.13, 0.12, 0.5])
    assert ov.reduce_fractions(fr, "product").tolist() == pytest.approx([0.012, 0.008, 0.0])


def test_synthetic_round_trip(synthetic_root, tmp_path):
    """Fractions recomputed from saved_dep/saved_pose match the generator's exact ray-cast ones."""
    roots = [str(synthetic_root.gibson_root), f"{synthetic_root.hm3d_root}/part*"]
    index = load_index(roots, cache_dir=str(tmp_path), settings=OverlapSettings(stride=1))
    assert set(index) == set(synthetic_root.fractions)
    diffs, agree = [], []
    for name, g in index.items():
        ours, exact = np.asarray(g.fractions), synthetic_root.fractions[name]
        assert g.labels == synthetic_root.labels[name].tolist()
        diffs.append(np.abs(ours - exact).ravel())
        agree.append(ov.benchmark_label(ours) == np.asarray(g.labels))
    diffs, agree = np.concatenate(diffs), np.concatenate(agree)
    assert diffs.mean() < 0.01 and np.quantile(diffs, 0.95) < 0.05
    assert agree.mean() >= 0.97
    # the wrong convention (yaw clockwise) breaks the round trip: the test can fail
    wrong = load_index(
        roots, cache_dir=str(tmp_path), settings=OverlapSettings(stride=1, convention=ov.PoseConvention(yaw_sign=-1.0))
    )
    wrong_diffs = np.concatenate(
        [np.abs(np.asarray(g.fractions) - synthetic_root.fractions[n]).ravel() for n, g in wrong.items()]
    )
    assert wrong_diffs.mean() > 3 * diffs.mean()
