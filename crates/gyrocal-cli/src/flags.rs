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

/// `--live [ADDR]`: serve the attitude output's channels to Foxglove while they are written.
#[derive(Debug, Clone, clap::Args)]
pub struct Live {
    /// Stream the attitude output live over the Foxglove WebSocket protocol while the run goes
    /// (open the printed ws:// URL in Foxglove: Open connection, Foxglove WebSocket). ADDR is
    /// HOST:PORT, loopback by default (127.0.0.1:8765); port 0 picks a free one.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = gyrocal_mcap::live::DEFAULT_ADDRESS)]
    pub live: Option<String>,
    /// With --live, wait up to this long (s) for a viewer to connect before the run starts,
    /// so that it sees the run from its first frame.
    #[arg(long, value_name = "S", default_value_t = 0.0, requires = "live")]
    pub live_wait_s: f64,
}

impl Live {
    /// Starts the server if asked, printing its URL on stderr (stdout stays the result's).
    pub fn start(&self) -> Result<Option<gyrocal_mcap::live::LiveServer>> {
        let Some(addr) = &self.live else {
            return Ok(None);
        };
        let mut server = gyrocal_mcap::live::LiveServer::start(addr)?;
        eprintln!(
            "live view: {} (Foxglove: Open connection, Foxglove WebSocket)",
            server.url()
        );
        if self.live_wait_s > 0.0 {
            let wait = std::time::Duration::try_from_secs_f64(self.live_wait_s)
                .map_err(|e| anyhow::anyhow!("--live-wait-s {}: {e}", self.live_wait_s))?;
            if !server.wait_for_viewer(wait) {
                eprintln!(
                    "live view: no viewer after {} s; going on",
                    self.live_wait_s
                );
            }
        }
        Ok(Some(server))
    }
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
