//! Rig descriptions (TOML): the beams, the two screens, the cameras and what they watch, the
//! surveyed calibration markers and the topics of a recording. See `docs/rig.md`.
//!
//! [`Rig::read`] parses and validates a file; every error names the file, the field's path
//! (`cameras[1].sensor.dx`, `[beams]`) and what is wrong. [`Rig::paper`] is the rig of Chen et
//! al. (2007) with its true cameras, and [`Rig::to_toml`] writes a rig back.
//!
//! The reference's own uncertainties (the marker survey, the beams' angles, the screens'
//! flatness) are optional; absent means exact. [`Rig::marker_covariance`],
//! [`Beams::angle_sigmas`] and [`Screen::flatness`] give them to the uncertainty budget and
//! [`Rig::exact_sources`] names those taken as exact.

use gyrocal_core::attitude::BeamGeometry;
use gyrocal_core::camera::{Camera, Sensor};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

use crate::files::camera_file::CameraFile;

/// The format tag of rig files (optional in the file; checked when present).
pub const RIG_FORMAT: &str = "gyrocal-rig/1";

/// A rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rig {
    /// Optional format tag, [`RIG_FORMAT`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub format: Option<String>,
    /// A name for reports.
    pub name: String,
    /// The laser beams fixed to the model.
    pub beams: Beams,
    /// Screen 1 (spots A1 and B1), on the `x < 0` side.
    pub screen1: Screen,
    /// Screen 2 (spots A2 and B2), on the `x > 0` side.
    pub screen2: Screen,
    /// The cameras.
    pub cameras: Vec<RigCamera>,
    /// Surveyed calibration markers given inline.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub markers: Vec<Marker>,
    /// A file of further markers, lines `id x y z [sigma_mm]` (mm), relative to the rig file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub markers_file: Option<PathBuf>,
    /// The survey's standard deviation per coordinate (mm), for every marker without a
    /// `sigma_mm` or `covariance_mm2` of its own; absent: exact.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker_sigma_mm: Option<f64>,
    /// Topics of the recordings made on this rig.
    pub topics: Topics,
    /// Markers loaded from `markers_file` by [`Rig::read`] (not written back).
    #[serde(skip)]
    pub file_markers: Vec<Marker>,
}

/// The two beams, in the body's `x_d`-`y_d` plane (paper-notes section 2).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Beams {
    /// Angle of beam A from `x_d` towards `y_d` (rad).
    pub alpha_rad: f64,
    /// Angle of beam B from `x_d` towards `y_d` (rad).
    pub beta_rad: f64,
    /// Offset of beam A from beam B along `z_d` (mm); unknown (estimated per frame) if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub separation_mm: Option<f64>,
    /// Standard deviation of `alpha_rad` as measured on the model (rad); absent: exact.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha_sigma_rad: Option<f64>,
    /// Standard deviation of `beta_rad` as measured on the model (rad); absent: exact.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beta_sigma_rad: Option<f64>,
}

impl Beams {
    /// The beam geometry of the core.
    pub fn geometry(&self) -> BeamGeometry {
        BeamGeometry {
            alpha: self.alpha_rad,
            beta: self.beta_rad,
        }
    }

    /// The standard deviations of `[alpha_rad, beta_rad]` (rad); zero for an angle taken as
    /// exact.
    pub fn angle_sigmas(&self) -> [f64; 2] {
        [
            self.alpha_sigma_rad.unwrap_or(0.0),
            self.beta_sigma_rad.unwrap_or(0.0),
        ]
    }
}

/// A flat rectangular screen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Screen {
    /// Centre of the screen's surface in {W} (mm).
    pub centre_mm: [f64; 3],
    /// Normal of the surface, pointing into the room (normalised on use).
    pub normal: [f64; 3],
    /// Extent along the screen's horizontal axis, `normalize(z_w x normal)` (mm).
    pub width_mm: f64,
    /// Extent along the screen's vertical axis, `normal x horizontal` (close to `z_w`) (mm).
    pub height_mm: f64,
    /// Flatness: the standard deviation of the surface from its plane (mm); absent: exact.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flatness_mm: Option<f64>,
}

