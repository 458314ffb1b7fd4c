//! The gyro report's plots as PNG: the Allan deviation of the residuals (log-log, one curve per
//! axis with the fitted four-term noise model) and the residuals over time (three stacked
//! panels, optionally with the residual accumulated into an angle).
//!
//! The renderers take plain data ([`AllanPlot`], [`ResidualPlot`]) so that the command line,
//! the viewer and the Python package can draw the same pictures from numbers they already
//! have; [`gyro_plots`] builds both from a fit. Drawing uses `plotters`' bitmap backend with
//! DejaVu Sans bundled as bytes (no system font libraries), into an RGB buffer encoded by
//! `image`; files are written atomically and never replace an existing file unless asked
//! ([`gyrocal_output::write_atomic`]).

use gyrocal_core::gyro::allan::{NoiseTerm, fit_noise};
use gyrocal_core::gyro::{AttitudeSample, GyroFitOptions, GyroSample, residuals};
use gyrocal_io::gyro::{AllanReport, GyroResult};
use gyrocal_output::write::{WriteError, write_atomic};
use plotters::coord::ranged1d::Ranged;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// File name of the Allan deviation plot in an output directory.
pub use gyrocal_io::run::ALLAN_PNG;
/// File name of the residuals plot in an output directory.
pub use gyrocal_io::run::RESIDUALS_PNG;
/// Size (pixels) of the Allan deviation plot.
pub const ALLAN_SIZE: (u32, u32) = (1000, 700);
/// Size (pixels) of the residuals plot.
pub const RESIDUALS_SIZE: (u32, u32) = (1200, 900);
/// Smallest plot accepted: below it the axis labels no longer fit.
pub const MIN_SIZE: (u32, u32) = (320, 240);

/// The background (white).
pub const BACKGROUND: [u8; 3] = [255, 255, 255];
/// The colour of each axis' curve (x, y, z), so that tests and other front ends can find or
/// match them.
pub const AXIS_COLORS: [[u8; 3]; 3] = [[200, 30, 30], [20, 140, 40], [30, 70, 200]];
/// The colour of the fitted model curve of each axis (a lighter shade of the axis colour).
pub const MODEL_COLORS: [[u8; 3]; 3] = [[240, 150, 150], [130, 210, 140], [140, 170, 245]];
/// The colour of the accumulated angle (right-hand axis of the residual panels).
pub const ACCUMULATED_COLOR: [u8; 3] = [150, 150, 150];

const AXES: [&str; 3] = ["x", "y", "z"];
/// rad/s to deg/h.
const DEG_H_PER_RAD_S: f64 = 180.0 / std::f64::consts::PI * 3600.0;
/// rad to arcsec.
const ARCSEC_PER_RAD: f64 = 180.0 / std::f64::consts::PI * 3600.0;
/// The family name the bundled font is registered under: plotters' default for labels.
const FONT: &str = "sans-serif";

/// Why a plot could not be drawn (before any file is involved).
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The image size is too small for the labels.
    #[error("a {width} x {height} pixel plot is too small: at least {min_w} x {min_h}")]
    Size {
        /// Width asked for.
        width: u32,
        /// Height asked for.
        height: u32,
        /// Smallest width.
        min_w: u32,
        /// Smallest height.
        min_h: u32,
    },
    /// An input series is empty.
    #[error("{what} is empty: nothing to plot")]
    Empty {
        /// The input.
        what: &'static str,
    },
    /// Two inputs that go together have different lengths.
    #[error("{what} has {got} entries, {expected} expected (one per {per})")]
    Length {
        /// The input.
        what: &'static str,
        /// Entries expected.
        expected: usize,
        /// Entries given.
        got: usize,
        /// What each entry goes with.
        per: &'static str,
    },
    /// A value cannot be drawn: not finite, or not positive on a log axis.
    #[error("{what} = {value} cannot be plotted: {need}")]
    Value {
        /// The input and its index, e.g. `adev_rad_s[3][y]`.
        what: String,
        /// The value.
        value: f64,
        /// What it must be.
        need: &'static str,
    },
    /// The abscissae go backwards.
    #[error("{what}[{index}] = {value} is before the previous value: {what} must increase")]
    NotIncreasing {
        /// The input.
        what: &'static str,
        /// The index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The bundled font was refused by the rasteriser.
    #[error("the bundled DejaVu Sans font could not be loaded")]
    Font,
    /// Drawing failed.
    #[error("drawing failed: {0}")]
    Draw(String),
    /// PNG encoding failed.
    #[error("PNG encoding failed: {0}")]
    Encode(#[from] image::ImageError),
}

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for RenderError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        RenderError::Draw(e.to_string())
    }
}

