//! A camera's gain from its own images, when the rig file does not give it.
//!
//! The spot fit weighs each pixel by its noise, the background's plus the spot's shot noise
//! (`s / g`, `g` the gain in e-/DN), and judges excess noise (speckle) against that. Without the
//! gain each spot estimates its own shot noise from its residuals, and a small spot (sigma about
//! 1 px, a few dozen pixels) cannot tell shot noise from speckle, whose grain its fit absorbs:
//! it takes the speckle for shot noise, its fit looks right (chi-square near its degrees of
//! freedom) and its covariance is several times too small (`docs/pipeline.md`, "Speckle").
//!
//! The gain is the camera's, not the spot's. So before the frames are processed, each camera
//! without a gain has the spots of its first images fitted, and the regression sums of their
//! residuals ([`gyrocal_core::spot::NoiseSums`]) are pooled: thousands of pixels resolve the
//! shot noise. The calibration sequence's marker images come first: the markers are lamps,
//! whose incoherent light does not speckle, so their spots give the gain clean. The spot
//! frames come next, for a camera whose markers do not resolve it (or a recording without a
//! calibration sequence); a laser spot's pooled residuals give the gain when the spots do not
//! speckle, but speckle on spots of about a pixel passes for shot noise, which
//! [`CameraNoise::source`] says.
//!
//! The camera's spots are then fitted with that gain, as if the rig gave it, and each spot's
//! speckle shows as excess noise in its fit.
//!
//! The speckle is the camera's too (its aperture and pixels, the screen's finish), so it is
//! pooled the same way ([`speckle_survey`]): laser-spot images spread over the recording are
//! fitted with the camera's gain, the statistics of their residuals that measure the contrast
//! and grain are summed, and every spot of the run is given the speckle they give. One spot's measurement scatters by tens
//! of per cent, and with its own error: a speckle that moves a centroid is partly absorbed by
//! the fit, whose residuals then report less noise, so the spots that err most would be
//! trusted most, and a gyro fit weighing frames by their covariance would be overconfident
//! (docs/pipeline.md, "Speckle", has the numbers).
//!
//! Both surveys read the recording's first images whatever window the run is asked for, so a
//! window's spots are fitted as the whole run's are (a recording split by time gives the same
//! poses).

use super::PipelineOptions;
use crate::files::rig::Rig;
use gyrocal_core::spot::{
    CentroidMethod, DetectOptions, MIN_POOLED_CONTRAST, NoiseModel, NoiseSums, RejectedCandidate,
    Run, Speckle, SpecklePool, Spot, detect_spots,
};
use gyrocal_mcap::{DecodeLimits, MessageFilter, Recording, decode};
use std::collections::{BTreeSet, HashMap};

/// Marker images per camera whose spots are pooled: about 3 000 pixels per 40 at the binned
/// paper rig's marker size, so 120 give the gain to about 4 %.
pub const SURVEY_MARKER_IMAGES: usize = 120;
/// Spot images per camera pooled at least (two spots each), when the markers do not give the
/// gain.
pub const SURVEY_IMAGES: usize = 40;
/// Spot images per camera pooled at most: more are read while the shot noise is known to worse
/// than 10 % (small spots have few pixels: a 4 x 4 binned rig needs about 150).
pub const SURVEY_MAX_IMAGES: usize = 400;
/// Spot-frame messages read at most while looking for them (a camera whose images never come,
/// or carry no spot, ends the survey there).
const MAX_MESSAGES: usize = 8000;

/// Stretches of the recording, evenly spread over its span, whose images the speckle survey
/// fits: a spot that barely moves between frames sees the same grains in each (a still
/// screen's speckle), so consecutive images would pool few independent patterns.
pub const SPECKLE_SEGMENTS: usize = 16;
/// Spot images per camera fitted in each stretch: 160 images (320 spots) per camera give the
/// pooled contrast to about 3 % (80 consecutive spots scattered by 7 %).
pub const SPECKLE_IMAGES_PER_SEGMENT: usize = 10;
/// The share of a camera's surveyed laser spots whose residuals must show excess noise for its
/// speckle to be pooled (below it, the screen does not speckle visibly, and the few spots that
/// show excess keep their own measurement).
pub const MIN_SPECKLED_SHARE: f64 = 0.5;

/// The laser spots' pooled neighbouring-residual correlation (in its standard deviations) above
/// which they do not give the gain ([`NoiseModel::neighbour_z`]).
pub const MAX_NEIGHBOUR_Z: f64 = 5.0;

