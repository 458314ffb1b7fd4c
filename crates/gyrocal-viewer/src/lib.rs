//! Desktop viewer for gyrocal recordings and calibration results.
//!
//! It opens what the command line writes (an attitude result, the recording it came from, the
//! rig and the cameras beside them; see [`data`]) and shows, on one timeline ([`timeline`]):
//! a 3D view of the rig and the model ([`view3d`]), plots of the attitude, the gyro, the fit's
//! residuals and the Allan deviation ([`plots`]), a camera's image with its spots
//! ([`image_view`]) and each camera's calibration residuals ([`calibration_view`]).
//!
//! The UI lives here (rather than in `main.rs`) so that it can be tested headlessly with
//! `egui_kittest`; `main.rs` only parses the command line.

pub mod budget;
pub mod calibration_view;
pub mod data;
pub mod decimate;
pub mod frames;
pub mod image_view;
pub mod plots;
pub mod screenshot;
pub mod timeline;
pub mod view3d;

use calibration_view::{CalibrationDrawn, CalibrationView};
use data::{AttitudeTrack, FitTrack, GyroTrack, Inputs, LoadEvent, Opened, PoseAt, ReportTrack};
use frames::{FrameRequest, FrameSpots, FrameWorker};
use gyrocal_io::pipeline::markers::CameraMarkers;
use image_view::{ImageDrawn, ImageView};
use plots::PlotStats;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::mpsc::Receiver;
use std::time::Instant;
use timeline::Timeline;
use view3d::{Drawn, View3d};

/// The application name, also used as the window title.
pub const APP_NAME: &str = "gyrocal viewer";

/// The application version (the crate version).
pub const APP_VERSION: &str = env!("CARGO_PKG_VERSION");

/// Text shown in the central panel when no file was given.
pub const NO_FILE_TEXT: &str = "No file open — pass a recording or result file (MCAP) on the command line, use Open..., or drop one on the window";

/// What the viewer knows about the file it was asked to open, before reading it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FileState {
    /// No file was given.
    NoFile,
    /// The path exists and is a file.
    Open(PathBuf),
    /// The path does not exist.
    NotFound(PathBuf),
    /// The path exists but is not a regular file (e.g. a directory).
    NotAFile(PathBuf),
    /// The path could not be inspected (e.g. permission denied).
    Inaccessible {
        /// The path that was given.
        path: PathBuf,
        /// The I/O error, as text.
        error: String,
    },
}

impl FileState {
    /// Inspects `path` (without reading it) and classifies it.
    pub fn probe(path: Option<PathBuf>) -> Self {
        let Some(path) = path else {
            return Self::NoFile;
        };
        match std::fs::metadata(&path) {
            Ok(meta) if meta.is_file() => Self::Open(path),
            Ok(_) => Self::NotAFile(path),
            Err(err) if err.kind() == io::ErrorKind::NotFound => Self::NotFound(path),
            Err(err) => Self::Inaccessible {
                path,
                error: err.to_string(),
            },
        }
    }

    /// The path that was given, if any.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Self::NoFile => None,
            Self::Open(path) | Self::NotFound(path) | Self::NotAFile(path) => Some(path),
            Self::Inaccessible { path, .. } => Some(path),
        }
    }

    /// The error line to show for this state, or `None` if there is no error.
    pub fn error_message(&self) -> Option<String> {
        match self {
            Self::NoFile | Self::Open(_) => None,
            Self::NotFound(path) => Some(format!("Error: file not found: {}", path.display())),
            Self::NotAFile(path) => Some(format!("Error: not a file: {}", path.display())),
            Self::Inaccessible { path, error } => {
                Some(format!("Error: cannot access {}: {error}", path.display()))
            }
        }
    }
}

/// The right-hand side's tabs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tab {
    /// Yaw, pitch, roll with +-1 sigma.
    Attitude,
    /// Gyro rate and reference rate per axis.
    Gyro,
    /// Fit residuals.
    Residuals,
    /// Allan deviation.
    Allan,
    /// Camera calibration residuals.
    Calibration,
}

impl Tab {
    /// All tabs, in order.
    pub const ALL: [Tab; 5] = [
        Tab::Attitude,
        Tab::Gyro,
        Tab::Residuals,
        Tab::Allan,
        Tab::Calibration,
    ];

