//! Laser-spot detection: background, threshold, connected components, sub-pixel centroids.
//!
//! [`detect_spots`] finds the spots of one camera image given as a borrowed [`ImageView`]
//! (8-bit, 16-bit, or 16-bit as raw little- or big-endian bytes, any row stride), and writes
//! each accepted spot into the caller's `&mut [Spot]` and each rejected candidate, with its
//! reason, into `&mut [RejectedCandidate]`. Nothing is allocated: the working storage is the
//! caller's `&mut [Run]` and fixed-size arrays on the stack (about 40 KiB at the deepest, some
//! 50 KiB more while a speckled spot's excess noise is measured); the
//! `spot_no_alloc` test proves it with a counting allocator. Nothing panics on any input (the
//! `spot_image` test throws random images, strides and options at it).
//!
//! # Steps
//!
//! 1. **Background.** With [`Background::Estimate`] (the default) the image is split into tiles
//!    (default 128 px, at most 32 x 32 tiles, widths multiples of 64 px); each tile's background
//!    is a plane (screens are lit unevenly) fitted to a sparse sample of 4 x 16 of its pixels
//!    (8 x 32 in images of fewer than 9 tiles) with clipping, started from the sample's median
//!    and MAD, and its noise the residuals' standard deviation pooled over the tile and its
//!    neighbours. Only the sampled rows are read (4 of 128). [`Background::Fixed`] gives level
//!    and noise instead, with no sampling pass.
//! 2. **Threshold.** Per tile and row, `plane + k noise` ([`Threshold::Sigma`], default
//!    `k = 5`; along a row the plane's highest value over half the tile, so a block of the row
//!    is compared with one value) or an absolute value ([`Threshold::Absolute`]); a pixel is a
//!    candidate pixel when its value is strictly above it.
//! 3. **Labelling.** One pass over the pixels: each row is scanned in blocks of 64 pixels; a
//!    block with no pixel above the threshold costs a few vectorised saturating subtractions and
//!    ORs and one branch. Runs of candidate pixels are stored in the caller's [`Run`] slice and
//!    joined to the touching runs of the row above by union-find (8-connectivity). More runs
//!    than the slice holds is [`SpotError::TooManyRuns`]. Components come out in raster order
//!    of their first pixel.
//! 4. **Measurement** of each component: area, bounding box, peak, saturated pixels and the
//!    background-subtracted intensity moments of its pixels (one read of only those pixels).
//! 5. **Gates**, in this order, each with its [`Rejection`]: [`Rejection::TooLarge`] (before any
//!    pixel is read), [`Rejection::TooSmall`], [`Rejection::Fragment`] (a smaller component
//!    within the equivalent radius of a larger one: at low SNR, noise splits pieces off a
//!    spot's edge; their pixels stay in the larger spot's fit), [`Rejection::TouchesBorder`],
//!    [`Rejection::NoSignal`], [`Rejection::Saturated`], [`Rejection::LowSnr`], then, after the
//!    centroid, [`Rejection::Elongated`].
//! 6. **Centroid** by [`CentroidMethod::GaussianFit`] (the default) or
//!    [`CentroidMethod::Moments`]. The moments centroid is always reported as well.
//!
//! Speed (measured while developing on a shared, loaded machine, so only indicative; not a
//! benchmark: 2048 x 2048 px, 4 spots, one core, release build): labelling and moments run
//! at the speed of a plain vectorised OR over the image (18 to 27 GB/s from cache, u8 and u16
//! alike); the background estimate adds about 0.15 ms per 4 Mpx, the Gaussian fit about 50 µs
//! per spot with the gain given and about twice that without (the shot-noise estimate and
//! refit). [`Background::Fixed`] and [`CentroidMethod::Moments`] are the fastest path. A
//! speckled spot's excess noise (below) costs more: in `tests/spot_speckle.rs` (its last
//! column; a loaded machine) the detection of a 40 x 40 image with one speckled spot took 5 to
//! 8 times as long as with a clean one when the grain was found by bisection (eight
//! sandwiches of seven convolved channels); its grid of twelve now costs about 1.5 times
//! that. With the speckle known ([`DetectOptions::speckle`]) a spot costs one sandwich,
//! without the lag statistic's.
//!
//! # Centroids and their covariance
//!
//! **Moments** of the component's pixels (those above the threshold), with `s_i = d_i - b` the
//! background-subtracted value (`b` the tile's level): `u = sum s_i x_i / S`, `S = sum s_i`.
//! Its covariance is the first-order propagation of independent pixel noise,
//! `C = sum v_i (x_i - u)(x_i - u)^T / S^2`, `v_i = sigma_bg^2 + max(s_i, 0) / g` (DN^2; the
//! background noise measured by the estimator plus the spot's shot noise, `g` the gain in e-/DN,
//! given or estimated by the fit). It ignores the randomness of which pixels pass the threshold
//! and the light below it, and so understates the true scatter: by a factor 2 to 6 in variance
//! in the measurements below.
//!
//! **Gaussian fit** of `B + A exp(-((x - x0)^T M (x - x0)) / 2)` (seven parameters: centre,
//! amplitude, background and the inverse covariance `M`, so elliptical and rotated spots fit)
//! over a window of about `±(3.5 sigma + 1)` px around the spot (at most [`MAX_FIT_WINDOW`]
//! px square), by Levenberg–Marquardt with weights `1 / v_i` from the model at each iteration
//! (iteratively reweighted least squares, whose fixed point is the maximum-likelihood estimate
//! under the Poisson + read noise model; with a known speckle `v_i` takes in its variance
//! too, below). Saturated pixels, pixels outside the image and the
//! pixels of other components (other than this one's fragments) get no weight, so a saturated
//! spot is fitted on its wings without bias. The window is recentred and enlarged (at most
//! twice) when the fit shows it too small. A spot whose fitted minor axis is below 0.8 px is
//! undersampled: its pixels are the Gaussian's integrals over their areas, which the sampled
//! Gaussian (of variance `sigma^2 + 1/12`) does not describe, and it is fitted again with the
//! model integrated over each pixel (3 x 3 Gauss–Legendre points). The fit's covariance is the `(x0, y0)` block of the
//! inverse of the information `J^T W J` at the solution (the Cramér–Rao bound of the model
//! evaluated at the estimate, with the shape estimated too); `fit.chi2_per_dof` near 1
//! confirms the noise model. When the gain is not given, the first fit weighs all pixels by the
//! background noise alone; the spot's shot noise per DN of signal, `1/g`, is then estimated
//! from that fit's residuals (the regression of `r_i^2 - sigma_bg^2 (1 - h_i)` on
//! `sum_j (I - H)_ij^2 s_j`, `H` the fit's hat matrix and `h_i` its diagonal, the pixel's
//! leverage: exact under independent noise, since a 7-parameter fit of a small spot absorbs
//! much of its central pixels' noise), and the fit is repeated with those weights;
//! `fit.gain_e_per_dn` reports the estimate. One spot's estimate is rough; the regression's
//! sums ([`FitInfo::noise_sums`], [`NoiseSums`]) pooled over a camera's spots give the
//! camera's gain to a few per cent, which is what the pipeline does when the rig does not give
//! it (`gyrocal_io::pipeline::noise_survey`). A fit that fails to converge falls back to the moments
//! ([`Spot::method`] says which was used; it never happened in the measurements below).
//!
//! **Excess noise (speckle).** A laser spot on a matte screen is grainy: its light is
//! multiplied by a speckle pattern, noise proportional to the signal and correlated over a
//! grain, far above the shot noise (at a contrast of 0.3 and a peak of 150 DN, about 45 DN
//! against 1.4 DN). The fit's covariance, the inverse information of the shot-noise model, is
//! then far too small. After the fit, when its chi-square exceeds its degrees of freedom by
//! more than 6 of their standard deviations, the excess is measured as speckle of contrast `c`
//! and grain `g` (from the chi-square and the products of neighbouring residuals, by their exact
//! expectations under the fit's projection, which absorbs part of the speckle) and the
//! covariance becomes the sandwich `H^-1 + c^2 H^-1 J^T W S W J H^-1` of that noise
//! (`S_ij = s_i s_j exp(-d_ij^2 / (2 g^2))`); [`FitInfo::excess_noise`] says by how much it
//! grew, [`FitInfo::speckle_contrast`] and [`FitInfo::speckle_grain_px`] what was measured.
//! Without the gain, speckle that shows (neighbouring residuals correlated, or squared
//! residuals growing as the square of the signal) is not taken for shot noise. Measured by
//! `tests/spot_speckle.rs` (8-bit, peak 150 DN, grain 1 px, 300 spots per row; "error/std" the
//! RMS error over the RMS reported standard deviation, 1 when honest; "grown" the spots whose
//! covariance grew):
//!
//! ```text
//! sigma px  contrast  gain given  error/std  NSE (2)  grown  measured contrast, grain px
//!   2          0        yes        0.983      1.95       1
//!   2          0        no         0.984      2.04       0
//!   1.5        0        yes        1.002      2.02       0
//!   2          0.3      yes        0.849      2.36     300    0.314, 1.01
//!   2          0.3      no         0.915      2.41     291    0.311, 1.01
//!   1.5        0.3      yes        0.945      2.71     300    0.297, 0.98
//!   2          0.6      yes        1.077      3.35     300    0.534, 0.92
//!   1.5        0.3      no         0.852      6.28     137    (not yet honest)
//!   2          0.6      no         0.866    109        273    (8 fits failed: moments)
//! ```
//!
//! Before (the fit's covariance alone), the reported standard deviation was 35 times too small
//! at contrast 0.3 with the gain given (31 at sigma 1.5 px, 62 at contrast 0.6) and 1.9 to 2.2
//! times without it; on clean spots the rows were 0.990, 0.983 and 1.001. Without the gain, small spots span few grains and often hide their speckle from both
//! tests (their shot-noise estimate absorbs it): not solved yet (the pipeline takes the gain
//! from the calibration sequence's markers). A fit that fails falls back to the moments,
//! whose covariance sees the speckle only when it is known (below).
//!
//! **A known speckle** ([`DetectOptions::speckle`]). One spot's measurement of its speckle
//! scatters by tens of per cent, and with its own error: grains that move the centroid are
//! partly absorbed by the fit, whose residuals then report less noise, and a spot whose
//! excess falls below the test keeps the shot-noise covariance. Each spot's reported std is
//! right on average, yet a weighted average of spots (what a fit over frames computes)
//! trusts most the spots that err most. The speckle belongs to the camera and the screen, so
//! pooled over a camera's spots ([`SpecklePool`], the sums of [`SpeckleMoments`] solved as
//! one spot's are) it is known to a few per cent, and measured again by the same spots
//! fitted with it ([`SpecklePool::refine`]: the chi-square of the fit that will use it).
//! Given to the detector, it changes two things. The fit's weights take in the speckle's variance,
//! `1 / (sigma_bg^2 + s_i / g + c^2 s_i^2)`: a pixel's speckle grows as its signal, its shot
//! noise as the square root, so the shot noise's weights trust the peak, where speckle is
//! strongest. And every spot's covariance is that speckle's sandwich,
//! `H^-1 (A + c^2 B) H^-1` (`A = J^T W V W J` with `V` the shot and background variances,
//! `B = J^T W S W J`, the speckle's correlation between pixels kept), and the moments'
//! (pixel variances `+ c^2 A_g s_i^2`, `A_g` the grain's lattice sum), so a failed fit's
//! fallback sees it too. Measured by `tests/spot_speckle.rs`
//! (`a_cameras_pooled_speckle_gives_its_spots_an_honest_weight`: the gain given, 300 spots
//! pooled, then 300 others detected with the pooled speckle; "weighted" the RMS error of
//! inverse-variance weighted averages of ten spots over their reported std; the bound is
//! [`speckled_centroid_cramer_rao`]'s, the speckle as Gaussian noise of its covariance beside
//! the shot noise, for estimators of the spot's mean profile):
//!
//! ```text
//!                     pooled           error/std      weighted      RMS / bound      bound px
//! sigma px contrast contrast, grain   own   pooled   own   pooled   own    pooled   (clean)
//!   2        0.3    0.297, 0.95      0.862  1.060   1.258  1.189    2.51   1.10     0.0733 (0.0052)
//!   1.5      0.3    0.292, 0.96      0.823  1.019   1.044  0.953    2.34   1.06     0.0700 (0.0053)
//!   2        0.6    0.552, 0.90      1.034  1.194   11.40  1.235    2.89   1.15     0.1252 (0.0052)
//!   1        0.3    0.306, 1.00      0.710  0.999   1.298  1.020    ...    1.12     0.0632 (0.0055)
//!   1        0.6    0.591, 1.02      0.682  0.940   3.664  0.973    ...    1.07     0.1085 (0.0055)
//! ```
//!
//! **Which estimator.** Speckle, not shot noise, sets the bound (14 to 24 times the clean
//! spot's). The Gaussian fit with the shot noise's weights ("own", measured on the first
//! three rows) is 2.3 to 2.9 times it, the thresholded moments (which weigh each pixel by its
//! signal) 1.7 to 2.2, the fit with the pooled speckle's weights 1.06 to 1.15: it is the one
//! used whenever the speckle is known. (A profile fitted to each spot's mean shape over
//! frames, the fourth candidate, is not measured: the pipeline's spots change shape with the
//! model's attitude, footprints stretched by their incidence.)
//! With each spot's own measurement, the weighted averages at contrast 0.6 are 11 times
//! overconfident (a few spots whose excess escaped the test keep a shot-noise std); pooled,
//! every statistic is within 24 % of honest. Given the rendered speckle itself (contrast
//! 0.3015 and 0.577, grain 1 px) the sandwich is honest (error/std 0.97 to 1.04 on spots of
//! 1 to 2 px, 1.01 to 1.03 on saturated spots of half a pixel): what remains comes from the
//! pooled speckle. How it is measured ([`SpecklePool::refine`]):
//! - **The contrast, beside the background's error.** The chi-square of a spot's window
//!   holds the background's variance over some 70 pixels, which the tile's estimate (64
//!   samples) gives to a few per cent; a faint speckle on a small spot adds about as much. So
//!   the chi-square is split between the spot's pixels and the window's others, each with its
//!   exact expectation under the fit's projection ([`Chi2Split`]), and a camera's pooled
//!   spots are solved for the contrast and that error together. On saturated spots of half a
//!   pixel with the lens' faint speckle (contrast 0.078, grain 0.35 px; the 4 x 4 binned
//!   rig's) the whole window gave 0.037 and the split gives 0.076
//!   (`a_faint_speckle_on_spots_of_half_a_pixel_is_measured_beside_the_backgrounds_error`).
//! - **The grain, from two fits.** The products of neighbouring residuals measure it, and
//!   biased: 4 to 16 % large from the shot-weighted fits (1.04 to 1.16 px on the rendered
//!   pipeline's spots of about a pixel for 1.0), 3 to 13 % small from the speckle-weighted
//!   ones (0.87 to 0.97 px): the fit, nonlinear in the spot's shape, absorbs the grains
//!   differently from its linearisation, and each weighting differently. Their geometric mean
//!   was within 3 % (0.97 to 1.03 px), and with the contrast the split chi-square gives at
//!   that grain the rendered pipeline's attitude NSE is 3.20 to 3.33 at contrasts 0.3 and
//!   0.6, where the first grain alone gave 2.39 to 2.90 and the second alone 3.57 to 4.37
//!   (docs/pipeline.md): chosen by measurement.
//!
//! The moments' covariance, with the known speckle, is honest to conservative (error/std
//! 0.60 to 0.96: its white-noise approximation of the grain overcounts it on small spots).
//!
//! **Measured precision** (`tests/spot_precision.rs`, 400 simulated spots per case at random
//! sub-pixel positions; 16-bit: gain 2 e-/DN, read noise 5 e-, background 100 e-; 8-bit: gain
//! 8 e-/DN, read noise 4 e-, background 60 e-; RMS error per coordinate over the Cramér–Rao
//! bound of [`centroid_cramer_rao`]; "cov" is the mean reported variance over the actual
//! error variance of the fit; with the gain given, and with the default options, which estimate
//! it; the moments' RMS does not depend on the gain):
//!
//! ```text
//!                                            gain given        default options
//! sigma px  peak SNR  bits  CRB px  moments  fit/CRB  cov      fit/CRB  cov
//!  1           20      16   0.0556   1.56     0.99    1.03      1.00    0.94
//!  1          200      16   0.0108   1.40     1.01    0.99      1.01    0.87
//!  2           20      16   0.0529   1.44     0.98    1.04      0.98    1.04
//!  2          200      16   0.0104   1.24     0.99    1.03      0.99    0.98
//!  4           20      16   0.0522   1.49     0.99    1.05      0.99    1.03
//!  4          200      16   0.0103   1.29     1.01    0.99      1.01    1.00
//!  1           20       8   0.0579   1.55     1.00    1.00      1.01    0.90
//!  1.5        100       8   0.0176   1.36     1.01    0.98      1.01    0.95
//!  3           50       8   0.0276   1.33     0.98    1.08      0.98    1.04
//!  3 x 1.5     50      16   0.0292   1.41     0.97    1.06      0.97    1.04  (rotated 0.5 rad)
//! ```
//!
//! The fit reaches the bound (ratios 0.97 to 1.01, within the ±2.5 % statistical scatter of
//! 800 samples) and reports its covariance within 13 %; the thresholded moments are 24 % to
//! 56 % above the bound, hence the default. On saturated spots (12-bit, peak 2 to 8 times the
//! full scale, 10 to 80 saturated pixels) the fit's RMS error is 0.003 to 0.004 px (1.1 to 1.8
//! times the bound of the same spot unsaturated), the moments' 0.003 to 0.007 px.
//!
//! # Per-spot outputs
//!
//! See [`Spot`]: centroid and covariance, total background-subtracted intensity, peak, area,
//! saturated pixels, shape (`sigma_major`, `sigma_minor`, orientation), bounding box, local
//! background and noise, peak SNR `(peak - background) / noise`.
//!
//! # Simulation
//!
//! [`render_spots`] renders pixel-integrated elliptical Gaussian spots with shot, read and
//! quantisation noise and saturation into a caller's buffer ([`render_spots_lit`] with the
//! light of each pixel shaped by the caller: speckle, an uneven background), and [`centroid_cramer_rao`] gives
//! the theoretical limit of the centroid (its formula is in its documentation).

