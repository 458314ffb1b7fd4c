//! Spot association: from the spots each camera detected in one frame to the four spots
//! `[A1, A2, B1, B2]` in space and the model's pose.
//!
//! A camera sees blobs, not beams: which blob is which spot follows from geometry, in three
//! steps.
//!
//! 1. **The same spot in two cameras** (stereo, per screen). Every blob of one camera that
//!    watches a screen is triangulated with every blob of the other. A pair is the same spot
//!    only if the two rays meet (the fit's chi-square, one degree of freedom for two cameras, is
//!    the epipolar distance in units of the centroids' noise), on the screen's plane (within
//!    `max_plane_distance_mm`) and within the screen's extent (plus `edge_margin_mm`). With
//!    both cameras nearly on the same epipolar plane, two spots may meet the first test either
//!    way round; the wrong pairing then meets in front of or behind the screen, which the
//!    second test catches. Exactly one way of pairing the blobs must survive. A blob seen by
//!    one camera only (the model may hide a spot from one of the two) is placed on the screen's
//!    plane from that camera, when that is the only reading left ([`SpotSource::mono`]); its
//!    covariance along the screen's normal is the screen's flatness, `flatness_mm`.
//! 2. **Which spot on one screen goes with which on the other** (the beams). The two ways of
//!    joining screen 1's spots to screen 2's give two pairs of lines: the right one meets the
//!    beams' angle `alpha - beta` (10 deg in the paper), the wrong one gives two nearly parallel
//!    lines. Both are fitted by the optimal attitude estimator; exactly one must pass its
//!    chi-square test.
//! 3. **Which line is beam A** (the labels). Swapping A and B maps one valid attitude onto
//!    another, the half turn about the beams' bisector (see
//!    [`crate::attitude::AttitudeOptions::max_chi2`]); no measurement in the frame tells them
//!    apart. The two differ in the sign of the body's `z_d` axis: a hanging model is upright
//!    (`z_d` has a positive world-z component), so the upright labelling is taken when
//!    `|z_d . z_w| >= min_upright`. Closer to a quarter turn than that, the labelling nearer to
//!    the previous frame's attitude is taken (continuity), and without a previous frame the
//!    frame is ambiguous.
//!
//! A frame with a spot missing, more than one reading, or an extra blob that might be a spot is
//! an error that says which and where; nothing is guessed. Blobs left over once both spots of a
//! screen are paired by its two cameras cannot be spots (a screen has two): they are stray light
//! (a lens ghost, a reflection, a lamp), set aside and counted
//! ([`AssociatedFrame::stray_blobs`]). Everything works on borrowed slices and fixed-size
//! matrices: no heap allocation.

use crate::attitude::{AttitudeError, AttitudeOptions, Pose, SpotFrame, estimate_pose};
use crate::camera::Camera;
use crate::math::{abs, cos, sin, sq};
use crate::rotation::log_so3;
use crate::triangulation::{
    Observation, Plane, Triangulated, TriangulationError, TriangulationOptions, triangulate_optimal,
};
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// Most blobs per camera and frame that association considers; more is an error.
pub const MAX_VIEW_SPOTS: usize = 8;
/// Most cameras per screen.
pub const MAX_SCREEN_VIEWS: usize = 2;
const MAX_CANDIDATES: usize = MAX_VIEW_SPOTS * MAX_VIEW_SPOTS;

/// A blob detected in an image: its centroid and the centroid's covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelSpot {
    /// Centroid (px).
    pub pixel: Vector2<f64>,
    /// Its covariance (px^2).
    pub covariance: Matrix2<f64>,
}

impl PixelSpot {
    /// An empty value to fill buffers with.
    pub const EMPTY: PixelSpot = PixelSpot {
        pixel: Vector2::new(0.0, 0.0),
        covariance: Matrix2::new(0.0, 0.0, 0.0, 0.0),
    };
}

