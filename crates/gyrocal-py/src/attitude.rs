//! `gyrocal.attitude` and the Euler-angle / quaternion conversions of eq. (2), around
//! `gyrocal_core::attitude`.

use crate::convert::{float_array, nd_array, optional_real, real, shape_text, value_error};
use gyrocal_core::attitude::{
    self as core_att, AttitudeOptions, BeamGeometry, Method, SPOT_NAMES, SpotFrame,
};
use nalgebra::{Matrix3, Vector3};
use pyo3::prelude::*;

/// Largest accepted `max |M M^T - I|` of a matrix given to `matrix_to_euler`.
const ORTHO_TOLERANCE: f64 = 1e-6;

/// Reads `yaw`, `pitch`, `roll` (array-likes of one shape, or scalars, which are repeated to
/// it), returning the common shape and the three flattened arrays.
fn angle_arrays(
    yaw: &Bound<'_, PyAny>,
    pitch: &Bound<'_, PyAny>,
    roll: &Bound<'_, PyAny>,
) -> PyResult<(Vec<usize>, [Vec<f64>; 3])> {
    let (sy, y) = float_array(yaw, "yaw")?;
    let (sp, p) = float_array(pitch, "pitch")?;
    let (sr, r) = float_array(roll, "roll")?;
    // A scalar goes with arrays (euler_to_matrix(yaw, 0.0, 0.0)); arrays must agree.
    let arrays: Vec<&Vec<usize>> = [&sy, &sp, &sr]
        .into_iter()
        .filter(|s| !s.is_empty())
        .collect();
    let shape = arrays.first().map(|s| (*s).clone()).unwrap_or_default();
    if arrays.iter().any(|s| **s != shape) {
        return Err(value_error(format!(
            "yaw, pitch and roll must have the same shape, or be scalars; got {}, {} and {}",
            shape_text(&sy),
            shape_text(&sp),
            shape_text(&sr)
        )));
    }
    let n: usize = shape.iter().product();
    let spread = |v: Vec<f64>, s: &[usize]| {
        if s.is_empty() && !shape.is_empty() {
            vec![v[0]; n]
        } else {
            v
        }
    };
    // Before the scalars are repeated: a NaN scalar with empty arrays is still an error.
    for (name, v, s) in [("yaw", &y, &sy), ("pitch", &p, &sp), ("roll", &r, &sr)] {
        if let Some(i) = v.iter().position(|a| !a.is_finite()) {
            let at = if s.is_empty() {
                String::new()
            } else {
                format!(" (flat index {i})")
            };
            return Err(value_error(format!(
                "{name}{at} is not finite (NaN or infinity); give angles in radians"
            )));
        }
    }
    let angles = [spread(y, &sy), spread(p, &sp), spread(r, &sr)];
    Ok((shape, angles))
}

/// The index of the flat position `i` in an array of `shape` as text, `[2, 1]`.
fn index_text(shape: &[usize], mut i: usize) -> String {
    let mut idx = vec![0; shape.len()];
    for (k, &n) in shape.iter().enumerate().rev() {
        if n > 0 {
            idx[k] = i % n;
            i /= n;
        }
    }
    let parts: Vec<String> = idx.iter().map(ToString::to_string).collect();
    format!("[{}]", parts.join(", "))
}

/// `(shape without the last `tail` axes, data)` of an array-like whose last axes are `tail`.
fn trailing(
    obj: &Bound<'_, PyAny>,
    name: &str,
    tail: &[usize],
    want: &str,
) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let (shape, data) = float_array(obj, name)?;
    if shape.len() < tail.len() || shape[shape.len() - tail.len()..] != *tail {
        return Err(value_error(format!(
            "{name} must have shape {want}; got shape {}",
            shape_text(&shape)
        )));
    }
    Ok((shape[..shape.len() - tail.len()].to_vec(), data))
}