mod background;
mod fit;
mod image;
mod label;
mod sim;

pub use background::MAX_TILES_PER_AXIS;
pub use image::{ImageView, MAX_DIMENSION, PixelFormat};
pub use label::Run;
#[cfg(feature = "alloc")]
pub use sim::speckled_centroid_cramer_rao;
pub use sim::{
    NoiseDraw, SensorModel, SimPixel, SimSpot, centroid_cramer_rao, noiseless, pixel_fraction,
    render_spots, render_spots_lit,
};

use background::{QUANTISATION_DN, Tiling};
use fit::{
    GRAIN_RANGE, MAX_HALF, Window, axes, censor_near_full_scale, excess_noise, from_axes,
    gauss_fit, inverse_sym, shot_noise_estimate, speckle_covariance,
};
use image::{Data, P8, P16, P16Be, P16Le, Pixels};
use label::{Chain, NONE, first_run_at_row, gap, geometry, label};

use crate::camera::Camera;
use crate::math::sqrt;
use crate::triangulation::Observation;
use nalgebra::{Matrix2, Vector2};

/// Largest side of the Gaussian fit's window (px).
pub const MAX_FIT_WINDOW: usize = 2 * MAX_HALF + 1;

/// How the background is obtained.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Background {
    /// Estimated per tile of about `tile_size` px (at least 8; tiles grow so that there are at
    /// most [`MAX_TILES_PER_AXIS`] per axis). Make tiles several times larger than a spot.
    Estimate {
        /// Tile side (px).
        tile_size: usize,
    },
    /// Known level and noise (DN), the same over the image; skips the sampling.
    Fixed {
        /// Background level (DN, >= 0).
        level_dn: f64,
        /// Background noise, standard deviation (DN, > 0).
        noise_dn: f64,
    },
}

impl Default for Background {
    fn default() -> Self {
        Background::Estimate { tile_size: 128 }
    }
}

/// The candidate-pixel threshold.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Threshold {
    /// `level + k noise` with the tile's background level and noise; `k > 0`.
    Sigma(f64),
    /// An absolute level (DN, >= 0).
    Absolute(f64),
}

impl Default for Threshold {
    fn default() -> Self {
        Threshold::Sigma(5.0)
    }
}

/// Which centroid [`Spot::centroid`] reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum CentroidMethod {
    /// Background-subtracted intensity moments of the above-threshold pixels.
    Moments,
    /// Weighted (maximum-likelihood) fit of an elliptical Gaussian; the default, being the more
    /// precise (see the module documentation).
    #[default]
    GaussianFit,
}

/// Options of [`detect_spots`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DetectOptions {
    /// Background estimate. Default: tiles of 128 px.
    pub background: Background,
    /// Threshold. Default `Sigma(5.0)`.
    pub threshold: Threshold,
    /// Centroid method. Default [`CentroidMethod::GaussianFit`].
    pub centroid: CentroidMethod,
    /// Camera gain (electrons per DN), for the spot's shot noise in the fit's weights and in
    /// the covariances. `None` (the default): the fit estimates the shot noise of each spot
    /// from its own residuals and refits with it (see the module documentation); giving the
    /// gain makes the per-spot covariance less noisy and saves that refit.
    pub gain_e_per_dn: Option<f64>,
    /// Pixels at or above this value are saturated. Default (`None`): the format's full scale
    /// (255 or 65535); set it for 10- or 12-bit data in 16-bit words.
    pub saturation_dn: Option<u16>,
    /// Smallest area (above-threshold pixels) of a spot. Default 3.
    pub min_area_px: u32,
    /// Largest area of a spot. Default 4096.
    pub max_area_px: u32,
    /// Largest fraction of saturated pixels in a spot, in `[0, 1]`. Default 0.5 (the fit
    /// ignores saturated pixels and stays unbiased while enough of the wings are left).
    pub max_saturated_fraction: f64,
    /// Largest ratio `sigma_major / sigma_minor`, >= 1 (may be infinite). Spots seen obliquely
    /// on a screen are perspective-stretched: allow at least `1 / cos(viewing angle)`. Default 3.
    pub max_axis_ratio: f64,
    /// Smallest peak SNR `(peak - background) / noise`, >= 0. Default 0 (no gate beyond the
    /// threshold).
    pub min_peak_snr: f64,
    /// A candidate whose bounding box is fewer than this many pixels from the image's edge is
    /// rejected; 1 (the default) rejects those touching the edge, 0 disables the gate.
    pub border_margin_px: u32,
    /// Iteration limit of the Gaussian fit. Default 30.
    pub max_fit_iterations: u32,
    /// The speckle of the camera's view of its screen, when known: every fitted spot's
    /// centroid covariance is then that noise's ([`Speckle`]), instead of the one its own
    /// residuals measure. Default `None`: each spot whose residuals show excess noise measures
    /// its own (see the module documentation). The speckle belongs to the screen and the optics,
    /// not to the spot: pooled over a camera's spots it is known to a few per cent, where one
    /// spot's estimate scatters by tens of per cent, and that scatter follows the spot's own
    /// error (a speckle that moves the centroid is partly absorbed by the fit, which then
    /// reports less noise), so a weighted average of frames trusts most the frames it should
    /// trust least. The pipeline pools it (`gyrocal_io::pipeline::noise_survey`).
    #[serde(default)]
    pub speckle: Option<Speckle>,
    /// Every fitted spot's speckle statistics in [`FitInfo::speckle_moments`], excess shown or
    /// not, for [`SpecklePool`] (the pipeline's speckle survey). Default false.
    #[serde(default)]
    pub pool_statistics: bool,
    /// Every fitted spot's chi-square split between its pixels and its window's others, in
    /// [`FitInfo::chi2_split`], for [`SpecklePool::shows_speckle_pooled`] (the pipeline's
    /// speckle survey). Default false.
    #[serde(default)]
    pub chi2_split: bool,
    /// The sensor blooms (a CCD without anti-blooming: a saturated pixel's excess charge
    /// spills along its column): every column of a fit's window with a saturated pixel is left
    /// out, since its other pixels hold spilled charge, and a spot is not rejected for its
    /// saturated share or its elongation (the trail's). The columns left are the spot's own.
    /// Default false.
    #[serde(default)]
    pub bloom_guard: bool,
}

