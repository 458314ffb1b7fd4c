//! Scrubbing speed: opens a file in the viewer (headless, egui_kittest without a renderer),
//! waits until it has loaded, then moves the timeline across the whole file in equal steps,
//! one frame per step, on each tab with a time plot, and prints the frame times (the UI's
//! CPU work: layout, decimation, the 3D view's and plots' shapes; no GPU rasterisation).
//!
//! ```sh
//! cargo run --release -p gyrocal-viewer --example scrub -- FILE [STEPS]
//! ```

use egui_kittest::Harness;
use gyrocal_viewer::{Tab, ViewerApp};
use std::process::ExitCode;
use std::time::{Duration, Instant};

fn main() -> ExitCode {
    let mut args = std::env::args().skip(1);
    let Some(file) = args.next() else {
        eprintln!("usage: scrub FILE [STEPS]");
        return ExitCode::from(2);
    };
    let steps: usize = match args.next().map(|s| s.parse()) {
        None => 600,
        Some(Ok(n)) if n > 1 => n,
        Some(_) => {
            eprintln!("error: STEPS must be an integer above 1");
            return ExitCode::from(2);
        }
    };
    let mut h = Harness::builder()
        .with_size(egui::vec2(1400.0, 860.0))
        .build_ui_state(
            |ui, app: &mut ViewerApp| app.show(ui),
            ViewerApp::new(Some(file.into())),
        );
    let start = Instant::now();
    let mut idle = 0;
    while idle < 3 {
        h.step();
        if h.state().is_idle() {
            idle += 1;
        } else {
            idle = 0;
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    if let Some(e) = h.state().load_error() {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    println!("loaded in {:.2} s", start.elapsed().as_secs_f64());
    let (t0, t1) = h.state().timeline.span;
    for tab in [Tab::Attitude, Tab::Gyro, Tab::Residuals] {
        h.state_mut().tab = tab;
        h.step();
        let mut times = Vec::with_capacity(steps);
        let mut points = 0;
        for i in 0..steps {
            let t = t0 + (t1 - t0) * i as f64 / (steps - 1) as f64;
            h.state_mut().timeline.set(t);
            let f = Instant::now();
            h.step();
            times.push(f.elapsed().as_secs_f64() * 1e3);
            points = points.max(h.state().summary().plots.points);
        }
        times.sort_by(f64::total_cmp);
        let q = |p: f64| times[((times.len() - 1) as f64 * p) as usize];
        println!(
            "{:<10} {steps} frames across {:.0} s: median {:.2} ms, 95th percentile {:.2} ms, \
             max {:.2} ms ({:.0} frames/s at the median); up to {points} plot points per frame",
            tab.title(),
            t1 - t0,
            q(0.5),
            q(0.95),
            q(1.0),
            1e3 / q(0.5)
        );
    }
    ExitCode::SUCCESS
}
