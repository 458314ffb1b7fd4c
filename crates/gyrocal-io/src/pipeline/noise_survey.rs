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
//! What a camera's residuals cannot see, two cameras can: a speckle whose grains exceed a spot
//! of half a pixel multiplies it by a smooth ramp, which moves the centroid as a whole while
//! the fit absorbs it, and the two cameras of a screen see different patterns. So the last
//! survey ([`stereo_survey`]) detects and associates frames spread over the recording as the run
//! does, averages each screen's two-camera triangulations' chi-square (one degree of freedom
//! each, so 1 when the centroids' covariances describe their errors); where it is clearly above
//! 1, the camera the test sees least is scaled to it ([`camera_scales`]).
//!
//! The surveys read the recording's first images whatever window the run is asked for, so a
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
/// Stretches after which the speckle survey's first pass ends when every camera's spots are
/// clearly clean ([`SpecklePool::clearly_clean`]): a quarter of the survey.
pub const CLEAN_AFTER_STRETCHES: usize = SPECKLE_SEGMENTS / 4;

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

    /// The first log times of [`SPECKLE_SEGMENTS`] equal stretches of the recording (of
    /// `filter`), so that a survey spreads over it; one stretch, the whole file, without a chunk
    /// index.
    fn stretches(&self) -> Vec<u64> {
        let chunks = self.rec.chunks_for(self.filter);
        let first = chunks
            .iter()
            .map(|c| c.message_start_time)
            .min()
            .unwrap_or(0);
        let last = chunks.iter().map(|c| c.message_end_time).max().unwrap_or(0);
        let segments = if last > first { SPECKLE_SEGMENTS } else { 1 };
        (0..segments)
            .map(|k| first + ((last - first) as u128 * k as u128 / segments as u128) as u64)
            .collect()
    }

    /// Calls `each(stretch, camera, message)` on the camera images of each of
    /// [`SurveyInput::stretches`] in turn, in reading order, outside the calibration sequence:
    /// from the stretch's start, past what the stretch before read (a short recording's
    /// stretches would overlap), at most [`MAX_MESSAGES`] messages over all stretches, until
    /// `each` says otherwise ([`Read`]).
    fn for_each_image(
        &self,
        topics: &HashMap<&str, usize>,
        mut each: impl FnMut(usize, usize, &gyrocal_mcap::RawMessage) -> Read,
    ) -> Result<(), Box<gyrocal_mcap::RecordingError>> {
        let stretches = self.stretches();
        let per_stretch = MAX_MESSAGES / stretches.len();
        let mut after = 0u64;
        for (k, &stretch) in stretches.iter().enumerate() {
            let messages = self
                .rec
                .messages(&self.filter.clone().start(stretch.max(after)))
                .map_err(Box::new)?;
            for msg in messages.take(per_stretch) {
                let Ok(msg) = msg else { continue };
                after = after.max(msg.log_time.saturating_add(1));
                if self.calibration.contains(&msg.log_time) {
                    continue;
                }
                let Some(&c) = topics.get(msg.topic()) else {
                    continue;
                };
                match each(k, c, &msg) {
                    Read::On => {}
                    Read::NextStretch => break,
                    Read::Done => return Ok(()),
                }
            }
        }
        Ok(())
    }
}