/// Grains of the grid on which a spot's speckle statistics are evaluated.
pub const GRAIN_GRID: usize = 12;

/// What a speckled spot's residuals say of its speckle, as sums that pool over a camera's
/// spots: under speckle of contrast `c` and grain `g`, `E excess = c^2 t1(g)` and
/// `E lag = c^2 l1(g)`, with `t1` and `l1` evaluated at the grains of a grid (12 values evenly
/// spaced in `log g` over `[0.25, 3]` px). One spot's solution scatters (and, since the
/// statistics are ratios of noisy sums, is biased low: grain 0.90 and contrast 0.287 where
/// 1.0 and 0.30 were rendered); the sums of many spots give both without that bias
/// ([`SpecklePool`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct SpeckleMoments {
    /// The chi-square's excess over its degrees of freedom.
    pub excess: f64,
    /// The products of neighbouring residuals beyond what the fit's projection of white noise
    /// gives them.
    pub lag: f64,
    /// The chi-square's expected growth per unit contrast squared at each grain of the grid.
    pub t1: [f64; GRAIN_GRID],
    /// The lag statistic's expected growth per unit contrast squared at each grain.
    pub l1: [f64; GRAIN_GRID],
    /// The chi-square's degrees of freedom (its variance is twice them without excess).
    #[serde(default)]
    pub dof: f64,
    /// The chi-square of the window's other pixels and of the spot's, each less the shot
    /// noise's share ([`Chi2Split`]).
    #[serde(default)]
    pub residual: [f64; 2],
    /// The background's share of each.
    #[serde(default)]
    pub background: [f64; 2],
    /// The spot's pixels' part of `t1` at each grain (the rest is the window's others').
    #[serde(default)]
    pub t1_spot: [f64; GRAIN_GRID],
}

impl SpeckleMoments {
    /// Adds another spot's statistics.
    pub fn add(&mut self, o: &SpeckleMoments) {
        self.excess += o.excess;
        self.lag += o.lag;
        self.dof += o.dof;
        for g in 0..2 {
            self.residual[g] += o.residual[g];
            self.background[g] += o.background[g];
        }
        for j in 0..GRAIN_GRID {
            self.t1[j] += o.t1[j];
            self.l1[j] += o.l1[j];
            self.t1_spot[j] += o.t1_spot[j];
        }
    }

    /// The speckle these statistics describe: the grain at which the contrast the chi-square
    /// gives (`c^2 = excess / t1(g)`) predicts the observed lag statistic (linear in `log g`
    /// between the grid's grains; the range's end when none does), and that contrast. `None`
    /// without excess.
    pub fn solve(&self) -> Option<Speckle> {
        if !(self.excess > 0.0 && self.excess.is_finite()) {
            return None;
        }
        self.solve_with(|j| (self.t1[j] > 0.0).then(|| self.excess / self.t1[j]))
    }

    /// [`SpeckleMoments::solve`] for a camera's pooled spots: at each grain the contrast from
    /// the chi-square of the spot's pixels and of the window's others together, with the
    /// background's variance scaled to what they show ([`Chi2Split`]), so that the background
    /// estimate's error of a few per cent is neither taken for speckle nor hides it (on spots
    /// of a pixel, taking it for exact measured the grain 12 % large and the contrast 10 %
    /// high with it). [`SpeckleMoments::solve`] for sums without the split.
    pub fn solve_pooled(&self) -> Option<Speckle> {
        if !self.has_split() {
            return self.solve();
        }
        self.solve_with(|j| self.split_contrast2(self.t1[j], self.t1_spot[j]))
    }

    /// The sums hold the chi-square's split ([`Chi2Split`]).
    fn has_split(&self) -> bool {
        self.background[0] > 0.0 && self.background[1] > 0.0
    }

    /// The contrast squared the split gives with the speckle's growths `t1` (the spot's pixels'
    /// part `t1_spot`), when positive.
    fn split_contrast2(&self, t1: f64, t1_spot: f64) -> Option<f64> {
        let [rf, rn] = self.residual;
        let [bf, bn] = self.background;
        let c2 = split_contrast2(&[[rf, bf, t1 - t1_spot, 0.0], [rn, bn, t1_spot, 0.0]]);
        (c2 > 0.0 && c2.is_finite()).then_some(c2)
    }

    /// The speckle of grain `grain_px` whose contrast the pooled chi-square split gives at
    /// that grain (its growths interpolated linearly in `log g` between the grid's grains).
    /// `None` without the split, or when it gives no positive contrast.
    pub fn at_grain(&self, grain_px: f64) -> Option<Speckle> {
        if !(self.has_split() && grain_px.is_finite()) {
            return None;
        }
        let g = grain_px.clamp(GRAIN_RANGE.0, GRAIN_RANGE.1);
        let (lo, hi) = (libm::log(GRAIN_RANGE.0), libm::log(GRAIN_RANGE.1));
        let x = (libm::log(g) - lo) / (hi - lo) * (GRAIN_GRID - 1) as f64;
        let i = (x as usize).min(GRAIN_GRID - 2);
        let t = x - i as f64;
        let lerp = |a: &[f64; GRAIN_GRID]| a[i] + t * (a[i + 1] - a[i]);
        let c2 = self.split_contrast2(lerp(&self.t1), lerp(&self.t1_spot))?;
        Some(Speckle {
            contrast: sqrt(c2).min(2.0),
            grain_px: g,
        })
    }

    /// The grain at which the contrast `c2_at(j)` gives at the grid's grain `j` predicts the
    /// observed lag statistic (linear in `log g` between the grid's grains; the range's end
    /// when none does), and that contrast.
    fn solve_with(&self, c2_at: impl Fn(usize) -> Option<f64>) -> Option<Speckle> {
        // Predicted minus observed lag at grain j, where the chi-square's contrast is defined.
        let miss = |j: usize| c2_at(j).map(|c2| c2 * self.l1[j] - self.lag);
        let log_g = |j: usize| libm::log(fit::grain_at(j));
        let mut at = (log_g(GRAIN_GRID - 1), GRAIN_GRID - 1, GRAIN_GRID - 1, 0.0);
        let mut previous: Option<(usize, f64)> = None;
        for j in 0..GRAIN_GRID {
            let Some(m) = miss(j) else { continue };
            if m >= 0.0 {
                at = match previous {
                    Some((i, mi)) => {
                        let t = mi / (mi - m);
                        (log_g(i) + t * (log_g(j) - log_g(i)), i, j, t)
                    }
                    None => (log_g(j), j, j, 0.0),
                };
                break;
            }
            previous = Some((j, m));
        }
        let (lg, i, j, t) = at;
        let c2 = match (c2_at(i), c2_at(j)) {
            (Some(a), Some(b)) => a + t * (b - a),
            (a, b) => a.or(b)?,
        };
        (c2 > 0.0 && c2.is_finite()).then(|| Speckle {
            contrast: sqrt(c2).min(2.0),
            grain_px: libm::exp(lg),
        })
    }
}

/// A fit's chi-square split between the spot's pixels (`[1]`: signal at least
/// [`SPOT_PIXEL_SIGMAS`] background standard deviations) and the window's others (`[0]`),
/// each with its expectation under the fit's projection `I - Q` (`Q = J H^-1 J^T W`): the
/// observed `sum w r^2` less the shot noise's share, the background's share, the speckle's
/// share per unit contrast squared (0 without a speckle given), and the shot noise's share.
/// Pooled over a camera's spots they measure the speckle with the background's variance
/// scaled to what the window's other pixels show ([`SpecklePool::refine`],
/// [`SpecklePool::shows_speckle_pooled`]): a faint speckle on a small spot adds about as
/// much to the chi-square as the background estimate's error of a few per cent does over
/// the window (64 samples per tile give it to about 9 %).
pub type Chi2Split = [[f64; 4]; 2];

/// Background standard deviations of signal from which a pixel counts as the spot's in
/// [`Chi2Split`].
pub const SPOT_PIXEL_SIGMAS: f64 = 3.0;

/// Standard deviations of the pooled chi-square's excess beyond which a camera's spots, few of
/// them showing it alone, are taken to speckle ([`SpecklePool::shows_speckle_pooled`]): hundreds of spots'
/// chi-square is known to a fraction of a per cent, so a model's slight misfit passes this
/// too, and [`MIN_POOLED_CONTRAST`] keeps it out.
pub const POOLED_EXCESS_SIGMAS: f64 = 10.0;

/// Pooled excess (standard deviations) under which a camera's spots are clearly clean
/// ([`SpecklePool::clearly_clean`]).
pub const CLEAN_EXCESS_SIGMAS: f64 = 2.0;

/// Spots a camera must have fitted before they can be called clearly clean.
pub const CLEAN_MIN_SPOTS: usize = 40;

/// The smallest pooled contrast taken for a speckle where few spots show it alone: a
/// Gaussian's misfit of a clean spot measures below it (see the module documentation).
pub const MIN_POOLED_CONTRAST: f64 = 0.03;

/// The speckle of a camera's spots, pooled over their fits ([`FitInfo::speckle_moments`],
/// summed and solved as one spot's are: [`SpeckleMoments::solve`]). A few hundred spots give
/// the contrast to a few per cent.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct SpecklePool {
    /// Spots added.
    pub spots: usize,
    /// Of those, the spots whose residuals showed excess noise.
    pub speckled: usize,
    /// Their statistics, summed.
    pub moments: SpeckleMoments,
    /// Every spot's statistics, summed, excess shown or not (spots fitted with
    /// [`DetectOptions::pool_statistics`]).
    #[serde(default)]
    pub all: SpeckleMoments,
    /// The sums of [`FitInfo::chi2_split`]: of spots fitted with a speckle given, what
    /// [`SpecklePool::refine`] solves; without, what [`SpecklePool::shows_speckle_pooled`]
    /// tests.
    #[serde(default)]
    pub chi2_split: Chi2Split,
}

impl SpecklePool {
    /// Adds a fitted spot.
    pub fn add(&mut self, fit: &FitInfo) {
        self.spots += 1;
        if fit.speckle_contrast > 0.0 {
            self.speckled += 1;
            self.moments.add(&fit.speckle_moments);
        }
        self.all.add(&fit.speckle_moments);
        for (pool, spot) in self.chi2_split.iter_mut().zip(&fit.chi2_split) {
            for (a, b) in pool.iter_mut().zip(spot) {
                *a += b;
            }
        }
    }

    /// `speckle` measured again by spots fitted with it given, as the fit that weighs it (the
    /// one whose covariance it sets) sees it. The contrast comes from their chi-square
    /// ([`FitInfo::chi2_split`]), the spot's pixels and the window's others solved together
    /// for the contrast and the background estimate's error ([`Chi2Split`]): on spots of half
    /// a pixel with a faint speckle (contrast 0.078) the chi-square of the whole window,
    /// taking the background's variance for exact, measured 0.037, this 0.076
    /// (`tests/spot_speckle.rs`). The grain, when the spots were fitted with [`DetectOptions::pool_statistics`], is
    /// the geometric mean of `speckle`'s (the shot noise's weights, which measure it 4 to 16 %
    /// large) and theirs (the speckle's weights, 3 to 13 % small), and the contrast is then
    /// the chi-square's at that grain: chosen by measurement, see the module documentation.
    /// `speckle` itself when they do not resolve it.
    pub fn refine(&self, speckle: Speckle) -> Speckle {
        if let Some(again) = self.all.solve_pooled()
            && let Some(sp) = self.all.at_grain(sqrt(speckle.grain_px * again.grain_px))
        {
            return sp;
        }
        let c2 = split_contrast2(&self.chi2_split);
        if c2 > 0.0 && c2.is_finite() {
            Speckle {
                contrast: sqrt(c2).min(2.0),
                ..speckle
            }
        } else {
            speckle
        }
    }