/// Why a plot file was not written; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The file exists (and overwriting was not asked for), or could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
    /// The plot could not be drawn.
    #[error("cannot draw {path}: {source}")]
    Render {
        /// The file that was to be written.
        path: PathBuf,
        /// Why.
        source: RenderError,
    },
    /// The output directory could not be created.
    #[error("cannot create the plot directory {path}: {source}")]
    Directory {
        /// The directory.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The fit's residuals could not be recomputed for the plot.
    #[error("cannot compute the residuals for {path}: {message}")]
    Residuals {
        /// The file that was to be written.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

/// The noise terms read from one axis' Allan deviation, for the legend.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisNoise {
    /// Angle random walk (deg/sqrt(h)); `None`: the curve does not show it.
    pub angle_random_walk_deg_sqrt_h: Option<f64>,
    /// Bias instability (deg/h).
    pub bias_instability_deg_h: Option<f64>,
    /// The bias instability is an upper bound (no minimum inside the curve).
    pub bias_instability_upper_bound: bool,
    /// Rate random walk (deg/h/sqrt(h)); `None`: needs a longer recording.
    pub rate_random_walk_deg_h_sqrt_h: Option<f64>,
}

/// What the Allan deviation plot draws.
#[derive(Debug, Clone, PartialEq)]
pub struct AllanPlot {
    /// Averaging times (s), increasing.
    pub taus_s: Vec<f64>,
    /// Allan deviation per averaging time and axis (rad/s), `adev_rad_s[k][axis]`.
    pub adev_rad_s: Vec<[f64; 3]>,
    /// The fitted four-term model per axis as Allan variance coefficients
    /// `(3 Q^2, N^2, (2 ln 2 / pi) B^2, K^2 / 3)` (rad and seconds; the layout of
    /// `gyrocal_core::gyro::allan::NoiseFit::coefficients`); `None`: no model curve.
    pub model_avar: [Option<[f64; 4]>; 3],
    /// The terms shown in the legend, per axis.
    pub noise: [AxisNoise; 3],
}

/// What the residuals plot draws.
#[derive(Debug, Clone, PartialEq)]
pub struct ResidualPlot {
    /// Time of each residual (s), non-decreasing (the middle of its attitude interval).
    pub t_s: Vec<f64>,
    /// Residual rotation per interval (rad, body axes).
    pub residual_rad: Vec<[f64; 3]>,
    /// Also draw the residuals accumulated into an angle, on a right-hand axis.
    pub accumulated: bool,
}

/// Where a panel's data range lies in the image, from the chart's own coordinate mapping:
/// `pixel` maps data to pixels (linearly, or linearly in `log10` for a log axis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlotArea {
    /// Data range along x (`x_range.0` at `left_px`, `x_range.1` at `right_px`).
    pub x_range: (f64, f64),
    /// Data range along y (`y_range.0` at `bottom_px`, `y_range.1` at `top_px`).
    pub y_range: (f64, f64),
    /// Pixel column of `x_range.0`.
    pub left_px: i32,
    /// Pixel column of `x_range.1`.
    pub right_px: i32,
    /// Pixel row of `y_range.1`.
    pub top_px: i32,
    /// Pixel row of `y_range.0`.
    pub bottom_px: i32,
    /// Both axes are logarithmic.
    pub log: bool,
}

impl PlotArea {
    /// The pixel (column, row) of the data point `(x, y)`, fractional.
    pub fn pixel(&self, x: f64, y: f64) -> (f64, f64) {
        let f = |v: f64| if self.log { v.log10() } else { v };
        let fx = (f(x) - f(self.x_range.0)) / (f(self.x_range.1) - f(self.x_range.0));
        let fy = (f(y) - f(self.y_range.0)) / (f(self.y_range.1) - f(self.y_range.0));
        (
            self.left_px as f64 + fx * (self.right_px - self.left_px) as f64,
            self.bottom_px as f64 + fy * (self.top_px - self.bottom_px) as f64,
        )
    }
}