/// The world-to-body matrix B = D_B_W(yaw, pitch, roll) of the paper's eq. (2), D v = B W v.
///
/// yaw (psi), pitch (theta), roll (gamma) in radians: floats, or array-likes of one shape
/// (...,), a float going with arrays (euler_to_matrix(yaw, 0.0, 0.0)). Returns a new (3, 3)
/// float64 array, or (..., 3, 3). B^T = Rz(yaw) Rx(pitch)
/// Ry(-roll): yaw about z_w (up), pitch about x_d, roll about y_d (forward; positive roll
/// raises x_d towards z_w). World frame: z up, x from screen 1 towards screen 2, y forward.
///
/// For a scipy Rotation of the body-to-world orientation (scipy is not a dependency):
/// Rotation.from_matrix(euler_to_matrix(yaw, pitch, roll).T). Raises ValueError for
/// non-finite angles or unequal shapes.
#[pyfunction]
pub(crate) fn euler_to_matrix<'py>(
    py: Python<'py>,
    yaw: &Bound<'py, PyAny>,
    pitch: &Bound<'py, PyAny>,
    roll: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let (mut shape, [y, p, r]) = angle_arrays(yaw, pitch, roll)?;
    let mut out = Vec::with_capacity(9 * y.len());
    for i in 0..y.len() {
        let b = core_att::euler_to_matrix(y[i], p[i], r[i]);
        for row in 0..3 {
            for col in 0..3 {
                out.push(b[(row, col)]);
            }
        }
    }
    shape.extend([3, 3]);
    nd_array(py, &shape, out)
}

/// (yaw, pitch, roll) in radians of a world-to-body matrix in the convention of eq. (2).
///
/// m: a (3, 3) rotation matrix (orthonormal to 1e-6, det +1), or (..., 3, 3). Returns a
/// tuple of three floats for one matrix, a new (..., 3) float64 array [yaw, pitch, roll]
/// otherwise. Pitch in [-pi/2, pi/2], yaw and roll in (-pi, pi]. At gimbal lock
/// (|cos pitch| < 1e-12) roll is 0 and yaw carries the angle that is defined. Inverse of
/// euler_to_matrix. Raises ValueError, naming the index, for a matrix that is not a rotation.
#[pyfunction]
pub(crate) fn matrix_to_euler<'py>(
    py: Python<'py>,
    m: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let (lead, data) = trailing(m, "m", &[3, 3], "(3, 3) or (..., 3, 3)")?;
    let mut out = Vec::with_capacity(data.len() / 3);
    for (i, c) in data.chunks_exact(9).enumerate() {
        let b = Matrix3::from_fn(|r, k| c[3 * r + k]);
        let at = if lead.is_empty() {
            String::new()
        } else {
            index_text(&lead, i)
        };
        if !b.iter().all(|v| v.is_finite()) {
            return Err(value_error(format!(
                "m{at} has a non-finite entry (NaN or infinity)"
            )));
        }
        let ortho = (b * b.transpose() - Matrix3::identity()).amax();
        if ortho > ORTHO_TOLERANCE || b.determinant() <= 0.0 {
            return Err(value_error(format!(
                "m{at} is not a rotation matrix (max |M M^T - I| = {ortho:.3e}, det = {:.6}); \
                 give an orthonormal matrix with det +1",
                b.determinant()
            )));
        }
        let (y, p, r) = core_att::matrix_to_euler(&b);
        out.extend([y, p, r]);
    }
    angles_out(py, lead, out)
}

/// The unit quaternion [w, x, y, z] (Hamilton, scalar first, w >= 0) of the world-to-body
/// matrix B = D_B_W(yaw, pitch, roll) of eq. (2): it rotates world into body coordinates,
/// D v = q (W v) q*; its conjugate is the body-to-world orientation.
///
/// yaw, pitch, roll in radians: floats, or array-likes of one shape (...,), a float going
/// with arrays. Returns a new (4,) float64 array, or (..., 4).
///
/// scipy uses scalar-last [x, y, z, w]: the body-to-world Rotation is
/// Rotation.from_quat([-x, -y, -z, w]) (the conjugate), or Rotation.from_quat([x, y, z, w])
/// for B itself.
#[pyfunction]
pub(crate) fn euler_to_quaternion<'py>(
    py: Python<'py>,
    yaw: &Bound<'py, PyAny>,
    pitch: &Bound<'py, PyAny>,
    roll: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let (mut shape, [y, p, r]) = angle_arrays(yaw, pitch, roll)?;
    let mut out = Vec::with_capacity(4 * y.len());
    for i in 0..y.len() {
        out.extend(core_att::euler_to_quaternion(y[i], p[i], r[i]));
    }
    shape.push(4);
    nd_array(py, &shape, out)
}

