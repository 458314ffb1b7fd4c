//! Desktop viewer for gyrocal recordings and calibration results.
//!
//! For now this is only the application shell: a window with the app name and version
//! in a top panel and, in the central panel, the file given on the command line (or a
//! hint that none is open). Loading MCAP recordings and results comes later.
//!
//! The UI lives here (rather than in `main.rs`) so that it can be tested headlessly
//! with `egui_kittest`.

use std::io;
use std::path::{Path, PathBuf};

/// The application name, also used as the window title.
pub const APP_NAME: &str = "gyrocal viewer";

/// The application version (the crate version).
pub const APP_VERSION: &str = env!("CARGO_PKG_VERSION");

/// Text shown in the central panel when no file was given.
pub const NO_FILE_TEXT: &str =
    "No file open — pass a recording or result file (MCAP) on the command line";

/// What the viewer knows about the file it was asked to open.
///
/// Determined once, when the [`ViewerApp`] is created; nothing is parsed yet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FileState {
    /// No file was given.
    NoFile,
    /// The path exists and is a file (its contents are not loaded yet).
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

/// The viewer application: its state and its UI.
///
/// Use it with eframe (it implements [`eframe::App`]) or draw it into any
/// [`egui::Ui`] with [`ViewerApp::show`].
#[derive(Debug, Clone)]
pub struct ViewerApp {
    file: FileState,
}

impl ViewerApp {
    /// Creates the app for the file at `path` (or with no file if `None`).
    ///
    /// The path is only checked for existence here; a missing or unusable path is
    /// reported in the UI, not as an error.
    pub fn new(path: Option<PathBuf>) -> Self {
        Self {
            file: FileState::probe(path),
        }
    }

    /// What the app knows about its file.
    pub fn file_state(&self) -> &FileState {
        &self.file
    }

    /// Draws the whole app into `ui`: a top panel with name and version, and a
    /// central panel with the file status.
    pub fn show(&mut self, ui: &mut egui::Ui) {
        egui::Panel::top("gyrocal_viewer_top_panel").show(ui, |ui| {
            ui.horizontal(|ui| {
                ui.heading(APP_NAME);
                ui.label(format!("v{APP_VERSION}"));
            });
        });

        egui::CentralPanel::default().show(ui, |ui| match &self.file {
            FileState::NoFile => {
                ui.label(NO_FILE_TEXT);
            }
            FileState::Open(path) => {
                ui.label(format!("File: {}", path.display()));
                ui.weak("(Contents are not loaded yet: MCAP loading is not implemented.)");
            }
            state => {
                if let Some(message) = state.error_message() {
                    ui.colored_label(ui.visuals().error_fg_color, message);
                }
            }
        });
    }
}

impl eframe::App for ViewerApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        self.show(ui);
    }
}
