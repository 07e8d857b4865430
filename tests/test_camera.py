"""Ground projection of a camera frame (OpenCV homographies)."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from massol.vision.camera import footprint_metres, ground_to_image, intrinsics, project_to_ground  # noqa: E402


def test_nadir_footprint_scale_and_orientation():
    K = intrinsics(640, 480, 90.0)  # f = 320 px
    fp = footprint_metres(K, 640, 480, altitude=100.0)
    # 90 degree horizontal FOV at 100 m: 200 m wide; top-left corner is north-west
    np.testing.assert_allclose(fp[0], [-100.0, 75.0], atol=1e-9)
    np.testing.assert_allclose(fp[2], [100.0, -75.0], atol=1e-9)


def test_yaw_turns_the_footprint_clockwise():
    K = intrinsics(100, 100, 60.0)
    H = ground_to_image(K, 50.0, yaw=np.pi / 2)  # flying east
    ahead = H @ np.array([10.0, 0.0, 1.0])  # a point 10 m east
    u, v = ahead[:2] / ahead[2]
    assert abs(u - 50) < 1e-6 and v < 50  # straight ahead = up in the image


def _render(ground, K, size, altitude, mpp, **att):
    """Synthesise the camera frame of a ground image (the forward model)."""
    from massol.vision.camera import ground_pixels_to_metres

    H = ground_to_image(K, altitude, **att) @ ground_pixels_to_metres(ground.shape[0], mpp, 0.0)
    return cv2.warpPerspective(ground, H, size, flags=cv2.INTER_LINEAR)


def test_projection_inverts_the_camera_for_a_tilted_frame():
    rng = np.random.default_rng(0)
    ground = cv2.resize(rng.integers(0, 255, (40, 40), dtype=np.uint8), (400, 400), interpolation=cv2.INTER_NEAREST)
    K = intrinsics(320, 240, 70.0)
    att = dict(roll=0.08, pitch=-0.05, yaw=0.6)
    frame = _render(ground, K, (320, 240), 120.0, 0.5, **att)
    back = project_to_ground(frame, K, 120.0, size=400, metres_per_pixel=0.5, heading_up=0.0, **att)
    seen = back > 0
    assert seen.mean() > 0.3
    err = np.abs(back.astype(float) - ground.astype(float))[seen]
    assert np.median(err) < 3  # recovered up to resampling at block edges


def test_bad_camera_inputs():
    with pytest.raises(ValueError, match="altitude"):
        ground_to_image(intrinsics(10, 10, 60), -5.0)
    with pytest.raises(ValueError, match="field of view"):
        intrinsics(10, 10, 200)
    with pytest.raises(ValueError, match="horizon"):
        footprint_metres(intrinsics(100, 100, 120), 100, 100, 100.0, pitch=1.2)


def test_real_oblique_aerial_photo_projects_to_a_trapezoid_ahead(tmp_path):
    """aero1.jpg from Debian's opencv-doc: a forward-tilted frame covers a
    trapezoid ahead of the camera, wider at the far edge."""
    from massol.vision.datasets import DataError, aero_images

    try:
        path = aero_images()[0]
    except DataError as e:
        pytest.skip(str(e))
    img = cv2.imread(str(path))
    K = intrinsics(img.shape[1], img.shape[0], 60.0)
    fp = footprint_metres(K, img.shape[1], img.shape[0], 300.0, pitch=np.radians(35))
    assert (fp[:, 1] > 0).all()  # all ahead (north)
    assert fp[1, 0] - fp[0, 0] > fp[2, 0] - fp[3, 0]  # far edge wider than near edge
    ground = project_to_ground(img, K, 300.0, size=600, metres_per_pixel=2.0, pitch=np.radians(35), heading_up=0.0)
    covered = ground.max(axis=2) > 0
    assert 0.1 < covered.mean() < 0.6 and covered[:300].mean() > covered[300:].mean()
