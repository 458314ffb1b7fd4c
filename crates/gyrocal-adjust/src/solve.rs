//! The bundle adjustment: Levenberg-Marquardt on the reduced system of the rig's parameters.

use crate::model::{PlaneParameters, PoseParameters, spot_on_screen};
use crate::{
    AdjustError, AdjustOptions, CAMERA_PARAMS, MIN_MARKERS_PER_CAMERA, Problem, SpotObservation,
};
use faer::Side;
use faer::linalg::solvers::{DenseSolveCore, Solve};
use gyrocal_core::attitude::BeamGeometry;
use gyrocal_core::calibration::{perturbed_camera, point_jacobian};
use gyrocal_core::camera::Camera;
use gyrocal_core::damping::Damping;
use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, SMatrix, Vector2, Vector3};
use rayon::prelude::*;

/// Where each of the rig's free parameters sits in the reduced system.
#[derive(Debug, Clone, PartialEq)]
struct Layout {
    cameras: usize,
    /// Offset of each marker's three coordinates; `None`: held exact.
    markers: Vec<Option<usize>>,
    /// Offset of the two screens' three parameters each.
    screens: usize,
    /// Offsets of `alpha` and `beta`; `None`: held exact.
    angles: [Option<usize>; 2],
    /// Offset of the separation.
    separation: usize,
    /// Free parameters.
    n: usize,
}

impl Layout {
    fn new(p: &Problem) -> Self {
        let mut k = CAMERA_PARAMS * p.cameras.len();
        let markers = p
            .markers
            .iter()
            .map(|m| {
                if m.covariance_mm2.iter().all(|v| *v == 0.0) {
                    None
                } else {
                    k += 3;
                    Some(k - 3)
                }
            })
            .collect();
        let screens = k;
        k += 6;
        let angles = p.beams.sigma_rad.map(|s| {
            if s > 0.0 {
                k += 1;
                Some(k - 1)
            } else {
                None
            }
        });
        let separation = k;
        k += 1;
        Layout {
            cameras: p.cameras.len(),
            markers,
            screens,
            angles,
            separation,
            n: k,
        }
    }
}

/// The current estimate.
#[derive(Debug, Clone, PartialEq)]
struct State {
    cameras: Vec<Camera>,
    markers: Vec<Vector3<f64>>,
    screens: [PlaneParameters; 2],
    geometry: BeamGeometry,
    separation: f64,
    poses: Vec<PoseParameters>,
}

impl State {
    /// Moved by `db` (the rig's free parameters) and `dp` (six per frame).
    fn moved(&self, lay: &Layout, db: &[f64], dp: &[[f64; 6]]) -> State {
        let cameras = self
            .cameras
            .iter()
            .enumerate()
            .map(|(c, cam)| {
                let mut d = [0.0; CAMERA_PARAMS];
                d.copy_from_slice(&db[CAMERA_PARAMS * c..CAMERA_PARAMS * (c + 1)]);
                perturbed_camera(cam, &d)
            })
            .collect();
        let markers = self
            .markers
            .iter()
            .zip(&lay.markers)
            .map(|(x, k)| match k {
                Some(k) => x + Vector3::new(db[*k], db[k + 1], db[k + 2]),
                None => *x,
            })
            .collect();
        let screens = [0, 1].map(|s| {
            let k = lay.screens + 3 * s;
            self.screens[s].moved(&[db[k], db[k + 1], db[k + 2]])
        });
        let angle = |i: usize| lay.angles[i].map_or(0.0, |k| db[k]);
        State {
            cameras,
            markers,
            screens,
            geometry: BeamGeometry {
                alpha: self.geometry.alpha + angle(0),
                beta: self.geometry.beta + angle(1),
            },
            separation: self.separation + db[lay.separation],
            poses: self.poses.iter().zip(dp).map(|(p, d)| p.moved(d)).collect(),
        }
    }
}

/// Steps of the numerical derivatives of a spot's position: pose (rotation, origin), screen
/// (tilt, shift), beams (angles, separation). Central differences of a smooth function that is
/// cheap to evaluate; the projections' derivatives are analytic.
const POSE_STEP: [f64; 6] = [1e-7, 1e-7, 1e-7, 1e-4, 1e-4, 1e-4];
const SCREEN_STEP: [f64; 3] = [1e-7, 1e-7, 1e-4];
const BEAM_STEP: [f64; 3] = [1e-7, 1e-7, 1e-4];

/// A spot's position and its derivatives with respect to the frame's pose (6), its screen's
/// plane (3) and the beams (`alpha`, `beta`, `h`).
fn spot_and_derivatives(
    pose: &PoseParameters,
    st: &State,
    spot: usize,
    screen: usize,
) -> Option<(Vector3<f64>, SMatrix<f64, 3, 12>)> {
    let at = |pose: &PoseParameters, plane: &PlaneParameters, g: &BeamGeometry, h: f64| {
        spot_on_screen(&pose.attitude, &pose.origin, g, h, spot, plane)
    };
    let plane = st.screens[screen];
    let x = at(pose, &plane, &st.geometry, st.separation)?;
    let mut d = SMatrix::<f64, 3, 12>::zeros();
    for k in 0..6 {
        let mut e = [0.0; 6];
        e[k] = POSE_STEP[k];
        let plus = at(&pose.moved(&e), &plane, &st.geometry, st.separation)?;
        e[k] = -POSE_STEP[k];
        let minus = at(&pose.moved(&e), &plane, &st.geometry, st.separation)?;
        d.set_column(k, &((plus - minus) / (2.0 * POSE_STEP[k])));
    }
    for k in 0..3 {
        let mut e = [0.0; 3];
        e[k] = SCREEN_STEP[k];
        let plus = at(pose, &plane.moved(&e), &st.geometry, st.separation)?;
        e[k] = -SCREEN_STEP[k];
        let minus = at(pose, &plane.moved(&e), &st.geometry, st.separation)?;
        d.set_column(6 + k, &((plus - minus) / (2.0 * SCREEN_STEP[k])));
    }
    for k in 0..3 {
        let h = BEAM_STEP[k];
        let moved = |s: f64| {
            let g = BeamGeometry {
                alpha: st.geometry.alpha + if k == 0 { s * h } else { 0.0 },
                beta: st.geometry.beta + if k == 1 { s * h } else { 0.0 },
            };
            at(
                pose,
                &plane,
                &g,
                st.separation + if k == 2 { s * h } else { 0.0 },
            )
        };
        d.set_column(9 + k, &((moved(1.0)? - moved(-1.0)?) / (2.0 * h)));
    }
    Some((x, d))
}

