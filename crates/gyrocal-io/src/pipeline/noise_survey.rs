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

use super::PipelineOptions;
use crate::files::rig::Rig;
use gyrocal_core::spot::{
    CentroidMethod, DetectOptions, NoiseModel, NoiseSums, RejectedCandidate, Run, Spot,
    detect_spots,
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

/// The laser spots' pooled neighbouring-residual correlation (in its standard deviations) above
/// which they do not give the gain ([`NoiseModel::neighbour_z`]).
pub const MAX_NEIGHBOUR_Z: f64 = 5.0;

/// Where a camera's gain came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseSource {
    /// The calibration sequence's markers (no speckle): the gain is trustworthy.
    Markers,
    /// The laser spots themselves: right when they do not speckle; speckle on spots of about a
    /// pixel can pass for shot noise, so give the gain in the rig file when the screens speckle.
    Spots,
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

/// Surveys the cameras without a gain (`gains[c]` is `None`) over the recording's marker
/// images (log times in `calibration`) and its first spot images (those of `filter`).
pub(crate) fn survey(
    rig: &Rig,
    pipeline: &PipelineOptions,
    rec: &Recording,
    filter: &MessageFilter,
    calibration: &BTreeSet<u64>,
    gains: &[Option<f64>],
) -> Result<Vec<CameraNoise>, Box<gyrocal_mcap::RecordingError>> {
    let wanted: HashMap<&str, usize> = rig
        .cameras
        .iter()
        .enumerate()
        .filter(|(c, _)| gains[*c].is_none())
        .map(|(c, rc)| (rc.topic.as_str(), c))
        .collect();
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
                && let Some(found) = scratch.fit(&msg)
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
            && let Some(found) = scratch.fit(&msg)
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
            let (gain_e_per_dn, source) =
                match (models[0].and_then(|m| m.gain_e_per_dn()), from_spots) {
                    (Some(g), _) => (Some(g), NoiseSource::Markers),
                    (None, Some(g)) => (Some(g), NoiseSource::Spots),
                    (None, None) => (None, NoiseSource::Unresolved),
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
                ..pipeline.detect
            },
            limits: DecodeLimits::default(),
        }
    }

    /// The fitted spots' sums of an image message; `None` when it is not an image the
    /// detector reads.
    fn fit(&mut self, msg: &gyrocal_mcap::RawMessage) -> Option<Found> {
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
        let mut out = Found {
            sums: NoiseSums::default(),
            spots: 0,
        };
        for s in &self.found[..det.spots_found.min(self.found.len())] {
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