impl From<&crate::spot::Spot> for PixelSpot {
    fn from(s: &crate::spot::Spot) -> Self {
        PixelSpot {
            pixel: s.centroid,
            covariance: s.covariance,
        }
    }
}

/// One camera's blobs in one frame.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// The calibrated camera.
    pub camera: &'a Camera,
    /// The blobs it detected on its screen.
    pub spots: &'a [PixelSpot],
}

/// A flat rectangular screen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScreenGeometry {
    /// Centre of the surface (mm).
    pub centre: Vector3<f64>,
    /// Unit normal.
    pub normal: Vector3<f64>,
    /// Unit horizontal axis of the surface.
    pub horizontal: Vector3<f64>,
    /// Unit vertical axis of the surface.
    pub vertical: Vector3<f64>,
    /// Half the extent along `horizontal` (mm).
    pub half_width_mm: f64,
    /// Half the extent along `vertical` (mm).
    pub half_height_mm: f64,
}

impl ScreenGeometry {
    /// The screen's plane.
    pub fn plane(&self) -> Plane {
        Plane::new(self.centre, self.normal)
    }

    /// How far `p` lies beyond the screen's edges (mm; 0 inside).
    pub fn outside_by(&self, p: &Vector3<f64>) -> f64 {
        let d = p - self.centre;
        let over = |x: f64, half: f64| (abs(x) - half).max(0.0);
        over(d.dot(&self.horizontal), self.half_width_mm)
            .max(over(d.dot(&self.vertical), self.half_height_mm))
    }
}

/// The cameras of one screen and what they saw.
#[derive(Debug, Clone, Copy)]
pub struct ScreenViews<'a> {
    /// The screen.
    pub screen: ScreenGeometry,
    /// One or two cameras watching it.
    pub views: &'a [View<'a>],
}

/// Options of [`associate_frame`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AssociationOptions {
    /// Triangulation settings (the plane is set per screen for single-camera spots).
    pub triangulation: TriangulationOptions,
    /// The attitude estimator, with the beams' geometry and its chi-square limit.
    pub attitude: AttitudeOptions,
    /// Largest chi-square of a two-camera triangulation (one degree of freedom): the epipolar
    /// test. Default 25 (a true pair fails it once in 1.7 million).
    pub max_stereo_chi2: f64,
    /// Largest distance of a triangulated spot from its screen's plane (mm). Default 50.
    pub max_plane_distance_mm: f64,
    /// How far beyond a screen's edges a spot may lie (mm). Default 50.
    pub edge_margin_mm: f64,
    /// Standard deviation of the screen's surface about its plane (mm): the covariance along
    /// the normal of a spot seen by one camera only. Default 1.
    pub flatness_mm: f64,
    /// Smallest `|z_d . z_w|` at which the upright labelling decides which beam is A.
    /// Default 0.25 (the model within about 75 deg of level).
    pub min_upright: f64,
}

impl Default for AssociationOptions {
    fn default() -> Self {
        AssociationOptions {
            triangulation: TriangulationOptions::default(),
            attitude: AttitudeOptions::default(),
            max_stereo_chi2: 25.0,
            max_plane_distance_mm: 50.0,
            edge_margin_mm: 50.0,
            flatness_mm: 1.0,
            min_upright: 0.25,
        }
    }
}

impl AssociationOptions {
    /// Checks the options.
    pub fn validate(&self) -> Result<(), AssociationError> {
        let bad = |field, reason| Err(AssociationError::InvalidOption { field, reason });
        if !(self.max_stereo_chi2 > 0.0) {
            return bad("max_stereo_chi2", "must be positive");
        }
        if !(self.max_plane_distance_mm > 0.0) {
            return bad("max_plane_distance_mm", "must be positive (mm)");
        }
        if !(self.edge_margin_mm >= 0.0) {
            return bad("edge_margin_mm", "must be >= 0 (mm)");
        }
        if !(self.flatness_mm > 0.0 && self.flatness_mm.is_finite()) {
            return bad("flatness_mm", "must be finite and positive (mm)");
        }
        if !(self.min_upright > 0.0 && self.min_upright < 1.0) {
            return bad("min_upright", "must be in (0, 1)");
        }
        // The triangulation checks its options before its observations (the plane is set per
        // screen, so the options' own is not used).
        let free = TriangulationOptions {
            plane: None,
            ..self.triangulation
        };
        if let Err(TriangulationError::InvalidOption { name, reason }) =
            triangulate_optimal(&[], &free)
        {
            return bad(name, reason);
        }
        self.attitude.validate().map_err(AssociationError::Attitude)
    }
}