    /// The pooled speckle, when at least `min_share` of the spots showed excess noise (below
    /// it the screen does not visibly speckle, and the few that show it misfit for another
    /// reason).
    pub fn speckle(&self, min_share: f64) -> Option<Speckle> {
        if self.speckled == 0 || (self.speckled as f64) < min_share * self.spots as f64 {
            return None;
        }
        self.moments.solve_pooled()
    }

    /// Whether the chi-square of the spots' pixels, pooled, exceeds what the shot noise and
    /// the background give it by more than [`POOLED_EXCESS_SIGMAS`] of its standard deviation,
    /// the background's variance scaled to what the windows' other pixels show (spots fitted
    /// with [`DetectOptions::chi2_split`]): spots of about a pixel or less show a faint speckle
    /// one by one too weakly, but together they show it.
    pub fn shows_speckle_pooled(&self) -> bool {
        self.pooled_excess_sigmas()
            .is_some_and(|z| z > POOLED_EXCESS_SIGMAS)
    }

    /// The pooled excess of [`SpecklePool::shows_speckle_pooled`] in its standard deviations;
    /// `None` without the split's sums.
    pub fn pooled_excess_sigmas(&self) -> Option<f64> {
        let [[rf, bf, _, sf], [rn, bn, _, sn]] = self.chi2_split;
        if !(bf > 0.0 && bn > 0.0) {
            return None;
        }
        let alpha = rf / bf;
        let ratio = bn / bf;
        // The near pixels' chi-square and the background's scale, each with the variance of
        // a chi-square of its expectation.
        let var = 2.0 * (alpha * bn + sn) + 2.0 * ratio * ratio * (alpha * bf + sf);
        (var > 0.0).then(|| (rn - alpha * bn) / sqrt(var))
    }

    /// Whether these spots show no speckle with a margin that more of the same spots would
    /// not overturn: under a tenth of them show excess alone (a speckle is pooled when half
    /// do), and the pooled excess is under [`CLEAN_EXCESS_SIGMAS`] (it grows as the root of
    /// the spots' number: a quarter of a survey at 2 sigma would give about 4 at its end,
    /// where [`POOLED_EXCESS_SIGMAS`] is asked). At least [`CLEAN_MIN_SPOTS`] spots.
    pub fn clearly_clean(&self) -> bool {
        self.spots >= CLEAN_MIN_SPOTS
            && self.speckled * 10 < self.spots
            && self
                .pooled_excess_sigmas()
                .is_some_and(|z| z < CLEAN_EXCESS_SIGMAS)
    }

    /// The speckle every spot's statistics describe ([`SpecklePool::all`], from spots fitted
    /// with [`DetectOptions::pool_statistics`]): a first guess, whose contrast the background
    /// estimate's error biases (low by a third on spots of half a pixel with a contrast of
    /// 0.078), for [`SpecklePool::refine`], whose contrast is to be at least
    /// [`MIN_POOLED_CONTRAST`].
    pub fn pooled_speckle(&self) -> Option<Speckle> {
        self.all.solve_pooled()
    }
}

/// The contrast squared of pooled [`Chi2Split`] sums: the spot's pixels and the window's
/// others each give `observed = alpha background + c^2 speckle`, solved for both, so that the
/// background estimate's error (`alpha` off 1 by a few per cent) is neither taken for speckle
/// nor hides it. With the groups too alike to tell the two apart (or `alpha` beyond a factor
/// 2), `alpha = 1`.
fn split_contrast2(sums: &Chi2Split) -> f64 {
    let [[rf, bf, sf, _], [rn, bn, sn, _]] = *sums;
    let det = bn * sf - sn * bf;
    if det.abs() > 1e-6 * (bn * sf).abs().max((sn * bf).abs()) {
        let alpha = (rn * sf - sn * rf) / det;
        let c2 = (bn * rf - rn * bf) / det;
        if (0.5..=2.0).contains(&alpha) && c2.is_finite() {
            return c2;
        }
    }
    (rf + rn - bf - bn) / (sf + sn)
}

/// A speckle's statistics on the sensor: the spot's light is multiplied by `1 + n`, `n` of
/// standard deviation `contrast` and correlation `exp(-d^2 / (2 grain_px^2))` between pixels
/// `d` apart (after the pixels' own averaging).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Speckle {
    /// Standard deviation of the multiplying noise relative to the signal, in `[0, 2]`.
    pub contrast: f64,
    /// Its correlation length (px), in `[0.25, 3]` (what one spot's residuals can measure).
    pub grain_px: f64,
}

impl Default for DetectOptions {
    fn default() -> Self {
        DetectOptions {
            background: Background::default(),
            threshold: Threshold::default(),
            centroid: CentroidMethod::default(),
            gain_e_per_dn: None,
            saturation_dn: None,
            min_area_px: 3,
            max_area_px: 4096,
            max_saturated_fraction: 0.5,
            max_axis_ratio: 3.0,
            min_peak_snr: 0.0,
            border_margin_px: 1,
            max_fit_iterations: 30,
            speckle: None,
            pool_statistics: false,
            chi2_split: false,
            bloom_guard: false,
        }
    }
}

impl DetectOptions {
    /// Checks every option; [`detect_spots`] calls it first.
    pub fn validate(&self) -> Result<(), SpotError> {
        let bad = |name, reason| Err(SpotError::InvalidOption { name, reason });
        match self.background {
            Background::Estimate { tile_size } => {
                if !(8..=MAX_DIMENSION).contains(&tile_size) {
                    return bad("background.tile_size", "must be in [8, 65536] px");
                }
            }
            Background::Fixed { level_dn, noise_dn } => {
                if !(level_dn.is_finite() && level_dn >= 0.0) {
                    return bad("background.level_dn", "must be finite and >= 0 (DN)");
                }
                if !(noise_dn.is_finite() && noise_dn > 0.0) {
                    return bad("background.noise_dn", "must be finite and > 0 (DN)");
                }
            }
        }
        match self.threshold {
            Threshold::Sigma(k) if !(k.is_finite() && k > 0.0) => {
                return bad(
                    "threshold",
                    "Sigma(k) needs a finite k > 0 (typically 4 to 6)",
                );
            }
            Threshold::Absolute(t) if !(t.is_finite() && t >= 0.0) => {
                return bad("threshold", "Absolute(dn) needs a finite level >= 0 DN");
            }
            _ => {}
        }
        if let Some(g) = self.gain_e_per_dn
            && !(g.is_finite() && g > 0.0)
        {
            return bad(
                "gain_e_per_dn",
                "must be finite and > 0 (electrons per DN), or None",
            );
        }
        if self.saturation_dn == Some(0) {
            return bad(
                "saturation_dn",
                "must be >= 1 DN, or None for the format's full scale",
            );
        }
        if self.min_area_px == 0 || self.min_area_px > self.max_area_px {
            return bad("min_area_px", "must be >= 1 and <= max_area_px");
        }
        if !(0.0..=1.0).contains(&self.max_saturated_fraction) {
            return bad("max_saturated_fraction", "must be in [0, 1]");
        }
        if !(self.max_axis_ratio >= 1.0) {
            return bad(
                "max_axis_ratio",
                "must be >= 1 (infinity disables the gate)",
            );
        }
        if !(self.min_peak_snr.is_finite() && self.min_peak_snr >= 0.0) {
            return bad("min_peak_snr", "must be finite and >= 0");
        }
        if self.max_fit_iterations == 0 {
            return bad("max_fit_iterations", "must be at least 1");
        }
        if let Some(sp) = self.speckle {
            if !(0.0..=2.0).contains(&sp.contrast) {
                return bad("speckle.contrast", "must be in [0, 2]");
            }
            if !(GRAIN_RANGE.0..=GRAIN_RANGE.1).contains(&sp.grain_px) {
                return bad("speckle.grain_px", "must be in [0.25, 3] px");
            }
        }
        Ok(())
    }
}

/// Inclusive pixel bounding box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct BoundingBox {
    /// First column.
    pub x_min: u32,
    /// First row.
    pub y_min: u32,
    /// Last column (inclusive).
    pub x_max: u32,
    /// Last row (inclusive).
    pub y_max: u32,
}

impl BoundingBox {
    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.x_max - self.x_min + 1
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.y_max - self.y_min + 1
    }
}

/// Shape of a spot: the axes of its intensity distribution.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Shape {
    /// Standard deviation along the major axis (px).
    pub sigma_major: f64,
    /// Standard deviation along the minor axis (px).
    pub sigma_minor: f64,
    /// Angle of the major axis from +u towards +v, radians in (-pi/2, pi/2].
    pub orientation: f64,
}

impl Shape {
    /// `sigma_major / sigma_minor` (infinite for a line).
    pub fn axis_ratio(&self) -> f64 {
        if self.sigma_minor > 0.0 {
            self.sigma_major / self.sigma_minor
        } else {
            f64::INFINITY
        }
    }
}

/// Diagnostics of a converged Gaussian fit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FitInfo {
    /// Levenberg–Marquardt iterations.
    pub iterations: u32,
    /// Weighted residual sum of squares over its degrees of freedom (pixels - 7); near 1 when
    /// the noise model (background noise, gain) is right.
    pub chi2_per_dof: f64,
    /// Fitted peak amplitude above the background (DN).
    pub amplitude: f64,
    /// The gain (electrons per DN) of the fit's shot-noise weights: the options' gain, or, when
    /// it is not given, the one estimated from this spot's residuals (infinite when they show
    /// no shot noise, or show speckle, which hides it). A rough estimate (tens of per cent from
    /// one spot).
    pub gain_e_per_dn: f64,
    /// Pixels the fit used.
    pub pixels: u32,
    /// The centroid's variance (trace of its covariance) over what the shot and background
    /// noise alone give: 1 when the residuals show no noise beyond them (`chi2_per_dof`
    /// within 6 of its standard deviations of 1), above 1 when they do (speckle, structure the
    /// Gaussian does not model) and the covariance grew with it (see the module
    /// documentation).
    pub excess_noise: f64,
    /// The excess noise's standard deviation relative to the spot's signal, as measured from
    /// the residuals (the speckle's contrast); 0 without excess.
    pub speckle_contrast: f64,
    /// The excess noise's correlation length (px), from the residuals of neighbouring pixels;
    /// 0 without excess.
    pub speckle_grain_px: f64,
    /// The residuals' statistics the contrast and grain were measured from, for pooling over
    /// a camera's spots ([`SpecklePool`]); zero without excess, or with the speckle given.
    #[serde(default)]
    pub speckle_moments: SpeckleMoments,
    /// The chi-square of the spot's pixels and of the window's others, each with its shares
    /// ([`Chi2Split`]; the speckle's at the given grain): with the speckle given, under this
    /// fit's weights, which take it in ([`SpecklePool::refine`]); without, under the shot
    /// noise's, with [`DetectOptions::chi2_split`] ([`SpecklePool::shows_speckle_pooled`]).
    /// Zero otherwise.
    #[serde(default)]
    pub chi2_split: Chi2Split,
    /// Without the gain given: the sums of the regression of this spot's squared residuals on
    /// its signal and the signal's square, for pooling over a camera's spots
    /// ([`NoiseSums::add`], [`NoiseSums::noise_model`]); zero with the gain given.
    #[serde(default)]
    pub noise_sums: NoiseSums,
}