    /// The tab's title.
    pub fn title(self) -> &'static str {
        match self {
            Tab::Attitude => "Attitude",
            Tab::Gyro => "Gyro rate",
            Tab::Residuals => "Residuals",
            Tab::Allan => "Allan deviation",
            Tab::Calibration => "Calibration",
        }
    }

    /// The tab named `name` (its title or a lowercase word of it).
    pub fn parse(name: &str) -> Option<Tab> {
        let n = name.to_ascii_lowercase();
        Tab::ALL.into_iter().find(|t| {
            let title = t.title().to_ascii_lowercase();
            title == n || title.split(' ').next() == Some(n.as_str())
        })
    }
}

/// What the last frame drew, for tests and the scrubbing benchmark.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameSummary {
    /// The 3D view.
    pub view3d: Drawn,
    /// The plots.
    pub plots: PlotStats,
    /// The image view.
    pub image: ImageDrawn,
    /// The calibration view (when its tab is shown).
    pub calibration: CalibrationDrawn,
    /// The pose shown.
    pub pose: Option<PoseAt>,
    /// The gyro report's budget table (when the residuals' tab shows one).
    pub budget: budget::BudgetDrawn,
}

/// Everything loaded so far.
#[derive(Debug, Default)]
struct Loaded {
    rx: Option<Receiver<LoadEvent>>,
    stage: Option<(&'static str, f32)>,
    opened: Option<Opened>,
    attitude: Option<AttitudeTrack>,
    gyro: Option<GyroTrack>,
    fit: Option<FitTrack>,
    report: Option<ReportTrack>,
    calibration: Option<Vec<CameraMarkers>>,
    problems: Vec<String>,
    failed: Option<String>,
    /// The directory of the attitude the viewer measured itself, kept while it is shown.
    measured: Option<std::sync::Arc<tempfile::TempDir>>,
    done: bool,
    started: Option<Instant>,
    finished_after_s: Option<f64>,
}

/// The viewer application: its state and its UI.
///
/// Use it with eframe (it implements [`eframe::App`]) or draw it into any [`egui::Ui`] with
/// [`ViewerApp::show`].
#[derive(Debug)]
pub struct ViewerApp {
    file: FileState,
    inputs: Option<Inputs>,
    loaded: Loaded,
    /// The timeline.
    pub timeline: Timeline,
    /// The tab shown on the right.
    pub tab: Tab,
    view3d: View3d,
    /// The image view's state (its camera).
    pub image: ImageView,
    calibration: CalibrationView,
    frames: Option<FrameWorker>,
    spots: Option<FrameSpots>,
    last: FrameSummary,
    first_frame: Option<f64>,
    created: Instant,
    last_frame: Option<Instant>,
}

impl ViewerApp {
    /// Creates the app for the file at `path` (or with no file if `None`). The file is read
    /// from the first frame on, in the background.
    pub fn new(path: Option<PathBuf>) -> Self {
        let inputs = path.clone().map(Inputs::file);
        Self::with_inputs(inputs)
    }

    /// Creates the app for `inputs` (the file and any companions named explicitly).
    pub fn with_inputs(inputs: Option<Inputs>) -> Self {
        let file = FileState::probe(inputs.as_ref().map(|i| i.file.clone()));
        ViewerApp {
            file,
            inputs,
            loaded: Loaded::default(),
            timeline: Timeline::default(),
            tab: Tab::Attitude,
            view3d: View3d::default(),
            image: ImageView::default(),
            calibration: CalibrationView::default(),
            frames: None,
            spots: None,
            last: FrameSummary::default(),
            first_frame: None,
            created: Instant::now(),
            last_frame: None,
        }
    }

    /// What the app knows about its file.
    pub fn file_state(&self) -> &FileState {
        &self.file
    }

    /// Opens another file (from the dialog or a drop), dropping what was loaded.
    pub fn open(&mut self, path: PathBuf) {
        let tab = self.tab;
        let camera = self.image.camera;
        *self = ViewerApp::new(Some(path));
        self.tab = tab;
        self.image.camera = camera;
    }

    /// Whether loading has finished (or failed) and the frame on screen has its image and
    /// spots: nothing is left to wait for.
    pub fn is_idle(&self) -> bool {
        let loading = matches!(self.file, FileState::Open(_)) && !self.loaded.done;
        let frame = self.frames.as_ref().is_some_and(FrameWorker::pending);
        !loading && !frame
    }

    /// The error that stopped loading, if any.
    pub fn load_error(&self) -> Option<&str> {
        self.loaded.failed.as_deref()
    }