/// Standard deviations by which the laser spots' shot noise may exceed the markers' estimate
/// before it is taken for speckle ([`NoiseSource::MarkersImprecise`]).
pub const MARKERS_CONTRADICT_SIGMAS: f64 = 5.0;

/// Where a camera's gain came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseSource {
    /// The calibration sequence's markers (no speckle): the gain is trustworthy.
    Markers,
    /// The laser spots themselves: right when they do not speckle; speckle on spots of about a
    /// pixel can pass for shot noise, so give the gain in the rig file when the screens speckle.
    Spots,
    /// The calibration sequence's markers, which do not resolve the gain to 20 % (spots of
    /// about a pixel, a few pixels each), where the laser spots' noise exceeds it by more than
    /// [`MARKERS_CONTRADICT_SIGMAS`] (speckle that their small spots pass for shot noise): the
    /// markers' estimate (at least its standard deviation), and the speckle survey measures
    /// the excess.
    MarkersImprecise,
    /// Neither resolved the shot noise (or the laser spots' residuals are correlated, as
    /// speckle makes them on spots of 2 px and more): each spot estimates its own.
    Unresolved,
}

/// What the survey found for one camera.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CameraNoise {
    /// Camera id.
    pub camera: String,
    /// Marker images and spot images fitted.
    pub images: [usize; 2],
    /// Marker spots and laser spots pooled.
    pub spots: [usize; 2],
    /// The markers' pooled noise model and the laser spots' (`None`: too few pixels).
    pub models: [Option<NoiseModel>; 2],
    /// The gain the camera's spots are fitted with (`None`: each spot estimates its own).
    pub gain_e_per_dn: Option<f64>,
    /// Where the gain came from.
    pub source: NoiseSource,
}

impl CameraNoise {
    /// One line for a run's printout.
    pub fn summary(&self) -> String {
        let gain = self
            .gain_e_per_dn
            .map_or("none".to_string(), |g| format!("{g:.3} e-/DN"));
        let what = match self.source {
            NoiseSource::Markers => format!("from {} marker spots", self.spots[0]),
            NoiseSource::MarkersImprecise => {
                let [m, l] = self.models.map(|m| m.map_or(f64::NAN, |m| m.inv_gain));
                let std = self.models[0].map_or(f64::NAN, |m| m.inv_gain_std);
                format!(
                    "from {} marker spots, imprecise (shot noise {m:.4} +- {std:.4} DN per DN), \
                     where {} laser spots give {l:.4}: their excess is taken for speckle",
                    self.spots[0], self.spots[1]
                )
            }
            NoiseSource::Spots => format!(
                "from {} laser spots (speckle on spots this small can pass for shot noise: give \
                 gain_e_per_dn in the rig file if the screens speckle)",
                self.spots[1]
            ),
            NoiseSource::Unresolved => format!(
                "not resolved by {} marker and {} laser spots{}: each spot estimates its own",
                self.spots[0],
                self.spots[1],
                if self.models[1].is_some_and(|m| m.neighbour_z > MAX_NEIGHBOUR_Z) {
                    " (their residuals are correlated: speckle, or a shape the model misses)"
                } else {
                    ""
                }
            ),
        };
        format!("camera {}: gain {gain} {what}", self.camera)
    }
}

/// What both surveys read: the rig, the run's options, the recording, the filter of its
/// camera topics (the whole file, not a window), and the log times of the calibration
/// sequence's marker images.
#[derive(Clone, Copy)]
pub(crate) struct SurveyInput<'a> {
    pub(crate) rig: &'a Rig,
    pub(crate) pipeline: &'a PipelineOptions,
    pub(crate) rec: &'a Recording,
    pub(crate) filter: &'a MessageFilter,
    pub(crate) calibration: &'a BTreeSet<u64>,
}

impl<'a> SurveyInput<'a> {
    /// Each kept camera's index by its image topic.
    fn camera_topics(&self, keep: impl Fn(usize) -> bool) -> HashMap<&'a str, usize> {
        self.rig
            .cameras
            .iter()
            .enumerate()
            .filter(|(c, _)| keep(*c))
            .map(|(c, rc)| (rc.topic.as_str(), c))
            .collect()
    }
}