impl Screen {
    /// The flatness (mm): the standard deviation of the surface from its plane; zero when the
    /// screen is taken as exactly flat.
    pub fn flatness(&self) -> f64 {
        self.flatness_mm.unwrap_or(0.0)
    }
    /// Centre (mm).
    pub fn centre(&self) -> Vector3<f64> {
        Vector3::from(self.centre_mm)
    }
    /// Unit normal.
    pub fn unit_normal(&self) -> Vector3<f64> {
        Vector3::from(self.normal).normalize()
    }
    /// Unit horizontal and vertical axes of the surface, `(h, v)`:
    /// `h = normalize(z_w x n)`, `v = n x h`.
    pub fn axes(&self) -> (Vector3<f64>, Vector3<f64>) {
        let n = self.unit_normal();
        let h = Vector3::z().cross(&n).normalize();
        (h, n.cross(&h))
    }
    /// Whether a point of the screen's plane lies within its extent (edges included).
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        let (h, v) = self.axes();
        let d = p - self.centre();
        d.dot(&h).abs() <= 0.5 * self.width_mm && d.dot(&v).abs() <= 0.5 * self.height_mm
    }
    /// Where the line `p + t l` meets the screen's plane, if it is not parallel to it.
    pub fn intersect(&self, p: &Vector3<f64>, l: &Vector3<f64>) -> Option<Vector3<f64>> {
        let n = self.unit_normal();
        let den = l.dot(&n);
        if den.abs() < 1e-12 {
            return None;
        }
        let t = (self.centre() - p).dot(&n) / den;
        Some(p + l * t)
    }
    /// The four corners (mm).
    pub fn corners(&self) -> [Vector3<f64>; 4] {
        let (h, v) = self.axes();
        let (a, b) = (h * (0.5 * self.width_mm), v * (0.5 * self.height_mm));
        let c = self.centre();
        [c - a - b, c + a - b, c + a + b, c - a + b]
    }
}

/// Which screen a camera watches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScreenId {
    /// Screen 1 (spots A1, B1).
    Screen1,
    /// Screen 2 (spots A2, B2).
    Screen2,
}

impl ScreenId {
    /// `screen1` or `screen2`.
    pub fn name(self) -> &'static str {
        match self {
            ScreenId::Screen1 => "screen1",
            ScreenId::Screen2 => "screen2",
        }
    }
    /// Indices into `[A1, A2, B1, B2]` of the spots on this screen.
    pub fn spot_indices(self) -> [usize; 2] {
        match self {
            ScreenId::Screen1 => [0, 2],
            ScreenId::Screen2 => [1, 3],
        }
    }
}

/// A camera of the rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigCamera {
    /// Unique id (also the image header's `frame_id`).
    pub id: String,
    /// The screen it looks at.
    pub watches: ScreenId,
    /// Its image topic.
    pub topic: String,
    /// Data-sheet constants.
    pub sensor: Sensor,
    /// A gyrocal camera file (JSON) relative to the rig file: its calibration, or for
    /// simulation its true model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<PathBuf>,
    /// The camera's gain (electrons per DN), from its data sheet or a photon-transfer
    /// measurement: spot detection then weighs the spots' shot noise exactly instead of
    /// estimating it from each spot (which is good to tens of per cent only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain_e_per_dn: Option<f64>,
    /// The sensor blooms (a CCD without anti-blooming): a saturated spot's columns hold
    /// spilled charge, and its fit leaves them out (`DetectOptions::bloom_guard`). Default
    /// false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub blooming: bool,
    /// The camera model: loaded from `calibration` by [`Rig::read`], or set by [`Rig::paper`].
    #[serde(skip)]
    pub model: Option<Camera>,
}

/// A surveyed calibration marker.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Marker {
    /// Unique id.
    pub id: u32,
    /// Position in {W} (mm).
    pub world_mm: [f64; 3],
    /// The survey's standard deviation of each coordinate of this marker (mm); overrides the
    /// rig's `marker_sigma_mm`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_mm: Option<f64>,
    /// The survey's covariance of this marker's position (mm^2, row-major); overrides the
    /// rig's `marker_sigma_mm`. Not together with `sigma_mm`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance_mm2: Option<[[f64; 3]; 3]>,
}