/// A drawn plot: the image and where its panels' data ranges are.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// The picture.
    pub image: image::RgbImage,
    /// The panels (one for the Allan plot; x, y, z for the residuals).
    pub areas: Vec<PlotArea>,
}

impl Rendered {
    /// The picture as PNG bytes.
    pub fn png(&self) -> Result<Vec<u8>, RenderError> {
        use image::ImageEncoder;
        let mut out = Vec::new();
        // The best level: 13 % smaller than the default on the demo's residuals plot (109
        // against 125 KB) for milliseconds more. Most of the saving is elsewhere: drawing
        // dense data without anti-aliasing (see `staircase`).
        image::codecs::png::PngEncoder::new_with_quality(
            &mut out,
            image::codecs::png::CompressionType::Best,
            image::codecs::png::FilterType::Adaptive,
        )
        .write_image(
            self.image.as_raw(),
            self.image.width(),
            self.image.height(),
            image::ExtendedColorType::Rgb8,
        )?;
        Ok(out)
    }
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// Registers the bundled font once per process (plotters keeps a global font table).
fn font() -> Result<(), RenderError> {
    static LOADED: OnceLock<bool> = OnceLock::new();
    let ok = *LOADED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    if ok { Ok(()) } else { Err(RenderError::Font) }
}

fn check_size(width: u32, height: u32) -> Result<(), RenderError> {
    if width < MIN_SIZE.0 || height < MIN_SIZE.1 {
        return Err(RenderError::Size {
            width,
            height,
            min_w: MIN_SIZE.0,
            min_h: MIN_SIZE.1,
        });
    }
    Ok(())
}

/// Draws into a fresh white RGB buffer and wraps it as an image.
fn with_buffer(
    width: u32,
    height: u32,
    draw: impl FnOnce(
        DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    ) -> Result<Vec<PlotArea>, RenderError>,
) -> Result<Rendered, RenderError> {
    font()?;
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    let areas = {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&rgb(BACKGROUND))?;
        let areas = draw(root.clone())?;
        root.present()?;
        areas
    };
    let image = image::RgbImage::from_raw(width, height, buf)
        .ok_or_else(|| RenderError::Draw("the pixel buffer has the wrong size".into()))?;
    Ok(Rendered { image, areas })
}

/// A tick label: six significant digits with the trailing zeros dropped, so that log axes
/// spanning decades and linear steps of 2.5 both read plainly (and float noise such as
/// 0.30000000000000004 does not show).
fn tick(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let decimals = (5.0 - v.abs().log10().floor()).clamp(0.0, 15.0) as usize;
    let s = format!("{:.*}", decimals, v);
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    }
}

/// Whole decades enclosing `[lo, hi]` (both positive).
fn decades(lo: f64, hi: f64) -> (f64, f64) {
    let a = 10f64.powf(lo.log10().floor());
    let mut b = 10f64.powf(hi.log10().ceil());
    if b <= a {
        b = a * 10.0;
    }
    (a, b)
}

fn area_of<X, Y>(
    chart: &ChartContext<'_, BitMapBackend<'_>, Cartesian2d<X, Y>>,
    x: (f64, f64),
    y: (f64, f64),
    log: bool,
) -> PlotArea
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let (l, b) = chart.backend_coord(&(x.0, y.0));
    let (r, t) = chart.backend_coord(&(x.1, y.1));
    PlotArea {
        x_range: x,
        y_range: y,
        left_px: l,
        right_px: r,
        top_px: t,
        bottom_px: b,
        log,
    }
}

/// The four-term model's Allan deviation (rad/s) at `tau` from its AVAR coefficients.
pub fn model_adev(coefficients: &[f64; 4], tau_s: f64) -> f64 {
    NoiseTerm::ALL
        .iter()
        .map(|t| coefficients[t.index()] * t.avar_basis(tau_s))
        .sum::<f64>()
        .sqrt()
}