/// Surveys the cameras without a gain (`gains[c]` is `None`) over the recording's marker
/// images (log times in `calibration`) and its first spot images (those of `filter`).
pub(crate) fn survey(
    input: &SurveyInput<'_>,
    gains: &[Option<f64>],
) -> Result<Vec<CameraNoise>, Box<gyrocal_mcap::RecordingError>> {
    let SurveyInput {
        rig,
        pipeline,
        rec,
        filter,
        calibration,
    } = *input;
    let wanted = input.camera_topics(|c| gains[c].is_none());
    if wanted.is_empty() {
        return Ok(Vec::new());
    }
    let n = rig.cameras.len();
    // Per camera, [markers, spots].
    let mut sums = vec![[NoiseSums::default(); 2]; n];
    let mut images = vec![[0usize; 2]; n];
    let mut spots = vec![[0usize; 2]; n];
    let mut scratch = Scratch::new(pipeline);
    // The marker images, wherever they are (a window's filter may leave them out).
    if let (Some(&first), Some(&last)) = (calibration.first(), calibration.last()) {
        let markers = MessageFilter::all()
            .topics(wanted.keys().map(|t| t.to_string()))
            .start(first)
            .end(last);
        for msg in rec.messages(&markers).map_err(Box::new)? {
            let Ok(msg) = msg else { continue };
            if !calibration.contains(&msg.log_time) {
                continue;
            }
            if let Some(&c) = wanted.get(msg.topic())
                && images[c][0] < SURVEY_MARKER_IMAGES
                && let Some(found) = scratch.fit(&msg, rig.cameras[c].blooming)
            {
                images[c][0] += usize::from(found.spots > 0);
                sums[c][0].add(&found.sums);
                spots[c][0] += found.spots;
            }
            if wanted
                .values()
                .all(|&c| images[c][0] >= SURVEY_MARKER_IMAGES)
            {
                break;
            }
        }
    }
    // Enough: the markers give the gain, or the spots give it to 10 %.
    let settled = |c: usize, images: &[[usize; 2]], sums: &[[NoiseSums; 2]]| {
        let precise = |m: Option<NoiseModel>| m.is_some_and(|m| m.inv_gain > 10.0 * m.inv_gain_std);
        sums[c][0]
            .noise_model()
            .and_then(|m| m.gain_e_per_dn())
            .is_some()
            || images[c][1] >= SURVEY_MAX_IMAGES
            || (images[c][1] >= SURVEY_IMAGES && precise(sums[c][1].noise_model()))
    };
    for (read, msg) in rec.messages(filter).map_err(Box::new)?.enumerate() {
        if read >= MAX_MESSAGES || wanted.values().all(|&c| settled(c, &images, &sums)) {
            break;
        }
        // A message the pipeline cannot read is its to report; the survey passes it by.
        let Ok(msg) = msg else { continue };
        if calibration.contains(&msg.log_time) {
            continue;
        }
        if let Some(&c) = wanted.get(msg.topic())
            && !settled(c, &images, &sums)
            && let Some(found) = scratch.fit(&msg, rig.cameras[c].blooming)
        {
            images[c][1] += 1;
            sums[c][1].add(&found.sums);
            spots[c][1] += found.spots;
        }
    }
    let mut out: Vec<CameraNoise> = wanted
        .values()
        .map(|&c| {
            let models = [sums[c][0].noise_model(), sums[c][1].noise_model()];
            // Laser spots whose neighbouring residuals are correlated speckle visibly (or misfit):
            // a gain from them would take the speckle for shot noise, where each spot's own
            // estimate sees it and leaves it to the excess noise.
            let from_spots = models[1]
                .filter(|m| m.neighbour_z <= MAX_NEIGHBOUR_Z)
                .and_then(|m| m.gain_e_per_dn());
            // Markers too small or too few to resolve the gain still bound it: laser spots
            // whose noise exceeds theirs by far (speckle on spots too small to show it
            // otherwise) do not give it, and the markers' estimate is taken (the speckle
            // survey then measures the excess it leaves).
            let contradicted = match (models[0], models[1]) {
                (Some(m), Some(l)) => {
                    l.inv_gain - m.inv_gain
                        > MARKERS_CONTRADICT_SIGMAS * l.inv_gain_std.hypot(m.inv_gain_std)
                }
                _ => false,
            };
            let from_markers_bound = models[0]
                .filter(|_| contradicted)
                .map(|m| 1.0 / m.inv_gain.max(m.inv_gain_std))
                .filter(|g| g.is_finite() && *g > 0.0);
            let (gain_e_per_dn, source) = match (
                models[0].and_then(|m| m.gain_e_per_dn()),
                from_spots,
                from_markers_bound,
            ) {
                (Some(g), _, _) => (Some(g), NoiseSource::Markers),
                (None, _, Some(g)) => (Some(g), NoiseSource::MarkersImprecise),
                (None, Some(g), None) => (Some(g), NoiseSource::Spots),
                (None, None, None) => (None, NoiseSource::Unresolved),
            };
            CameraNoise {
                camera: rig.cameras[c].id.clone(),
                images: images[c],
                spots: spots[c],
                models,
                gain_e_per_dn,
                source,
            }
        })
        .collect();
    out.sort_by_key(|n| rig.cameras.iter().position(|rc| rc.id == n.camera));
    Ok(out)
}