/// What a spot fit's residuals say of the signal's noise, as sums a caller pools over a
/// camera's spots: the weighted regression of the pixels' excess squared residuals
/// `y_i = r_i^2 / (1 - h_i) - sigma_bg^2` on their signals `s_i` and `s_i^2` (shot noise
/// `s_i / g`, `g` the gain in e-/DN, beside noise growing as `s_i^2`), weighted by the inverse
/// squared variances under shot noise alone, `1 / (sigma_bg^2 + s_i / g_0)^2` (`g_0` the spot's
/// own shot-noise-only estimate); and the products of neighbouring residuals, which shot noise
/// leaves uncorrelated (slightly negative, through the fit) and speckle makes positive. One
/// spot of a few dozen pixels rarely resolves either; a camera's spots over many frames do,
/// since the gain and the speckle are the camera's and the screen's.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct NoiseSums {
    /// `sum w s^2`, `sum w s^3`, `sum w s^4`.
    pub a: [f64; 3],
    /// `sum w s y`, `sum w s^2 y`.
    pub b: [f64; 2],
    /// `sum r_i r_j` and `sum r_i^2 r_j^2` over the pairs of neighbours along rows and columns.
    pub neighbours: [f64; 2],
    /// The unbiased shot-noise regression of `e_i = r_i^2 - sigma_bg^2 (1 - h_i)` on
    /// `u_i = 1 - h_i` and `z_i = sum_j (I - H)_ij^2 s_j` (`H` the fit's hat matrix, `h_i` its
    /// diagonal): `E e_i = d u_i + z_i / g` under shot and background noise alone, `d` the
    /// error of the background's variance (the tile's estimate, a few per cent off, would
    /// otherwise bias the faint pixels' shot noise). `[sum w u^2, sum w u z, sum w z^2,
    /// sum w u e, sum w z e]`, unweighted (`w = 1`).
    pub shot: [f64; 5],
    /// `sum e^2`, for the regression's residual variance.
    pub shot_ee: f64,
    /// Pixels in the shot-noise regression (those not near full scale).
    pub shot_pixels: u64,
    /// Pixels summed.
    pub pixels: u64,
}

/// A camera's signal-dependent noise, from pooled [`NoiseSums`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseModel {
    /// Shot noise per DN of signal, `1 / g` (DN).
    pub inv_gain: f64,
    /// Its standard deviation under shot noise alone.
    pub inv_gain_std: f64,
    /// The neighbouring residuals' correlation in standard deviations of its value were they
    /// independent, `sum r_i r_j / sqrt(sum r_i^2 r_j^2)`: a few units negative for shot noise,
    /// large and positive for speckle on spots of 2 px and more; but any misfit of the model
    /// correlates them too, pooled over many spots, so it is reported, not acted on.
    pub neighbour_z: f64,
    /// Pixels pooled.
    pub pixels: u64,
}

impl NoiseModel {
    /// The gain (e-/DN) the camera's spots should be fitted with when the shot noise is
    /// resolved (positive by more than 5 standard deviations, a 20 % estimate or better);
    /// `None` otherwise.
    pub fn gain_e_per_dn(&self) -> Option<f64> {
        let g = 1.0 / self.inv_gain;
        (self.inv_gain > 5.0 * self.inv_gain_std && g.is_finite()).then_some(g)
    }
}

impl NoiseSums {
    /// The regression sums of pixels with signals `sigs` and excess squared residuals `ys`,
    /// weighted for background noise `noise2` and shot noise `shot` per DN.
    pub(crate) fn of(sigs: &[f32], ys: &[f32], noise2: f64, shot: f64) -> Self {
        let mut n = NoiseSums::default();
        for (&s, &y) in sigs.iter().zip(ys) {
            let (s, y) = (s as f64, y as f64);
            let v = noise2 + shot * s;
            let q = 1.0 / (v * v);
            n.a[0] += q * s * s;
            n.a[1] += q * s * s * s;
            n.a[2] += q * s * s * s * s;
            n.b[0] += q * s * y;
            n.b[1] += q * s * s * y;
        }
        n.pixels = sigs.len() as u64;
        n
    }

    /// Adds the unbiased shot-noise regression's sums of pixels `[u_i, z_i, e_i]` (all zero:
    /// left out), unweighted:
    /// weights from the spot's own shot-noise estimate would follow its residuals, and a spot
    /// whose noise happened high would count for less, biasing the pooled estimate low (by a
    /// third on spots of 1 px).
    pub(crate) fn add_shot(&mut self, pixels: &[[f32; 3]]) {
        for &[u, z, e] in pixels {
            if u == 0.0 && z == 0.0 {
                continue;
            }
            self.shot_pixels += 1;
            let (u, z, e) = (u as f64, z as f64, e as f64);
            for (k, t) in [u * u, u * z, z * z, u * e, z * e].into_iter().enumerate() {
                self.shot[k] += t;
            }
            self.shot_ee += e * e;
        }
    }

    /// Adds another spot's sums.
    pub fn add(&mut self, o: &NoiseSums) {
        for k in 0..3 {
            self.a[k] += o.a[k];
        }
        for k in 0..2 {
            self.b[k] += o.b[k];
            self.neighbours[k] += o.neighbours[k];
        }
        for k in 0..5 {
            self.shot[k] += o.shot[k];
        }
        self.shot_ee += o.shot_ee;
        self.shot_pixels += o.shot_pixels;
        self.pixels += o.pixels;
    }

    /// The neighbouring residuals' correlation in standard deviations (0 without pairs).
    pub(crate) fn neighbour_z(&self) -> f64 {
        let [sum, var] = self.neighbours;
        if var > 0.0 { sum / sqrt(var) } else { 0.0 }
    }

    /// The pooled noise model (`None` when the pixels do not separate the shot noise from the
    /// background's): the shot noise from the unbiased regression, its standard deviation from
    /// the regression's residuals.
    pub fn noise_model(&self) -> Option<NoiseModel> {
        let [uu, uz, zz, ue, ze] = self.shot;
        let det = uu * zz - uz * uz;
        if !(det > 1e-9 * uu * zz) || !det.is_finite() {
            return None;
        }
        Some(NoiseModel {
            inv_gain: (uu * ze - uz * ue) / det,
            inv_gain_std: sqrt(self.shot_residual_variance() * uu / det),
            neighbour_z: self.neighbour_z(),
            pixels: self.pixels,
        })
    }

    /// The shot regression's residual variance per pixel, `(sum e^2 - b^T X^T e) / (n - 2)`.
    fn shot_residual_variance(&self) -> f64 {
        let [uu, uz, zz, ue, ze] = self.shot;
        let det = uu * zz - uz * uz;
        let d = (zz * ue - uz * ze) / det;
        let a = (uu * ze - uz * ue) / det;
        let n = self.shot_pixels.saturating_sub(2).max(1) as f64;
        ((self.shot_ee - d * ue - a * ze) / n).max(0.0)
    }

    /// Whether one spot's sums resolve speckle beside the shot noise: the score test of the
    /// `s^2` term of the regression on `s` and `s^2`, positive by more than 2 of its standard
    /// deviations, `sqrt(2 (X^T W X)^-1)`.
    pub(crate) fn speckle_resolved(&self) -> bool {
        let [a11, a12, a22] = self.a;
        let det = a11 * a22 - a12 * a12;
        if !(det > 1e-12 * a11 * a22) {
            return false;
        }
        let [b1, b2] = self.b;
        let speckle = (a11 * b2 - a12 * b1) / det;
        speckle / sqrt(2.0 * a11 / det) > 2.0
    }
}

/// One detected spot.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Spot {
    /// Centroid `(u, v)` (px, origin at the top-left pixel's centre) by [`Spot::method`].
    pub centroid: Vector2<f64>,
    /// Covariance of the centroid (px^2); see the module documentation for how.
    pub covariance: Matrix2<f64>,
    /// The method that produced `centroid` (the options' method, or `Moments` when the fit
    /// failed).
    pub method: CentroidMethod,
    /// Moments centroid, always computed.
    pub moments: Vector2<f64>,
    /// Covariance of the moments centroid (px^2).
    pub moments_covariance: Matrix2<f64>,
    /// Total background-subtracted intensity (DN): the fitted Gaussian's volume
    /// `2 pi A / sqrt(det M)` for the fit, the sum over the component for the moments.
    pub intensity: f64,
    /// Background level under the spot (DN): the fitted one, or the tile's.
    pub background: f64,
    /// Background noise, standard deviation (DN), of the spot's tile.
    pub noise: f64,
    /// Brightest pixel (DN).
    pub peak: u16,
    /// `(peak - tile background) / noise`.
    pub peak_snr: f64,
    /// Number of above-threshold pixels.
    pub area: u32,
    /// Number of saturated pixels.
    pub saturated: u32,
    /// Shape. From the fit: the fitted covariance less the pixel's `1/12 px^2` (the spot's own
    /// size, comparable with [`SimSpot`]'s sigmas). From the moments: the component's
    /// second moments' axis ratio and orientation, scaled to the Gaussian whose threshold
    /// contour has the component's area.
    pub shape: Shape,
    /// Bounding box of the above-threshold pixels.
    pub bbox: BoundingBox,
    /// The fit's diagnostics when it produced the centroid.
    pub fit: Option<FitInfo>,
}

impl Spot {
    /// An empty value to fill output slices with.
    pub const EMPTY: Spot = Spot {
        centroid: Vector2::new(0.0, 0.0),
        covariance: Matrix2::new(0.0, 0.0, 0.0, 0.0),
        method: CentroidMethod::Moments,
        moments: Vector2::new(0.0, 0.0),
        moments_covariance: Matrix2::new(0.0, 0.0, 0.0, 0.0),
        intensity: 0.0,
        background: 0.0,
        noise: 0.0,
        peak: 0,
        peak_snr: 0.0,
        area: 0,
        saturated: 0,
        shape: Shape {
            sigma_major: 0.0,
            sigma_minor: 0.0,
            orientation: 0.0,
        },
        bbox: BoundingBox {
            x_min: 0,
            y_min: 0,
            x_max: 0,
            y_max: 0,
        },
        fit: None,
    };

    /// The spot as a triangulation observation by `camera`, with its covariance.
    pub fn observation<'a>(&self, camera: &'a Camera) -> Observation<'a> {
        Observation::new(camera, self.centroid).with_covariance(self.covariance)
    }
}

impl Default for Spot {
    fn default() -> Self {
        Spot::EMPTY
    }
}

/// Why a candidate was not accepted as a spot; each message says what to do.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error, serde::Serialize, serde::Deserialize)]
pub enum Rejection {
    /// Fewer pixels than `min_area_px`.
    #[error(
        "only {area} pixel(s) above the threshold, fewer than min_area_px = {min}: noise or a \
         hot pixel; lower min_area_px if real spots are this small"
    )]
    TooSmall {
        /// Above-threshold pixels.
        area: u32,
        /// The limit.
        min: u32,
    },
    /// More pixels than `max_area_px`.
    #[error(
        "{area} pixels above the threshold, more than max_area_px = {max}: a reflection, a lit \
         region or a threshold at the background; raise the threshold, or max_area_px for \
         large spots"
    )]
    TooLarge {
        /// Above-threshold pixels.
        area: u32,
        /// The limit.
        max: u32,
    },
    /// Too close to the image's edge: part of the spot may be cut off, biasing its centroid.
    #[error(
        "the candidate is {distance} px from the image's edge, closer than border_margin_px = \
         {margin}: part of the spot may be outside the image; keep spots inside the field of \
         view, or lower border_margin_px"
    )]
    TouchesBorder {
        /// Distance of the bounding box from the nearest edge (px).
        distance: u32,
        /// The limit.
        margin: u32,
    },
    /// A piece of a larger candidate nearby: noise split the edge of a faint spot. Its pixels
    /// take part in the larger candidate's fit.
    #[error(
        "a fragment of a larger candidate ({host_area} px) within {reach} px: noise split the \
         edge of a faint spot, and these pixels belong to it (they join its fit); nothing to \
         do, unless two real spots are this close (then separate them on the screen)"
    )]
    Fragment {
        /// Area of the larger candidate.
        host_area: u32,
        /// Distance within which smaller candidates count as its fragments (px).
        reach: u32,
    },
    /// Background-subtracted intensity not positive (threshold below the background).
    #[error(
        "the background-subtracted intensity is {intensity:.3} DN, not positive: the threshold \
         is at or below the background; raise it"
    )]
    NoSignal {
        /// Sum over the component (DN).
        intensity: f64,
    },
    /// Too many saturated pixels.
    #[error(
        "{saturated} of {area} pixels are saturated, more than max_saturated_fraction = {max}: \
         shorten the exposure or dim the laser, or raise the limit"
    )]
    Saturated {
        /// Saturated pixels.
        saturated: u32,
        /// Above-threshold pixels.
        area: u32,
        /// The limit (fraction).
        max: f64,
    },
    /// Peak SNR below `min_peak_snr`.
    #[error(
        "peak SNR {snr:.2} is below min_peak_snr = {min}: too faint to centroid well; brighten \
         the spot or lower the limit"
    )]
    LowSnr {
        /// `(peak - background) / noise`.
        snr: f64,
        /// The limit.
        min: f64,
    },
    /// Axis ratio above `max_axis_ratio`.
    #[error(
        "axis ratio {ratio:.2} exceeds max_axis_ratio = {max}: merged spots, a streak or a \
         reflection; raise max_axis_ratio for strongly oblique views"
    )]
    Elongated {
        /// `sigma_major / sigma_minor`.
        ratio: f64,
        /// The limit.
        max: f64,
    },
    /// The background-subtracted centroid lies outside the candidate's pixels: much of the
    /// candidate is below the background level, so its intensity-weighted mean is not a spot's
    /// centre (a wrong stated background, or a structured one).
    #[error(
        "the background-subtracted centroid ({x:.2}, {y:.2}) lies outside the candidate's \
         pixels: much of it is below the background level; check the background setting"
    )]
    CentroidOutside {
        /// Centroid column (px).
        x: f64,
        /// Centroid row (px).
        y: f64,
    },
}