impl Marker {
    /// A marker with no uncertainty of its own.
    pub fn new(id: u32, world_mm: [f64; 3]) -> Marker {
        Marker {
            id,
            world_mm,
            ..Default::default()
        }
    }

    /// The covariance of the position (mm^2) from the marker's own `covariance_mm2` or
    /// `sigma_mm`, else from `default_sigma_mm` (the rig's `marker_sigma_mm`); zero when none.
    pub fn covariance(&self, default_sigma_mm: Option<f64>) -> Matrix3<f64> {
        if let Some(c) = self.covariance_mm2 {
            return Matrix3::from_fn(|i, j| c[i][j]);
        }
        let s = self.sigma_mm.or(default_sigma_mm).unwrap_or(0.0);
        Matrix3::identity() * (s * s)
    }
}

/// Topics of recordings on this rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Topics {
    /// The gyro's `sensor_msgs/msg/Imu` topic.
    pub gyro: String,
    /// The lit-marker announcements of the camera calibration sequence (JSON).
    pub marker: String,
}

/// Errors reading or validating a rig.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// The file could not be read.
    #[error("cannot read rig file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Malformed TOML, an unknown field, a missing required field or a value of the wrong type.
    #[error("rig file {path}: {location}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Line, column and enclosing table.
        location: String,
        /// The parser's message (names the field).
        message: String,
    },
    /// A semantic error.
    #[error("rig file {path}: `{field}`: {problem}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field's path, e.g. `cameras[1].sensor.dx`.
        field: String,
        /// What is wrong.
        problem: String,
    },
}

/// The table header (`[beams]`, `[[cameras]] #2`) enclosing byte offset `at` of `text`.
fn enclosing_table(text: &str, at: usize) -> Option<String> {
    let mut counts: std::collections::HashMap<String, usize> = Default::default();
    let mut found = None;
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        if offset > at {
            break;
        }
        let t = line.trim();
        if t.starts_with("[[") {
            let name = t
                .trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim()
                .to_owned();
            let n = counts.entry(name.clone()).or_insert(0);
            found = Some(format!("{name}[{n}]"));
            *n += 1;
        } else if t.starts_with('[') {
            found = Some(
                t.trim_start_matches('[')
                    .split(']')
                    .next()
                    .unwrap_or("")
                    .trim()
                    .to_owned(),
            );
        }
        offset += line.len();
    }
    found
}

fn line_col(text: &str, at: usize) -> (usize, usize) {
    let before = &text[..at.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, col)
}

impl Rig {
    /// The cameras' ids, in the rig's order.
    pub fn camera_ids(&self) -> Vec<String> {
        self.cameras.iter().map(|c| c.id.clone()).collect()
    }

    /// The four spots `[A1, A2, B1, B2]` (mm) where the beams of a model with world-to-body
    /// matrix `b` and origin `origin` meet the planes of the rig's screens (A1, B1 on screen
    /// 1), and whether each lies within its screen's extent. Beam B passes through the origin,
    /// beam A through `origin + separation_mm z_d`. `None` for a beam parallel to a screen.
    pub fn beam_spots(
        &self,
        b: &Matrix3<f64>,
        origin: &Vector3<f64>,
        separation_mm: f64,
    ) -> Option<([Vector3<f64>; 4], [bool; 4])> {
        let bt = b.transpose();
        let dirs = self.beams.geometry().body_directions();
        let zd: Vector3<f64> = bt.column(2).into();
        let through = [origin + zd * separation_mm, *origin];
        let mut spots = [Vector3::zeros(); 4];
        let mut inside = [false; 4];
        for i in 0..2 {
            let l = bt * dirs[i];
            for (j, screen) in [&self.screen1, &self.screen2].into_iter().enumerate() {
                let p = screen.intersect(&through[i], &l)?;
                spots[2 * i + j] = p;
                inside[2 * i + j] = screen.contains(&p);
            }
        }
        Some((spots, inside))
    }

