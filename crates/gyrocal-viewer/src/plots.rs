//! The plots (egui_plot), each with a cursor at the timeline's time; a click in a time plot
//! moves the timeline there. Time plots share their time axis. Every line is decimated to the
//! visible range and the plot's width ([`crate::decimate`]), so an hour of 1 kHz samples pans
//! and zooms as smoothly as a second of them.

use crate::data::{AttitudeTrack, FitTrack, GyroTrack, ch};
use crate::decimate::Series;
use egui::{Color32, Id, Ui};
use egui_plot::{FilledArea, Legend, Line, Plot, PlotPoints, PlotUi, VLine};

/// Colours of the x, y, z (yaw, pitch, roll) axes.
pub const AXIS_COLOURS: [Color32; 3] = [
    Color32::from_rgb(230, 80, 70),
    Color32::from_rgb(90, 190, 90),
    Color32::from_rgb(80, 140, 240),
];

/// Names of the attitude angles.
pub const ANGLE_NAMES: [&str; 3] = ["yaw", "pitch", "roll"];

/// Names of the gyro axes.
pub const AXIS_NAMES: [&str; 3] = ["x", "y", "z"];

/// How many points a line gets per pixel of plot width (min and max per column).
const POINTS_PER_PIXEL: f32 = 2.0;

/// What a frame of plots drew: total points, for the tests and the scrubbing benchmark.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlotStats {
    /// Points handed to egui_plot.
    pub points: usize,
    /// Plots drawn.
    pub plots: usize,
}

fn time_group() -> Id {
    Id::unique("gyrocal-viewer-time-axis")
}

