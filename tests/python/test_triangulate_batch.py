"""gyrocal.triangulate on batches large enough to be split over worker threads: the same points
as spot by spot, in order, and an error names the lowest failing spot."""

import numpy as np
import pytest

import gyrocal

SENSOR = gyrocal.Sensor(576, 576, 0.023, 0.023, 576, 384)


def look_at(centre, kappa1):
    centre = np.asarray(centre, float)
    z = -centre / np.linalg.norm(centre)
    x = np.cross([0.0, 0.0, -1.0], z)
    x /= np.linalg.norm(x)
    rotation = np.array([x, np.cross(z, x), z])
    return gyrocal.Camera(SENSOR, 16.0, kappa1, 290.3, 188.7, 1.001, rotation, -rotation @ centre)


CAMERAS = [look_at((-700.0, -2000.0, 300.0), -4e-4), look_at((800.0, -2100.0, 200.0), -6e-4)]
N = 20_000  # several blocks of spots per worker


@pytest.fixture(scope="module")
def spots():
    rng = np.random.default_rng(5)
    truth = rng.uniform(-100, 100, (N, 3))
    pixels = np.stack([c.project(truth) for c in CAMERAS], axis=1)
    return truth, pixels + 0.05 * rng.standard_normal(pixels.shape)


@pytest.mark.parametrize("method", ["optimal", "linear"])
def test_batch_matches_spot_by_spot(spots, method):
    truth, pixels = spots
    points = gyrocal.triangulate(CAMERAS, pixels, method=method)
    assert points.shape == (N, 3)
    assert np.sqrt(np.mean(np.sum((points - truth) ** 2, axis=1))) < 1.0  # mm, 0.05 px noise
    picks = np.arange(0, N, 613)
    one_by_one = np.array(
        [gyrocal.triangulate(CAMERAS, pixels[i : i + 1], method=method)[0] for i in picks]
    )
    np.testing.assert_array_equal(points[picks], one_by_one)


def test_batch_covariances_match_spot_by_spot(spots):
    _, pixels = spots
    points, cov = gyrocal.triangulate(CAMERAS, pixels, return_cov=True)
    assert cov.shape == (N, 3, 3)
    for i in (0, N // 2 + 1, N - 1):
        p, c = gyrocal.triangulate(CAMERAS, pixels[i : i + 1], return_cov=True)
        np.testing.assert_array_equal(points[i], p[0])
        np.testing.assert_array_equal(cov[i], c[0])


@pytest.mark.parametrize("method", ["optimal", "linear"])
def test_the_lowest_failing_spot_is_named(spots, method):
    _, pixels = spots
    bad = pixels.copy()
    # Three spots fail (the second camera's pixel puts the point behind the first camera), in
    # different blocks of the split: the error names the lowest, whichever worker fails first.
    for i in (N - 5, N // 2 + 7, 3 * N // 4):
        bad[i, 1] = [1e6, 1e6]
    with pytest.raises(ValueError, match=rf"image_points\[{N // 2 + 7}\]: spot {N // 2 + 7} "):
        gyrocal.triangulate(CAMERAS, bad, method=method)