impl AllanPlot {
    /// The plot of an Allan report. `n_samples` is the number of accumulated-angle samples
    /// the report's curve came from (residual intervals + 1): with it the four-term model is
    /// refitted to the report's curve exactly as the report did (`fit_noise` on the same
    /// points, counts and record length), because the report keeps the terms it could resolve
    /// but not the fitted coefficients the model curve needs.
    pub fn from_report(report: &AllanReport, n_samples: usize) -> Self {
        let taus = &report.taus_s;
        let model_avar = std::array::from_fn(|axis| {
            let tau0 = *taus.first()?;
            let counts: Option<Vec<usize>> = taus
                .iter()
                .map(|t| n_samples.checked_sub(2 * (t / tau0).round() as usize))
                .collect();
            let adev: Vec<f64> = report.adev_rad_s.iter().map(|a| a[axis]).collect();
            fit_noise(taus, &adev, &counts?, n_samples)
                .ok()
                .map(|f| f.coefficients)
        });
        let noise = std::array::from_fn(|axis| {
            let bi = report.bias_instability_deg_h[axis].value;
            AxisNoise {
                angle_random_walk_deg_sqrt_h: report.angle_random_walk_deg_sqrt_h[axis]
                    .map(|v| v.value),
                bias_instability_deg_h: bi.is_finite().then_some(bi),
                bias_instability_upper_bound: !report.bias_instability_seen[axis],
                rate_random_walk_deg_h_sqrt_h: report.rate_random_walk_deg_h_sqrt_h[axis]
                    .map(|v| v.value),
            }
        });
        AllanPlot {
            taus_s: taus.clone(),
            adev_rad_s: report.adev_rad_s.clone(),
            model_avar,
            noise,
        }
    }

    fn validate(&self) -> Result<(), RenderError> {
        if self.taus_s.is_empty() {
            return Err(RenderError::Empty { what: "taus_s" });
        }
        if self.adev_rad_s.len() != self.taus_s.len() {
            return Err(RenderError::Length {
                what: "adev_rad_s",
                expected: self.taus_s.len(),
                got: self.adev_rad_s.len(),
                per: "averaging time",
            });
        }
        let positive = "a positive finite number (log axis)";
        for (i, &t) in self.taus_s.iter().enumerate() {
            if !(t > 0.0) || !t.is_finite() {
                return Err(RenderError::Value {
                    what: format!("taus_s[{i}]"),
                    value: t,
                    need: positive,
                });
            }
            if i > 0 && !(t > self.taus_s[i - 1]) {
                return Err(RenderError::NotIncreasing {
                    what: "taus_s",
                    index: i,
                    value: t,
                });
            }
        }
        for (i, a) in self.adev_rad_s.iter().enumerate() {
            for (axis, &v) in a.iter().enumerate() {
                if !(v > 0.0) || !v.is_finite() {
                    return Err(RenderError::Value {
                        what: format!("adev_rad_s[{i}][{}]", AXES[axis]),
                        value: v,
                        need: positive,
                    });
                }
            }
        }
        for (axis, m) in self.model_avar.iter().enumerate() {
            let Some(c) = m else { continue };
            for (j, &v) in c.iter().enumerate() {
                if !(v >= 0.0) || !v.is_finite() {
                    return Err(RenderError::Value {
                        what: format!("model_avar[{}][{j}]", AXES[axis]),
                        value: v,
                        need: "a non-negative finite Allan variance coefficient",
                    });
                }
            }
            if c.iter().all(|&v| v == 0.0) {
                return Err(RenderError::Value {
                    what: format!("model_avar[{}]", AXES[axis]),
                    value: 0.0,
                    need: "a model with at least one non-zero coefficient (or None)",
                });
            }
        }
        Ok(())
    }

    /// The legend entry of an axis: its noise terms.
    fn label(&self, axis: usize) -> String {
        let n = &self.noise[axis];
        let or_dash = |v: Option<f64>, d: usize| v.map_or("-".to_owned(), |v| format!("{v:.d$}"));
        format!(
            "{}: ARW {} deg/sqrt(h), BI {}{} deg/h, RRW {} deg/h/sqrt(h)",
            AXES[axis],
            or_dash(n.angle_random_walk_deg_sqrt_h, 4),
            if n.bias_instability_upper_bound && n.bias_instability_deg_h.is_some() {
                "<="
            } else {
                ""
            },
            or_dash(n.bias_instability_deg_h, 4),
            or_dash(n.rate_random_walk_deg_h_sqrt_h, 3),
        )
    }