/// One frame's share of the normal equations: its pose block, its coupling to the rig's
/// parameters it touches (`cols`), and those parameters' own block.
#[derive(Debug, Clone)]
struct FrameSystem {
    cols: Vec<usize>,
    hpp: SMatrix<f64, 6, 6>,
    hpb: DMatrix<f64>,
    hbb: DMatrix<f64>,
    gp: SMatrix<f64, 6, 1>,
    gb: DVector<f64>,
    cost: f64,
}

/// The whitening of a 2 x 2 covariance, `L^-1` with `C = L L^T`.
fn whitening(c: &Matrix2<f64>) -> Option<Matrix2<f64>> {
    c.cholesky()?.l().try_inverse()
}

fn frame_context(p: &Problem, f: usize) -> String {
    format!("frame {} (stamp {} ns)", f, p.frames[f].stamp_ns)
}

/// Frame `f`'s system at `st`, with only the spot observations `active` says.
fn frame_system(
    p: &Problem,
    lay: &Layout,
    st: &State,
    white: &[Matrix2<f64>],
    active: &[bool],
    f: usize,
) -> Result<FrameSystem, AdjustError> {
    let frame = &p.frames[f];
    let pose = &st.poses[f];
    // The rig's columns this frame touches: its cameras, both screens, the beams.
    let mut cams: Vec<usize> = frame.spots.iter().map(|s| s.camera).collect();
    cams.sort_unstable();
    cams.dedup();
    let mut cols: Vec<usize> = Vec::with_capacity(CAMERA_PARAMS * cams.len() + 9);
    for &c in &cams {
        cols.extend(CAMERA_PARAMS * c..CAMERA_PARAMS * (c + 1));
    }
    let screen_col = cols.len();
    cols.extend(lay.screens..lay.screens + 6);
    let beam_cols: [Option<usize>; 3] = [
        lay.angles[0].map(|k| {
            cols.push(k);
            cols.len() - 1
        }),
        lay.angles[1].map(|k| {
            cols.push(k);
            cols.len() - 1
        }),
        {
            cols.push(lay.separation);
            Some(cols.len() - 1)
        },
    ];
    let k = cols.len();
    let mut j = DMatrix::<f64>::zeros(2, 6 + k);
    let mut hfull = DMatrix::<f64>::zeros(6 + k, 6 + k);
    let mut gfull = DVector::<f64>::zeros(6 + k);
    let mut cost = 0.0;
    for (o, obs) in frame.spots.iter().enumerate() {
        if !active[o] {
            continue;
        }
        let screen = frame.screens[obs.spot];
        let (x, dx) = spot_and_derivatives(pose, st, obs.spot, screen).ok_or_else(|| {
            AdjustError::Geometry {
                what: frame_context(p, f),
                message: format!("beam of spot {} parallel to its screen", obs.spot),
            }
        })?;
        let cam = &st.cameras[obs.camera];
        let pj = point_jacobian(cam, &[x.x, x.y, x.z]).map_err(|e| AdjustError::Geometry {
            what: format!("{}, camera {}", frame_context(p, f), obs.camera),
            message: e.to_string(),
        })?;
        let w = white[o];
        let r = w * (pj.pixel - obs.pixel);
        cost += r.norm_squared();
        j.fill(0.0);
        let dpix = w * pj.world * dx;
        for c in 0..6 {
            j[(0, c)] = dpix[(0, c)];
            j[(1, c)] = dpix[(1, c)];
        }
        let cam_col = 6 + CAMERA_PARAMS * cams.binary_search(&obs.camera).unwrap_or(0);
        for q in 0..CAMERA_PARAMS {
            let raw = Vector2::new(pj.rows[0][q], pj.rows[1][q]);
            let wr = w * raw;
            j[(0, cam_col + q)] = wr.x;
            j[(1, cam_col + q)] = wr.y;
        }
        for q in 0..3 {
            let c = 6 + screen_col + 3 * screen + q;
            j[(0, c)] = dpix[(0, 6 + q)];
            j[(1, c)] = dpix[(1, 6 + q)];
        }
        for (q, bc) in beam_cols.iter().enumerate() {
            if let Some(bc) = bc {
                j[(0, 6 + bc)] = dpix[(0, 9 + q)];
                j[(1, 6 + bc)] = dpix[(1, 9 + q)];
            }
        }
        hfull.gemm_tr(1.0, &j, &j, 1.0);
        gfull.gemv_tr(1.0, &j, &r, 1.0);
    }
    Ok(FrameSystem {
        hpp: hfull.fixed_view::<6, 6>(0, 0).into_owned(),
        hpb: hfull.view((0, 6), (6, k)).into_owned(),
        hbb: hfull.view((6, 6), (k, k)).into_owned(),
        gp: gfull.fixed_rows::<6>(0).into_owned(),
        gb: gfull.rows(6, k).into_owned(),
        cols,
        cost,
    })
}