/// What [`SurveyInput::for_each_image`] reads after an image.
enum Read {
    /// The stretch's next image.
    On,
    /// The next stretch's first.
    NextStretch,
    /// Nothing more.
    Done,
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
    let rig = input.rig;
    let n = rig.cameras.len();
    let topics = input.camera_topics(|_| true);
    let mut scratch = Scratch::new(input.pipeline);
    // One pass over the survey's images, each camera's spots fitted with `speckle[c]` given.
    // With `pool`, every spot's speckle statistics, not only those of spots showing excess.
    let mut pass =
        |speckle: &[Option<Speckle>], pool: bool| -> Result<_, Box<gyrocal_mcap::RecordingError>> {
            scratch.options.pool_statistics = pool;
            scratch.options.chi2_split = true;
            let mut images = vec![0usize; n];
            let mut pooled = vec![SpecklePool::default(); n];
            input.for_each_image(&topics, |k, c, msg| {
                // Clean spots over the first stretches stay clean over the rest: the first
                // pass ends there, and a clean recording is surveyed at a quarter of the cost.
                if speckle.iter().all(Option::is_none)
                    && !pool
                    && k >= CLEAN_AFTER_STRETCHES
                    && pooled.iter().all(SpecklePool::clearly_clean)
                {
                    return Read::Done;
                }
                let quota = SPECKLE_IMAGES_PER_SEGMENT * (k + 1);
                if images[c] < quota {
                    scratch.options.gain_e_per_dn = gains[c];
                    scratch.options.speckle = speckle[c];
                    scratch.options.bloom_guard = rig.cameras[c].blooming;
                    if let Some(found) = scratch.detect(msg) {
                        images[c] += usize::from(found > 0);
                        for f in scratch.found[..found].iter().filter_map(|s| s.fit.as_ref()) {
                            pooled[c].add(f);
                        }
                    }
                }
                if images.iter().any(|&i| i < quota) {
                    Read::On
                } else {
                    Read::NextStretch
                }
            })?;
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

/// Complete frames the stereo survey triangulates in each of [`SPECKLE_SEGMENTS`] stretches:
/// some 190 frames, 380 spots per screen, give the chi-square's mean to 7 %.
pub const STEREO_FRAMES_PER_SEGMENT: usize = 12;

/// Standard deviations of its mean by which a screen's stereo chi-square must exceed its
/// degrees of freedom for the screen's centroid covariances to be scaled to it.
pub const STEREO_EXCESS_SIGMAS: f64 = 4.0;

/// The least mean chi-square acted on: below it, the excess is within what the cameras'
/// calibration and the spots' model may leave, and scaling would gain nothing worth a change.
pub const MIN_STEREO_SCALE: f64 = 1.1;

/// What the stereo survey found for one screen: the chi-square of its spots' two-camera
/// triangulations (one degree of freedom each) over the surveyed frames.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ScreenStereo {
    /// The screen, 1 or 2.
    pub screen: u8,
    /// Its cameras' ids.
    pub cameras: Vec<String>,
    /// Spots triangulated from both cameras.
    pub spots: usize,
    /// Their mean chi-square (1 when the centroids' covariances describe their errors).
    pub mean_chi2: f64,
    /// The factors the two cameras' centroid covariances are scaled by (1: none).
    pub scales: [f64; 2],
}

impl ScreenStereo {
    /// One line for a run's printout.
    pub fn summary(&self) -> String {
        let what = if self.scales.iter().any(|&k| k > 1.0) {
            let each: Vec<String> = self
                .cameras
                .iter()
                .zip(&self.scales)
                .map(|(c, k)| format!("{c} by {k:.2}"))
                .collect();
            format!(
                "the centroids scatter more than their covariances say: scaled, {}",
                each.join(", ")
            )
        } else {
            "consistent with the centroids' covariances".to_string()
        };
        format!(
            "screen {}: stereo chi-square {:.2} per degree of freedom over {} spots, {what}",
            self.screen, self.mean_chi2, self.spots
        )
    }
}

/// The centroids' scatter as the screens' two cameras see it: frames spread over the recording
/// (of `input.filter`, outside the calibration sequence; [`STEREO_FRAMES_PER_SEGMENT`] complete
/// frames in each of [`SPECKLE_SEGMENTS`] stretches) are detected and associated as the run's
/// are, and each screen's two-camera triangulations' chi-square is averaged. Each camera's
/// residuals measure the noise its fit can see; a speckle whose grains exceed a spot of half
/// a pixel moves the centroid as a whole, unseen by them, and two cameras see it differently.
/// A screen whose mean exceeds 1 by [`STEREO_EXCESS_SIGMAS`] of its standard deviation (and
/// reaches [`MIN_STEREO_SCALE`]) has a camera's centroid covariances scaled
/// ([`camera_scales`]). Only screens with a camera whose spots speckle (a pooled speckle) are
/// surveyed; screens seen by one camera have no stereo and are left out.
pub(super) fn stereo_survey(
    input: &SurveyInput<'_>,
    setup: &super::Setup<'_>,
) -> Result<Vec<ScreenStereo>, Box<gyrocal_mcap::RecordingError>> {
    // Only where a camera's spots speckle: it costs a second reading of some 190 frames, a
    // large share of a short recording's work.
    let speckled: Vec<usize> = (0..2)
        .filter(|&s| {
            let cams = &setup.views.screen_cameras[s];
            cams.len() == 2 && cams.iter().any(|&c| setup.speckle[c].is_some())
        })
        .collect();
    if speckled.is_empty() {
        return Ok(Vec::new());
    }
    let n = input.rig.cameras.len();
    let topics = input.camera_topics(|_| true);
    let tol = i128::from(input.pipeline.sync_tolerance_ns);
    let mut buffers = super::Buffers::new();
    // Per screen, each two-camera spot's chi-square and its first camera's share of its
    // expectation.
    let mut spots: [Vec<(f64, f64)>; 2] = [Vec::new(), Vec::new()];
    // The stretch being read, its frames being gathered, and its frames triangulated.
    let mut stretch = usize::MAX;
    let mut open: Vec<(i128, Vec<Option<super::Arrived>>)> = Vec::new();
    let mut done = 0usize;
    input.for_each_image(&topics, |k, c, msg| {
        if k != stretch {
            (stretch, done) = (k, 0);
            open.clear();
        }
        let (stamp, Ok(image)) = super::arrive(msg) else {
            return Read::On;
        };
        let at = match open.iter().position(|(s, _)| (s - stamp).abs() <= tol) {
            Some(at) => at,
            None => {
                // A frame left incomplete long ago will not be completed.
                if open.len() >= input.pipeline.max_pending.max(1) {
                    open.remove(0);
                }
                open.push((stamp, (0..n).map(|_| None).collect()));
                open.len() - 1
            }
        };
        open[at].1[c] = Some(image);
        if open[at].1.iter().all(Option::is_some) {
            let (_, images) = open.remove(at);
            done += usize::from(stereo_frame(setup, &images, &mut buffers, &mut spots));
        }
        if done < STEREO_FRAMES_PER_SEGMENT {
            Read::On
        } else {
            Read::NextStretch
        }
    })?;
    Ok(speckled
        .into_iter()
        .filter(|&s| !spots[s].is_empty())
        .map(|s| {
            let found = &spots[s];
            let mean_chi2 = found.iter().map(|f| f.0).sum::<f64>() / found.len() as f64;
            ScreenStereo {
                screen: s as u8 + 1,
                cameras: setup.views.screen_cameras[s]
                    .iter()
                    .map(|&c| input.rig.cameras[c].id.clone())
                    .collect(),
                spots: found.len(),
                mean_chi2,
                scales: camera_scales(found),
            }
        })
        .collect())
}

/// Detects and associates one frame's `images` (every camera's) as the run does, and adds
/// each two-camera spot's `(chi2, first camera's share)` to its screen's `spots`; whether
/// every image was detected.
fn stereo_frame(
    setup: &super::Setup<'_>,
    images: &[Option<super::Arrived>],
    buffers: &mut super::Buffers,
    spots: &mut [Vec<(f64, f64)>; 2],
) -> bool {
    let mut blobs = vec![Vec::new(); images.len()];
    for (c, (a, b)) in images.iter().zip(&mut blobs).enumerate() {
        match a.as_ref().map(|a| super::detect(setup, c, a, buffers)) {
            Some(Ok(found)) => *b = found,
            _ => return false,
        }
    }
    let Ok(frame) = super::associate(setup, &blobs, None) else {
        return true;
    };
    for (k, src) in frame.sources.iter().enumerate() {
        let (Some(i), Some(j)) = (src.blobs[0], src.blobs[1]) else {
            continue;
        };
        if src.mono || !(1..=2).contains(&src.screen) {
            continue;
        }
        let s = usize::from(src.screen - 1);
        let cams = &setup.views.screen_cameras[s];
        if cams.len() != 2 {
            continue;
        }
        let seen = [(cams[0], i), (cams[1], j)].map(|(c, b)| {
            blobs[c]
                .get(usize::from(b))
                .map(|spot| (&setup.cameras[c], spot.covariance))
        });
        if let [Some(first), Some(second)] = seen
            && let Some(a) = first_share(first, second, &frame.spots.spots[k])
            && src.chi2.is_finite()
        {
            spots[s].push((src.chi2, a));
        }
    }
    true
}

/// The first camera's share `a` of a two-camera triangulation's expected chi-square at the
/// point `p` (the second's is `1 - a`): with `H_c = J_c^T C_c^-1 J_c` each camera's information
/// and `H` their sum, the chi-square is `e^T (W - W J H^-1 J^T W) e`, whose expectation under
/// errors of covariance `k_c C_c` is `k_1 (2 - tr(H^-1 H_1)) + k_2 (2 - tr(H^-1 H_2))`.
fn first_share(
    (cam1, c1): (&gyrocal_core::camera::Camera, nalgebra::Matrix2<f64>),
    (cam2, c2): (&gyrocal_core::camera::Camera, nalgebra::Matrix2<f64>),
    p: &nalgebra::Vector3<f64>,
) -> Option<f64> {
    let info = |cam: &gyrocal_core::camera::Camera, c: nalgebra::Matrix2<f64>| {
        let pj = cam.project_with_jacobian(&cam.world_to_camera(p)).ok()?;
        let j = pj.d_camera_point * cam.rotation;
        Some(j.transpose() * c.try_inverse()? * j)
    };
    let (h1, h2) = (info(cam1, c1)?, info(cam2, c2)?);
    let h = (h1 + h2).try_inverse()?;
    let a = 2.0 - (h * h1).trace();
    (a.is_finite() && (0.0..=1.0).contains(&a)).then_some(a)
}

/// Each camera's centroid covariance scale from its screen's spots `(chi2, a)`. Their mean
/// chi-square `m` is `k_1 a + k_2 (1 - a)` on average, which does not tell the two cameras'
/// scales apart (the shares scatter by 0.06 to 0.1 from spot to spot: too little to regress
/// on). The triangulated point's covariance grows by `((2 - a) k_1 + (1 + a) k_2) / 3` (each
/// camera's share of the point's information, `tr(H^-1 H_c)`, is 2 less its share of the
/// chi-square): the camera with the smaller share of the chi-square weighs the most in the
/// point and is the least seen by the stereo test. So the excess is put on it,
/// `k = 1 + (m - 1) / share`, the other kept at 1: the scale that covers the point whichever
/// camera scatters (conservative when it is the other). Nothing is scaled unless `m` exceeds 1 by
/// [`STEREO_EXCESS_SIGMAS`] of its standard deviation and reaches [`MIN_STEREO_SCALE`].
fn camera_scales(spots: &[(f64, f64)]) -> [f64; 2] {
    let n = spots.len() as f64;
    let mean = spots.iter().map(|s| s.0).sum::<f64>() / n;
    // A chi-square of one degree of freedom has variance 2.
    if !(mean > 1.0 + STEREO_EXCESS_SIGMAS * (2.0 / n).sqrt() && mean >= MIN_STEREO_SCALE) {
        return [1.0; 2];
    }
    let first = spots.iter().map(|s| s.1).sum::<f64>() / n;
    let (c, share) = if first <= 0.5 {
        (0, first)
    } else {
        (1, 1.0 - first)
    };
    let mut out = [1.0; 2];
    out[c] = 1.0 + (mean - 1.0) / share.max(MIN_SHARE);
    out
}

/// The least share of the stereo chi-square a camera is taken to have: a camera whose spots
/// the other's far outweigh in it would otherwise take an unbounded scale.
const MIN_SHARE: f64 = 0.1;

#[cfg(test)]
mod tests {
    use super::*;