    /// Draws the plot (`width` x `height` pixels).
    pub fn render(&self, width: u32, height: u32) -> Result<Rendered, RenderError> {
        self.validate()?;
        check_size(width, height)?;
        let t_lo = self.taus_s[0];
        let t_hi = *self.taus_s.last().expect("validated non-empty");
        let x = decades(t_lo, t_hi);
        // The model is drawn across the measured averaging times only: outside them it is an
        // extrapolation the data do not support.
        const MODEL_POINTS: usize = 200;
        let model_taus: Vec<f64> = (0..MODEL_POINTS)
            .map(|i| {
                let f = i as f64 / (MODEL_POINTS - 1) as f64;
                10f64.powf(t_lo.log10() + f * (t_hi.log10() - t_lo.log10()))
            })
            .collect();
        let models: [Option<Vec<(f64, f64)>>; 3] = std::array::from_fn(|axis| {
            self.model_avar[axis].map(|c| {
                model_taus
                    .iter()
                    .map(|&t| (t, model_adev(&c, t) * DEG_H_PER_RAD_S))
                    .filter(|p| p.1 > 0.0)
                    .collect()
            })
        });
        let mut lo = f64::INFINITY;
        let mut hi = 0.0f64;
        for a in &self.adev_rad_s {
            for v in a {
                lo = lo.min(v * DEG_H_PER_RAD_S);
                hi = hi.max(v * DEG_H_PER_RAD_S);
            }
        }
        for p in models.iter().flatten().flatten() {
            lo = lo.min(p.1);
            hi = hi.max(p.1);
        }
        let y = decades(lo, hi);
        with_buffer(width, height, |root| {
            let mut chart = ChartBuilder::on(&root)
                .caption(
                    "Allan deviation of the gyro residuals (dashed: fitted four-term model)",
                    (FONT, 20),
                )
                .margin(14)
                .x_label_area_size(48)
                .y_label_area_size(72)
                .build_cartesian_2d((x.0..x.1).log_scale(), (y.0..y.1).log_scale())?;
            chart
                .configure_mesh()
                .x_desc("averaging time tau (s)")
                .y_desc("Allan deviation (deg/h)")
                .x_label_formatter(&|v| tick(*v))
                .y_label_formatter(&|v| tick(*v))
                .label_style((FONT, 14))
                .axis_desc_style((FONT, 15))
                .light_line_style(RGBColor(238, 238, 238))
                .bold_line_style(RGBColor(215, 215, 215))
                .draw()?;
            for axis in 0..3 {
                let color = rgb(AXIS_COLORS[axis]);
                if let Some(m) = &models[axis] {
                    chart.draw_series(DashedLineSeries::new(
                        m.iter().copied(),
                        9,
                        6,
                        rgb(MODEL_COLORS[axis]).stroke_width(2),
                    ))?;
                }
                let points: Vec<(f64, f64)> = self
                    .taus_s
                    .iter()
                    .zip(&self.adev_rad_s)
                    .map(|(&t, a)| (t, a[axis] * DEG_H_PER_RAD_S))
                    .collect();
                chart
                    .draw_series(LineSeries::new(
                        points.iter().copied(),
                        color.stroke_width(2),
                    ))?
                    .label(self.label(axis))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
                chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.9))
                .border_style(RGBColor(160, 160, 160))
                .label_font((FONT, 14))
                .draw()?;
            Ok(vec![area_of(&chart, x, y, true)])
        })
    }
}

