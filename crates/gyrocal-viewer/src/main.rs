//! `gyrocal-viewer [FILE]`: opens the gyrocal viewer window, optionally on `FILE`;
//! `--screenshot OUT.png` renders the window once everything is loaded and exits.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use clap::Parser;
use gyrocal_viewer::data::Inputs;
use gyrocal_viewer::screenshot::{Outcome, ScreenshotApp, ScreenshotOptions};
use gyrocal_viewer::{APP_NAME, Tab, ViewerApp};

/// The gyrocal viewer: a recording or result file (MCAP) on one timeline, in 3D, plots and
/// images. Companions (the recording or the attitude result, `*.rig.toml`, `<camera>.json`)
/// are found beside FILE unless given.
#[derive(Debug, Parser)]
#[command(name = "gyrocal-viewer", version)]
struct Args {
    /// A gyrocal attitude result or recording (MCAP).
    file: Option<PathBuf>,
    /// The rig (TOML); default: the `*.rig.toml` beside FILE.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// The recording (MCAP); default: the recording beside FILE.
    #[arg(long)]
    recording: Option<PathBuf>,
    /// The attitude result (MCAP); default: the attitude result beside FILE.
    #[arg(long)]
    attitude: Option<PathBuf>,
    /// Render the window to this PNG once everything is loaded, then exit (needs a display:
    /// under CI, `xvfb-run`).
    #[arg(long, value_name = "OUT.png", requires = "file")]
    screenshot: Option<PathBuf>,
    /// The time to show (s from the first frame).
    #[arg(long, value_name = "T")]
    time: Option<f64>,
    /// The tab on the right: attitude, gyro, residuals, allan, calibration.
    #[arg(long, default_value = "attitude", value_parser = parse_tab)]
    tab: Tab,
    /// Window size, WIDTHxHEIGHT in points.
    #[arg(long, default_value = "1400x860", value_parser = parse_size)]
    size: [f32; 2],
    /// Screenshot mode gives up after this many seconds.
    #[arg(long, default_value_t = 600.0)]
    timeout_s: f64,
}

fn parse_tab(s: &str) -> Result<Tab, String> {
    Tab::parse(s).ok_or_else(|| {
        format!("unknown tab `{s}`: one of attitude, gyro, residuals, allan, calibration")
    })
}

fn parse_size(s: &str) -> Result<[f32; 2], String> {
    let bad = || format!("`{s}` is not WIDTHxHEIGHT (e.g. 1400x860)");
    let (w, h) = s.split_once('x').ok_or_else(bad)?;
    let w: f32 = w.trim().parse().map_err(|_| bad())?;
    let h: f32 = h.trim().parse().map_err(|_| bad())?;
    if !(w >= 200.0 && h >= 150.0 && w <= 8192.0 && h <= 8192.0) {
        return Err(format!(
            "window size {s} out of range (200x150 to 8192x8192)"
        ));
    }
    Ok([w, h])
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Some(t) = args.time
        && !t.is_finite()
    {
        eprintln!("error: --time must be a finite number of seconds, not {t}");
        return ExitCode::from(2);
    }
    let inputs = args.file.clone().map(|file| Inputs {
        file,
        rig: args.rig.clone(),
        recording: args.recording.clone(),
        attitude: args.attitude.clone(),
    });
    let app = ViewerApp::with_inputs(inputs);
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title(APP_NAME)
            .with_inner_size(args.size)
            .with_drag_and_drop(true),
        ..Default::default()
    };
    let outcome: Outcome = Arc::new(Mutex::new(None));
    let result = match args.screenshot {
        Some(out) => {
            let opts = ScreenshotOptions {
                out,
                time: args.time,
                tab: args.tab,
                timeout: Duration::from_secs_f64(args.timeout_s.max(1.0)),
            };
            let shared = outcome.clone();
            eframe::run_native(
                APP_NAME,
                options,
                Box::new(move |_cc| Ok(Box::new(ScreenshotApp::new(app, opts, shared)))),
            )
        }
        None => {
            let mut app = app;
            app.tab = args.tab;
            if let Some(t) = args.time {
                app.timeline.t = t;
            }
            eframe::run_native(APP_NAME, options, Box::new(move |_cc| Ok(Box::new(app))))
        }
    };
    if let Err(err) = result {
        eprintln!("error: {err}");
        return ExitCode::FAILURE;
    }
    match outcome.lock().unwrap_or_else(|e| e.into_inner()).take() {
        Some(Ok(line)) => {
            eprintln!("{line}");
            ExitCode::SUCCESS
        }
        Some(Err(e)) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
        None => ExitCode::SUCCESS,
    }
}