/// The rig's own rows (marker pixels and priors), by kind: their normal matrices, gradient and
/// cost.
struct RigSystem {
    /// `(kind, H_g)` of the marker pixels, the survey, the beam angles and the screens.
    blocks: Vec<(&'static str, DMatrix<f64>)>,
    g: DVector<f64>,
    cost: f64,
    /// Per camera, marker pixels' squared residuals (px^2) and count.
    marker_sse: Vec<(f64, usize)>,
    /// Per marker, squared pixel residuals (px^2) and count.
    per_marker: Vec<(f64, usize)>,
}

struct Priors {
    /// Per marker, `L^-1` of its survey covariance (free markers only).
    marker_white: Vec<Option<Matrix3<f64>>>,
}

fn rig_system(
    p: &Problem,
    lay: &Layout,
    st: &State,
    priors: &Priors,
) -> Result<RigSystem, AdjustError> {
    let n = lay.n;
    let mut h_pix = DMatrix::<f64>::zeros(n, n);
    let mut h_sur = DMatrix::<f64>::zeros(n, n);
    let mut h_beam = DMatrix::<f64>::zeros(n, n);
    let mut h_scr = DMatrix::<f64>::zeros(n, n);
    let mut g = DVector::<f64>::zeros(n);
    let mut cost = 0.0;
    let mut marker_sse = vec![(0.0, 0usize); lay.cameras];
    let mut per_marker = vec![(0.0, 0usize); p.markers.len()];
    for obs in &p.marker_observations {
        let x = st.markers[obs.marker];
        let pj = point_jacobian(&st.cameras[obs.camera], &[x.x, x.y, x.z]).map_err(|e| {
            AdjustError::Geometry {
                what: format!(
                    "marker {} in camera {}",
                    p.markers[obs.marker].id, obs.camera
                ),
                message: e.to_string(),
            }
        })?;
        let raw = pj.pixel - obs.pixel;
        marker_sse[obs.camera].0 += raw.norm_squared();
        marker_sse[obs.camera].1 += 1;
        per_marker[obs.marker].0 += raw.norm_squared();
        per_marker[obs.marker].1 += 1;
        let r = raw / obs.sigma_px;
        cost += r.norm_squared();
        // Sparse row: the camera's 11 columns and the marker's 3.
        let mut idx: Vec<usize> =
            (CAMERA_PARAMS * obs.camera..CAMERA_PARAMS * (obs.camera + 1)).collect();
        let mut rows = [[0.0; CAMERA_PARAMS + 3]; 2];
        for a in 0..2 {
            rows[a][..CAMERA_PARAMS].copy_from_slice(&pj.rows[a]);
            for b in 0..3 {
                rows[a][CAMERA_PARAMS + b] = pj.world[(a, b)];
            }
        }
        let width = if let Some(k) = lay.markers[obs.marker] {
            idx.extend(k..k + 3);
            CAMERA_PARAMS + 3
        } else {
            CAMERA_PARAMS
        };
        for a in 0..2 {
            let ra = [r.x, r.y][a];
            for u in 0..width {
                let ju = rows[a][u] / obs.sigma_px;
                g[idx[u]] += ju * ra;
                for v in 0..width {
                    h_pix[(idx[u], idx[v])] += ju * rows[a][v] / obs.sigma_px;
                }
            }
        }
    }
    for (m, prior) in p.markers.iter().enumerate() {
        let (Some(k), Some(w)) = (lay.markers[m], priors.marker_white[m]) else {
            continue;
        };
        let r = w * (st.markers[m] - prior.world_mm);
        cost += r.norm_squared();
        let h = w.transpose() * w;
        let gm = w.transpose() * r;
        for a in 0..3 {
            g[k + a] += gm[a];
            for b in 0..3 {
                h_sur[(k + a, k + b)] += h[(a, b)];
            }
        }
    }
    let measured = [p.beams.geometry.alpha, p.beams.geometry.beta];
    let current = [st.geometry.alpha, st.geometry.beta];
    for i in 0..2 {
        if let Some(k) = lay.angles[i] {
            let s = p.beams.sigma_rad[i];
            let r = (current[i] - measured[i]) / s;
            cost += r * r;
            g[k] += r / s;
            h_beam[(k, k)] += 1.0 / (s * s);
        }
    }
    // The screens' weak priors: offset along the rig file's normal, tilt away from it.
    for s in 0..2 {
        let prior = &p.screens[s];
        let nominal = PlaneParameters::through(&prior.point, &prior.normal);
        let (u, v) = nominal.axes();
        let resid = |pl: &PlaneParameters| -> [f64; 3] {
            [
                pl.normal.dot(&u) / prior.tilt_sigma_rad,
                pl.normal.dot(&v) / prior.tilt_sigma_rad,
                (pl.offset - nominal.offset) / prior.offset_sigma_mm,
            ]
        };
        let here = st.screens[s];
        let r = resid(&here);
        cost += r.iter().map(|x| x * x).sum::<f64>();
        let mut jac = Matrix3::<f64>::zeros();
        for q in 0..3 {
            let mut e = [0.0; 3];
            e[q] = SCREEN_STEP[q];
            let plus = resid(&here.moved(&e));
            e[q] = -SCREEN_STEP[q];
            let minus = resid(&here.moved(&e));
            for a in 0..3 {
                jac[(a, q)] = (plus[a] - minus[a]) / (2.0 * SCREEN_STEP[q]);
            }
        }
        let k = lay.screens + 3 * s;
        let h = jac.transpose() * jac;
        let gs = jac.transpose() * Vector3::from(r);
        for a in 0..3 {
            g[k + a] += gs[a];
            for b in 0..3 {
                h_scr[(k + a, k + b)] += h[(a, b)];
            }
        }
    }
    Ok(RigSystem {
        blocks: vec![
            (SHARE_NAMES[0], h_pix),
            (SHARE_NAMES[1], h_sur),
            (SHARE_NAMES[2], h_beam),
            (SHARE_NAMES[3], h_scr),
        ],
        g,
        cost,
        marker_sse,
        per_marker,
    })
}

/// The kinds of observation whose shares of the rig's covariance are kept apart.
pub const SHARE_NAMES: [&str; 5] = [
    "marker pixels",
    "marker survey",
    "beam angles",
    "screen planes",
    "spot pixels",
];

/// One kind of observation's share of the rig's covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct Share {
    /// The kind ([`SHARE_NAMES`]).
    pub name: &'static str,
    /// Its share, `H^-1 H_g H^-1` over the rig's free parameters.
    pub covariance: DMatrix<f64>,
}