/// Decimates `(t, v)` for drawing `columns` pixel columns across `t_range`: in each column the
/// smallest and the largest value are kept (in their order in time), so every excursion still
/// shows while an hour at 200 Hz draws as a few thousand points. Series with no more than two
/// points per column are returned whole. `t` must be non-decreasing.
pub fn decimate_min_max(
    t: &[f64],
    v: &[f64],
    t_range: (f64, f64),
    columns: usize,
) -> Vec<(f64, f64)> {
    let n = t.len().min(v.len());
    if n <= 2 * columns.max(1) {
        return t.iter().copied().zip(v.iter().copied()).take(n).collect();
    }
    let span = t_range.1 - t_range.0;
    let col = |x: f64| {
        if span > 0.0 {
            (((x - t_range.0) / span * columns as f64).floor().max(0.0) as usize).min(columns - 1)
        } else {
            0
        }
    };
    let mut out = Vec::with_capacity(2 * columns + 2);
    let mut current = col(t[0]);
    let (mut lo, mut hi) = (0usize, 0usize);
    let flush = |lo: usize, hi: usize, out: &mut Vec<(f64, f64)>| {
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.push((t[a], v[a]));
        if b != a {
            out.push((t[b], v[b]));
        }
    };
    for i in 1..n {
        let c = col(t[i]);
        if c != current {
            flush(lo, hi, &mut out);
            current = c;
            lo = i;
            hi = i;
        } else {
            if v[i] < v[lo] {
                lo = i;
            }
            if v[i] > v[hi] {
                hi = i;
            }
        }
    }
    flush(lo, hi, &mut out);
    out
}

/// The staircase through `points`: each value held until the next point's time. A residual
/// belongs to its whole attitude interval, and a staircase has only horizontal and vertical
/// segments, which the rasteriser draws without anti-aliasing: a dense noisy series then
/// compresses to a fraction of the PNG size its anti-aliased polyline takes.
fn staircase(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(2 * points.len());
    for (i, &p) in points.iter().enumerate() {
        if i > 0 {
            out.push((p.0, points[i - 1].1));
        }
        out.push(p);
    }
    out
}

/// The runs of `t` without a gap: a step more than five times the median step (an interval
/// the fit left out, a dropout) ends a run, so the plot does not draw a line across it.
fn runs(t: &[f64]) -> Vec<std::ops::Range<usize>> {
    let mut steps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    steps.sort_by(f64::total_cmp);
    // No steps (a single point): no gap either.
    let gap = steps.get(steps.len() / 2).map_or(0.0, |s| 5.0 * s);
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..t.len() {
        if gap > 0.0 && t[i] - t[i - 1] > gap {
            out.push(start..i);
            start = i;
        }
    }
    out.push(start..t.len());
    out
}

impl ResidualPlot {
    fn validate(&self) -> Result<(), RenderError> {
        if self.t_s.is_empty() {
            return Err(RenderError::Empty { what: "t_s" });
        }
        if self.residual_rad.len() != self.t_s.len() {
            return Err(RenderError::Length {
                what: "residual_rad",
                expected: self.t_s.len(),
                got: self.residual_rad.len(),
                per: "time",
            });
        }
        for (i, &t) in self.t_s.iter().enumerate() {
            if !t.is_finite() {
                return Err(RenderError::Value {
                    what: format!("t_s[{i}]"),
                    value: t,
                    need: "a finite time",
                });
            }
            if i > 0 && t < self.t_s[i - 1] {
                return Err(RenderError::NotIncreasing {
                    what: "t_s",
                    index: i,
                    value: t,
                });
            }
        }
        for (i, r) in self.residual_rad.iter().enumerate() {
            for (axis, &v) in r.iter().enumerate() {
                if !v.is_finite() {
                    return Err(RenderError::Value {
                        what: format!("residual_rad[{i}][{}]", AXES[axis]),
                        value: v,
                        need: "a finite residual",
                    });
                }
            }
        }
        Ok(())
    }