    /// Reads, resolves (`markers_file`, `calibration` files, relative to the rig file) and
    /// validates a rig file.
    pub fn read(path: &Path) -> Result<Self, RigError> {
        let text = std::fs::read_to_string(path).map_err(|source| RigError::Io {
            path: path.to_owned(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new(""));
        Self::parse(&text, path, Some(base))
    }

    /// Parses and validates rig TOML. `path` is used in messages; referenced files are
    /// resolved relative to `base` (and not loaded when `base` is `None`).
    pub fn parse(text: &str, path: &Path, base: Option<&Path>) -> Result<Self, RigError> {
        let mut rig: Rig = toml::from_str(text).map_err(|e| {
            let (location, message) = match e.span() {
                Some(span) => {
                    let (l, c) = line_col(text, span.start);
                    let table = enclosing_table(text, span.start)
                        .map_or_else(|| "top level".to_owned(), |t| format!("in [{t}]"));
                    (
                        format!("line {l}, column {c}, {table}"),
                        e.message().to_owned(),
                    )
                }
                None => ("top level".to_owned(), e.message().to_owned()),
            };
            RigError::Parse {
                path: path.to_owned(),
                location,
                message,
            }
        })?;
        if let Some(base) = base {
            rig.load_files(path, base)?;
        }
        rig.validate(path)?;
        Ok(rig)
    }

    fn load_files(&mut self, path: &Path, base: &Path) -> Result<(), RigError> {
        let invalid = |field: String, problem: String| RigError::Invalid {
            path: path.to_owned(),
            field,
            problem,
        };
        if let Some(file) = &self.markers_file {
            let full = base.join(file);
            let text = std::fs::read_to_string(&full).map_err(|e| {
                invalid(
                    "markers_file".into(),
                    format!("cannot read {}: {e}", full.display()),
                )
            })?;
            self.file_markers = parse_markers(&text).map_err(|(line, why)| {
                invalid(
                    "markers_file".into(),
                    format!("{} line {line}: {why}", full.display()),
                )
            })?;
        }
        for (i, cam) in self.cameras.iter_mut().enumerate() {
            if let Some(file) = &cam.calibration {
                let full = base.join(file);
                let cf = CameraFile::read(&full)
                    .map_err(|e| invalid(format!("cameras[{i}].calibration"), e.to_string()))?;
                cam.model = Some(cf.camera);
            }
        }
        Ok(())
    }

    /// Inline markers followed by those of `markers_file`.
    pub fn all_markers(&self) -> Vec<Marker> {
        self.markers
            .iter()
            .chain(&self.file_markers)
            .copied()
            .collect()
    }

    /// The screen with this id.
    pub fn screen(&self, id: ScreenId) -> &Screen {
        match id {
            ScreenId::Screen1 => &self.screen1,
            ScreenId::Screen2 => &self.screen2,
        }
    }

    /// The covariance (mm^2) of the position of the marker `id` (inline or from
    /// `markers_file`): its own `covariance_mm2`, else its own `sigma_mm`, else the rig's
    /// `marker_sigma_mm` (per coordinate, uncorrelated); the zero matrix when none is given
    /// (taken as exact). `None` for an unknown id.
    pub fn marker_covariance(&self, id: u32) -> Option<Matrix3<f64>> {
        self.markers
            .iter()
            .chain(&self.file_markers)
            .find(|m| m.id == id)
            .map(|m| m.covariance(self.marker_sigma_mm))
    }

    /// The sources of the reference's uncertainty that the rig takes as exact, from
    /// `"marker survey"` (no marker has a non-zero covariance), `"beam angles"` (both beam
    /// sigmas zero) and `"screen flatness"` (both screens' flatness zero), in that order.
    pub fn exact_sources(&self) -> Vec<&'static str> {
        let mut out = Vec::new();
        if self
            .markers
            .iter()
            .chain(&self.file_markers)
            .all(|m| m.covariance(self.marker_sigma_mm).iter().all(|&v| v == 0.0))
        {
            out.push("marker survey");
        }
        if self.beams.angle_sigmas() == [0.0, 0.0] {
            out.push("beam angles");
        }
        if self.screen1.flatness() == 0.0 && self.screen2.flatness() == 0.0 {
            out.push("screen flatness");
        }
        out
    }

    /// Checks the rig's semantics (see `docs/rig.md`); `path` is used in messages.
    pub fn validate(&self, path: &Path) -> Result<(), RigError> {
        let err = |field: &str, problem: String| {
            Err(RigError::Invalid {
                path: path.to_owned(),
                field: field.to_owned(),
                problem,
            })
        };
        if let Some(f) = &self.format
            && f != RIG_FORMAT
        {
            return err("format", format!("`{f}` is not `{RIG_FORMAT}`"));
        }
        let b = &self.beams;
        for (name, v) in [
            ("beams.alpha_rad", b.alpha_rad),
            ("beams.beta_rad", b.beta_rad),
        ] {
            if !v.is_finite() || v.abs() > std::f64::consts::FRAC_PI_2 {
                return err(
                    name,
                    format!("{v} must be finite and within +-pi/2 of x_d (radians, not degrees)"),
                );
            }
        }
        if let Err(e) = b.geometry().validate() {
            return err("beams", e.to_string());
        }
        if let Some(s) = b.separation_mm
            && !s.is_finite()
        {
            return err("beams.separation_mm", format!("{s} is not finite"));
        }
        for (name, v) in [
            ("marker_sigma_mm", self.marker_sigma_mm),
            ("beams.alpha_sigma_rad", b.alpha_sigma_rad),
            ("beams.beta_sigma_rad", b.beta_sigma_rad),
            ("screen1.flatness_mm", self.screen1.flatness_mm),
            ("screen2.flatness_mm", self.screen2.flatness_mm),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && v >= 0.0)
            {
                return err(
                    name,
                    format!("{v} must be finite and non-negative (a standard deviation)"),
                );
            }
        }
        for (name, s) in [("screen1", &self.screen1), ("screen2", &self.screen2)] {
            if !s.centre_mm.iter().all(|v| v.is_finite()) {
                return err(&format!("{name}.centre_mm"), "not finite".into());
            }
            let n = Vector3::from(s.normal);
            if !n.iter().all(|v| v.is_finite()) || n.norm() < 1e-9 {
                return err(
                    &format!("{name}.normal"),
                    "must be a finite, non-zero vector".into(),
                );
            }
            if n.normalize().z.abs() > 0.5 {
                return err(
                    &format!("{name}.normal"),
                    "the screens must stand upright (normal within 30 deg of horizontal)".into(),
                );
            }
            for (f, v) in [("width_mm", s.width_mm), ("height_mm", s.height_mm)] {
                if !(v.is_finite() && v > 0.0) {
                    return err(
                        &format!("{name}.{f}"),
                        format!("{v} must be finite and positive"),
                    );
                }
            }
        }
        let (n1, n2) = (self.screen1.unit_normal(), self.screen2.unit_normal());
        let gap = self.screen2.centre() - self.screen1.centre();
        if !(gap.x > 0.0) {
            return err(
                "screen2.centre_mm",
                "screen 2 must lie on the +x side of screen 1 (x runs from screen 1 to screen 2)"
                    .into(),
            );
        }
        if !(n1.dot(&gap) > 0.0) {
            return err(
                "screen1.normal",
                "must point into the room, towards screen 2".into(),
            );
        }
        if !(n2.dot(&gap) < 0.0) {
            return err(
                "screen2.normal",
                "must point into the room, towards screen 1".into(),
            );
        }
        if n1.dot(&n2) > -(5f64.to_radians().cos()) {
            return err(
                "screen2.normal",
                format!(
                    "the screens must be parallel within 5 deg; the normals are {:.1} deg from opposite",
                    (-n1.dot(&n2)).clamp(-1.0, 1.0).acos().to_degrees()
                ),
            );
        }
        if self.cameras.is_empty() {
            return err("cameras", "the rig has no cameras".into());
        }
        let mut ids = HashSet::new();
        let mut topics = HashSet::new();
        for t in [&self.topics.gyro, &self.topics.marker] {
            if t.is_empty() {
                return err("topics", "topic names must not be empty".into());
            }
        }
        if self.topics.gyro == self.topics.marker {
            return err(
                "topics.marker",
                format!("`{}` is also the gyro topic", self.topics.marker),
            );
        }
        topics.insert(self.topics.gyro.as_str());
        topics.insert(self.topics.marker.as_str());
        for (i, c) in self.cameras.iter().enumerate() {
            if c.id.is_empty() {
                return err(&format!("cameras[{i}].id"), "must not be empty".into());
            }
            if !ids.insert(c.id.as_str()) {
                return err(
                    &format!("cameras[{i}].id"),
                    format!("duplicate camera id `{}`", c.id),
                );
            }
            if c.topic.is_empty() {
                return err(&format!("cameras[{i}].topic"), "must not be empty".into());
            }
            if let Some(g) = c.gain_e_per_dn
                && !(g.is_finite() && g > 0.0)
            {
                return err(
                    &format!("cameras[{i}].gain_e_per_dn"),
                    format!("{g} must be finite and positive (electrons per DN)"),
                );
            }
            if !topics.insert(c.topic.as_str()) {
                return err(
                    &format!("cameras[{i}].topic"),
                    format!("duplicate topic `{}`", c.topic),
                );
            }
            if let Err(gyrocal_core::CameraError::InvalidSensor { field, value }) =
                c.sensor.validate()
            {
                return err(
                    &format!("cameras[{i}].sensor.{field}"),
                    format!("{value} must be finite and positive"),
                );
            }
            if let Some(m) = &c.model {
                if m.sensor != c.sensor {
                    let what = c.calibration.as_ref().map_or_else(
                        || "the camera model".to_owned(),
                        |p| p.display().to_string(),
                    );
                    return err(
                        &format!("cameras[{i}].calibration"),
                        format!(
                            "the sensor of {what} ({:?}) differs from cameras[{i}].sensor ({:?})",
                            m.sensor, c.sensor
                        ),
                    );
                }
                if let Err(e) = m.validate() {
                    return err(&format!("cameras[{i}].calibration"), e.to_string());
                }
            }
        }
        for s in [ScreenId::Screen1, ScreenId::Screen2] {
            if !self.cameras.iter().any(|c| c.watches == s) {
                return err("cameras", format!("no camera watches {}", s.name()));
            }
        }
        let mut marker_ids = HashSet::new();
        let n_inline = self.markers.len();
        for (i, m) in self.all_markers().iter().enumerate() {
            let field = if i < n_inline {
                format!("markers[{i}]")
            } else {
                "markers_file".to_owned()
            };
            if !m.world_mm.iter().all(|v| v.is_finite()) {
                return err(
                    &format!("{field}.world_mm"),
                    format!("marker {}: not finite", m.id),
                );
            }
            if !marker_ids.insert(m.id) {
                return err(
                    &format!("{field}.id"),
                    format!("duplicate marker id {}", m.id),
                );
            }
            if let Some(s) = m.sigma_mm
                && !(s.is_finite() && s >= 0.0)
            {
                return err(
                    &format!("{field}.sigma_mm"),
                    format!("marker {}: {s} must be finite and non-negative (mm)", m.id),
                );
            }
            if let Some(c) = &m.covariance_mm2 {
                let field = format!("{field}.covariance_mm2");
                if m.sigma_mm.is_some() {
                    return err(
                        &field,
                        format!(
                            "marker {}: give either sigma_mm or covariance_mm2, not both",
                            m.id
                        ),
                    );
                }
                if let Err(problem) = check_covariance(c) {
                    return err(&field, format!("marker {}: {problem}", m.id));
                }
            }
        }
        Ok(())
    }