/// A candidate that failed a gate.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RejectedCandidate {
    /// Why.
    pub reason: Rejection,
    /// Bounding box of its above-threshold pixels.
    pub bbox: BoundingBox,
    /// Above-threshold pixels.
    pub area: u32,
    /// Brightest pixel (DN); 0 when rejected as too large before its pixels were read.
    pub peak: u16,
    /// Moments centroid (px); the bounding box's centre when not computed.
    pub centroid: Vector2<f64>,
}

impl RejectedCandidate {
    /// An empty value to fill output slices with.
    pub const EMPTY: RejectedCandidate = RejectedCandidate {
        reason: Rejection::TooSmall { area: 0, min: 0 },
        bbox: BoundingBox {
            x_min: 0,
            y_min: 0,
            x_max: 0,
            y_max: 0,
        },
        area: 0,
        peak: 0,
        centroid: Vector2::new(0.0, 0.0),
    };
}

impl Default for RejectedCandidate {
    fn default() -> Self {
        RejectedCandidate::EMPTY
    }
}

/// Summary of one detection.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Detection {
    /// Spots accepted; more than `spots_written` when the output slice was too short.
    pub spots_found: usize,
    /// Spots written to the output slice (`min(spots_found, spots.len())`).
    pub spots_written: usize,
    /// Candidates rejected.
    pub rejected_found: usize,
    /// Rejected candidates written (`min(rejected_found, rejected.len())`).
    pub rejected_written: usize,
    /// Connected components of above-threshold pixels (`spots_found + rejected_found`).
    pub components: usize,
    /// Runs used of the run storage.
    pub runs_used: usize,
    /// Median over the tiles of the background level (DN).
    pub background_dn: f64,
    /// Median over the tiles of the background noise (DN).
    pub noise_dn: f64,
    /// Tiles of the background estimate, `(columns, rows)`.
    pub tiles: (usize, usize),
}

/// Why detection could not run; each message says what to do.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SpotError {
    /// Zero width or height.
    #[error("the image is {width} x {height} pixels: give a non-empty image")]
    EmptyImage {
        /// Width given.
        width: usize,
        /// Height given.
        height: usize,
    },
    /// Width or height beyond [`MAX_DIMENSION`].
    #[error(
        "the image is {width} x {height} pixels, beyond the limit of {max} per side: the \
         dimensions are probably corrupt (swapped or misread header); check them"
    )]
    ImageTooLarge {
        /// Width given.
        width: usize,
        /// Height given.
        height: usize,
        /// The limit.
        max: usize,
    },
    /// Row stride below the width.
    #[error(
        "the row stride {stride} is less than the width {width}: give the stride in pixels \
         (elements, not bytes for 16-bit data), at least the width"
    )]
    StrideTooSmall {
        /// Stride given.
        stride: usize,
        /// Width given.
        width: usize,
    },
    /// `stride * (height - 1) + width` overflows.
    #[error(
        "a row stride of {stride} over {height} rows overflows the address space: the stride \
         is absurd; check it"
    )]
    SizeOverflow {
        /// Stride given.
        stride: usize,
        /// Height given.
        height: usize,
    },
    /// Buffer shorter than the dimensions need.
    #[error(
        "the buffer holds {len} {unit} but the dimensions and stride need {needed} (stride x \
         (height - 1) + width pixels): check the dimensions, the stride and the pixel format"
    )]
    BufferTooShort {
        /// Buffer length.
        len: usize,
        /// Length needed.
        needed: usize,
        /// Unit of the lengths.
        unit: &'static str,
    },
    /// The run storage is full.
    #[error(
        "more runs of above-threshold pixels than the run storage holds ({capacity}; full at \
         row {row}): the threshold is probably at the background or the image is very noisy; \
         raise the threshold, or give more run storage"
    )]
    TooManyRuns {
        /// Length of the run storage.
        capacity: usize,
        /// Row being scanned when it filled.
        row: usize,
    },
    /// An option is out of range.
    #[error("invalid option `{name}`: {reason}")]
    InvalidOption {
        /// Which option.
        name: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A simulation parameter is out of range.
    #[error("invalid simulation parameter of {}: {reason}; fix it", sim_subject(.spot))]
    InvalidSimulation {
        /// Index of the spot, `None` for the sensor.
        spot: Option<usize>,
        /// What is wrong.
        reason: &'static str,
    },
}

fn sim_subject(spot: &Option<usize>) -> SimSubject {
    SimSubject(*spot)
}

struct SimSubject(Option<usize>);

impl core::fmt::Display for SimSubject {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.0 {
            Some(i) => write!(f, "spot {i}"),
            None => write!(f, "the sensor"),
        }
    }
}

/// Detects the spots of `image` (see the module documentation).
///
/// `runs` is the working storage of the labelling (its length bounds the number of runs; see
/// [`Run`]); accepted spots go to `spots` and rejected candidates to `rejected` (either may be
/// empty), in raster order of their first pixel; the returned [`Detection`] counts how many
/// were found and how many written.
pub fn detect_spots(
    image: &ImageView<'_>,
    options: &DetectOptions,
    runs: &mut [Run],
    spots: &mut [Spot],
    rejected: &mut [RejectedCandidate],
) -> Result<Detection, SpotError> {
    options.validate()?;
    let full = image.format().full_scale();
    let sat = options.saturation_dn.unwrap_or(full).min(full);
    let geo = Geometry {
        width: image.width(),
        height: image.height(),
        stride: image.stride(),
        saturation: sat,
    };
    match image.data {
        Data::U8(d) => detect_impl(P8(d), geo, options, runs, spots, rejected),
        Data::U16(d) => detect_impl(P16(d), geo, options, runs, spots, rejected),
        Data::U16Le(d) => detect_impl(P16Le(d), geo, options, runs, spots, rejected),
        Data::U16Be(d) => detect_impl(P16Be(d), geo, options, runs, spots, rejected),
    }
}

#[derive(Debug, Clone, Copy)]
struct Geometry {
    width: usize,
    height: usize,
    stride: usize,
    saturation: u16,
}

/// The smallest tiles the background estimate goes down to where its planes miss the
/// background's shape: a spot of a few pixels still covers well under half of a tile.
const MIN_ADAPTIVE_TILE: usize = 32;

fn detect_impl<P: Pixels>(
    px: P,
    geo: Geometry,
    options: &DetectOptions,
    runs: &mut [Run],
    spots: &mut [Spot],
    rejected: &mut [RejectedCandidate],
) -> Result<Detection, SpotError> {
    let (w, h, stride) = (geo.width, geo.height, geo.stride);
    let mut tiles = match options.background {
        Background::Estimate { tile_size } => {
            let t = Tiling::estimate(px, w, h, stride, tile_size, false);
            // A background with a shape the tiles' planes miss (a lit room's lamps): tiles a
            // quarter the size follow it, and the noise is the pixels' differences', which no
            // shape of the background reaches.
            let finer = (tile_size / 4).max(MIN_ADAPTIVE_TILE);
            if t.structured > 0 && finer < tile_size {
                Tiling::estimate(px, w, h, stride, finer, true)
            } else {
                t
            }
        }
        Background::Fixed { level_dn, noise_dn } => Tiling::uniform(w, h, level_dn, noise_dn),
    };
    tiles.set_thresholds(options.threshold);
    let n = label(px, w, h, stride, &tiles, runs)?;
    let runs = &runs[..n];
    let (background_dn, noise_dn) = tiles.medians();
    let mut det = Detection {
        spots_found: 0,
        spots_written: 0,
        rejected_found: 0,
        rejected_written: 0,
        components: 0,
        runs_used: n,
        background_dn,
        noise_dn,
        tiles: (tiles.tx, tiles.ty),
    };
    let mut win = Window::new();
    for root in 0..n {
        if runs[root].parent as usize != root {
            continue;
        }
        det.components += 1;
        match measure(px, geo, &tiles, runs, root, options, &mut win) {
            Ok(spot) => {
                if let Some(slot) = spots.get_mut(det.spots_found) {
                    *slot = spot;
                    det.spots_written += 1;
                }
                det.spots_found += 1;
            }
            Err(candidate) => {
                if let Some(slot) = rejected.get_mut(det.rejected_found) {
                    *slot = candidate;
                    det.rejected_written += 1;
                }
                det.rejected_found += 1;
            }
        }
    }
    Ok(det)
}

/// The variance per `max(s, 0)^2` that a known speckle adds to a moments centroid's pixels:
/// `c^2` times the lattice sum of its correlation, `(sum_d exp(-d^2 / (2 g^2)))^2`, the
/// correlated neighbours counted as if their signal and lever arm were the pixel's (a
/// conservative approximation where the grain is not much smaller than the spot; the moments
/// are the fallback of a failed fit).
fn speckle_share(sp: Speckle) -> f64 {
    let g2 = sp.grain_px * sp.grain_px;
    let line: f64 = (-6i32..=6)
        .map(|d| libm::exp(-0.5 * f64::from(d * d) / g2))
        .sum();
    sp.contrast * sp.contrast * line * line
}

/// Moment sums of a component, coordinates relative to its bounding box's corner.
#[derive(Debug, Default, Clone, Copy)]
struct Sums {
    s: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
    syy: f64,
    /// Sums of 1, x, y, x^2, xy, y^2 (the background noise's share of the variance).
    n: [f64; 6],
    /// The same weighted by `max(s, 0)` (the shot noise's share, per 1/gain).
    q: [f64; 6],
    /// The same weighted by `max(s, 0)^2` (a speckle's share, per contrast squared).
    r: [f64; 6],
}

impl Sums {
    /// Covariance of the moments centroid `(mx, my)` (relative to the box's corner) for pixel
    /// variances `noise2 + max(s, 0) inv_gain + speckle max(s, 0)^2`:
    /// `sum v (x - m)(x - m)^T / S^2` (`speckle` from [`speckle_share`]).
    fn covariance(
        &self,
        mx: f64,
        my: f64,
        noise2: f64,
        inv_gain: f64,
        speckle: f64,
    ) -> Matrix2<f64> {
        let v: [f64; 6] = core::array::from_fn(|k| {
            noise2 * self.n[k] + inv_gain * self.q[k] + speckle * self.r[k]
        });
        let s2 = self.s * self.s;
        let cxx = (v[3] - 2.0 * mx * v[1] + mx * mx * v[0]) / s2;
        let cyy = (v[5] - 2.0 * my * v[2] + my * my * v[0]) / s2;
        let cxy = (v[4] - mx * v[2] - my * v[1] + mx * my * v[0]) / s2;
        Matrix2::new(cxx, cxy, cxy, cyy)
    }
}

