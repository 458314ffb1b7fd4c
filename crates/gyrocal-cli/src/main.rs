//! `gyrocal`: calibrate cameras and gyros against an optical attitude reference.

mod attitude;
mod calibrate_camera;
mod calibrate_cameras;
mod calibrate_gyro;
mod calibrate_rig;
mod certificate;
mod demo;
mod flags;
mod gyro_design;
mod inspect;
mod report;
mod run;
mod simulate;
mod uncertainty;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Calibrate cameras and gyroscopes against an optical attitude reference (two laser beams
/// fixed to the model, four spots on two screens, four cameras).
#[derive(Debug, Parser)]
#[command(name = "gyrocal", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// Parsed once per run: the size of the largest variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Subcommand)]
enum Command {
    /// The model's attitude trajectory from a recording: spots, their 3D positions, the pose
    /// and its covariance, written as MCAP and CSV.
    Attitude(attitude::Args),
    /// The calibration certificate of a run's results: every coefficient with its expanded
    /// uncertainty and budget, a specification's verdict, the evidence (HTML; PDF with --pdf).
    Certificate(certificate::Args),
    /// Calibrate one camera (Tsai's method) from a point file of `xw yw zw u v` lines.
    CalibrateCamera(calibrate_camera::Args),
    /// Calibrate every camera of a rig from the marker sequence of a recording.
    CalibrateCameras(calibrate_cameras::Args),
    /// Calibrate the gyro (scale factors, misalignment, bias, g-sensitivity, clock offset,
    /// noise) against the attitude measured from the recording's images.
    CalibrateGyro(calibrate_gyro::Args),
    /// Self-calibrate the rig: cameras, markers, screens and beams adjusted together from the
    /// marker sequence and the spot frames of a recording; names markers whose survey the
    /// images contradict.
    CalibrateRig(calibrate_rig::Args),
    /// The whole job on a simulated recording of the paper's rig: cameras, attitude, gyro,
    /// each compared with the truth.
    Demo(demo::Args),
    /// Show what an MCAP recording holds: topics, schemas, encodings, counts, rates, gaps,
    /// compression (any MCAP file).
    Inspect(inspect::Args),
    /// The whole chain on a recording: cameras, attitude, gyro model, report.
    Run(run::Args),
    /// Simulate a recording of a rig (default: the paper's) with its ground truth beside it.
    Simulate(simulate::Args),
    /// The attitude error analysis: the paper's, a full propagation, the Cramer-Rao bound and
    /// Monte Carlo, side by side over a range of attitudes.
    Uncertainty(uncertainty::Args),
}

/// Exit status of an interrupted run (128 + SIGINT, as shells report it).
const EXIT_INTERRUPTED: u8 = 130;

fn main() -> ExitCode {
    let cli = Cli::parse();
    // The first Ctrl-C asks the run to stop at its next frame and abandons every output not
    // yet in place; a second one exits at once.
    let handler = ctrlc::set_handler(|| {
        if gyrocal_output::interrupt::request() {
            std::process::exit(i32::from(EXIT_INTERRUPTED));
        }
        eprintln!(
            "\nstopping (outputs not yet complete will not be written; Ctrl-C again to quit now)"
        );
    });
    if let Err(e) = handler {
        eprintln!("warning: Ctrl-C will stop the run abruptly: {e}");
    }
    let result = match cli.command {
        Command::Attitude(args) => attitude::run(&args),
        Command::Certificate(args) => certificate::run(&args),
        Command::CalibrateCamera(args) => calibrate_camera::run(&args),
        Command::CalibrateCameras(args) => calibrate_cameras::run(&args),
        Command::CalibrateGyro(args) => calibrate_gyro::run(&args),
        Command::CalibrateRig(args) => calibrate_rig::run(&args),
        Command::Demo(args) => demo::run(&args),
        Command::Inspect(args) => inspect::run(&args),
        Command::Run(args) => run::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Uncertainty(args) => uncertainty::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(_) if gyrocal_output::interrupt::requested() => {
            eprintln!("interrupted: no incomplete output was left in place");
            ExitCode::from(EXIT_INTERRUPTED)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
