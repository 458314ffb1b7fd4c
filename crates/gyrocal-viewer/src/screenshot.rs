//! `--screenshot OUT.png`: run the real window until everything is loaded and the frame at the
//! requested time has its image, save what the window shows as a PNG and close. Used for the
//! README's picture and to time opening a file (the times go to stderr).

use crate::{Tab, ViewerApp};
use egui::ColorImage;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What the screenshot run asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct ScreenshotOptions {
    /// The PNG to write.
    pub out: PathBuf,
    /// The time to show (s from the first frame); the start if `None`.
    pub time: Option<f64>,
    /// The tab to show on the right.
    pub tab: Tab,
    /// Give up after this long.
    pub timeout: Duration,
}

/// The outcome, shared with `main`: `Ok` with a line to print, or the error.
pub type Outcome = Arc<Mutex<Option<Result<String, String>>>>;

#[derive(Debug)]
enum Phase {
    Loading,
    Settling(u32),
    Requested(Receiver<Arc<ColorImage>>),
    Finished,
}

/// The viewer wrapped to take one screenshot.
#[derive(Debug)]
pub struct ScreenshotApp {
    app: ViewerApp,
    options: ScreenshotOptions,
    phase: Phase,
    time_set: bool,
    first_reported: bool,
    started: Instant,
    outcome: Outcome,
}

impl ScreenshotApp {
    /// Wraps `app`; the result lands in `outcome`.
    pub fn new(mut app: ViewerApp, options: ScreenshotOptions, outcome: Outcome) -> Self {
        app.tab = options.tab;
        ScreenshotApp {
            app,
            time_set: options.time.is_none(),
            first_reported: false,
            options,
            phase: Phase::Loading,
            started: Instant::now(),
            outcome,
        }
    }

    fn finish(&mut self, ctx: &egui::Context, result: Result<String, String>) {
        *self.outcome.lock().unwrap_or_else(|e| e.into_inner()) = Some(result);
        self.phase = Phase::Finished;
        ctx.send_viewport_cmd(egui::ViewportCommand::Close);
    }
}

/// Writes an egui image as an RGB PNG (the window is opaque: alpha would only add bytes).
pub fn write_png(path: &Path, image: &ColorImage) -> Result<(), String> {
    let err = |e: &dyn std::fmt::Display| format!("writing {}: {e}", path.display());
    let file = std::fs::File::create(path).map_err(|e| err(&e))?;
    let [w, h] = image.size;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::High);
    let mut writer = enc.write_header().map_err(|e| err(&e))?;
    let data: Vec<u8> = image
        .pixels
        .iter()
        .flat_map(|c| {
            let [r, g, b, _] = c.to_srgba_unmultiplied();
            [r, g, b]
        })
        .collect();
    writer.write_image_data(&data).map_err(|e| err(&e))?;
    writer.finish().map_err(|e| err(&e))
}

impl eframe::App for ScreenshotApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let ctx = ui.ctx().clone();
        self.app.show(ui);
        ctx.request_repaint();
        if matches!(self.phase, Phase::Finished) {
            return;
        }
        if let (false, Some(t)) = (self.first_reported, self.app.first_frame_s()) {
            eprintln!("first frame with a pose drawn {t:.3} s after start");
            self.first_reported = true;
        }
        if self.started.elapsed() > self.options.timeout {
            let e = format!(
                "screenshot: gave up after {:.0} s (still loading or decoding)",
                self.options.timeout.as_secs_f64()
            );
            self.finish(&ctx, Err(e));
            return;
        }
        if let Some(e) = self.app.load_error() {
            let e = format!("cannot open the file: {e}");
            self.finish(&ctx, Err(e));
            return;
        }
        if let Some(e) = self.app.file_state().error_message() {
            self.finish(&ctx, Err(e));
            return;
        }
        if !self.time_set && self.app.attitude().is_some() {
            if let Some(t) = self.options.time {
                self.app.timeline.set(t);
            }
            self.time_set = true;
        }
        let idle = self.app.is_idle() && self.time_set;
        self.phase = match std::mem::replace(&mut self.phase, Phase::Loading) {
            Phase::Loading if idle => Phase::Settling(0),
            // A few frames after the last data arrived, so that plots have laid out and the
            // image's texture is on screen.
            Phase::Settling(n) if idle && n >= 3 => {
                let (tx, rx) = channel();
                ctx.request_screenshot(move |img| {
                    let _ = tx.send(img);
                });
                Phase::Requested(rx)
            }
            Phase::Settling(n) if idle => Phase::Settling(n + 1),
            Phase::Settling(_) => Phase::Loading,
            Phase::Requested(rx) => match rx.try_recv() {
                Ok(img) => {
                    let result = write_png(&self.options.out, &img).map(|()| {
                        format!(
                            "wrote {} ({}x{}); first frame with a pose {:.3} s after start, \
                             loading done {:.3} s after start",
                            self.options.out.display(),
                            img.size[0],
                            img.size[1],
                            self.app.first_frame_s().unwrap_or(f64::NAN),
                            self.app.load_time_s().unwrap_or(f64::NAN)
                        )
                    });
                    self.finish(&ctx, result);
                    return;
                }
                Err(_) => Phase::Requested(rx),
            },
            other => other,
        };
    }
}