/// Why a frame could not be associated. Screens are numbered 1 and 2, cameras (views) from 0
/// in the order given for their screen.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum AssociationError {
    /// An option is out of range.
    #[error("association option `{field}` is invalid: {reason}")]
    InvalidOption {
        /// The option.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A screen has no camera, or more than [`MAX_SCREEN_VIEWS`].
    #[error(
        "screen {screen} is watched by {views} camera(s); association needs one or two per screen"
    )]
    ViewCount {
        /// The screen.
        screen: u8,
        /// Cameras given.
        views: usize,
    },
    /// A camera reported more blobs than association considers.
    #[error(
        "screen {screen}, camera {view}: {spots} blobs, more than the {max} association considers \
         (stray light or a threshold too low)"
    )]
    TooManyBlobs {
        /// The screen.
        screen: u8,
        /// The camera.
        view: usize,
        /// Blobs detected.
        spots: usize,
        /// The limit, [`MAX_VIEW_SPOTS`].
        max: usize,
    },
    /// Fewer than two spots could be placed on a screen.
    #[error(
        "screen {screen}: only {found} of its two spots found; {}",
        MissingDetail(.blobs, .closest)
    )]
    MissingSpots {
        /// The screen.
        screen: u8,
        /// Spots placed.
        found: usize,
        /// Blobs each of the screen's cameras saw (0 for a camera the screen does not have).
        blobs: [u8; MAX_SCREEN_VIEWS],
        /// With two cameras, the pair of their blobs, of those left over, nearest to passing
        /// the stereo tests, and what it failed.
        closest: Option<StereoMiss>,
    },
    /// A camera saw blobs that are not one of the screen's two spots.
    #[error(
        "screen {screen}, camera {view}: {blobs} blobs, {extra} of them not one of the screen's \
         two spots (stray light or a reflection)"
    )]
    ExtraBlobs {
        /// The screen.
        screen: u8,
        /// The camera.
        view: usize,
        /// Blobs the camera saw.
        blobs: usize,
        /// Blobs left over.
        extra: usize,
    },
    /// More than one way of pairing the two cameras' blobs fits.
    #[error(
        "screen {screen}: {readings} ways of pairing the two cameras' blobs fit; the frame is \
         ambiguous"
    )]
    AmbiguousStereo {
        /// The screen.
        screen: u8,
        /// Pairings that fit.
        readings: usize,
    },
    /// Both ways of joining screen 1's spots to screen 2's fit the beams.
    #[error(
        "both ways of joining the screens' spots fit the beams (chi-square {chi2:?}); the frame \
         is ambiguous"
    )]
    AmbiguousBeams {
        /// The two fits' chi-squares.
        chi2: [f64; 2],
    },
    /// Neither way of joining the screens' spots fits the beams.
    #[error(
        "no way of joining the screens' spots fits two beams at the rig's angle (chi-square \
         {chi2:?}, limit {limit}): a spot is misplaced or the beam angles are wrong"
    )]
    NoBeamFit {
        /// The two fits' chi-squares (infinite where the fit failed).
        chi2: [f64; 2],
        /// The limit.
        limit: f64,
    },
    /// The model is near a quarter turn from level and there is no previous frame to say which
    /// beam is A.
    #[error(
        "which beam is A is undecided: the model's z axis is {z_up:.2} from horizontal (upright \
         needs {min}) and no previous frame is given"
    )]
    AmbiguousLabels {
        /// `|z_d . z_w|`.
        z_up: f64,
        /// The options' `min_upright`.
        min: f64,
    },
    /// The pose of the associated spots failed.
    #[error("pose: {0}")]
    Attitude(AttitudeError),
}