fn measure<P: Pixels>(
    px: P,
    geo: Geometry,
    tiles: &Tiling,
    runs: &[Run],
    root: usize,
    o: &DetectOptions,
    win: &mut Window,
) -> Result<Spot, RejectedCandidate> {
    let chain = || Chain {
        runs,
        cur: root as u32,
    };
    // Geometry from the runs alone.
    let mut area = 0u32;
    let mut bbox = BoundingBox {
        x_min: u32::MAX,
        y_min: u32::MAX,
        x_max: 0,
        y_max: 0,
    };
    for r in chain() {
        area = area.saturating_add(r.x1 - r.x0);
        bbox.x_min = bbox.x_min.min(r.x0);
        bbox.x_max = bbox.x_max.max(r.x1 - 1);
        bbox.y_min = bbox.y_min.min(r.y);
        bbox.y_max = bbox.y_max.max(r.y);
    }
    let centre = Vector2::new(
        0.5 * (bbox.x_min as f64 + bbox.x_max as f64),
        0.5 * (bbox.y_min as f64 + bbox.y_max as f64),
    );
    let reject = |reason, peak, centroid| RejectedCandidate {
        reason,
        bbox,
        area,
        peak,
        centroid,
    };
    if area > o.max_area_px {
        return Err(reject(
            Rejection::TooLarge {
                area,
                max: o.max_area_px,
            },
            0,
            centre,
        ));
    }

    // One read of the component's pixels.
    let tile = tiles.tile_of(centre.x as usize, centre.y as usize);
    let bg = tiles.level_at(centre.x, centre.y);
    let noise = (tiles.noise[tile] as f64).max(QUANTISATION_DN);
    let noise2 = noise * noise;
    let inv_gain = o.gain_e_per_dn.map_or(0.0, |g| 1.0 / g);
    let mut peak = 0u16;
    let mut saturated = 0u32;
    let mut m = Sums::default();
    for r in chain() {
        let base = r.y as usize * geo.stride;
        let dy = (r.y - bbox.y_min) as f64;
        for x in r.x0..r.x1 {
            let p = px.at(base + x as usize);
            peak = peak.max(p);
            saturated += (p >= geo.saturation) as u32;
            let s = p as f64 - bg;
            let dx = (x - bbox.x_min) as f64;
            m.s += s;
            m.sx += s * dx;
            m.sy += s * dy;
            m.sxx += s * dx * dx;
            m.sxy += s * dx * dy;
            m.syy += s * dy * dy;
            let t = [1.0, dx, dy, dx * dx, dx * dy, dy * dy];
            let sp = s.max(0.0);
            for k in 0..6 {
                m.n[k] += t[k];
                m.q[k] += sp * t[k];
                m.r[k] += sp * sp * t[k];
            }
        }
    }
    let (mx, my) = if m.s > 0.0 {
        (m.sx / m.s, m.sy / m.s)
    } else {
        (centre.x - bbox.x_min as f64, centre.y - bbox.y_min as f64)
    };
    let moments = Vector2::new(bbox.x_min as f64 + mx, bbox.y_min as f64 + my);

    if area < o.min_area_px {
        return Err(reject(
            Rejection::TooSmall {
                area,
                min: o.min_area_px,
            },
            peak,
            moments,
        ));
    }
    let bb = [bbox.x_min, bbox.y_min, bbox.x_max, bbox.y_max];
    if let Some((host_area, reach)) = host_of(runs, root, area, &bb) {
        return Err(reject(
            Rejection::Fragment { host_area, reach },
            peak,
            moments,
        ));
    }
    let distance = bbox
        .x_min
        .min(bbox.y_min)
        .min(geo.width as u32 - 1 - bbox.x_max)
        .min(geo.height as u32 - 1 - bbox.y_max);
    if distance < o.border_margin_px {
        return Err(reject(
            Rejection::TouchesBorder {
                distance,
                margin: o.border_margin_px,
            },
            peak,
            moments,
        ));
    }
    if !(m.s > 0.0) {
        return Err(reject(
            Rejection::NoSignal { intensity: m.s },
            peak,
            moments,
        ));
    }
    // With every pixel above the background the moments centroid lies inside the pixels'
    // bounding box; pixels below it (negative weights) can throw it anywhere.
    let inside = |c: &Vector2<f64>, margin: f64| {
        c.x >= bbox.x_min as f64 - margin
            && c.x <= bbox.x_max as f64 + margin
            && c.y >= bbox.y_min as f64 - margin
            && c.y <= bbox.y_max as f64 + margin
    };
    if !inside(&moments, 0.5) {
        return Err(reject(
            Rejection::CentroidOutside {
                x: moments.x,
                y: moments.y,
            },
            peak,
            moments,
        ));
    }
    if !o.bloom_guard && saturated as f64 > o.max_saturated_fraction * area as f64 {
        return Err(reject(
            Rejection::Saturated {
                saturated,
                area,
                max: o.max_saturated_fraction,
            },
            peak,
            moments,
        ));
    }
    let peak_snr = (peak as f64 - bg) / noise;
    if peak_snr < o.min_peak_snr {
        return Err(reject(
            Rejection::LowSnr {
                snr: peak_snr,
                min: o.min_peak_snr,
            },
            peak,
            moments,
        ));
    }

    // Moments: centroid covariance and shape.
    let speckle = o.speckle.map_or(0.0, speckle_share);
    let moments_covariance = m.covariance(mx, my, noise2, inv_gain, speckle);
    let mxx = (m.sxx / m.s - mx * mx).max(0.0) + 1.0 / 12.0;
    let myy = (m.syy / m.s - my * my).max(0.0) + 1.0 / 12.0;
    let mxy = m.sxy / m.s - mx * my;
    let (maj, min, angle) = axes(mxx, mxy, myy);
    let ratio = if min > 0.0 {
        (maj / min).clamp(1.0, 20.0)
    } else {
        20.0
    };
    // The Gaussian whose contour at the threshold level encloses `area` pixels:
    // area = 2 pi sigma_a sigma_b ln(A / t).
    let amp0 = (peak as f64 - bg).max(noise);
    let t_level = match o.threshold {
        Threshold::Sigma(k) => k * noise,
        Threshold::Absolute(t) => t - bg,
    };
    let geo_var = if t_level > 0.0 {
        let l = libm::log(amp0 / t_level).max(0.5);
        area as f64 / (2.0 * core::f64::consts::PI * l)
    } else {
        maj * min
    }
    .max(0.25);
    let moment_shape = Shape {
        sigma_major: sqrt(geo_var * ratio),
        sigma_minor: sqrt(geo_var / ratio),
        orientation: angle,
    };

    let mut spot = Spot {
        centroid: moments,
        covariance: moments_covariance,
        method: CentroidMethod::Moments,
        moments,
        moments_covariance,
        intensity: m.s,
        background: bg,
        noise,
        peak,
        peak_snr,
        area,
        saturated,
        shape: moment_shape,
        bbox,
        fit: None,
    };

    if o.centroid == CentroidMethod::GaussianFit {
        // A bloomed spot's moments are its trail's: start the fit round, as wide as the trail.
        let init = if o.bloom_guard && saturated > 0 {
            from_axes(moment_shape.sigma_minor, moment_shape.sigma_minor, 0.0)
        } else {
            from_axes(
                moment_shape.sigma_major,
                moment_shape.sigma_minor,
                moment_shape.orientation,
            )
        };
        let job = FitJob {
            px,
            geo,
            runs,
            root,
            area,
            noise2,
            inv_gain,
            tilt: (tiles.gx[tile] as f64, tiles.gy[tile] as f64),
            max_iterations: o.max_fit_iterations,
            speckle: o.speckle,
            pool: o.pool_statistics,
            split: o.chi2_split,
            bloom_guard: o.bloom_guard,
        };
        // A fit whose centre left the candidate's pixels diverged: keep the moments.
        if let Some(f) = job
            .run(win, moments, bbox, amp0, bg, init)
            .filter(|f| inside(&f.centroid, 0.5))
        {
            spot.centroid = f.centroid;
            spot.covariance = f.covariance;
            spot.method = CentroidMethod::GaussianFit;
            spot.intensity = f.intensity;
            spot.background = f.background;
            spot.shape = f.shape;
            // Without a given gain, the moments' covariance takes the fit's estimate.
            if inv_gain == 0.0 && f.info.gain_e_per_dn.is_finite() {
                spot.moments_covariance =
                    m.covariance(mx, my, noise2, 1.0 / f.info.gain_e_per_dn, speckle);
            }
            spot.fit = Some(f.info);
        }
    }

    let ratio = spot.shape.axis_ratio();
    if ratio > o.max_axis_ratio && !(o.bloom_guard && saturated > 0) {
        return Err(reject(
            Rejection::Elongated {
                ratio,
                max: o.max_axis_ratio,
            },
            peak,
            spot.centroid,
        ));
    }
    Ok(spot)
}

/// Largest distance (px) at which a smaller component can be a fragment of a larger one.
const MAX_REACH: u32 = 2 * MAX_HALF as u32;

/// Distance (px) within which smaller components are fragments of a component of `area`
/// pixels: its equivalent radius `sqrt(area / pi)`, at least 2, at most [`MAX_REACH`].
fn reach(area: u32) -> u32 {
    (libm::ceil(sqrt(area as f64 / core::f64::consts::PI)).clamp(2.0, MAX_REACH as f64)) as u32
}

/// Component `a` outranks `b`: larger, or as large and earlier.
fn outranks(a_area: u32, a_root: usize, b_area: u32, b_root: usize) -> bool {
    a_area > b_area || (a_area == b_area && a_root < b_root)
}

/// Some run of component `n` (of `n_area` pixels) lies within its reach of the box `b`.
fn within_reach(runs: &[Run], n: usize, n_area: u32, b: &[u32; 4]) -> bool {
    let limit = reach(n_area);
    Chain {
        runs,
        cur: n as u32,
    }
    .any(|r| gap(&r, b) <= limit)
}

/// The component that `root` (of `area` pixels in the box `b`) is a fragment of: one that
/// outranks it and has a run within its reach of `b`. Returns its area and reach.
fn host_of(runs: &[Run], root: usize, area: u32, b: &[u32; 4]) -> Option<(u32, u32)> {
    let y_hi = b[3].saturating_add(MAX_REACH);
    let mut cache = [(NONE, 0u32); 8];
    let mut slot = 0;
    let mut k = first_run_at_row(runs, b[1].saturating_sub(MAX_REACH));
    while k < runs.len() && runs[k].y <= y_hi {
        let r = runs[k];
        k += 1;
        let n = r.parent;
        if n as usize == root {
            continue;
        }
        let g = gap(&r, b);
        if g > MAX_REACH {
            continue;
        }
        let n_area = match cache.iter().find(|c| c.0 == n) {
            Some(c) => c.1,
            None => {
                let a = geometry(runs, n as usize).0;
                cache[slot] = (n, a);
                slot = (slot + 1) % cache.len();
                a
            }
        };
        if outranks(n_area, n as usize, area, root) && g <= reach(n_area) {
            return Some((n_area, reach(n_area)));
        }
    }
    None
}

/// Spots whose fitted minor axis is below this (px) are fitted again with the model integrated
/// over the pixels' areas.
const INTEGRATE_BELOW_PX: f64 = 0.8;

struct FitJob<'a, P> {
    px: P,
    geo: Geometry,
    runs: &'a [Run],
    root: usize,
    area: u32,
    noise2: f64,
    inv_gain: f64,
    /// The slopes of the background's plane under the spot (DN per px), taken out of the
    /// window's pixels.
    tilt: (f64, f64),
    max_iterations: u32,
    /// The camera's speckle, when the caller knows it.
    speckle: Option<Speckle>,
    /// Every spot's speckle statistics, for pooling.
    pool: bool,
    /// Every spot's chi-square split, for pooling.
    split: bool,
    /// Leave out the window's columns with a saturated pixel (a blooming sensor).
    bloom_guard: bool,
}