    /// The rig as TOML (`file_markers` and camera models are not written: they live in the
    /// files named by `markers_file` and `calibration`).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("rigs serialise to TOML")
    }

    /// A copy with `markers_file`'s markers inline and no file references (camera models are
    /// kept in memory).
    pub fn resolved(&self) -> Rig {
        let mut r = self.clone();
        r.markers = self.all_markers();
        r.file_markers.clear();
        r.markers_file = None;
        for c in &mut r.cameras {
            c.calibration = None;
        }
        r
    }

    /// The paper's rig with its true cameras (see `docs/rig.md`): screens 7 m wide, 6 m high and
    /// 7 m apart at `x = -+3500` mm; beams at +-5 deg, 20 mm apart; four 1280 x 1024 cameras of 12 um
    /// pixels with 11.5 mm lenses, two beside each screen (`x = -+3300`, `y = +-2500`,
    /// `z = +-300` mm) looking across at the opposite screen; a 7 x 6 grid of markers (1 m pitch)
    /// on each screen and four markers on 500 mm posts in front of each.
    pub fn paper() -> Rig {
        Self::paper_binned(1)
    }

    /// The paper's rig with its cameras' pixels binned `bin` x `bin` (same field of view,
    /// `1280 / bin` x `1024 / bin` pixels): small images for quick simulations and tests.
    pub fn paper_binned(bin: u32) -> Rig {
        let bin = bin.max(1);
        let b = f64::from(bin);
        let screen = |x: f64| Screen {
            centre_mm: [x, 0.0, 0.0],
            normal: [-x.signum(), 0.0, 0.0],
            width_mm: 7000.0,
            height_mm: 6000.0,
            flatness_mm: None,
        };
        let (screen1, screen2) = (screen(-3500.0), screen(3500.0));
        let sensor = Sensor {
            ncx: 1280.0 / b,
            nfx: 1280.0 / b,
            dx: 0.012 * b,
            dy: 0.012 * b,
            width: 1280 / bin,
            height: 1024 / bin,
        };
        let specs = [
            (
                "cam1",
                ScreenId::Screen2,
                [-3300.0, 2500.0, 300.0],
                11.45,
                -3.1e-4,
                (3.2, -2.5),
                1.0002,
            ),
            (
                "cam2",
                ScreenId::Screen2,
                [-3300.0, -2500.0, -300.0],
                11.55,
                -2.9e-4,
                (-1.8, 2.9),
                0.9998,
            ),
            (
                "cam3",
                ScreenId::Screen1,
                [3300.0, -2500.0, 300.0],
                11.5,
                -3.0e-4,
                (2.1, 1.4),
                1.0001,
            ),
            (
                "cam4",
                ScreenId::Screen1,
                [3300.0, 2500.0, -300.0],
                11.4,
                -3.2e-4,
                (-2.6, -1.7),
                0.9999,
            ),
        ];
        let cameras = specs
            .iter()
            .map(|&(id, watches, eye, f, kappa1, (dcx, dcy), sx)| {
                let target_screen = if watches == ScreenId::Screen1 {
                    &screen1
                } else {
                    &screen2
                };
                let eye = Vector3::from(eye);
                // Aim along the mean direction to the watched screen's corners.
                let dir: Vector3<f64> = target_screen
                    .corners()
                    .iter()
                    .map(|c| (c - eye).normalize())
                    .sum();
                let rotation = look_at(&eye, &(eye + dir), &Vector3::z());
                let (cx0, cy0) = sensor.nominal_centre();
                let model = Camera {
                    sensor,
                    f,
                    kappa1,
                    cx: cx0 + dcx / b,
                    cy: cy0 + dcy / b,
                    sx,
                    rotation,
                    translation: -(rotation * eye),
                };
                RigCamera {
                    id: id.into(),
                    watches,
                    topic: format!("/{id}/image"),
                    sensor,
                    calibration: None,
                    gain_e_per_dn: None,
                    blooming: false,
                    model: Some(model),
                }
            })
            .collect();
        let mut markers = Vec::new();
        for (base, x, inward) in [(100u32, -3500.0, 1.0), (200, 3500.0, -1.0)] {
            let mut k = 1;
            for j in 0..6 {
                for i in 0..7 {
                    let y = -3000.0 + 1000.0 * f64::from(i);
                    let z = -2500.0 + 1000.0 * f64::from(j);
                    markers.push(Marker::new(base + k, [x, y, z]));
                    k += 1;
                }
            }
            for (p, (y, z)) in [
                (-2000.0, -1500.0),
                (2000.0, -1500.0),
                (-1500.0, 1500.0),
                (1500.0, 1500.0),
            ]
            .into_iter()
            .enumerate()
            {
                markers.push(Marker::new(
                    base + 51 + p as u32,
                    [x + inward * 500.0, y, z],
                ));
            }
        }
        Rig {
            format: Some(RIG_FORMAT.into()),
            name: if bin == 1 {
                "paper rig".into()
            } else {
                format!("paper rig, {bin}x{bin} binned")
            },
            beams: Beams {
                alpha_rad: 5f64.to_radians(),
                beta_rad: -(5f64.to_radians()),
                separation_mm: Some(20.0),
                alpha_sigma_rad: None,
                beta_sigma_rad: None,
            },
            screen1,
            screen2,
            cameras,
            markers,
            markers_file: None,
            marker_sigma_mm: None,
            topics: Topics {
                gyro: "/imu".into(),
                marker: "/calibration/marker".into(),
            },
            file_markers: Vec::new(),
        }
    }
}

