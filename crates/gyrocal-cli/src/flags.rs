//! Flags several subcommands share, declared once and flattened into each subcommand's options.
//!
//! Each flag keeps its name and meaning everywhere; a subcommand whose outputs call for other
//! words in its help replaces the help text with `#[command(mut_arg("force", |a| a.help(..)))]`.

use anyhow::Result;
use gyrocal_core::camera::Camera;
use gyrocal_io::files::rig::Rig;
use std::path::PathBuf;

/// `--force`: replace existing outputs.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct Force {
    /// Replace existing outputs.
    #[arg(long)]
    pub force: bool,
}

/// `--json`: print machine-readable JSON instead of text.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct Json {
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `--quiet`: no progress bar.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct Quiet {
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// `--cameras DIR`: the calibrated cameras from camera files instead of the rig's.
#[derive(Debug, Clone, clap::Args)]
pub struct CamerasDir {
    /// Directory of camera files `<camera id>.json` (from `calibrate-cameras`); default: the
    /// rig's `calibration` files.
    #[arg(long)]
    pub cameras: Option<PathBuf>,
}

impl CamerasDir {
    /// The calibrated cameras, in the rig's order (see [`crate::attitude::load_cameras`]).
    pub fn load(&self, rig: &Rig) -> Result<Vec<Camera>> {
        crate::attitude::load_cameras(rig, self.cameras.as_deref())
    }
}