/// A time plot; `add` draws its items for the visible range `(t0, t1)` with at most `n`
/// points per line and returns how many it drew. Returns the time clicked, if any.
fn time_plot(
    ui: &mut Ui,
    id: &str,
    height: f32,
    y_label: &str,
    cursor: f64,
    span: (f64, f64),
    stats: &mut PlotStats,
    add: impl FnOnce(&mut PlotUi<'_>, f64, f64, usize) -> usize,
) -> Option<f64> {
    let n = (ui.available_width() * POINTS_PER_PIXEL).max(64.0) as usize;
    let response = Plot::new(id)
        .height(height)
        .legend(Legend::default().position(egui_plot::Corner::RightTop))
        .link_axis(time_group(), [true, false])
        .link_cursor(time_group(), [true, false])
        .x_axis_label("time (s)")
        .y_axis_label(y_label)
        .show(ui, |pu| {
            let b = pu.plot_bounds();
            let (t0, t1) = if b.is_valid_x() && b.width() > 0.0 {
                (b.min()[0], b.max()[0])
            } else {
                span
            };
            let drawn = add(pu, t0, t1, n);
            pu.vline(
                VLine::new("time", cursor)
                    .color(Color32::from_rgb(250, 220, 90))
                    .width(1.5),
            );
            let clicked = pu
                .response()
                .clicked()
                .then(|| pu.pointer_coordinate())
                .flatten();
            (drawn, clicked.map(|p| p.x))
        });
    stats.points += response.inner.0;
    stats.plots += 1;
    response.inner.1
}

fn line(pu: &mut PlotUi<'_>, name: &str, pts: Vec<[f64; 2]>, colour: Color32, width: f32) -> usize {
    let n = pts.len();
    pu.line(
        Line::new(name, PlotPoints::new(pts))
            .color(colour)
            .width(width),
    );
    n
}

/// Yaw, pitch and roll with their +-1 sigma bands, one plot each.
pub fn attitude_plots(
    ui: &mut Ui,
    track: &AttitudeTrack,
    cursor: f64,
    span: (f64, f64),
    stats: &mut PlotStats,
) -> Option<f64> {
    let h = ((ui.available_height() - 12.0) / 3.0).max(60.0);
    let mut clicked = None;
    for k in 0..3 {
        let s = &track.series;
        let c = time_plot(
            ui,
            &format!("attitude-{k}"),
            h,
            &format!("{} (deg)", ANGLE_NAMES[k]),
            cursor,
            span,
            stats,
            |pu, t0, t1, n| {
                let (xs, lo, hi) = s.decimate_band(ch::LOWER[k], ch::UPPER[k], t0, t1, n);
                let mut drawn = xs.len() * 2;
                pu.add(
                    FilledArea::new("+-1 sigma", &xs, &lo, &hi)
                        .fill_color(AXIS_COLOURS[k].gamma_multiply(0.3)),
                );
                drawn += line(
                    pu,
                    ANGLE_NAMES[k],
                    s.decimate(ch::ANGLES[k], t0, t1, n),
                    AXIS_COLOURS[k],
                    1.5,
                );
                drawn
            },
        );
        clicked = clicked.or(c);
    }
    clicked
}

/// Per axis, the gyro's raw output and the reference rate from the attitude.
pub fn gyro_plots(
    ui: &mut Ui,
    track: &GyroTrack,
    cursor: f64,
    span: (f64, f64),
    stats: &mut PlotStats,
) -> Option<f64> {
    let h = ((ui.available_height() - 12.0) / 3.0).max(60.0);
    let mut clicked = None;
    for k in 0..3 {
        let c = time_plot(
            ui,
            &format!("gyro-{k}"),
            h,
            &format!("rate {} (deg/s)", AXIS_NAMES[k]),
            cursor,
            span,
            stats,
            |pu, t0, t1, n| {
                let mut drawn = line(
                    pu,
                    &format!("gyro {}", AXIS_NAMES[k]),
                    track.raw.decimate(k, t0, t1, n),
                    AXIS_COLOURS[k].gamma_multiply(0.7),
                    1.0,
                );
                if let Some(r) = &track.reference {
                    drawn += line(
                        pu,
                        &format!("reference {}", AXIS_NAMES[k]),
                        r.decimate(k, t0, t1, n),
                        Color32::from_gray(230),
                        1.5,
                    );
                }
                drawn
            },
        );
        clicked = clicked.or(c);
    }
    clicked
}

/// The fit's residual angles per attitude interval, per axis.
pub fn residual_plot(
    ui: &mut Ui,
    fit: &FitTrack,
    cursor: f64,
    span: (f64, f64),
    stats: &mut PlotStats,
) -> Option<f64> {
    let r = &fit.result.report;
    // The fit's own check of its linear regime, as the summary text gives it.
    let regime = match &r.linearity {
        Some(l) if !l.holds => format!(
            "; outside its linear regime ({}): the uncertainties do not describe the errors",
            l.failure.as_deref().unwrap_or("a rise far from 1")
        ),
        _ => String::new(),
    };
    ui.label(format!(
        "residual RMS {:.3}\" over {} intervals, chi2/dof {:.3}{regime}",
        r.residual_rms_arcsec, r.intervals, r.chi2_per_dof
    ));
    let h = (ui.available_height() - 8.0).max(80.0);
    time_plot(
        ui,
        "residuals",
        h,
        "residual (arcsec)",
        cursor,
        span,
        stats,
        |pu, t0, t1, n| {
            (0..3)
                .map(|k| {
                    line(
                        pu,
                        &format!("residual {}", AXIS_NAMES[k]),
                        fit.residuals.decimate(k, t0, t1, n),
                        AXIS_COLOURS[k],
                        1.0,
                    )
                })
                .sum()
        },
    )
}

fn pow10_label(mark: egui_plot::GridMark, _: &std::ops::RangeInclusive<f64>) -> String {
    let v = 10f64.powf(mark.value);
    if (mark.value - mark.value.round()).abs() < 1e-9 {
        format!("{v:e}")
    } else {
        String::new()
    }
}

/// The Allan deviation of the residual rate on log-log axes, per axis, with the noise terms
/// read from it.
pub fn allan_plot(ui: &mut Ui, fit: &FitTrack, stats: &mut PlotStats) {
    let Some(a) = fit.allan() else {
        ui.label("No Allan deviation: the run is too short (fewer than 64 attitude intervals).");
        return;
    };
    let deg_h = 180.0 / std::f64::consts::PI * 3600.0;
    ui.horizontal_wrapped(|ui| {
        for k in 0..3 {
            let arw = a.angle_random_walk_deg_sqrt_h[k]
                .map_or("-".to_owned(), |v| format!("{:.4}", v.value));
            let bi = &a.bias_instability_deg_h[k];
            ui.colored_label(
                AXIS_COLOURS[k],
                format!(
                    "{}: ARW {arw} deg/sqrt(h), bias instability {:.4} deg/h{}",
                    AXIS_NAMES[k],
                    bi.value,
                    if a.bias_instability_seen[k] {
                        ""
                    } else {
                        " (bound)"
                    }
                ),
            );
        }
    });
    let h = (ui.available_height() - 8.0).max(80.0);
    Plot::new("allan")
        .height(h)
        .legend(Legend::default())
        .x_axis_label("tau (s)")
        .y_axis_label("Allan deviation (deg/h)")
        .x_grid_spacer(egui_plot::log_grid_spacer(10))
        .y_grid_spacer(egui_plot::log_grid_spacer(10))
        .x_axis_formatter(pow10_label)
        .y_axis_formatter(pow10_label)
        .label_formatter(|h| {
            let p = match h {
                egui_plot::HoverPosition::NearDataPoint { position, .. } => *position,
                egui_plot::HoverPosition::Elsewhere { position } => *position,
            };
            Some(format!(
                "tau {:.3e} s\n{:.3e} deg/h",
                10f64.powf(p.x),
                10f64.powf(p.y)
            ))
        })
        .show(ui, |pu| {
            for k in 0..3 {
                let pts: Vec<[f64; 2]> = a
                    .taus_s
                    .iter()
                    .zip(&a.adev_rad_s)
                    .filter(|(t, d)| **t > 0.0 && d[k] > 0.0)
                    .map(|(t, d)| [t.log10(), (d[k] * deg_h).log10()])
                    .collect();
                stats.points += pts.len();
                pu.line(
                    Line::new(format!("axis {}", AXIS_NAMES[k]), PlotPoints::new(pts))
                        .color(AXIS_COLOURS[k])
                        .width(1.5),
                );
            }
        });
    stats.plots += 1;
}

/// Points of a series drawn for a range, for tests: what a plot of `width` pixels shows.
pub fn points_for(series: &Series, channel: usize, t0: f64, t1: f64, width: f32) -> usize {
    series
        .decimate(channel, t0, t1, (width * POINTS_PER_PIXEL) as usize)
        .len()
}