/// What the speckle survey found for one camera.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CameraSpeckle {
    /// Camera id.
    pub camera: String,
    /// Laser-spot images fitted.
    pub images: usize,
    /// Laser spots fitted, and those whose residuals showed excess noise.
    pub spots: [usize; 2],
    /// The pooled speckle every spot of the camera is given (`None`: too few spots showed
    /// excess noise, and each keeps its own measurement).
    pub speckle: Option<Speckle>,
}

impl CameraSpeckle {
    /// One line for a run's printout.
    pub fn summary(&self) -> String {
        match self.speckle {
            Some(sp) => format!(
                "camera {}: speckle contrast {:.3}, grain {:.2} px, pooled over {} of {} laser \
                 spots (every spot's covariance from it)",
                self.camera, sp.contrast, sp.grain_px, self.spots[1], self.spots[0]
            ),
            None => format!(
                "camera {}: no speckle pooled ({} of {} laser spots showed excess noise; each \
                 keeps its own)",
                self.camera, self.spots[1], self.spots[0]
            ),
        }
    }
}

/// Pools each camera's speckle over the laser spots of [`SPECKLE_IMAGES_PER_SEGMENT`] spot
/// images at the start of each of [`SPECKLE_SEGMENTS`] stretches spread over the recording
/// (of `filter`, outside the calibration sequence), fitted with `gains`: their residuals'
/// speckle statistics summed and solved as one spot's are ([`SpecklePool`]), then its
/// contrast measured again by the same spots fitted with it ([`SpecklePool::refine`]).
pub(crate) fn speckle_survey(
    input: &SurveyInput<'_>,
    gains: &[Option<f64>],
) -> Result<Vec<CameraSpeckle>, Box<gyrocal_mcap::RecordingError>> {
    let SurveyInput {
        rig,
        pipeline,
        rec,
        filter,
        calibration,
    } = *input;
    let n = rig.cameras.len();
    let topics = input.camera_topics(|_| true);
    let mut scratch = Scratch::new(pipeline);
    // The stretches' first log times (one stretch, the whole file, without a chunk index).
    let chunks = rec.chunks_for(filter);
    let first = chunks
        .iter()
        .map(|c| c.message_start_time)
        .min()
        .unwrap_or(0);
    let last = chunks.iter().map(|c| c.message_end_time).max().unwrap_or(0);
    let segments = if last > first { SPECKLE_SEGMENTS } else { 1 };
    // One pass over the survey's images, each camera's spots fitted with `speckle[c]` given.
    // With `pool`, every spot's speckle statistics, not only those of spots showing excess.
    let mut pass = |speckle: &[Option<Speckle>],
                    pool: bool|
     -> Result<_, Box<gyrocal_mcap::RecordingError>> {
        scratch.options.pool_statistics = pool;
        scratch.options.chi2_split = true;
        let mut images = vec![0usize; n];
        let mut pooled = vec![SpecklePool::default(); n];
        // After the last message read: a short recording's stretches would overlap.
        let mut after = 0u64;
        for k in 0..segments {
            let stretch = first + ((last - first) as u128 * k as u128 / segments as u128) as u64;
            let start = stretch.max(after);
            let quota = SPECKLE_IMAGES_PER_SEGMENT * (k + 1);
            for (read, msg) in rec
                .messages(&filter.clone().start(start))
                .map_err(Box::new)?
                .enumerate()
            {
                if read >= MAX_MESSAGES / segments || images.iter().all(|&i| i >= quota) {
                    break;
                }
                let Ok(msg) = msg else { continue };
                after = after.max(msg.log_time.saturating_add(1));
                if calibration.contains(&msg.log_time) {
                    continue;
                }
                let Some(&c) = topics.get(msg.topic()) else {
                    continue;
                };
                if images[c] >= quota {
                    continue;
                }
                scratch.options.gain_e_per_dn = gains[c];
                scratch.options.speckle = speckle[c];
                scratch.options.bloom_guard = rig.cameras[c].blooming;
                let Some(found) = scratch.detect(&msg) else {
                    continue;
                };
                images[c] += usize::from(found > 0);
                for f in scratch.found[..found].iter().filter_map(|s| s.fit.as_ref()) {
                    pooled[c].add(f);
                }
            }
        }
        Ok((images, pooled))
    };
    // First each spot measures its speckle with the shot noise's weights; then the spots are
    // fitted again with the pooled speckle given, whose chi-square measures the contrast as
    // the run's fit (which weighs the speckle) sees it.
    let (images, pooled) = pass(&vec![None; n], false)?;
    let mut first_guess: Vec<Option<Speckle>> = pooled
        .iter()
        .map(|p| p.speckle(MIN_SPECKLED_SHARE))
        .collect();
    // A camera whose spots show a speckle together but too few of them alone (spots of about
    // a pixel or less, a faint speckle): every spot's statistics, in one more pass.
    let faint: Vec<bool> = pooled
        .iter()
        .zip(&first_guess)
        .map(|(p, g)| g.is_none() && p.shows_speckle_pooled())
        .collect();
    if faint.iter().any(|&f| f) {
        let (_, all) = pass(&vec![None; n], true)?;
        for c in (0..n).filter(|&c| faint[c]) {
            first_guess[c] = all[c].pooled_speckle();
        }
    }
    let refined = if first_guess.iter().any(Option::is_some) {
        let (_, again) = pass(&first_guess, true)?;
        // A faint camera's speckle is kept when its contrast, measured again, is one: a
        // Gaussian's misfit of clean spots measures below it.
        first_guess
            .iter()
            .zip(&again)
            .zip(&faint)
            .map(|((g, p), &faint)| {
                g.map(|sp| p.refine(sp))
                    .filter(|sp| !faint || sp.contrast >= MIN_POOLED_CONTRAST)
            })
            .collect()
    } else {
        first_guess
    };
    Ok((0..n)
        .map(|c| CameraSpeckle {
            camera: rig.cameras[c].id.clone(),
            images: images[c],
            spots: [pooled[c].spots, pooled[c].speckled],
            speckle: refined[c],
        })
        .collect())
}

