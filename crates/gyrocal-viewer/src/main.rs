//! `gyrocal-viewer [FILE]`: opens the gyrocal viewer window, optionally on `FILE`.

use std::path::PathBuf;
use std::process::ExitCode;

use gyrocal_viewer::{APP_NAME, APP_VERSION, ViewerApp};

const USAGE: &str =
    "usage: gyrocal-viewer [FILE]\n\n  FILE  a gyrocal recording or result file (MCAP)";

fn main() -> ExitCode {
    let mut args = std::env::args_os().skip(1);
    let path = args.next().map(PathBuf::from);
    if args.next().is_some() {
        eprintln!("error: too many arguments\n{USAGE}");
        return ExitCode::from(2);
    }
    match path.as_deref().and_then(|p| p.to_str()) {
        Some("-h" | "--help") => {
            println!("{APP_NAME} {APP_VERSION}\n{USAGE}");
            return ExitCode::SUCCESS;
        }
        Some("-V" | "--version") => {
            println!("{APP_NAME} {APP_VERSION}");
            return ExitCode::SUCCESS;
        }
        _ => {}
    }

    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title(APP_NAME)
            .with_inner_size([800.0, 500.0]),
        ..Default::default()
    };
    let result = eframe::run_native(
        APP_NAME,
        options,
        Box::new(move |_cc| Ok(Box::new(ViewerApp::new(path)))),
    );
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err}");
            ExitCode::FAILURE
        }
    }
}