/// (yaw, pitch, roll) in radians of eq. (2) from a world-to-body quaternion [w, x, y, z]
/// (Hamilton, scalar first; normalised first).
///
/// q: (4,) or (..., 4). Returns a tuple of three floats for one quaternion, a new (..., 3)
/// float64 array otherwise; gimbal lock as in matrix_to_euler. Raises ValueError, naming the
/// index, for a zero or non-finite quaternion.
#[pyfunction]
pub(crate) fn quaternion_to_euler<'py>(
    py: Python<'py>,
    q: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let (lead, data) = trailing(q, "q", &[4], "(4,) or (..., 4)")?;
    let mut out = Vec::with_capacity(data.len() / 4 * 3);
    for (i, c) in data.chunks_exact(4).enumerate() {
        let quat = [c[0], c[1], c[2], c[3]];
        let (y, p, r) = core_att::quaternion_to_euler(&quat).map_err(|e| {
            let at = if lead.is_empty() {
                String::new()
            } else {
                index_text(&lead, i)
            };
            value_error(format!("q{at}: {e}"))
        })?;
        out.extend([y, p, r]);
    }
    angles_out(py, lead, out)
}

/// Angles `(yaw, pitch, roll)` as a tuple of floats for one input (`lead` empty), else as a
/// new (..., 3) array.
fn angles_out<'py>(
    py: Python<'py>,
    lead: Vec<usize>,
    out: Vec<f64>,
) -> PyResult<Bound<'py, PyAny>> {
    if lead.is_empty() {
        return Ok((out[0], out[1], out[2]).into_pyobject(py)?.into_any());
    }
    let mut shape = lead;
    shape.push(3);
    nd_array(py, &shape, out)
}

/// Flattened rows of a 3x3 matrix.
fn push_matrix(out: &mut Vec<f64>, m: &Matrix3<f64>) {
    for r in 0..3 {
        for c in 0..3 {
            out.push(m[(r, c)]);
        }
    }
}