    /// Problems met while loading (the rest loaded).
    pub fn problems(&self) -> &[String] {
        &self.loaded.problems
    }

    /// What the last frame drew.
    pub fn summary(&self) -> FrameSummary {
        self.last
    }

    /// Seconds from creation to the first frame drawn with a pose, once there was one.
    pub fn first_frame_s(&self) -> Option<f64> {
        self.first_frame
    }

    /// Seconds from the start of loading to its end, once it ended.
    pub fn load_time_s(&self) -> Option<f64> {
        self.loaded.finished_after_s
    }

    /// The attitude track, once loaded.
    pub fn attitude(&self) -> Option<&AttitudeTrack> {
        self.loaded.attitude.as_ref()
    }

    /// The gyro track, once loaded.
    pub fn gyro(&self) -> Option<&GyroTrack> {
        self.loaded.gyro.as_ref()
    }

    /// The gyro fit, once done.
    pub fn fit(&self) -> Option<&FitTrack> {
        self.loaded.fit.as_ref()
    }

    /// The gyro report found beside the attitude result (a run's `gyro.json`), if any.
    pub fn report(&self) -> Option<&ReportTrack> {
        self.loaded.report.as_ref()
    }

    /// The files and scene, once open.
    pub fn opened(&self) -> Option<&Opened> {
        self.loaded.opened.as_ref()
    }

    /// The spots of the frame shown, once read.
    pub fn spots(&self) -> Option<&FrameSpots> {
        self.spots.as_ref()
    }

    fn start_loading(&mut self, ctx: &egui::Context) {
        if self.loaded.rx.is_some() || self.loaded.done {
            return;
        }
        let (FileState::Open(_), Some(inputs)) = (&self.file, &self.inputs) else {
            return;
        };
        let ctx = ctx.clone();
        self.loaded.started = Some(Instant::now());
        self.loaded.rx = Some(data::spawn_loader(inputs.clone(), move || {
            ctx.request_repaint()
        }));
    }

    fn poll_loader(&mut self, ctx: &egui::Context) {
        let Some(rx) = &self.loaded.rx else { return };
        let events: Vec<LoadEvent> = rx.try_iter().collect();
        for e in events {
            match e {
                LoadEvent::Progress { stage, fraction } => {
                    self.loaded.stage = Some((stage, fraction))
                }
                LoadEvent::Opened(o) => {
                    self.timeline.span = o.span;
                    self.timeline.set(self.timeline.t);
                    let repaint = ctx.clone();
                    self.frames = Some(FrameWorker::spawn(
                        o.sources.attitude.clone(),
                        o.sources.recording.clone(),
                        move || repaint.request_repaint(),
                    ));
                    self.loaded.problems.extend(o.notes.iter().cloned());
                    self.loaded.opened = Some(*o);
                }
                LoadEvent::Attitude(a) => self.loaded.attitude = Some(*a),
                LoadEvent::Measured { attitude, dir } => {
                    if let Some(o) = &mut self.loaded.opened {
                        o.sources.attitude = Some(attitude.clone());
                        let repaint = ctx.clone();
                        self.frames = Some(FrameWorker::spawn(
                            Some(attitude),
                            o.sources.recording.clone(),
                            move || repaint.request_repaint(),
                        ));
                    }
                    self.loaded.measured = Some(dir);
                }
                LoadEvent::Gyro(g) => self.loaded.gyro = Some(*g),
                LoadEvent::Fit(f) => self.loaded.fit = Some(*f),
                LoadEvent::Report(r) => self.loaded.report = Some(*r),
                LoadEvent::Calibration(c) => self.loaded.calibration = Some(c),
                LoadEvent::Problem(p) => self.loaded.problems.push(p),
                LoadEvent::Failed(e) => self.loaded.failed = Some(e),
                LoadEvent::Done => {
                    self.loaded.done = true;
                    self.loaded.stage = None;
                    self.loaded.finished_after_s =
                        self.loaded.started.map(|s| s.elapsed().as_secs_f64());
                }
            }
        }
        if self.loaded.done {
            self.loaded.rx = None;
        }
    }

    /// The pose at the current time: from the track, or the first pose before it loads.
    fn pose(&self) -> Option<PoseAt> {
        match &self.loaded.attitude {
            Some(a) => a.pose_at(self.timeline.t),
            None => self.loaded.opened.as_ref().and_then(|o| o.first_pose),
        }
    }