/// A camera's residuals after the adjustment.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CameraResiduals {
    /// Marker observations.
    pub markers: usize,
    /// Their RMS residual per coordinate (px).
    pub marker_rms_px: f64,
    /// Spot observations used.
    pub spots: usize,
    /// Their RMS residual per coordinate (px).
    pub spot_rms_px: f64,
    /// Their chi-square per coordinate with the spots' own covariances (1 expected).
    pub spot_chi2_per_coordinate: f64,
}

/// A marker's residuals after the adjustment.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MarkerResiduals {
    /// The marker's id.
    pub id: u32,
    /// Adjusted minus surveyed position (mm).
    pub moved_mm: [f64; 3],
    /// The survey residual's chi-square with its own covariance (`S - P`, survey minus
    /// adjusted, over the directions the images determine: one camera's view leaves the depth
    /// along its ray to the survey); `None` for a marker held exact or one the images do not
    /// determine apart from its survey.
    pub survey_chi2: Option<f64>,
    /// Its degrees of freedom (0 to 3).
    pub survey_dof: usize,
    /// Its pixel residuals' RMS per coordinate over the cameras that see it (px).
    pub pixel_rms_px: f64,
    /// Cameras that see it.
    pub views: usize,
    /// The images disagree with the survey (`survey_chi2` beyond [`SURVEY_CHI2_LIMIT`]).
    pub disagrees: bool,
}

/// Chi-square (1, 2 and 3 degrees of freedom) beyond which a marker's survey is said to
/// disagree with the images: p = 1e-4, a false alarm in one rig of a hundred with a hundred
/// markers.
pub const SURVEY_CHI2_LIMIT: [f64; 3] = [15.14, 18.42, 21.11];

/// A survey residual `r`'s chi-square and degrees of freedom, with `S - P` its covariance
/// (survey `S`, adjusted `P`), over the directions where the images add to the survey.
fn survey_test(s: &Matrix3<f64>, p: &Matrix3<f64>, r: &Vector3<f64>) -> Option<(f64, usize)> {
    let e = (s - p).symmetric_eigen();
    let floor = 1e-3 * s.trace();
    let mut chi2 = 0.0;
    let mut dof = 0;
    for k in 0..3 {
        let l = e.eigenvalues[k];
        if l > floor {
            chi2 += e.eigenvectors.column(k).dot(r).powi(2) / l;
            dof += 1;
        }
    }
    (dof > 0).then_some((chi2, dof))
}

/// The adjusted rig.
#[derive(Debug, Clone)]
pub struct Adjustment {
    /// The cameras.
    pub cameras: Vec<Camera>,
    /// The markers' positions (mm).
    pub markers: Vec<Vector3<f64>>,
    /// The screens' planes.
    pub screens: [PlaneParameters; 2],
    /// The beams' angles.
    pub geometry: BeamGeometry,
    /// The beams' separation (mm).
    pub separation_mm: f64,
    /// Each frame's pose: world-to-body rotation and origin (mm).
    pub poses: Vec<(Matrix3<f64>, Vector3<f64>)>,
    /// Covariance of the rig's free parameters (see the offset methods).
    pub covariance: DMatrix<f64>,
    /// Its shares by kind of observation ([`SHARE_NAMES`]); they sum to `covariance`.
    pub shares: Vec<Share>,
    /// Residuals per camera.
    pub camera_residuals: Vec<CameraResiduals>,
    /// Residuals per marker.
    pub marker_residuals: Vec<MarkerResiduals>,
    /// Spot observations left out as outliers.
    pub outliers: usize,
    /// Final cost (sum of squared normalised residuals, priors included).
    pub cost: f64,
    /// Observations (coordinates, priors included) minus free parameters.
    pub degrees_of_freedom: usize,
    /// Levenberg-Marquardt iterations.
    pub iterations: usize,
    layout: Layout,
}