/// A pair of blobs from a screen's two cameras that failed to be one spot: the tests of
/// association's first step and their values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoMiss {
    /// The blob of each camera.
    pub blobs: [u8; 2],
    /// The stereo fit's chi-square, or infinite when the rays could not be triangulated.
    pub chi2: f64,
    /// Its limit, [`AssociationOptions::max_stereo_chi2`].
    pub max_chi2: f64,
    /// Distance of the point from the screen's plane (mm).
    pub plane_distance_mm: f64,
    /// Its limit, [`AssociationOptions::max_plane_distance_mm`].
    pub max_plane_distance_mm: f64,
    /// How far outside the screen's extent the point is (mm; 0 inside).
    pub outside_mm: f64,
    /// Its limit, [`AssociationOptions::edge_margin_mm`].
    pub edge_margin_mm: f64,
}

/// The rest of [`AssociationError::MissingSpots`]'s message: what the cameras saw and why
/// their nearest pair is not a spot.
struct MissingDetail<'a>(&'a [u8; MAX_SCREEN_VIEWS], &'a Option<StereoMiss>);

impl core::fmt::Display for MissingDetail<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let [a, b] = *self.0;
        match self.1 {
            None if a == 0 && b == 0 => write!(
                f,
                "its cameras saw no blob (a spot off the screen, hidden, or too faint)"
            ),
            None => write!(
                f,
                "its cameras saw {a} and {b} blob(s) (a spot off the screen, hidden, or too \
                 faint)"
            ),
            Some(m) => {
                write!(
                    f,
                    "its cameras saw {a} and {b} blobs; the nearest pair (blob {} of its first \
                     camera with blob {} of its second) failed ",
                    m.blobs[0], m.blobs[1]
                )?;
                if !m.chi2.is_finite() {
                    write!(
                        f,
                        "triangulation (the rays do not meet in front of both cameras)"
                    )
                } else if m.chi2 > m.max_chi2 {
                    write!(
                        f,
                        "the stereo test: chi-square {:.1} above max_stereo_chi2 = {} (the \
                         centroids' covariance is too small for their errors, or the cameras' \
                         calibration is off)",
                        m.chi2, m.max_chi2
                    )
                } else if abs(m.plane_distance_mm) > m.max_plane_distance_mm {
                    write!(
                        f,
                        "the plane test: {:.1} mm from the screen's plane, more than \
                         max_plane_distance_mm = {} (a reflection, or the screen's plane is off)",
                        m.plane_distance_mm, m.max_plane_distance_mm
                    )
                } else {
                    write!(
                        f,
                        "the extent test: {:.1} mm outside the screen, more than edge_margin_mm \
                         = {}",
                        m.outside_mm, m.edge_margin_mm
                    )
                }
            }
        }
    }
}

/// Where one of the four spots came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpotSource {
    /// The screen, 1 or 2.
    pub screen: u8,
    /// Index of the blob in each of the screen's views (`None`: that camera did not see it).
    pub blobs: [Option<u8>; MAX_SCREEN_VIEWS],
    /// Placed on the screen's plane from one camera.
    pub mono: bool,
    /// Chi-square of its triangulation (0 for a single camera).
    pub chi2: f64,
    /// Signed distance from the screen's plane (mm; 0 for a single camera).
    pub plane_distance_mm: f64,
}

/// How the beam labels were decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Labelling {
    /// By the model's being upright.
    Upright,
    /// By the previous frame's attitude.
    Continuity,
}