/// The model's attitude from the four laser spots of each frame (paper section 2).
///
/// spots: (N, 4, 3) array-like, per frame the spots [A1, A2, B1, B2] in the world frame
/// (mm; z up, x from screen 1 towards screen 2, y forward), with A2 - A1 and B2 - B1
/// pointing along beams A and B (for a level model A1 and B1 are on screen 1, x < 0).
/// alpha, beta: the angles of beams A and B from x_d in the body's x_d-y_d plane (radians,
/// within +-pi/2: a larger one is taken for degrees and refused): D l1 = [cos alpha,
/// sin alpha, 0], D l2 = [cos beta, sin beta, 0].
///
/// Keyword-only (exactly one of sigma and spot_cov is required, the covariance needs it):
/// - method: "optimal" (default; maximum likelihood, every attitude) or "paper" (the
///   closed form of eqs. 9, 11, 6; |yaw|, |roll| < 90 deg only).
/// - sigma: standard deviation of every spot coordinate (mm, isotropic, independent).
/// - spot_cov: (N, 4, 3, 3) covariance of each spot (mm^2, symmetric positive definite).
///
/// Returns (angles, cov): angles a new (N, 3) float64 array of [yaw, pitch, roll] (radians,
/// eq. 2; see euler_to_matrix), cov (N, 3, 3) their covariance (rad^2), NaN for a frame at
/// gimbal lock (pitch = +-90 deg), where the Euler angles are not differentiable. Raises
/// ValueError for invalid input (naming the argument), for parallel beams, and for a frame
/// that fails, naming the frame index with the core's explanation. Releases the GIL.
#[pyfunction]
#[pyo3(signature = (spots, alpha, beta, *, method = "optimal", sigma = None, spot_cov = None))]
pub(crate) fn attitude<'py>(
    py: Python<'py>,
    spots: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = real)] alpha: f64,
    #[pyo3(from_py_with = real)] beta: f64,
    method: &str,
    #[pyo3(from_py_with = optional_real)] sigma: Option<f64>,
    spot_cov: Option<&Bound<'py, PyAny>>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let method = match method {
        "optimal" => Method::Optimal,
        "paper" => Method::Paper,
        _ => {
            return Err(value_error(format!(
                "unknown method {method:?}; use \"optimal\" or \"paper\""
            )));
        }
    };
    let geometry = BeamGeometry::new(alpha, beta).map_err(|e| value_error(e.to_string()))?;
    let (shape, data) = float_array(spots, "spots")?;
    let [n, 4, 3] = shape.as_slice() else {
        return Err(value_error(format!(
            "spots must have shape (N, 4, 3) (frames, [A1, A2, B1, B2], xyz mm); got shape {}",
            shape_text(&shape)
        )));
    };
    let n = *n;
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        let (f, s) = (i / 12, (i / 3) % 4);
        return Err(value_error(format!(
            "spots[{f}, {s}] (frame {f}, spot {}) has a non-finite coordinate (NaN or \
             infinity); fix or drop the frame",
            SPOT_NAMES[s]
        )));
    }
    let spot_cov = spot_cov.filter(|c| !c.is_none());
    let covs: Vec<[Matrix3<f64>; 4]> = match (sigma, spot_cov) {
        (Some(_), Some(_)) => {
            return Err(value_error(
                "give either sigma (mm) or spot_cov (mm^2), not both",
            ));
        }
        (None, None) => {
            return Err(value_error(
                "give sigma (per-coordinate standard deviation of the spots, mm) or spot_cov \
                 ((N, 4, 3, 3), mm^2): the covariance of the attitude needs one",
            ));
        }
        (Some(s), None) => {
            if !(s.is_finite() && s > 0.0) {
                return Err(value_error(format!(
                    "sigma is {s}; it must be finite and positive (mm)"
                )));
            }
            vec![[Matrix3::identity() * (s * s); 4]; n]
        }
        (None, Some(c)) => {
            let (cs, cd) = float_array(c, "spot_cov")?;
            if cs.as_slice() != [n, 4, 3, 3] {
                return Err(value_error(format!(
                    "spot_cov must have shape ({n}, 4, 3, 3) like spots; got shape {}",
                    shape_text(&cs)
                )));
            }
            if let Some(i) = cd.iter().position(|v| !v.is_finite()) {
                let (f, s) = (i / 36, (i / 9) % 4);
                return Err(value_error(format!(
                    "spot_cov[{f}, {s}] has a non-finite entry (NaN or infinity)"
                )));
            }
            cd.chunks_exact(36)
                .map(|f| core::array::from_fn(|s| Matrix3::from_fn(|r, k| f[9 * s + 3 * r + k])))
                .collect()
        }
    };
    // Checked last, so that a malformed argument is named first.
    for (name, v) in [("alpha", alpha), ("beta", beta)] {
        if v.abs() > core::f64::consts::FRAC_PI_2 {
            return Err(value_error(format!(
                "{name} = {v} rad is more than pi/2 from x_d: degrees? give radians \
                 (math.radians({v})); a beam that points backwards is the same line at \
                 {name} -+ pi with its two spots swapped"
            )));
        }
    }
    let frames: Vec<SpotFrame> = data
        .chunks_exact(12)
        .zip(covs)
        .map(|(f, c)| {
            SpotFrame::new(
                core::array::from_fn(|s| Vector3::new(f[3 * s], f[3 * s + 1], f[3 * s + 2])),
                c,
            )
        })
        .collect();
    let options = AttitudeOptions {
        geometry,
        method,
        ..AttitudeOptions::default()
    };
    let outcome = py.detach(move || {
        let mut angles = Vec::with_capacity(3 * frames.len());
        let mut cov = Vec::with_capacity(9 * frames.len());
        for (i, f) in frames.iter().enumerate() {
            let est = core_att::estimate_attitude(f, &options).map_err(|e| (i, e))?;
            angles.extend(est.angles());
            let c = est
                .euler_covariance
                .unwrap_or_else(|| Matrix3::repeat(f64::NAN));
            push_matrix(&mut cov, &c);
        }
        Ok((angles, cov))
    });
    let (angles, cov) = outcome.map_err(|(i, e): (usize, core_att::AttitudeError)| {
        value_error(format!("spots[{i}] (frame {i}): {e}"))
    })?;
    Ok((
        nd_array(py, &[n, 3], angles)?,
        nd_array(py, &[n, 3, 3], cov)?,
    ))
}