    fn request_frame(&mut self, pose: Option<PoseAt>) {
        let (Some(o), Some(w)) = (&self.loaded.opened, &mut self.frames) else {
            return;
        };
        let t = pose.map_or(self.timeline.t, |p| p.t);
        let image_topic = o
            .scene
            .as_ref()
            .and_then(|s| s.cameras.get(self.image.camera))
            .map(|c| c.topic.clone())
            .filter(|_| o.sources.recording.is_some());
        w.request(FrameRequest {
            t_ns: o.t0_ns + (t * 1e9).round() as i128,
            image_topic,
            window_ns: 20_000_000,
        });
        for r in w.poll() {
            if let Some(s) = r.spots {
                match s {
                    Ok(s) => self.spots = Some(s),
                    Err(e) => {
                        if !self.loaded.problems.contains(&e) {
                            self.loaded.problems.push(e);
                        }
                    }
                }
            }
            if let Some(i) = r.image {
                self.image.set_image(i);
            }
        }
    }

    fn top_bar(&mut self, ui: &mut egui::Ui) -> Option<PathBuf> {
        let mut open = None;
        ui.horizontal(|ui| {
            ui.heading(APP_NAME);
            ui.label(format!("v{APP_VERSION}"));
            if ui.button("Open...").clicked() {
                open = rfd::FileDialog::new()
                    .add_filter("MCAP", &["mcap"])
                    .pick_file();
            }
            if let Some(p) = self.file.path() {
                ui.label(format!("File: {}", p.display()));
            }
            if let Some((stage, f)) = self.loaded.stage {
                ui.add(
                    egui::ProgressBar::new(f.clamp(0.0, 1.0))
                        .desired_width(160.0)
                        .text(format!("loading {stage}")),
                );
                ui.spinner();
            }
        });
        if let Some(o) = &self.loaded.opened {
            let name = |p: &Option<PathBuf>| {
                p.as_ref()
                    .and_then(|p| p.file_name())
                    .map_or("-".to_owned(), |n| n.to_string_lossy().into_owned())
            };
            ui.weak(format!(
                "attitude: {}   recording: {}   rig: {}",
                name(&o.sources.attitude),
                name(&o.sources.recording),
                name(&o.sources.rig)
            ));
        }
        if !self.loaded.problems.is_empty() {
            egui::CollapsingHeader::new(format!("{} note(s)", self.loaded.problems.len()))
                .id_salt("problems")
                .show(ui, |ui| {
                    for p in &self.loaded.problems {
                        ui.colored_label(ui.visuals().warn_fg_color, p);
                    }
                });
        }
        open
    }

    fn right_side(&mut self, ui: &mut egui::Ui, summary: &mut FrameSummary) -> Option<f64> {
        ui.horizontal(|ui| {
            for t in Tab::ALL {
                ui.selectable_value(&mut self.tab, t, t.title());
            }
        });
        let cursor = self.timeline.t;
        let span = self.timeline.span;
        let l = &self.loaded;
        let waiting = |ui: &mut egui::Ui, what: &str| {
            if l.done {
                ui.label(format!("No {what} in these files."));
            } else {
                ui.label(format!("Loading {what}..."));
            }
        };
        match self.tab {
            Tab::Attitude => match &l.attitude {
                Some(a) => {
                    if let Some(p) = summary.pose {
                        let i = a.series.index_at(p.t);
                        let v = |c: usize| f64::from(a.series.values(c)[i]);
                        ui.label(format!(
                            "frame at {:.3} s: yaw {:.4}, pitch {:.4}, roll {:.4} deg (+-{:.1}\", {:.1}\", {:.1}\")",
                            p.t,
                            v(0),
                            v(1),
                            v(2),
                            (v(4) - v(0)) * 3600.0,
                            (v(6) - v(1)) * 3600.0,
                            (v(8) - v(2)) * 3600.0
                        ));
                    }
                    return plots::attitude_plots(ui, a, cursor, span, &mut summary.plots);
                }
                None => waiting(ui, "attitude"),
            },
            Tab::Gyro => match &l.gyro {
                Some(g) => return plots::gyro_plots(ui, g, cursor, span, &mut summary.plots),
                None => waiting(ui, "gyro samples"),
            },
            Tab::Residuals => {
                // The run's own result with its budget, above the viewer's fit of the same data.
                if let Some(r) = &l.report {
                    summary.budget = budget::budget_table(ui, r);
                }
                match &l.fit {
                    Some(f) => {
                        return plots::residual_plot(ui, f, cursor, span, &mut summary.plots);
                    }
                    None => waiting(ui, "gyro fit"),
                }
            }
            Tab::Allan => match &l.fit {
                Some(f) => plots::allan_plot(ui, f, &mut summary.plots),
                None => waiting(ui, "gyro fit"),
            },
            Tab::Calibration => {
                let cams = l
                    .opened
                    .as_ref()
                    .and_then(|o| o.scene.as_ref())
                    .map_or(&[][..], |s| &s.cameras[..]);
                summary.calibration = self.calibration.show(ui, cams, l.calibration.as_deref());
            }
        }
        None
    }