/// One image's pooled sums.
struct Found {
    sums: NoiseSums,
    spots: usize,
}

/// Detection buffers and options for the survey's fits (no gain: each spot's residuals).
struct Scratch {
    runs: Vec<Run>,
    found: [Spot; 8],
    rejected: [RejectedCandidate; 16],
    options: DetectOptions,
    limits: DecodeLimits,
}

impl Scratch {
    fn new(pipeline: &PipelineOptions) -> Self {
        Scratch {
            runs: vec![Run::EMPTY; 1 << 16],
            found: [Spot::EMPTY; 8],
            rejected: [RejectedCandidate::EMPTY; 16],
            options: DetectOptions {
                gain_e_per_dn: None,
                centroid: CentroidMethod::GaussianFit,
                speckle: None,
                ..pipeline.detect
            },
            limits: DecodeLimits::default(),
        }
    }

    /// Detects an image message's spots into `found`, returning how many; `None` when it is
    /// not an image the detector reads.
    fn detect(&mut self, msg: &gyrocal_mcap::RawMessage) -> Option<usize> {
        let image = decode(msg).ok()?;
        let mut converted = None;
        let view = image.spot_view(&self.limits, &mut converted).ok()?;
        let det = detect_spots(
            &view,
            &self.options,
            &mut self.runs,
            &mut self.found,
            &mut self.rejected,
        )
        .ok()?;
        Some(det.spots_found.min(self.found.len()))
    }

    /// The fitted spots' sums of an image message from a camera that blooms or not; `None`
    /// when it is not an image the detector reads.
    fn fit(&mut self, msg: &gyrocal_mcap::RawMessage, blooming: bool) -> Option<Found> {
        self.options.bloom_guard = blooming;
        let found = self.detect(msg)?;
        let mut out = Found {
            sums: NoiseSums::default(),
            spots: 0,
        };
        for s in &self.found[..found] {
            if let Some(f) = &s.fit
                && f.noise_sums.pixels > 0
            {
                out.sums.add(&f.noise_sums);
                out.spots += 1;
            }
        }
        Some(out)
    }
}