/// The body-to-world quaternion in scipy's order, [x, y, z, w] (scalar last), of the attitude
/// (yaw, pitch, roll) of eq. (2): what scipy.spatial.transform.Rotation.from_quat takes for the
/// model's orientation in the world (Rotation.apply maps body coordinates to world ones). It
/// is the conjugate of euler_to_quaternion's [w, x, y, z] (which represents the world-to-body
/// matrix B), reordered: [-x, -y, -z, w], w >= 0. Needs no scipy.
///
/// yaw, pitch, roll in radians: floats, or array-likes of one shape (...,), a float going
/// with arrays. Returns a new (4,) float64 array, or (..., 4). Raises ValueError for
/// non-finite angles or unequal shapes.
#[pyfunction]
pub(crate) fn euler_to_scipy_quat<'py>(
    py: Python<'py>,
    yaw: &Bound<'py, PyAny>,
    pitch: &Bound<'py, PyAny>,
    roll: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let (mut shape, [y, p, r]) = angle_arrays(yaw, pitch, roll)?;
    let mut out = Vec::with_capacity(4 * y.len());
    for i in 0..y.len() {
        let [w, x, qy, z] = core_att::euler_to_quaternion(y[i], p[i], r[i]);
        out.extend([-x, -qy, -z, w]);
    }
    shape.push(4);
    nd_array(py, &shape, out)
}

/// scipy.spatial.transform.Rotation, imported when first needed (scipy is optional).
fn scipy_rotation_class<'py>(py: Python<'py>, caller: &str) -> PyResult<Bound<'py, PyAny>> {
    let module = py.import("scipy.spatial.transform").map_err(|e| {
        pyo3::exceptions::PyImportError::new_err(format!(
            "{caller} needs scipy, which gyrocal does not depend on (pip install scipy): {e}; \
             euler_to_scipy_quat gives the [x, y, z, w] quaternion without it"
        ))
    })?;
    module.getattr("Rotation")
}

/// The attitude (yaw, pitch, roll) of eq. (2) as a scipy.spatial.transform.Rotation of the
/// model's orientation in the world, body to world: rotation.as_matrix() is B^T (the
/// transpose of euler_to_matrix) and rotation.apply(v_body) gives world coordinates.
/// scipy is imported when called (it is not a dependency of gyrocal).
///
/// yaw, pitch, roll in radians: floats, or 1-D array-likes of one length N (a Rotation of N
/// rotations). Equal to Rotation.from_quat(euler_to_scipy_quat(yaw, pitch, roll)). Raises
/// ImportError without scipy, ValueError for non-finite angles or unequal shapes.
#[pyfunction]
pub(crate) fn euler_to_scipy<'py>(
    py: Python<'py>,
    yaw: &Bound<'py, PyAny>,
    pitch: &Bound<'py, PyAny>,
    roll: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let rotation = scipy_rotation_class(py, "euler_to_scipy")?;
    let q = euler_to_scipy_quat(py, yaw, pitch, roll)?;
    rotation.call_method1("from_quat", (q,))
}

/// (yaw, pitch, roll) in radians of eq. (2) from a scipy.spatial.transform.Rotation of the
/// model's orientation, body to world (as euler_to_scipy returns it): the inverse of
/// euler_to_scipy.
///
/// rotation: a scipy Rotation (one, or N). Returns a tuple of three floats for one rotation, a
/// new (N, 3) float64 array [yaw, pitch, roll] otherwise; pitch in [-pi/2, pi/2], gimbal lock
/// as in matrix_to_euler. Raises ValueError for an object without as_matrix().
#[pyfunction]
pub(crate) fn scipy_to_euler<'py>(
    py: Python<'py>,
    rotation: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let m = rotation.call_method0("as_matrix").map_err(|_| {
        value_error(format!(
            "rotation must be a scipy.spatial.transform.Rotation; got {}",
            rotation
                .get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        ))
    })?;
    // The Rotation is B^T; matrix_to_euler takes B.
    let np = py.import("numpy")?;
    let b = np.call_method1("swapaxes", (m, -1, -2))?;
    matrix_to_euler(py, &b)
}
