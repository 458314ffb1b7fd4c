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
    type Outcome = Result<(Vec<[f64; 3]>, Vec<[[f64; 3]; 3]>), (Option<usize>, TriangulationError)>;
    let outcome: Outcome = py.detach(move || {
        let mut points = vec![[0.0; 3]; n];
        // The linear method has no covariance: none is allocated for it.
        let mut covs = vec![[[0.0; 3]; 3]; if linear { 0 } else { n }];
        // Spots are independent: split them over the cores in contiguous blocks (each block
        // writes its own part of the outputs), and report the failure of the lowest index.
        let threads = worker_threads(n);
        let block = n.div_ceil(threads).max(1);
        let solve = |first: usize, points: &mut [[f64; 3]], covs: &mut [[[f64; 3]; 3]]| {
            let m = points.len();
            let px = &pixels[first * nc..(first + m) * nc];
            let first_failure = if linear {
                triangulate_linear_batch(&cams, px, &options, points, None)
                    .map_err(|e| (None, e))?
                    .first_failure
            } else {
                triangulate_batch(&cams, px, None, &options, points, covs, None)
                    .map_err(|e| (None, e))?
                    .first_failure
            };
            match first_failure {
                Some((s, e)) => Err((Some(first + s), e)),
                None => Ok(()),
            }
        };
        let results: Vec<Result<(), (Option<usize>, TriangulationError)>> = if threads == 1 {
            vec![solve(0, &mut points, &mut covs)]
        } else {
            std::thread::scope(|scope| {
                // Empty for the linear method: every block gets an empty slice.
                let mut cov_parts = covs.chunks_mut(block);
                let handles: Vec<_> = points
                    .chunks_mut(block)
                    .enumerate()
                    .map(|(k, p)| {
                        let c = cov_parts.next().unwrap_or(&mut []);
                        let solve = &solve;
                        scope.spawn(move || solve(k * block, p, c))
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
                    .collect()
            })
        };
        // Blocks are in spot order, so the first error is the lowest spot's.
        results.into_iter().collect::<Result<(), _>>()?;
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

/// Spots per worker below which a thread costs more than it saves (a spot takes a few
/// microseconds; spawning a thread some tens).
const MIN_SPOTS_PER_THREAD: usize = 2048;

/// Worker threads for `n` spots: one per core, fewer for small batches.
fn worker_threads(n: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    cores.min(n / MIN_SPOTS_PER_THREAD).max(1)
}