impl Adjustment {
    /// Offset of camera `c`'s 11 parameters in [`Adjustment::covariance`].
    pub fn camera_offset(&self, c: usize) -> usize {
        CAMERA_PARAMS * c
    }
    /// Offset of marker `m`'s coordinates; `None` for a marker held exact.
    pub fn marker_offset(&self, m: usize) -> Option<usize> {
        self.layout.markers[m]
    }
    /// Offsets of the beams' `alpha` and `beta`; `None` for an angle held exact.
    pub fn angle_offsets(&self) -> [Option<usize>; 2] {
        self.layout.angles
    }
    /// Offset of the screens' parameters (tilt `a`, `b`, shift `c` of screen 1, then of 2).
    pub fn screen_offset(&self) -> usize {
        self.layout.screens
    }
    /// Offset of the beams' separation.
    pub fn separation_offset(&self) -> usize {
        self.layout.separation
    }
    /// The covariance of the rig's parameters `rows` (offsets into it), from `m`.
    pub fn block(m: &DMatrix<f64>, rows: &[usize]) -> DMatrix<f64> {
        DMatrix::from_fn(rows.len(), rows.len(), |a, b| m[(rows[a], rows[b])])
    }
}

fn validate(p: &Problem) -> Result<Priors, AdjustError> {
    let invalid = |what: String, message: &str| AdjustError::Invalid {
        what,
        message: message.into(),
    };
    if p.frames.is_empty() {
        return Err(AdjustError::NoFrames);
    }
    let mut seen = vec![0usize; p.cameras.len()];
    for o in &p.marker_observations {
        if o.camera >= p.cameras.len() || o.marker >= p.markers.len() {
            return Err(invalid(
                format!(
                    "marker observation of marker {} in camera {}",
                    o.marker, o.camera
                ),
                "names no camera or marker of the problem",
            ));
        }
        if !(o.sigma_px.is_finite() && o.sigma_px > 0.0) {
            return Err(invalid(
                format!(
                    "marker {} in camera {}: sigma_px",
                    p.markers[o.marker].id, o.camera
                ),
                "must be positive and finite",
            ));
        }
        if !o.pixel.iter().all(|v| v.is_finite()) {
            return Err(invalid(
                format!(
                    "marker {} in camera {}: pixel",
                    p.markers[o.marker].id, o.camera
                ),
                "not finite",
            ));
        }
        seen[o.camera] += 1;
    }
    for (c, &n) in seen.iter().enumerate() {
        if n < MIN_MARKERS_PER_CAMERA {
            return Err(AdjustError::TooFewMarkers {
                camera: c,
                seen: n,
                needed: MIN_MARKERS_PER_CAMERA,
            });
        }
    }
    let mut marker_white = Vec::with_capacity(p.markers.len());
    for m in &p.markers {
        if !m
            .world_mm
            .iter()
            .chain(m.covariance_mm2.iter())
            .all(|v| v.is_finite())
        {
            return Err(invalid(
                format!("marker {}", m.id),
                "position or covariance not finite",
            ));
        }
        if m.covariance_mm2.iter().all(|v| *v == 0.0) {
            marker_white.push(None);
            continue;
        }
        let w = m
            .covariance_mm2
            .cholesky()
            .and_then(|c| c.l().try_inverse())
            .ok_or_else(|| {
                invalid(
                    format!("marker {}: covariance_mm2", m.id),
                    "not positive definite",
                )
            })?;
        marker_white.push(Some(w));
    }
    for (i, s) in p.beams.sigma_rad.iter().enumerate() {
        if !(s.is_finite() && *s >= 0.0) {
            return Err(invalid(
                format!("beams.{}_sigma_rad", ["alpha", "beta"][i]),
                "must be zero or positive and finite",
            ));
        }
    }
    for (s, sc) in p.screens.iter().enumerate() {
        if !(sc.offset_sigma_mm > 0.0 && sc.tilt_sigma_rad > 0.0) {
            return Err(invalid(
                format!("screen{}", s + 1),
                "the plane's prior standard deviations must be positive",
            ));
        }
    }
    for (f, fr) in p.frames.iter().enumerate() {
        for o in &fr.spots {
            if o.camera >= p.cameras.len() || o.spot >= 4 {
                return Err(invalid(
                    frame_context(p, f),
                    "a spot observation names no camera or spot of the problem",
                ));
            }
        }
    }
    Ok(Priors { marker_white })
}

/// Solves `m x = rhs` and inverts `m` by its Cholesky factorisation.
fn cholesky(m: &DMatrix<f64>) -> Result<faer::linalg::solvers::Llt<f64>, AdjustError> {
    let fm = faer::Mat::<f64>::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)]);
    fm.llt(Side::Lower)
        .map_err(|e| AdjustError::Singular(format!("{e:?}")))
}

fn to_faer(v: &DVector<f64>) -> faer::Mat<f64> {
    faer::Mat::<f64>::from_fn(v.len(), 1, |i, _| v[i])
}

/// The reduced system at `st` with damping `lambda`: its matrix, right-hand side, and each
/// frame's pose elimination for the back-substitution.
struct Reduced {
    s: DMatrix<f64>,
    rhs: DVector<f64>,
    /// Per frame: damped `H_pp^-1`.
    hpp_inv: Vec<SMatrix<f64, 6, 6>>,
}