impl<P> FitJob<'_, P> {
    /// The fit's noise model with the spot's shot noise `inv_gain` (DN per electron): the
    /// background's and, when the camera's speckle is known, the speckle's, which the weights
    /// then take in (a pixel's speckle grows as its signal, its shot noise as the square root:
    /// weighing by the shot noise alone trusts the peak, where speckle is strongest).
    fn noise(&self, inv_gain: f64) -> (f64, f64, f64) {
        let speckle2 = self.speckle.map_or(0.0, |sp| sp.contrast * sp.contrast);
        (self.noise2, inv_gain, speckle2)
    }
}

struct FitOutput {
    centroid: Vector2<f64>,
    covariance: Matrix2<f64>,
    intensity: f64,
    background: f64,
    shape: Shape,
    info: FitInfo,
}

/// Half-width of the window for a spot of standard deviation `sigma` along an axis.
fn half_width(sigma: f64) -> usize {
    (libm::ceil(3.5 * sigma + 1.0).clamp(2.0, MAX_HALF as f64)) as usize
}

impl<P: Pixels> FitJob<'_, P> {
    /// Copies the window `(rx ± hx, ry ± hy)`, clipped to the image, into `win`, excluding
    /// saturated pixels and the pixels of other components (except this one's fragments).
    fn fill(&self, win: &mut Window, rx: i64, ry: i64, hx: usize, hy: usize) -> bool {
        let (w, h) = (self.geo.width as i64, self.geo.height as i64);
        let xa = (rx - hx as i64).max(0);
        let xb = (rx + hx as i64).min(w - 1);
        let ya = (ry - hy as i64).max(0);
        let yb = (ry + hy as i64).min(h - 1);
        if xa > xb || ya > yb {
            return false;
        }
        win.nx = (xb - xa + 1) as usize;
        win.ny = (yb - ya + 1) as usize;
        win.x0 = (xa - rx) as f64;
        win.y0 = (ya - ry) as f64;
        let (xa, xb, ya, yb) = (xa as usize, xb as usize, ya as usize, yb as usize);
        let runs = self.runs;
        // Decisions per foreign component: (root, excluded), a small round-robin cache.
        let mut cache = [(NONE, false); 8];
        let mut slot = 0;
        let mut k = first_run_at_row(runs, ya as u32);
        // Window columns with a saturated pixel of this spot (or of no component).
        let mut bloomed = 0u64;
        win.full_scale = f64::from(self.geo.saturation);
        win.tilt = self.tilt;
        for (j, y) in (ya..=yb).enumerate() {
            let mut excluded = 0u64;
            while k < runs.len() && runs[k].y as usize == y {
                let r = runs[k];
                k += 1;
                let f = r.parent;
                if f as usize == self.root || r.x1 as usize <= xa || r.x0 as usize > xb {
                    continue;
                }
                let exclude = match cache.iter().find(|c| c.0 == f) {
                    Some(c) => c.1,
                    None => {
                        let (fa, fb) = geometry(runs, f as usize);
                        let fragment = outranks(self.area, self.root, fa, f as usize)
                            && within_reach(runs, self.root, self.area, &fb);
                        cache[slot] = (f, !fragment);
                        slot = (slot + 1) % cache.len();
                        !fragment
                    }
                };
                if exclude {
                    let lo = (r.x0 as usize).max(xa);
                    let hi = (r.x1 as usize).min(xb + 1);
                    for x in lo..hi {
                        excluded |= 1u64 << (x - xa);
                    }
                }
            }
            let base = y * self.geo.stride;
            // The background's tilt taken out: the model's background is a constant.
            let (gx, gy) = self.tilt;
            let row_tilt = gy * (y as f64 - ry as f64);
            for (i, x) in (xa..=xb).enumerate() {
                let p = self.px.at(base + x);
                let saturated = p >= self.geo.saturation;
                if saturated && excluded & (1u64 << i) == 0 {
                    bloomed |= 1u64 << i;
                }
                win.vals[j * win.nx + i] = if saturated || excluded & (1u64 << i) != 0 {
                    f32::NAN
                } else {
                    (p as f64 - row_tilt - gx * (x as f64 - rx as f64)) as f32
                };
            }
        }
        win.saturated = bloomed != 0;
        if self.bloom_guard && bloomed != 0 {
            // Spilled charge fills these columns beyond the saturated pixels.
            for j in 0..win.ny {
                for i in (0..win.nx).filter(|&i| bloomed & (1u64 << i) != 0) {
                    win.vals[j * win.nx + i] = f32::NAN;
                }
            }
        }
        true
    }

    fn run(
        &self,
        win: &mut Window,
        moments: Vector2<f64>,
        bbox: BoundingBox,
        amp0: f64,
        bg: f64,
        init: (f64, f64, f64),
    ) -> Option<FitOutput> {
        win.integrate = false;
        let (mut sxx, mut sxy, mut syy) = (init.0 + 1.0 / 12.0, init.1, init.2 + 1.0 / 12.0);
        let mut rx = libm::round(moments.x) as i64;
        let mut ry = libm::round(moments.y) as i64;
        let (mut u, mut v) = (moments.x, moments.y);
        let (mut amp, mut b) = (amp0, bg);
        let mut last = None;
        for _attempt in 0..3 {
            // The window covers the component and 3.5 sigma.
            let cover_x = (rx - bbox.x_min as i64).max(bbox.x_max as i64 - rx).max(0) as usize + 1;
            let cover_y = (ry - bbox.y_min as i64).max(bbox.y_max as i64 - ry).max(0) as usize + 1;
            let hx = half_width(sqrt(sxx)).max(cover_x).min(MAX_HALF);
            let hy = half_width(sqrt(syy)).max(cover_y).min(MAX_HALF);
            if !self.fill(win, rx, ry, hx, hy) {
                return None;
            }
            let (a, bb, c) = inverse_sym(sxx, sxy, syy)?;
            let p0 = [u - rx as f64, v - ry as f64, amp, b, a, bb, c];
            let f = gauss_fit(win, p0, self.noise(self.inv_gain), self.max_iterations)?;
            let (fsxx, fsxy, fsyy) = inverse_sym(f.p[4], f.p[5], f.p[6])?;
            u = rx as f64 + f.p[0];
            v = ry as f64 + f.p[1];
            amp = f.p[2];
            b = f.p[3];
            (sxx, sxy, syy) = (fsxx, fsxy, fsyy);
            last = Some(f);
            let (nrx, nry) = (libm::round(u) as i64, libm::round(v) as i64);
            let need_x = half_width(sqrt(fsxx));
            let need_y = half_width(sqrt(fsyy));
            let recentre = (nrx - rx).abs() > 1 || (nry - ry).abs() > 1;
            let grow = (need_x > hx + 1 && hx < MAX_HALF) || (need_y > hy + 1 && hy < MAX_HALF);
            if !recentre && !grow {
                break;
            }
            rx = nrx;
            ry = nry;
        }
        let mut f = last?;
        // An undersampled spot: its pixels are the Gaussian's integrals over their areas, which
        // a sampled Gaussian of variance sigma^2 + 1/12 px^2 approximates only for sigma of
        // about a pixel and more. Refit with the integrated model.
        win.integrate = false;
        let (_, minor, _) = axes(sxx - 1.0 / 12.0, sxy, syy - 1.0 / 12.0);
        if minor < INTEGRATE_BELOW_PX
            && let Some((a, bb, c)) = inverse_sym(
                (sxx - 1.0 / 12.0).max(0.01),
                sxy,
                (syy - 1.0 / 12.0).max(0.01),
            )
        {
            win.integrate = true;
            let p0 = [f.p[0], f.p[1], f.p[2], f.p[3], a, bb, c];
            match gauss_fit(win, p0, self.noise(self.inv_gain), self.max_iterations) {
                Some(g) => f = g,
                None => win.integrate = false,
            }
        }
        // A saturated spot: its pixels near full scale left out too, by the model's value.
        if win.saturated
            && censor_near_full_scale(win, &f.p, self.noise(self.inv_gain))
            && let Some(g) = gauss_fit(win, f.p, self.noise(self.inv_gain), self.max_iterations)
        {
            f = g;
        }
        // Without the gain, estimate the spot's shot noise from the residuals and refit once
        // with the weights it gives (from the converged solution: one or two iterations).
        let mut inv_gain = self.inv_gain;
        let mut noise_sums = NoiseSums::default();
        if inv_gain == 0.0 {
            let clip = 0.8 * f64::from(self.geo.saturation);
            let (shot, sums) = shot_noise_estimate(win, &f.p, self.noise2, clip);
            inv_gain = shot;
            noise_sums = sums;
            if inv_gain > 0.0
                && let Some(g) = gauss_fit(win, f.p, self.noise(inv_gain), self.max_iterations)
            {
                f = g;
            }
        }
        // The solution, from the last of the refits.
        u = rx as f64 + f.p[0];
        v = ry as f64 + f.p[1];
        amp = f.p[2];
        b = f.p[3];
        (sxx, sxy, syy) = inverse_sym(f.p[4], f.p[5], f.p[6])?;
        // The fitted centre must lie within the image.
        if !(u >= -0.5
            && v >= -0.5
            && u <= self.geo.width as f64 - 0.5
            && v <= self.geo.height as f64 - 0.5)
        {
            return None;
        }
        // Noise beyond the model (speckle, structure) grows the covariance: the camera's
        // speckle when the caller knows it, else what this spot's residuals measure.
        let model_cov = Matrix2::new(f.cov[0][0], f.cov[0][1], f.cov[1][0], f.cov[1][1]);
        // With the speckle known, the fit weighed it (its marginal variance), and the
        // covariance's sandwich adds its correlation; `shot` is the shot and background
        // noise's share of the centroid's variance, which `excess_noise` compares with.
        let (excess, shot, split, pooled) = match self.speckle {
            Some(sp) => speckle_covariance(win, &f.p, self.noise2, inv_gain, sp, self.pool).map_or(
                (None, model_cov.trace(), [[0.0; 4]; 2], None),
                |(e, t, x, m)| (Some(e), t, x, m),
            ),
            None => {
                let (e, m, x) =
                    excess_noise(win, &f.p, self.noise2, inv_gain, self.pool, self.split);
                (e, model_cov.trace(), x, m)
            }
        };
        let covariance = excess.map_or(model_cov, |e| {
            Matrix2::new(e.cov[0][0], e.cov[0][1], e.cov[1][0], e.cov[1][1])
        });
        let det = f.p[4] * f.p[6] - f.p[5] * f.p[5];
        let intensity = 2.0 * core::f64::consts::PI * amp / sqrt(det);
        // The spot's own covariance: the fitted one (integrated over the pixels), or less the
        // pixel's 1/12 px^2 when that stays positive definite.
        let pixel = if win.integrate { 0.0 } else { 1.0 / 12.0 };
        let (qxx, qyy) = (sxx - pixel, syy - pixel);
        let (ax_maj, ax_min, angle) = if qxx > 0.0 && qyy > 0.0 && qxx * qyy > sxy * sxy {
            axes(qxx, sxy, qyy)
        } else {
            axes(sxx, sxy, syy)
        };
        Some(FitOutput {
            centroid: Vector2::new(u, v),
            covariance,
            intensity,
            background: b,
            shape: Shape {
                sigma_major: ax_maj,
                sigma_minor: ax_min,
                orientation: angle,
            },
            info: FitInfo {
                iterations: f.iterations,
                chi2_per_dof: f.chi2 / f.dof.max(1) as f64,
                amplitude: amp,
                gain_e_per_dn: 1.0 / inv_gain,
                pixels: (f.dof + 7) as u32,
                excess_noise: excess.map_or(1.0, |_| covariance.trace() / shot),
                speckle_contrast: excess.map_or(0.0, |e| e.contrast),
                speckle_grain_px: excess.map_or(0.0, |e| e.grain_px),
                speckle_moments: pooled.or(excess.map(|e| e.moments)).unwrap_or_default(),
                chi2_split: split,
                noise_sums,
            },
        })
    }
}