    /// Draws the whole app into `ui`: a top bar, the timeline at the bottom, and the views.
    pub fn show(&mut self, ui: &mut egui::Ui) {
        let ctx = ui.ctx().clone();
        self.start_loading(&ctx);
        self.poll_loader(&ctx);
        let dropped = ctx.input(|i| i.raw.dropped_files.first().map(|f| f.path().to_owned()));

        let now = Instant::now();
        if let Some(prev) = self.last_frame {
            self.timeline
                .advance(now.duration_since(prev).as_secs_f64().min(0.25));
        }
        self.last_frame = Some(now);

        let mut open = None;
        egui::Panel::top("gyrocal_viewer_top_panel").show(ui, |ui| {
            open = self.top_bar(ui);
        });
        egui::Panel::bottom("gyrocal_viewer_timeline").show(ui, |ui| {
            let frames = self.loaded.attitude.as_ref().map(|a| a.series.times());
            self.timeline.keys(ui, frames);
            self.timeline.ui(ui, frames);
        });
        if self.timeline.playing {
            ctx.request_repaint();
        }
        let pose = self.pose();
        self.request_frame(pose);
        let mut summary = FrameSummary {
            pose,
            ..FrameSummary::default()
        };
        let mut clicked = None;
        egui::CentralPanel::default().show(ui, |ui| {
            if let Some(message) = self.file.error_message() {
                ui.colored_label(ui.visuals().error_fg_color, message);
                return;
            }
            if matches!(self.file, FileState::NoFile) {
                ui.label(NO_FILE_TEXT);
                return;
            }
            if let Some(e) = &self.loaded.failed {
                ui.colored_label(ui.visuals().error_fg_color, format!("Error: {e}"));
                return;
            }
            let full = ui.available_rect_before_wrap();
            let left_w = (full.width() * 0.5).floor();
            let left = egui::Rect::from_min_size(full.min, egui::vec2(left_w - 4.0, full.height()));
            let right = egui::Rect::from_min_max(
                egui::pos2(full.min.x + left_w + 4.0, full.min.y),
                full.max,
            );
            let h3d = (full.height() * 0.55).floor();
            let top = egui::Rect::from_min_size(left.min, egui::vec2(left.width(), h3d));
            let bottom =
                egui::Rect::from_min_max(egui::pos2(left.min.x, left.min.y + h3d + 4.0), left.max);
            let scene = self.loaded.opened.as_ref().and_then(|o| o.scene.as_ref());
            let separation = pose
                .map(|p| p.separation_mm)
                .filter(|s| s.is_finite())
                .or_else(|| scene.and_then(|s| s.rig.beams.separation_mm))
                .unwrap_or(0.0);
            ui.scope_builder(egui::UiBuilder::new().max_rect(top), |ui| {
                summary.view3d = self.view3d.show(
                    ui,
                    scene,
                    self.loaded.attitude.as_ref(),
                    pose,
                    separation,
                    self.spots.as_ref(),
                );
            });
            ui.scope_builder(egui::UiBuilder::new().max_rect(bottom), |ui| {
                let cams = scene.map_or(&[][..], |s| &s.cameras[..]);
                summary.image = self.image.show(ui, cams, self.spots.as_ref());
            });
            ui.scope_builder(egui::UiBuilder::new().max_rect(right), |ui| {
                clicked = self.right_side(ui, &mut summary);
            });
        });
        if let Some(t) = clicked {
            self.timeline.playing = false;
            self.timeline.set(t);
        }
        if self.first_frame.is_none() && pose.is_some() {
            self.first_frame = Some(self.created.elapsed().as_secs_f64());
        }
        self.last = summary;
        if let Some(p) = open.or(dropped) {
            self.open(p);
        }
    }
}

impl eframe::App for ViewerApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        self.show(ui);
    }
}