/// One associated frame: the spots in space, where they came from, and the pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AssociatedFrame {
    /// The spots `[A1, A2, B1, B2]` (mm) and their covariances.
    pub spots: SpotFrame,
    /// Their sources, same order.
    pub sources: [SpotSource; 4],
    /// The pose.
    pub pose: Pose,
    /// Chi-square of the rejected way of joining the screens' spots (infinite if it failed).
    pub rejected_join_chi2: f64,
    /// How the labels were decided.
    pub labelling: Labelling,
    /// Blobs set aside per screen: left over once both of its spots were paired by its two
    /// cameras, so not spots (stray light: a lens ghost, a reflection, a lamp).
    pub stray_blobs: [u8; 2],
}

/// A spot placed on one screen.
#[derive(Debug, Clone, Copy)]
struct Placed {
    point: Vector3<f64>,
    covariance: Matrix3<f64>,
    source: SpotSource,
}

const NO_SOURCE: SpotSource = SpotSource {
    screen: 0,
    blobs: [None; MAX_SCREEN_VIEWS],
    mono: false,
    chi2: 0.0,
    plane_distance_mm: 0.0,
};

/// A spot from one camera on the screen's plane, its covariance completed by the flatness.
fn mono_spot(
    screen_no: u8,
    screen: &ScreenGeometry,
    view: usize,
    camera: &Camera,
    spot: &PixelSpot,
    blob: usize,
    options: &AssociationOptions,
) -> Option<Placed> {
    let topts = TriangulationOptions {
        plane: Some(screen.plane()),
        ..options.triangulation
    };
    let obs = [Observation::new(camera, spot.pixel).with_covariance(spot.covariance)];
    let t = triangulate_optimal(&obs, &topts).ok()?;
    if screen.outside_by(&t.point) > options.edge_margin_mm {
        return None;
    }
    let n = screen.normal;
    let mut blobs = [None; MAX_SCREEN_VIEWS];
    blobs[view] = Some(blob as u8);
    Some(Placed {
        point: t.point,
        covariance: t.covariance + n * n.transpose() * sq(options.flatness_mm),
        source: SpotSource {
            screen: screen_no,
            blobs,
            mono: true,
            chi2: 0.0,
            plane_distance_mm: 0.0,
        },
    })
}

