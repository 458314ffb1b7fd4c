//! `gyrocal.triangulate`: argument parsing and validation around
//! `gyrocal_core::triangulation`.

use crate::camera::PyCamera;
use crate::convert::{Finite, float_data, nd_array, real, shape_text, value_error, vector};
use gyrocal_core::Camera;
use gyrocal_core::triangulation::{
    Plane, TriangulationError, TriangulationOptions, triangulate_batch, triangulate_linear_batch,
};
use nalgebra::Vector3;
use pyo3::prelude::*;
use rayon::prelude::*;

/// The cameras of `cameras`, each a `gyrocal.Camera`.
pub(crate) fn read_cameras(cameras: &Bound<'_, PyAny>) -> PyResult<Vec<Camera>> {
    let iter = cameras
        .try_iter()
        .map_err(|_| value_error("cameras must be a sequence of gyrocal.Camera"))?;
    let mut out = Vec::new();
    for (i, c) in iter.enumerate() {
        let c = c?;
        let cam = c.cast::<PyCamera>().map_err(|_| {
            value_error(format!(
                "cameras[{i}] must be a gyrocal.Camera; got {}",
                c.get_type()
                    .name()
                    .map(|n| n.to_string())
                    .unwrap_or_default()
            ))
        })?;
        out.push(cam.get().camera);
    }
    Ok(out)
}

/// `plane`: None or a pair (point (3,), normal (3,)).
fn read_plane(plane: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Plane>> {
    let Some(p) = plane.filter(|p| !p.is_none()) else {
        return Ok(None);
    };
    let bad = || value_error("plane must be None or a pair (point (3,), normal (3,)) in mm");
    let items: Vec<Bound<'_, PyAny>> = p.try_iter().map_err(|_| bad())?.collect::<PyResult<_>>()?;
    let [point, normal] = items.as_slice() else {
        return Err(bad());
    };
    let point = vector::<3>(point, "plane[0] (point)", Finite::Required)?;
    let normal = vector::<3>(normal, "plane[1] (normal)", Finite::Required)?;
    Ok(Some(Plane::new(
        Vector3::from(point),
        Vector3::from(normal),
    )))
}

/// Triangulates laser spots seen by several calibrated cameras (paper section 3.3).
///
/// cameras: a sequence of C `Camera` (calibrated, one world frame).
/// image_points: (N, C, 2) array-like of observed (distorted) pixels, spot-major:
/// image_points[n, c] is spot n seen by camera c (origin at the top-left pixel's centre, u
/// right, v down). Every camera must see every spot: NaN or infinity is an error.
///
/// Keyword-only:
/// - method: "optimal" (default; maximum likelihood: minimises the reprojection error in
///   pixels, by Gauss-Newton from the linear solution) or "linear" (the paper's eq. 33, each
///   equation scaled to unit coefficients so that its residual is a distance in mm).
/// - return_cov: also return each point's covariance (method "optimal" only).
/// - sigma_px: standard deviation of each pixel coordinate (px, default 0.1); the covariance
///   scales with its square.
/// - plane: None or (point (3,), normal (3,)) in mm, world frame: constrains the points to
///   this plane (a screen); then one camera suffices and the covariance has rank 2.
///
/// Returns a new (N, 3) float64 array of points (mm, world frame), or with return_cov a tuple
/// (points, cov), cov (N, 3, 3) in mm^2 (first-order propagation of sigma_px, not rescaled by
/// the residual). Raises ValueError for invalid input (naming the argument) and for a spot
/// that cannot be triangulated (naming the spot index, with the core's explanation: nearly
/// parallel rays, a point behind a camera, ...). Releases the GIL.
#[pyfunction]
#[pyo3(signature = (cameras, image_points, *, method = "optimal", return_cov = false, sigma_px = 0.1, plane = None))]
pub(crate) fn triangulate<'py>(
    py: Python<'py>,
    cameras: &Bound<'py, PyAny>,
    image_points: &Bound<'py, PyAny>,
    method: &str,
    return_cov: bool,
    #[pyo3(from_py_with = real)] sigma_px: f64,
    plane: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let linear = match method {
        "optimal" => false,
        "linear" => true,
        _ => {
            return Err(value_error(format!(
                "unknown method {method:?}; use \"optimal\" or \"linear\""
            )));
        }
    };
    if linear && return_cov {
        return Err(value_error(
            "return_cov needs method=\"optimal\": the linear method has no covariance",
        ));
    }
    // Checked here too, not only by the core: with no spots the core never sees it.
    if !(sigma_px.is_finite() && sigma_px > 0.0) {
        return Err(value_error(format!(
            "sigma_px is {sigma_px}; it must be finite and positive (pixels)"
        )));
    }
    let cams = read_cameras(cameras)?;
    let plane = read_plane(plane)?;
    let nc = cams.len();
    let need = if plane.is_some() { 1 } else { 2 };
    if nc < need {
        let e = TriangulationError::TooFewObservations { got: nc, need };
        return Err(value_error(format!("cameras: {e}")));
    }
    let (shape, data) = float_data(image_points, "image_points")?;
    let n = match shape.as_slice() {
        [n, c, 2] if *c == nc => *n,
        _ => {
            return Err(value_error(format!(
                "image_points must have shape (N, {nc}, 2) (spots, one pixel per camera of the \
                 {nc} cameras, u v); got shape {}",
                shape_text(&shape)
            )));
        }
    };
    // Pixels that are not finite are found by the core's checks, spot by spot (below).
    let (pixels, _) = data.as_slice().as_chunks::<2>();
    let options = TriangulationOptions {
        sigma_px,
        plane,
        ..TriangulationOptions::default()
    };
    type Outcome = Result<(Vec<[f64; 3]>, Vec<[[f64; 3]; 3]>), SpotFailure>;
    let outcome: Outcome = py.detach(move || {
        let mut points = vec![[0.0; 3]; n];
        // The linear method has no covariance: none is allocated for it.
        let mut covs = vec![[[0.0; 3]; 3]; if linear { 0 } else { n }];
        solve_blocks(&cams, pixels, linear, &options, &mut points, &mut covs)?;
        Ok((points, covs))
    });
    let (points, covs) = outcome.map_err(|(spot, e)| match (spot, e) {
        (
            Some(s),
            TriangulationError::NonFinite {
                observation: c,
                what: "pixel",
            },
        ) => value_error(format!(
            "image_points[{s}, {c}] (spot {s}, camera {c}) is not finite (NaN or infinity): \
             every camera must see every spot; drop the spot or the camera"
        )),
        (Some(s), e) => value_error(format!(
            "image_points[{s}]: spot {s} cannot be triangulated: {e}"
        )),
        (None, e) => value_error(e.to_string()),
    })?;
    let points = nd_array(py, &[n, 3], points.into_flattened())?;
    if !return_cov {
        return Ok(points);
    }
    let covs = nd_array(py, &[n, 3, 3], covs.into_flattened().into_flattened())?;
    Ok((points, covs).into_pyobject(py)?.into_any())
}