fn reduce(
    lay: &Layout,
    rig: &RigSystem,
    frames: &[FrameSystem],
    lambda: f64,
) -> Result<Reduced, AdjustError> {
    let n = lay.n;
    let mut s = DMatrix::<f64>::zeros(n, n);
    for (_, b) in &rig.blocks {
        s += b;
    }
    let mut rhs = rig.g.clone();
    // The border's Marquardt damping, on the diagonal of the full (unreduced) normal matrix.
    let mut diag = s.diagonal();
    for fs in frames {
        for (a, &ca) in fs.cols.iter().enumerate() {
            diag[ca] += fs.hbb[(a, a)];
        }
    }
    let mut hpp_inv = Vec::with_capacity(frames.len());
    for (f, fs) in frames.iter().enumerate() {
        let mut hpp = fs.hpp;
        for i in 0..6 {
            hpp[(i, i)] *= 1.0 + lambda;
        }
        let inv = hpp.try_inverse().ok_or_else(|| {
            AdjustError::Singular(format!("the pose of frame {f} is not determined"))
        })?;
        let t = inv * &fs.hpb; // 6 x k
        let local = &fs.hbb - fs.hpb.transpose() * &t;
        let lr = &fs.gb - t.transpose() * fs.gp;
        for (a, &ca) in fs.cols.iter().enumerate() {
            rhs[ca] += lr[a];
            for (b, &cb) in fs.cols.iter().enumerate() {
                s[(ca, cb)] += local[(a, b)];
            }
        }
        hpp_inv.push(inv);
    }
    for i in 0..n {
        s[(i, i)] += lambda * diag[i].max(1e-12);
    }
    Ok(Reduced { s, rhs, hpp_inv })
}

fn systems(
    p: &Problem,
    lay: &Layout,
    st: &State,
    white: &[Vec<Matrix2<f64>>],
    active: &[Vec<bool>],
) -> Result<Vec<FrameSystem>, AdjustError> {
    (0..p.frames.len())
        .into_par_iter()
        .map(|f| frame_system(p, lay, st, &white[f], &active[f], f))
        .collect()
}

/// Where spot observation `obs` of frame `f` falls in its camera at `st`; `None` when its
/// beam is parallel to its screen or the spot is behind the camera.
fn predicted_pixel(
    p: &Problem,
    st: &State,
    f: usize,
    obs: &SpotObservation,
) -> Option<Vector2<f64>> {
    let pose = &st.poses[f];
    let plane = &st.screens[p.frames[f].screens[obs.spot]];
    spot_on_screen(
        &pose.attitude,
        &pose.origin,
        &st.geometry,
        st.separation,
        obs.spot,
        plane,
    )
    .and_then(|x| st.cameras[obs.camera].project(&x).ok())
}

/// The cost at `st` alone, without the derivatives: what a trial step needs. A spot the state
/// cannot place fails the step, as in [`frame_system`].
fn total_cost(
    p: &Problem,
    lay: &Layout,
    st: &State,
    priors: &Priors,
    white: &[Vec<Matrix2<f64>>],
    active: &[Vec<bool>],
) -> Result<f64, AdjustError> {
    let spots: Result<Vec<f64>, AdjustError> = (0..p.frames.len())
        .into_par_iter()
        .map(|f| {
            let mut cost = 0.0;
            for (o, obs) in p.frames[f].spots.iter().enumerate() {
                if !active[f][o] {
                    continue;
                }
                let px = predicted_pixel(p, st, f, obs).ok_or_else(|| AdjustError::Geometry {
                    what: format!("{}, camera {}", frame_context(p, f), obs.camera),
                    message: format!("spot {} cannot be placed", obs.spot),
                })?;
                cost += (white[f][o] * (px - obs.pixel)).norm_squared();
            }
            Ok(cost)
        })
        .collect();
    Ok(rig_system(p, lay, st, priors)?.cost + spots?.iter().sum::<f64>())
}

/// Levenberg-Marquardt from `st`; returns the solution and the iterations taken.
fn minimise(
    p: &Problem,
    lay: &Layout,
    mut st: State,
    priors: &Priors,
    white: &[Vec<Matrix2<f64>>],
    active: &[Vec<bool>],
    options: &AdjustOptions,
) -> Result<(State, usize), AdjustError> {
    // Gentler than the small solvers' tenfold steps: each trial here costs a factorisation of
    // the reduced system.
    let mut damping = Damping {
        raise: 4.0,
        ease: 1.0 / 3.0,
        ceiling: 1e12,
        ..Damping::new(1e-4, 1e-12)
    };
    let mut cost = total_cost(p, lay, &st, priors, white, active)?;
    let mut iterations = 0;
    while iterations < options.max_iterations {
        iterations += 1;
        let rig = rig_system(p, lay, &st, priors)?;
        let frames = systems(p, lay, &st, white, active)?;
        let accepted = damping.step(|lambda| {
            let red = reduce(lay, &rig, &frames, lambda)?;
            let llt = cholesky(&red.s)?;
            let db = llt.solve(to_faer(&red.rhs));
            let db: Vec<f64> = (0..lay.n).map(|i| -db[(i, 0)]).collect();
            let dp: Vec<[f64; 6]> = frames
                .iter()
                .zip(&red.hpp_inv)
                .map(|(fs, inv)| {
                    let mut v = fs.gp;
                    for (a, &ca) in fs.cols.iter().enumerate() {
                        for i in 0..6 {
                            v[i] += fs.hpb[(i, a)] * db[ca];
                        }
                    }
                    let d = -(inv * v);
                    [d[0], d[1], d[2], d[3], d[4], d[5]]
                })
                .collect();
            let trial = st.moved(lay, &db, &dp);
            // A step that sends a point behind a camera is too long: damp it.
            Ok(match total_cost(p, lay, &trial, priors, white, active) {
                Ok(c) if c.is_finite() && c <= cost => Some((trial, c)),
                _ => None,
            })
        })?;
        let Some((trial, c)) = accepted else {
            break;
        };
        let drop = (cost - c) / cost.max(1e-300);
        st = trial;
        cost = c;
        if drop <= options.tolerance {
            break;
        }
    }
    Ok((st, iterations))
}