    /// Draws the plot (`width` x `height` pixels): panels x, y, z from top to bottom.
    pub fn render(&self, width: u32, height: u32) -> Result<Rendered, RenderError> {
        self.validate()?;
        check_size(width, height)?;
        let t0 = self.t_s[0];
        let mut t1 = *self.t_s.last().expect("validated non-empty");
        if !(t1 > t0) {
            // A single time: give the axis some width around it.
            t1 = t0 + 1.0;
        }
        let t_range = (t0, t1);
        let title = if self.accumulated {
            "Gyro residual per attitude interval (grey, right axis: accumulated into an angle)"
        } else {
            "Gyro residual per attitude interval"
        };
        with_buffer(width, height, |root| {
            let (head, body) = root.split_vertically(36);
            head.titled(title, (FONT, 20))?;
            let panels = body.split_evenly((3, 1));
            let mut areas = Vec::new();
            for (axis, panel) in panels.iter().enumerate() {
                let values: Vec<f64> = self
                    .residual_rad
                    .iter()
                    .map(|r| r[axis] * ARCSEC_PER_RAD)
                    .collect();
                let peak = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let ymax = if peak > 0.0 { peak * 1.1 } else { 1.0 };
                let last = axis == 2;
                let mut builder = ChartBuilder::on(panel);
                builder
                    .margin_left(10)
                    .margin_right(10)
                    .margin_top(6)
                    .margin_bottom(6)
                    .x_label_area_size(if last { 44 } else { 22 })
                    .y_label_area_size(80);
                if self.accumulated {
                    builder.right_y_label_area_size(80);
                }
                let chart = builder.build_cartesian_2d(t0..t1, -ymax..ymax)?;
                let (px, _) = chart.plotting_area().get_pixel_range();
                let columns = (px.end - px.start).max(1) as usize;
                let color = rgb(AXIS_COLORS[axis]);
                let area = area_of(&chart, t_range, (-ymax, ymax), false);
                let x_desc = if last { "time (s)" } else { "" };
                let y_desc = format!("{} (arcsec)", AXES[axis]);
                let runs = runs(&self.t_s);
                let series = |v: &[f64]| -> Vec<Vec<(f64, f64)>> {
                    runs.iter()
                        .map(|r| {
                            staircase(&decimate_min_max(
                                &self.t_s[r.clone()],
                                &v[r.clone()],
                                t_range,
                                columns,
                            ))
                        })
                        .collect()
                };
                if self.accumulated {
                    let mut sum = 0.0;
                    let acc: Vec<f64> = values
                        .iter()
                        .map(|v| {
                            sum += v;
                            sum
                        })
                        .collect();
                    let (alo, ahi) = acc
                        .iter()
                        .fold((0.0f64, 0.0f64), |(a, b), &v| (a.min(v), b.max(v)));
                    let pad = ((ahi - alo) * 0.05).max(1e-3);
                    let mut chart = chart.set_secondary_coord(t0..t1, (alo - pad)..(ahi + pad));
                    chart
                        .configure_mesh()
                        .x_desc(x_desc)
                        .y_desc(y_desc)
                        .x_label_formatter(&|v| tick(*v))
                        .y_label_formatter(&|v| tick(*v))
                        .label_style((FONT, 13))
                        .axis_desc_style((FONT, 14))
                        .light_line_style(RGBColor(240, 240, 240))
                        .bold_line_style(RGBColor(220, 220, 220))
                        .draw()?;
                    chart
                        .configure_secondary_axes()
                        .y_desc(format!("accumulated {} (arcsec)", AXES[axis]))
                        .y_label_formatter(&|v| tick(*v))
                        .label_style((FONT, 13))
                        .axis_desc_style((FONT, 14))
                        .draw()?;
                    // The accumulated angle first, so the residuals (the primary data) are
                    // drawn over it where they cross.
                    for run in series(&acc) {
                        chart
                            .draw_secondary_series(LineSeries::new(run, rgb(ACCUMULATED_COLOR)))?;
                    }
                    for run in series(&values) {
                        chart.draw_series(LineSeries::new(run, color))?;
                    }
                } else {
                    let mut chart = chart;
                    chart
                        .configure_mesh()
                        .x_desc(x_desc)
                        .y_desc(y_desc)
                        .x_label_formatter(&|v| tick(*v))
                        .y_label_formatter(&|v| tick(*v))
                        .label_style((FONT, 13))
                        .axis_desc_style((FONT, 14))
                        .light_line_style(RGBColor(240, 240, 240))
                        .bold_line_style(RGBColor(220, 220, 220))
                        .draw()?;
                    for run in series(&values) {
                        chart.draw_series(LineSeries::new(run, color))?;
                    }
                }
                areas.push(area);
            }
            Ok(areas)
        })
    }
}