    /// The excess goes to the camera with the smaller share of the chi-square, so that the
    /// triangulated point's covariance grows by at least what the scatter asks; a chi-square
    /// within its spread scales nothing.
    #[test]
    fn the_stereo_excess_goes_to_the_camera_the_test_sees_least() {
        // 400 spots whose chi-squares average 2, the first camera's share 0.25 or 0.8.
        let spots = |a: f64| -> Vec<(f64, f64)> {
            (0..400)
                .map(|i| (if i % 2 == 0 { 0.5 } else { 3.5 }, a))
                .collect()
        };
        let k = camera_scales(&spots(0.25));
        assert!((k[0] - 5.0).abs() < 1e-12 && k[1] == 1.0, "{k:?}");
        let k = camera_scales(&spots(0.8));
        assert!(k[0] == 1.0 && (k[1] - 6.0).abs() < 1e-12, "{k:?}");
        // The point's covariance grows by ((2 - a) k1 + (1 + a) k2) / 3, at least the mean.
        let a = 0.25;
        let k = camera_scales(&spots(a));
        assert!(((2.0 - a) * k[0] + (1.0 + a) * k[1]) / 3.0 >= 2.0);
        // Chi-squares averaging 1.2 over 400 spots: within 4 standard deviations (0.28).
        let calm: Vec<(f64, f64)> = (0..400).map(|_| (1.2, 0.5)).collect();
        assert_eq!(camera_scales(&calm), [1.0; 2]);
        // A share near 0 is bounded.
        let k = camera_scales(&spots(0.99));
        assert!((k[1] - (1.0 + 1.0 / MIN_SHARE)).abs() < 1e-12, "{k:?}");
    }
}