/// The two spots of one screen.
fn place_screen(
    screen_no: u8,
    sv: &ScreenViews<'_>,
    options: &AssociationOptions,
) -> Result<([Placed; 2], u8), AssociationError> {
    let views = sv.views;
    if views.is_empty() || views.len() > MAX_SCREEN_VIEWS {
        return Err(AssociationError::ViewCount {
            screen: screen_no,
            views: views.len(),
        });
    }
    for (v, view) in views.iter().enumerate() {
        if view.spots.len() > MAX_VIEW_SPOTS {
            return Err(AssociationError::TooManyBlobs {
                screen: screen_no,
                view: v,
                spots: view.spots.len(),
                max: MAX_VIEW_SPOTS,
            });
        }
    }
    let empty = Placed {
        point: Vector3::zeros(),
        covariance: Matrix3::zeros(),
        source: NO_SOURCE,
    };
    let mut out = [empty; 2];
    let mut found = 0;
    let mut used = [[false; MAX_VIEW_SPOTS]; MAX_SCREEN_VIEWS];
    // The stereo pairs that failed, for the message of a screen left short.
    let mut pairs = [[None::<StereoMiss>; MAX_VIEW_SPOTS]; MAX_VIEW_SPOTS];
    if views.len() == 2 {
        // Every stereo pair that passes the tests.
        let mut cands: [(u8, u8, Triangulated); MAX_CANDIDATES] = [(
            0,
            0,
            Triangulated {
                point: Vector3::zeros(),
                covariance: Matrix3::zeros(),
                rms_px: 0.0,
                chi2: 0.0,
                iterations: 0,
            },
        ); MAX_CANDIDATES];
        let mut nc = 0;
        let free = TriangulationOptions {
            plane: None,
            ..options.triangulation
        };
        for (i, a) in views[0].spots.iter().enumerate() {
            for (j, b) in views[1].spots.iter().enumerate() {
                let obs = [
                    Observation::new(views[0].camera, a.pixel).with_covariance(a.covariance),
                    Observation::new(views[1].camera, b.pixel).with_covariance(b.covariance),
                ];
                let miss = |chi2, d, out| StereoMiss {
                    blobs: [i as u8, j as u8],
                    chi2,
                    max_chi2: options.max_stereo_chi2,
                    plane_distance_mm: d,
                    max_plane_distance_mm: options.max_plane_distance_mm,
                    outside_mm: out,
                    edge_margin_mm: options.edge_margin_mm,
                };
                let Ok(t) = triangulate_optimal(&obs, &free) else {
                    pairs[i][j] = Some(miss(f64::INFINITY, 0.0, 0.0));
                    continue;
                };
                let d = sv.screen.plane().signed_distance(&t.point);
                let out = sv.screen.outside_by(&t.point).max(0.0);
                if t.chi2 <= options.max_stereo_chi2
                    && abs(d) <= options.max_plane_distance_mm
                    && out <= options.edge_margin_mm
                {
                    cands[nc] = (i as u8, j as u8, t);
                    nc += 1;
                } else {
                    pairs[i][j] = Some(miss(t.chi2, d, out));
                }
            }
        }
        // Readings: the largest sets (two, else one) of candidates sharing no blob.
        let mut two = 0;
        let mut best = (0, 0);
        for c1 in 0..nc {
            for c2 in c1 + 1..nc {
                if cands[c1].0 != cands[c2].0 && cands[c1].1 != cands[c2].1 {
                    two += 1;
                    best = (c1, c2);
                }
            }
        }
        if two > 1 {
            return Err(AssociationError::AmbiguousStereo {
                screen: screen_no,
                readings: two,
            });
        }
        let chosen: &[usize] = if two == 1 {
            &[best.0, best.1]
        } else if nc == 1 {
            &[0]
        } else if nc > 1 {
            // Several single pairs, no two compatible: more than one reading.
            return Err(AssociationError::AmbiguousStereo {
                screen: screen_no,
                readings: nc,
            });
        } else {
            &[]
        };
        for &c in chosen {
            let (i, j, t) = cands[c];
            used[0][i as usize] = true;
            used[1][j as usize] = true;
            out[found] = Placed {
                point: t.point,
                covariance: t.covariance,
                source: SpotSource {
                    screen: screen_no,
                    blobs: [Some(i), Some(j)],
                    mono: false,
                    chi2: t.chi2,
                    plane_distance_mm: sv.screen.plane().signed_distance(&t.point),
                },
            };
            found += 1;
        }
    }
    // Blobs no pair explains: single-camera spots if that is the only reading left.
    let mut left = [0usize; MAX_SCREEN_VIEWS];
    for (v, view) in views.iter().enumerate() {
        left[v] = (0..view.spots.len()).filter(|&k| !used[v][k]).count();
    }
    let total_left: usize = left.iter().sum();
    let missing =
        |found: usize,
         used: &[[bool; MAX_VIEW_SPOTS]; MAX_SCREEN_VIEWS],
         pairs: &[[Option<StereoMiss>; MAX_VIEW_SPOTS]; MAX_VIEW_SPOTS]| {
            let mut blobs = [0u8; MAX_SCREEN_VIEWS];
            for (b, view) in blobs.iter_mut().zip(views) {
                *b = view.spots.len() as u8;
            }
            // Of the pairs of blobs left over, the one failing by the least chi-square.
            let closest = pairs
                .iter()
                .enumerate()
                .flat_map(|(i, row)| row.iter().enumerate().map(move |(j, m)| (i, j, m)))
                .filter(|(i, j, _)| !used[0][*i] && !used[1][*j])
                .filter_map(|(_, _, m)| *m)
                .min_by(|a, b| a.chi2.total_cmp(&b.chi2));
            AssociationError::MissingSpots {
                screen: screen_no,
                found,
                blobs,
                closest,
            }
        };
    let need = 2 - found;
    let single_view = left.iter().filter(|&&n| n > 0).count() <= 1;
    if need > 0 && single_view && total_left > need {
        // One camera's blobs, more of them than spots missing: which are the spots is unknown.
        let v = left.iter().position(|&n| n > 0).unwrap_or(0);
        return Err(AssociationError::ExtraBlobs {
            screen: screen_no,
            view: v,
            blobs: views[v].spots.len(),
            extra: total_left - need,
        });
    }
    if need > 0 && single_view {
        // At most the spots missing: each is a reading (too few are reported below).
        for (v, view) in views.iter().enumerate() {
            for (k, s) in view.spots.iter().enumerate() {
                if used[v][k] {
                    continue;
                }
                let p = mono_spot(screen_no, &sv.screen, v, view.camera, s, k, options)
                    .ok_or_else(|| missing(found, &used, &pairs))?;
                used[v][k] = true;
                out[found] = p;
                found += 1;
            }
        }
    }
    if found < 2 {
        return Err(missing(found, &used, &pairs));
    }
    // Both spots seen by both cameras and paired uniquely: a screen has two spots, so any blob
    // left is stray light (a ghost, a reflection, a lamp), set aside and counted. With a spot
    // from one camera only, a blob left over might be the spot's own view: refused.
    let stereo = out.iter().all(|p| !p.source.mono);
    let mut stray = 0u8;
    for (v, view) in views.iter().enumerate() {
        let extra = (0..view.spots.len()).filter(|&k| !used[v][k]).count();
        if extra > 0 && !stereo {
            return Err(AssociationError::ExtraBlobs {
                screen: screen_no,
                view: v,
                blobs: view.spots.len(),
                extra,
            });
        }
        stray += extra as u8;
    }
    Ok((out, stray))
}