/// A failed triangulation: the spot (none for a problem of the batch as a whole) and why.
type SpotFailure = (Option<usize>, TriangulationError);

/// Spots per block of work on the thread pool: a spot takes a few microseconds, handing a block
/// to the pool well under one; fewer spots are solved on the calling thread.
const SPOTS_PER_BLOCK: usize = 2048;

/// Triangulates every spot (`pixels[s * cams.len() + c]` is spot `s` in camera `c`) into
/// `points` and, for the optimal method, `covs` (empty for the linear method), by the linear
/// method or the optimal one. Spots are independent: they are split in contiguous blocks of
/// [`SPOTS_PER_BLOCK`] solved on the rayon pool, each writing its own part of the outputs, so
/// the outputs are those of one call on all the spots whatever the number of threads. The error
/// is that of the lowest failed spot (the other spots are still solved, their outputs NaN).
fn solve_blocks(
    cams: &[Camera],
    pixels: &[[f64; 2]],
    linear: bool,
    options: &TriangulationOptions,
    points: &mut [[f64; 3]],
    covs: &mut [[[f64; 3]; 3]],
) -> Result<(), SpotFailure> {
    let nc = cams.len();
    let solve = |first: usize, points: &mut [[f64; 3]], covs: &mut [[[f64; 3]; 3]]| {
        let m = points.len();
        let px = &pixels[first * nc..(first + m) * nc];
        let first_failure = if linear {
            triangulate_linear_batch(cams, px, options, points, None)
                .map_err(|e| (None, e))?
                .first_failure
        } else {
            triangulate_batch(cams, px, None, options, points, covs, None)
                .map_err(|e| (None, e))?
                .first_failure
        };
        match first_failure {
            Some((s, e)) => Err((Some(first + s), e)),
            None => Ok(()),
        }
    };
    let n = points.len();
    if n <= SPOTS_PER_BLOCK {
        return solve(0, points, covs);
    }
    // Empty for the linear method: then every block gets an empty slice.
    let mut cov_parts: Vec<&mut [[[f64; 3]; 3]]> = covs.chunks_mut(SPOTS_PER_BLOCK).collect();
    cov_parts.resize_with(n.div_ceil(SPOTS_PER_BLOCK), || &mut []);
    let results: Vec<Result<(), SpotFailure>> = points
        .par_chunks_mut(SPOTS_PER_BLOCK)
        .zip(cov_parts)
        .enumerate()
        .map(|(k, (p, c))| solve(k * SPOTS_PER_BLOCK, p, c))
        .collect();
    // Blocks are in spot order, so the first error is the lowest spot's.
    results.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use gyrocal_io::files::rig::{Rig, ScreenId};

    /// Screen 1's two cameras and `n` spots spread over the screen as they see them (spot-major),
    /// the first pixel of each spot of `bad` NaN.
    fn spots(n: usize, bad: &[usize]) -> (Vec<Camera>, Vec<[f64; 2]>) {
        let rig = Rig::paper_binned(2);
        let cams: Vec<Camera> = rig
            .cameras
            .iter()
            .filter(|c| c.watches == ScreenId::Screen1)
            .map(|c| c.model.unwrap())
            .collect();
        let screen = rig.screen(ScreenId::Screen1);
        let (h, v) = screen.axes();
        let mut pixels = Vec::with_capacity(n * cams.len());
        for k in 0..n {
            let a = ((k as f64 * 0.618_034).fract() - 0.5) * 0.8 * screen.width_mm;
            let b = ((k as f64 * 0.414_214).fract() - 0.5) * 0.8 * screen.height_mm;
            let p = screen.centre() + h * a + v * b;
            for c in &cams {
                let px = c.project(&p).unwrap();
                pixels.push([px.x, px.y]);
            }
        }
        for &s in bad {
            pixels[s * cams.len()][0] = f64::NAN;
        }
        (cams, pixels)
    }

    type Solved = (Result<(), SpotFailure>, Vec<u64>);

    /// The outcome and the outputs' bits (NaN compared as any other value).
    fn solved(cams: &[Camera], pixels: &[[f64; 2]], linear: bool) -> Solved {
        let n = pixels.len() / cams.len();
        let mut points = vec![[0.0; 3]; n];
        let mut covs = vec![[[0.0; 3]; 3]; if linear { 0 } else { n }];
        let options = TriangulationOptions::default();
        let r = solve_blocks(cams, pixels, linear, &options, &mut points, &mut covs);
        let bits = points
            .as_flattened()
            .iter()
            .chain(covs.as_flattened().as_flattened())
            .map(|x| x.to_bits())
            .collect();
        (r, bits)
    }

    #[test]
    fn blocks_do_not_depend_on_the_thread_count() {
        let n = 3 * SPOTS_PER_BLOCK + 5;
        let bad = [2 * SPOTS_PER_BLOCK + 7, SPOTS_PER_BLOCK + 3];
        for bad in [&bad[..0], &bad[..]] {
            let (cams, pixels) = spots(n, bad);
            for linear in [false, true] {
                let on = |threads: usize| {
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap()
                        .install(|| solved(&cams, &pixels, linear))
                };
                let one = on(1);
                assert_eq!(one, on(3), "linear {linear}, bad spots {bad:?}");
                // The same bits as one call on all the spots.
                let mut points = vec![[0.0; 3]; n];
                let mut covs = vec![[[0.0; 3]; 3]; if linear { 0 } else { n }];
                let options = TriangulationOptions::default();
                if linear {
                    triangulate_linear_batch(&cams, &pixels, &options, &mut points, None).unwrap();
                } else {
                    triangulate_batch(&cams, &pixels, None, &options, &mut points, &mut covs, None)
                        .unwrap();
                }
                let whole: Vec<u64> = points
                    .as_flattened()
                    .iter()
                    .chain(covs.as_flattened().as_flattened())
                    .map(|x| x.to_bits())
                    .collect();
                assert_eq!(one.1, whole, "linear {linear}, bad spots {bad:?}");
                match (&one.0, bad) {
                    (Ok(()), []) => {}
                    (Err((Some(s), _)), [_, lowest]) => assert_eq!(*s, *lowest),
                    (r, _) => panic!("linear {linear}, bad spots {bad:?}: {r:?}"),
                }
            }
        }
    }
}