/// Draws `render()`'s result into `path` as PNG, atomically, replacing an existing file only
/// with `force`. The existence check comes first, so a refused write draws nothing.
fn write_png(
    path: &Path,
    force: bool,
    render: impl FnOnce() -> Result<Rendered, RenderError>,
) -> Result<(), PlotError> {
    if !force && path.exists() {
        return Err(WriteError::Exists {
            path: path.to_owned(),
        }
        .into());
    }
    let bad = |source| PlotError::Render {
        path: path.to_owned(),
        source,
    };
    let png = render().and_then(|r| r.png()).map_err(bad)?;
    write_atomic(path, &png, force)?;
    Ok(())
}

/// Writes the Allan deviation plot ([`ALLAN_SIZE`]) to `path`.
pub fn write_allan_png(path: &Path, plot: &AllanPlot, force: bool) -> Result<(), PlotError> {
    write_png(path, force, || plot.render(ALLAN_SIZE.0, ALLAN_SIZE.1))
}

/// Writes the residuals plot ([`RESIDUALS_SIZE`]) to `path`.
pub fn write_residuals_png(path: &Path, plot: &ResidualPlot, force: bool) -> Result<(), PlotError> {
    write_png(path, force, || {
        plot.render(RESIDUALS_SIZE.0, RESIDUALS_SIZE.1)
    })
}

/// The plot files of an output directory: [`ALLAN_PNG`] and [`RESIDUALS_PNG`].
pub fn plot_paths(dir: &Path) -> [PathBuf; 2] {
    [dir.join(ALLAN_PNG), dir.join(RESIDUALS_PNG)]
}

/// Refuses (naming the file) when a plot file of `dir` exists and `force` is not given: lets a
/// command stop before its long work rather than after it.
pub fn check_plot_paths(dir: &Path, force: bool) -> Result<(), PlotError> {
    for p in plot_paths(dir) {
        if !force && p.exists() {
            return Err(WriteError::Exists { path: p }.into());
        }
    }
    Ok(())
}

/// The residuals of a fit (`result.fit.model` on the samples and options it was fitted with),
/// accumulated-angle panels included, and its Allan plot (`None` when the report has no Allan
/// deviation: the record was too short for one).
pub fn gyro_plots(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    options: &GyroFitOptions,
    result: &GyroResult,
) -> Result<(ResidualPlot, Option<AllanPlot>), gyrocal_core::gyro::GyroError> {
    let mut t_s = Vec::new();
    let mut residual_rad = Vec::new();
    residuals(att, gyro, &result.fit.model, options, &mut |t, r, _| {
        t_s.push(t);
        residual_rad.push([r.x, r.y, r.z]);
    })?;
    // The Allan report's curve is of the angle accumulated from these residuals, which has
    // one sample more than there are intervals.
    let n_samples = t_s.len() + 1;
    let allan = result
        .allan
        .as_ref()
        .map(|a| AllanPlot::from_report(a, n_samples));
    Ok((
        ResidualPlot {
            t_s,
            residual_rad,
            accumulated: true,
        },
        allan,
    ))
}

/// What [`write_gyro_plots`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct WrittenPlots {
    /// The Allan deviation plot; `None` when the record was too short for an Allan deviation
    /// (the report has none), so nothing was drawn.
    pub allan: Option<PathBuf>,
    /// The residuals plot.
    pub residuals: PathBuf,
}

/// Writes [`ALLAN_PNG`] and [`RESIDUALS_PNG`] of a fit into `dir` (created if missing),
/// replacing existing files only with `force`; nothing is written if either exists.
pub fn write_gyro_plots(
    dir: &Path,
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    options: &GyroFitOptions,
    result: &GyroResult,
    force: bool,
) -> Result<WrittenPlots, PlotError> {
    std::fs::create_dir_all(dir).map_err(|source| PlotError::Directory {
        path: dir.to_owned(),
        source,
    })?;
    check_plot_paths(dir, force)?;
    let [allan_path, residuals_path] = plot_paths(dir);
    let (res, allan) =
        gyro_plots(att, gyro, options, result).map_err(|e| PlotError::Residuals {
            path: residuals_path.clone(),
            message: e.to_string(),
        })?;
    let allan = match allan {
        Some(a) => {
            write_allan_png(&allan_path, &a, force)?;
            Some(allan_path)
        }
        None => None,
    };
    write_residuals_png(&residuals_path, &res, force)?;
    Ok(WrittenPlots {
        allan,
        residuals: residuals_path,
    })
}