fn frame_of(a: [&Placed; 4]) -> (SpotFrame, [SpotSource; 4]) {
    (
        SpotFrame::new(
            [a[0].point, a[1].point, a[2].point, a[3].point],
            [
                a[0].covariance,
                a[1].covariance,
                a[2].covariance,
                a[3].covariance,
            ],
        ),
        [a[0].source, a[1].source, a[2].source, a[3].source],
    )
}

/// Associates one frame's blobs to the spots `[A1, A2, B1, B2]` and estimates the pose (see
/// the module documentation). `screens[0]` is screen 1 (spots A1, B1), `screens[1]` screen 2.
/// `previous` is the world-to-body matrix of the last frame accepted, used only when the
/// upright rule cannot decide the labels. Allocates nothing.
pub fn associate_frame(
    screens: &[ScreenViews<'_>; 2],
    options: &AssociationOptions,
    previous: Option<&Matrix3<f64>>,
) -> Result<AssociatedFrame, AssociationError> {
    options.validate()?;
    let (s1, stray1) = place_screen(1, &screens[0], options)?;
    let (s2, stray2) = place_screen(2, &screens[1], options)?;
    // The two ways of joining the screens: (A1, A2, B1, B2).
    let joins = [
        [&s1[0], &s2[0], &s1[1], &s2[1]],
        [&s1[0], &s2[1], &s1[1], &s2[0]],
    ];
    let trial = AttitudeOptions {
        max_chi2: f64::INFINITY,
        ..options.attitude
    };
    let limit = options.attitude.max_chi2;
    let mut chi2 = [f64::INFINITY; 2];
    let mut poses = [None; 2];
    for (k, j) in joins.iter().enumerate() {
        let (frame, _) = frame_of(*j);
        if let Ok(p) = estimate_pose(&frame, &trial) {
            chi2[k] = p.attitude.chi2;
            poses[k] = Some(p);
        }
    }
    let fits = [chi2[0] <= limit, chi2[1] <= limit];
    let k = match fits {
        [true, true] => return Err(AssociationError::AmbiguousBeams { chi2 }),
        [false, false] => return Err(AssociationError::NoBeamFit { chi2, limit }),
        [true, false] => 0,
        [false, true] => 1,
    };
    let j = joins[k];
    let pose = poses[k].expect("a fitting join has a pose");
    // The other labelling swaps beams A and B.
    let swapped = [j[2], j[3], j[0], j[1]];
    let z_up = pose.attitude.matrix[(2, 2)];
    let (labels, labelling) = if abs(z_up) >= options.min_upright {
        (if z_up > 0.0 { j } else { swapped }, Labelling::Upright)
    } else if let Some(prev) = previous {
        // The swapped labelling is the half turn about the beams' bisector `u` (body frame):
        // `B' = (2 u u^T - I) B`. Compare both with the previous frame.
        let b = pose.attitude.matrix;
        let g = &options.attitude.geometry;
        let m = 0.5 * (g.alpha + g.beta);
        let u = Vector3::new(cos(m), sin(m), 0.0);
        let flip = (u * u.transpose() * 2.0 - Matrix3::identity()) * b;
        let near = |m: &Matrix3<f64>| log_so3(&(m * prev.transpose())).norm();
        (
            if near(&b) <= near(&flip) { j } else { swapped },
            Labelling::Continuity,
        )
    } else {
        return Err(AssociationError::AmbiguousLabels {
            z_up: abs(z_up),
            min: options.min_upright,
        });
    };
    let (spots, sources) = frame_of(labels);
    let pose = estimate_pose(&spots, &options.attitude).map_err(AssociationError::Attitude)?;
    Ok(AssociatedFrame {
        spots,
        sources,
        pose,
        rejected_join_chi2: chi2[1 - k],
        labelling,
        stray_blobs: [stray1, stray2],
    })
}

/// The pose of a frame already associated (`sources`, from [`associate_frame`]), with its
/// spots triangulated again from the same blobs by the cameras of `screens`: what the frame
/// would have measured with other cameras or beams (the uncertainty budget's sensitivity). No
/// gate is applied: the association is the one decided with the nominal cameras. Allocates
/// nothing.
pub fn repose_frame(
    screens: &[ScreenViews<'_>; 2],
    sources: &[SpotSource; 4],
    options: &AssociationOptions,
) -> Result<Pose, AssociationError> {
    let mut points = [Vector3::zeros(); 4];
    let mut covariances = [Matrix3::zeros(); 4];
    for (k, src) in sources.iter().enumerate() {
        let screen_no = src.screen;
        let sv = screens.get(usize::from(screen_no).wrapping_sub(1)).ok_or(
            AssociationError::ViewCount {
                screen: screen_no,
                views: 0,
            },
        )?;
        let mut obs = [Observation::new(sv.views[0].camera, Vector2::zeros()); MAX_SCREEN_VIEWS];
        let mut n = 0;
        for (v, b) in src.blobs.iter().enumerate() {
            let Some(b) = *b else { continue };
            let view = sv.views.get(v).ok_or(AssociationError::ViewCount {
                screen: screen_no,
                views: sv.views.len(),
            })?;
            let spot = view
                .spots
                .get(usize::from(b))
                .ok_or(AssociationError::TooManyBlobs {
                    screen: screen_no,
                    view: v,
                    spots: view.spots.len(),
                    max: MAX_VIEW_SPOTS,
                })?;
            obs[n] = Observation::new(view.camera, spot.pixel).with_covariance(spot.covariance);
            n += 1;
        }
        let topts = TriangulationOptions {
            plane: src.mono.then(|| sv.screen.plane()),
            ..options.triangulation
        };
        let t =
            triangulate_optimal(&obs[..n], &topts).map_err(|_| AssociationError::ViewCount {
                screen: screen_no,
                views: n,
            })?;
        points[k] = t.point;
        covariances[k] = if src.mono {
            let nrm = sv.screen.normal;
            t.covariance + nrm * nrm.transpose() * sq(options.flatness_mm)
        } else {
            t.covariance
        };
    }
    estimate_pose(&SpotFrame::new(points, covariances), &options.attitude)
        .map_err(AssociationError::Attitude)
}