/// Parses a marker file: lines `id x y z [sigma_mm]` (mm; the optional fifth column is the
/// survey's standard deviation per coordinate), `#` comments and blank lines ignored.
/// Errors give the 1-based line and the problem.
pub fn parse_markers(text: &str) -> Result<Vec<Marker>, (usize, String)> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if !(4..=5).contains(&f.len()) {
            return Err((
                i + 1,
                format!("expected `id x y z [sigma_mm]`, found {} fields", f.len()),
            ));
        }
        let id = f[0]
            .parse::<u32>()
            .map_err(|e| (i + 1, format!("id `{}`: {e}", f[0])))?;
        let mut w = [0.0; 3];
        for k in 0..3 {
            w[k] = f[k + 1]
                .parse::<f64>()
                .map_err(|e| (i + 1, format!("coordinate `{}`: {e}", f[k + 1])))?;
        }
        let sigma_mm = match f.get(4) {
            None => None,
            Some(t) => {
                let s = t
                    .parse::<f64>()
                    .map_err(|e| (i + 1, format!("sigma_mm `{t}`: {e}")))?;
                if !(s.is_finite() && s >= 0.0) {
                    return Err((
                        i + 1,
                        format!("sigma_mm `{t}` must be finite and non-negative (mm)"),
                    ));
                }
                Some(s)
            }
        };
        out.push(Marker {
            id,
            world_mm: w,
            sigma_mm,
            covariance_mm2: None,
        });
    }
    Ok(out)
}

/// Checks a marker's covariance (mm^2): finite, symmetric (relative tolerance 1e-9 of its
/// largest entry) and positive definite, or all zeros (exact).
fn check_covariance(c: &[[f64; 3]; 3]) -> Result<(), String> {
    let m = Matrix3::from_fn(|i, j| c[i][j]);
    if !m.iter().all(|v| v.is_finite()) {
        return Err("not finite".into());
    }
    if m.iter().all(|&v| v == 0.0) {
        return Ok(());
    }
    let scale = m.amax();
    for i in 0..3 {
        for j in 0..i {
            if (m[(i, j)] - m[(j, i)]).abs() > 1e-9 * scale {
                return Err(format!(
                    "not symmetric: [{i}][{j}] = {} but [{j}][{i}] = {}",
                    m[(i, j)],
                    m[(j, i)]
                ));
            }
        }
    }
    if m.cholesky().is_none() {
        return Err(
            "not positive definite (a covariance in mm^2; all zeros for an exact marker)".into(),
        );
    }
    Ok(())
}

/// Rotation world to camera for a camera at `eye` looking at `target`: camera z towards the
/// target, x to the right, y down in the image (as close to `-up` as the view allows).
fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Matrix3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(up).normalize();
    let y = z.cross(&x);
    Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}