/// The rig's bundle adjustment (see the crate's documentation).
pub fn adjust(p: &Problem, options: &AdjustOptions) -> Result<Adjustment, AdjustError> {
    let priors = validate(p)?;
    let lay = Layout::new(p);
    let mut white: Vec<Vec<Matrix2<f64>>> = Vec::with_capacity(p.frames.len());
    for (f, fr) in p.frames.iter().enumerate() {
        white.push(Vec::with_capacity(fr.spots.len()));
        for o in &fr.spots {
            white[f].push(
                whitening(&o.covariance).ok_or_else(|| AdjustError::Invalid {
                    what: format!(
                        "{}, camera {}, spot {}",
                        frame_context(p, f),
                        o.camera,
                        o.spot
                    ),
                    message: "its covariance is not positive definite".into(),
                })?,
            );
        }
    }
    let start = State {
        cameras: p.cameras.clone(),
        markers: p.markers.iter().map(|m| m.world_mm).collect(),
        screens: p
            .screens
            .map(|s| PlaneParameters::through(&s.point, &s.normal)),
        geometry: p.beams.geometry,
        separation: p.beams.separation_mm,
        poses: p
            .frames
            .iter()
            .map(|f| PoseParameters {
                attitude: f.attitude,
                origin: f.origin,
            })
            .collect(),
    };
    let mut active: Vec<Vec<bool>> = p.frames.iter().map(|f| vec![true; f.spots.len()]).collect();
    let (mut st, mut iterations) = minimise(p, &lay, start, &priors, &white, &active, options)?;
    // Leave out the spot observations the solution cannot explain, and solve again.
    let mut outliers = 0;
    for (f, fr) in p.frames.iter().enumerate() {
        for (o, obs) in fr.spots.iter().enumerate() {
            let chi2 = predicted_pixel(p, &st, f, obs).map_or(f64::INFINITY, |px| {
                (white[f][o] * (px - obs.pixel)).norm_squared()
            });
            if chi2 > options.outlier_chi2 {
                active[f][o] = false;
                outliers += 1;
            }
        }
    }
    if outliers > 0 {
        let (again, more) = minimise(p, &lay, st, &priors, &white, &active, options)?;
        st = again;
        iterations += more;
    }
    // The covariance, undamped, and its shares.
    let rig = rig_system(p, &lay, &st, &priors)?;
    let frames = systems(p, &lay, &st, &white, &active)?;
    let red = reduce(&lay, &rig, &frames, 0.0)?;
    let inv = cholesky(&red.s)?.inverse();
    let covariance = DMatrix::from_fn(lay.n, lay.n, |i, j| 0.5 * (inv[(i, j)] + inv[(j, i)]));
    let mut shares = Vec::new();
    let mut rest = covariance.clone();
    for (name, h) in &rig.blocks {
        let c = &covariance * h * &covariance;
        rest -= &c;
        shares.push(Share {
            name,
            covariance: c,
        });
    }
    shares.push(Share {
        name: SHARE_NAMES[4],
        covariance: rest,
    });
    // Residuals per camera.
    let mut spot_sse = vec![(0.0, 0.0, 0usize); lay.cameras];
    for (f, fr) in p.frames.iter().enumerate() {
        for (o, obs) in fr.spots.iter().enumerate() {
            if active[f][o]
                && let Some(px) = predicted_pixel(p, &st, f, obs)
            {
                let r = px - obs.pixel;
                let e = &mut spot_sse[obs.camera];
                e.0 += r.norm_squared();
                e.1 += (white[f][o] * r).norm_squared();
                e.2 += 1;
            }
        }
    }
    let rms = |sse: f64, n: usize| {
        if n > 0 {
            (sse / (2 * n) as f64).sqrt()
        } else {
            f64::NAN
        }
    };
    let camera_residuals = (0..lay.cameras)
        .map(|c| CameraResiduals {
            markers: rig.marker_sse[c].1,
            marker_rms_px: rms(rig.marker_sse[c].0, rig.marker_sse[c].1),
            spots: spot_sse[c].2,
            spot_rms_px: rms(spot_sse[c].0, spot_sse[c].2),
            spot_chi2_per_coordinate: if spot_sse[c].2 > 0 {
                spot_sse[c].1 / (2 * spot_sse[c].2) as f64
            } else {
                f64::NAN
            },
        })
        .collect();
    let marker_residuals = p
        .markers
        .iter()
        .enumerate()
        .map(|(m, prior)| {
            let moved = st.markers[m] - prior.world_mm;
            let survey = lay.markers[m].and_then(|k| {
                let cp = Matrix3::from_fn(|a, b| covariance[(k + a, k + b)]);
                survey_test(&prior.covariance_mm2, &cp, &moved)
            });
            let (sse, views) = rig.per_marker[m];
            MarkerResiduals {
                id: prior.id,
                moved_mm: [moved.x, moved.y, moved.z],
                survey_chi2: survey.map(|t| t.0),
                survey_dof: survey.map_or(0, |t| t.1),
                pixel_rms_px: rms(sse, views),
                views,
                disagrees: survey.is_some_and(|(c, dof)| c > SURVEY_CHI2_LIMIT[dof - 1]),
            }
        })
        .collect();
    let observations = 2 * p.marker_observations.len()
        + 2 * active.iter().flatten().filter(|a| **a).count()
        + 3 * lay.markers.iter().flatten().count()
        + lay.angles.iter().flatten().count()
        + 6;
    let cost = rig.cost + frames.iter().map(|f| f.cost).sum::<f64>();
    Ok(Adjustment {
        cameras: st.cameras,
        markers: st.markers,
        screens: st.screens,
        geometry: st.geometry,
        separation_mm: st.separation,
        poses: st.poses.iter().map(|p| (p.attitude, p.origin)).collect(),
        covariance,
        shares,
        camera_residuals,
        marker_residuals,
        outliers,
        cost,
        degrees_of_freedom: observations.saturating_sub(lay.n + 6 * p.frames.len()),
        iterations,
        layout: lay,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{BeamPrior, Frame, MarkerObservation, MarkerPrior, ScreenPrior};
    use gyrocal_core::camera::Sensor;

    /// A camera at 4 m looking along -x at screen 1, markers on a grid of it, one frame.
    fn problem(markers: usize) -> Problem {
        let sensor = Sensor {
            ncx: 1280.0,
            nfx: 1280.0,
            dx: 0.012,
            dy: 0.012,
            width: 1280,
            height: 1024,
        };
        let camera = Camera {
            sensor,
            f: 12.0,
            kappa1: 0.0,
            cx: 640.0,
            cy: 512.0,
            sx: 1.0,
            rotation: gyrocal_core::rotation::look_at(
                &Vector3::new(500.0, 0.0, 0.0),
                &Vector3::new(-3500.0, 0.0, 0.0),
                &Vector3::z(),
            ),
            translation: Vector3::zeros(),
        };
        let mut camera = camera;
        camera.translation = -(camera.rotation * Vector3::new(500.0, 0.0, 0.0));
        let priors: Vec<MarkerPrior> = (0..markers)
            .map(|k| MarkerPrior {
                id: k as u32,
                world_mm: Vector3::new(
                    -3500.0,
                    -1000.0 + 500.0 * (k % 5) as f64,
                    -500.0 + 500.0 * (k / 5) as f64,
                ),
                covariance_mm2: Matrix3::identity() * 0.01,
            })
            .collect();
        let obs = priors
            .iter()
            .enumerate()
            .map(|(m, p)| MarkerObservation {
                camera: 0,
                marker: m,
                pixel: camera.project(&p.world_mm).unwrap(),
                sigma_px: 0.02,
            })
            .collect();
        Problem {
            cameras: vec![camera],
            markers: priors,
            marker_observations: obs,
            screens: [
                ScreenPrior {
                    point: Vector3::new(-3500.0, 0.0, 0.0),
                    normal: Vector3::x(),
                    offset_sigma_mm: 100.0,
                    tilt_sigma_rad: 0.1,
                },
                ScreenPrior {
                    point: Vector3::new(3500.0, 0.0, 0.0),
                    normal: -Vector3::x(),
                    offset_sigma_mm: 100.0,
                    tilt_sigma_rad: 0.1,
                },
            ],
            beams: BeamPrior {
                geometry: BeamGeometry::paper(),
                sigma_rad: [1e-5, 1e-5],
                separation_mm: 20.0,
            },
            frames: vec![Frame {
                stamp_ns: 0,
                attitude: Matrix3::identity(),
                origin: Vector3::zeros(),
                screens: [0, 1, 0, 1],
                spots: Vec::new(),
            }],
        }
    }

    #[test]
    fn too_few_markers_and_bad_priors_are_named() {
        let e = adjust(&problem(4), &AdjustOptions::default()).unwrap_err();
        assert_eq!(
            e,
            AdjustError::TooFewMarkers {
                camera: 0,
                seen: 4,
                needed: MIN_MARKERS_PER_CAMERA
            }
        );
        assert!(e.to_string().contains("--no-self-calibration"), "{e}");
        let mut p = problem(10);
        p.markers[3].covariance_mm2 = Matrix3::new(1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        let e = adjust(&p, &AdjustOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("marker 3: covariance_mm2") && e.contains("positive definite"),
            "{e}"
        );
        let mut p = problem(10);
        p.beams.sigma_rad[1] = -1.0;
        let e = adjust(&p, &AdjustOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("beams.beta_sigma_rad"), "{e}");
        let mut p = problem(10);
        p.marker_observations[0].sigma_px = f64::NAN;
        let e = adjust(&p, &AdjustOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("sigma_px"), "{e}");
        let mut p = problem(10);
        p.frames.clear();
        assert_eq!(
            adjust(&p, &AdjustOptions::default()).unwrap_err(),
            AdjustError::NoFrames
        );
    }

    #[test]
    fn a_survey_residual_is_tested_only_where_the_images_add_to_the_survey() {
        let s = Matrix3::identity() * 0.09;
        // The images fix x and y; z is the survey's alone.
        let p = Matrix3::from_diagonal(&Vector3::new(0.03, 0.03, 0.09));
        let (chi2, dof) = survey_test(&s, &p, &Vector3::new(0.3, 0.0, 7.0)).unwrap();
        assert_eq!(dof, 2);
        assert!((chi2 - 0.09 / 0.06).abs() < 1e-12, "{chi2}");
        assert!(survey_test(&s, &s, &Vector3::new(1.0, 1.0, 1.0)).is_none());
    }

    #[test]
    fn a_plane_moved_by_its_shift_keeps_its_normal() {
        let p = PlaneParameters::through(&Vector3::new(-3000.0, 0.0, 0.0), &Vector3::x());
        let q = p.moved(&[0.0, 0.0, 2.0]);
        assert_eq!(q.normal, p.normal);
        assert!((q.offset - p.offset - 2.0).abs() < 1e-12);
        let (u, v) = p.axes();
        assert!(u.dot(&p.normal).abs() < 1e-15 && v.dot(&p.normal).abs() < 1e-15);
        assert!(u.dot(&v).abs() < 1e-15);
    }
}
