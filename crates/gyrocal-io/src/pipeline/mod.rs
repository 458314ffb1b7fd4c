//! Recording in, poses out: the frames of a rig's cameras are gathered by their header stamps,
//! their spots detected and associated, and the model's pose estimated, frame by frame in
//! parallel on all cores, with memory bounded by a batch of frames whatever the recording's
//! length. The mathematics is the core's ([`gyrocal_core::spot`],
//! [`gyrocal_core::association`], [`gyrocal_core::attitude`]); this module reads, schedules and
//! reports.
//!
//! Frames are read in log-time order. Images of the rig's cameras whose header stamps lie
//! within `sync_tolerance_ns` of one another form one frame; a frame that is still missing a
//! camera when `max_pending` newer frames have begun is reported incomplete. Images logged at
//! the time of a marker announcement belong to the camera calibration sequence and are left
//! out. Every frame comes out, in stamp order, with its pose or the reason it has none; a frame
//! whose images all arrive after a later frame has gone out is reported out of order, without
//! a pose, so that the poses are always in stamp order.

pub mod markers;
pub mod noise_survey;
pub mod output;
pub mod views;

pub use views::{RigViews, screen_geometry};

use crate::files::rig::Rig;
use gyrocal_core::association::{
    AssociatedFrame, AssociationError, AssociationOptions, MAX_VIEW_SPOTS, PixelSpot,
};
use gyrocal_core::camera::Camera;
use gyrocal_core::spot::{DetectOptions, RejectedCandidate, Run, Speckle, Spot, detect_spots};
use gyrocal_mcap::{
    DecodeLimits, Decoded, ImageError, MessageFilter, RawMessage, Recording, RecordingError, decode,
};
use nalgebra::Matrix3;
use rayon::prelude::*;
use std::collections::BTreeSet;
use std::path::Path;
use std::sync::{Mutex, PoisonError};

/// What to do when an image cannot be decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OnError {
    /// Report the frame and go on.
    #[default]
    Skip,
    /// Stop with the error.
    Stop,
}

/// Options of [`process_recording`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PipelineOptions {
    /// Spot detection.
    pub detect: DetectOptions,
    /// Association and pose.
    pub association: AssociationOptions,
    /// Images whose header stamps differ by at most this much belong to one frame (ns).
    pub sync_tolerance_ns: u64,
    /// Frames begun after an incomplete one before it is given up (per camera lag allowed).
    pub max_pending: usize,
    /// Earliest log time read (ns).
    pub start_ns: Option<u64>,
    /// Latest log time read (ns).
    pub end_ns: Option<u64>,
    /// Worker threads: 0 for the current rayon pool (the global one, one thread per core,
    /// unless the caller runs the pipeline inside another pool's `install`), otherwise a pool
    /// of this many threads for the run. The results do not depend on it.
    pub threads: usize,
    /// Frames per parallel batch and worker.
    pub frames_per_worker: usize,
    /// Undecodable images: skip the frame or stop.
    pub on_error: OnError,
    /// Pool each camera's speckle over its first spot images and give every spot its
    /// covariance ([`noise_survey::speckle_survey`]); `false` leaves each spot to measure its
    /// own. Not done for a camera whose `detect.speckle` is given. Default `true`.
    pub pool_speckle: bool,
    /// Scale each screen's centroid covariances to the scatter its two cameras' triangulations
    /// show, on screens with a camera whose spots speckle ([`noise_survey::stereo_survey`]).
    /// Default `true`.
    pub stereo_scale: bool,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        PipelineOptions {
            detect: DetectOptions::default(),
            association: AssociationOptions::default(),
            sync_tolerance_ns: 1_000_000,
            max_pending: 16,
            start_ns: None,
            end_ns: None,
            threads: 0,
            frames_per_worker: 8,
            on_error: OnError::Skip,
            pool_speckle: true,
            stereo_scale: true,
        }
    }
}

impl PipelineOptions {
    /// The defaults with the rig's beams (their angles and, if the rig gives it, their
    /// separation) and its screens' flatness, if given.
    pub fn for_rig(rig: &Rig) -> Self {
        let mut o = PipelineOptions::default();
        o.association.attitude.geometry = rig.beams.geometry();
        o.association.attitude.separation_mm = rig.beams.separation_mm;
        // A spot placed on a screen from one camera carries the screen's flatness along its
        // normal; the rougher screen's when the rig states them (else the default, 1 mm).
        let flatness = rig.screen1.flatness().max(rig.screen2.flatness());
        if flatness > 0.0 {
            o.association.flatness_mm = flatness;
        }
        o
    }
}

/// Errors that stop the pipeline.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The rig cannot be processed as given.
    #[error("{0}")]
    Rig(String),
    /// Reading the recording failed (boxed: large and cold).
    #[error(transparent)]
    Recording(#[from] Box<RecordingError>),
    /// A frame failed and the options say stop.
    #[error("frame at stamp {stamp_ns} ns: {reason}")]
    Frame {
        /// Header stamp (ns).
        stamp_ns: i128,
        /// Why.
        reason: FrameError,
    },
    /// The output sink failed.
    #[error("writing the results: {0}")]
    Sink(String),
    /// A stop was requested (Ctrl-C).
    #[error(transparent)]
    Interrupted(#[from] gyrocal_output::interrupt::Interrupted),
}

/// Why a frame has no pose.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// Some cameras have no image with this stamp.
    #[error("no image from camera(s) {}", missing.join(", "))]
    Incomplete {
        /// Camera ids without an image.
        missing: Vec<String>,
    },
    /// An image could not be decoded.
    #[error("{0}")]
    Decode(String),
    /// Two images of one camera share the stamp.
    #[error("camera {camera}: two images with the same stamp")]
    Duplicate {
        /// Camera id.
        camera: String,
    },
    /// The frame's images came after a frame with a later (or the same) stamp had gone out.
    #[error(
        "out of order: its images were logged after the frame at stamp {later_ns} ns had gone out"
    )]
    OutOfOrder {
        /// Stamp of the frame that went out first (ns).
        later_ns: i128,
    },
    /// Spot detection refused an image.
    #[error("camera {camera}: spot detection: {message}")]
    Detection {
        /// Camera id.
        camera: String,
        /// What went wrong.
        message: String,
    },
    /// The spots could not be associated or the pose failed.
    #[error("{0}")]
    Association(AssociationError),
}

/// One frame's result.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord {
    /// Position among the frames of the run (0-based).
    pub index: u64,
    /// The frame's number in the recording: the largest index of its images among their
    /// cameras' images read (from the start of the recording, or of the options' `start_ns`),
    /// as the simulator's truth numbers frames; calibration frames count. `index` when no image
    /// of the frame could be read.
    pub frame: u64,
    /// Header stamp (ns).
    pub stamp_ns: i128,
    /// Earliest log time of its images (ns).
    pub log_time: u64,
    /// Blobs detected per camera (rig order; empty for a camera without an image).
    pub blobs: Vec<Vec<PixelSpot>>,
    /// The associated spots and the pose, or why there are none.
    pub result: Result<AssociatedFrame, FrameError>,
}

/// Progress of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PipelineProgress {
    /// Frames finished.
    pub frames: u64,
    /// Frames with a pose.
    pub posed: u64,
    /// Fraction of the selected log-time span read (0 to 1).
    pub fraction: f64,
}

/// Totals of a run.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct PipelineSummary {
    /// Frames seen.
    pub frames: u64,
    /// Frames with a pose.
    pub posed: u64,
    /// Frames skipped, by reason.
    pub incomplete: u64,
    /// Frames with an undecodable image.
    pub decode_errors: u64,
    /// Frames whose spots could not be associated.
    pub unassociated: u64,
    /// Frames whose pose failed after association.
    pub pose_errors: u64,
    /// Images left out as part of the camera calibration sequence.
    pub calibration_images: u64,
    /// Posed frames in which blobs were set aside as stray light (left over once every spot of
    /// their screen was paired by its two cameras: `AssociatedFrame::stray_blobs`), and those
    /// blobs.
    pub stray_frames: u64,
    /// The blobs set aside in them.
    pub stray_blobs: u64,
    /// For a cut recording, the offset where reading stopped (the frames before it were
    /// read; see [`gyrocal_mcap::Messages::truncated_at`]).
    pub truncated_at: Option<u64>,
    /// The cameras whose gain the rig does not give: what their first images' spots say of
    /// their noise, and the gain their spots were fitted with ([`noise_survey`]).
    pub noise: Vec<noise_survey::CameraNoise>,
    /// Each camera's speckle as pooled over its first spot images
    /// ([`noise_survey::speckle_survey`]; empty when not pooled).
    pub speckle: Vec<noise_survey::CameraSpeckle>,
    /// Each two-camera screen's stereo chi-square and the scale of its centroid covariances
    /// ([`noise_survey::stereo_survey`]; empty when not asked, and for screens whose spots do
    /// not speckle).
    pub stereo: Vec<noise_survey::ScreenStereo>,
}

/// One frame's images, gathered.
struct Pending {
    stamp_ns: i128,
    log_time: u64,
    images: Vec<Option<Result<Arrived, String>>>,
    duplicate: Option<usize>,
    /// The stamp of a later frame that went out before this one.
    after: Option<i128>,
}

/// One image as it arrived: decoded up to its pixels, with where it came from.
struct Arrived {
    image: Decoded,
    /// Its index on its topic.
    index: u64,
    /// Its log time (ns).
    log_time: u64,
}

/// An image message decoded up to its pixels, with its header's stamp (ns); when it is not
/// an image, or not decodable, why, with its log time for the stamp (it has no header).
fn arrive(msg: &RawMessage) -> (i128, Result<Arrived, String>) {
    let (stamp, image) = match decode(msg) {
        Ok(Decoded::Image(i)) => (i.header.stamp.as_nanos(), Ok(Decoded::Image(i))),
        Ok(Decoded::CompressedImage(i)) => {
            (i.header.stamp.as_nanos(), Ok(Decoded::CompressedImage(i)))
        }
        Ok(_) => (
            i128::from(msg.log_time),
            Err(format!(
                "{}: message {} is not an image",
                msg.topic(),
                msg.index
            )),
        ),
        Err(e) => (i128::from(msg.log_time), Err(e.to_string())),
    };
    let image = image.map(|image| Arrived {
        image,
        index: msg.index,
        log_time: msg.log_time,
    });
    (stamp, image)
}

/// The per-worker buffers of spot detection.
struct Buffers {
    runs: Vec<Run>,
    spots: [Spot; MAX_VIEW_SPOTS + 1],
    rejected: [RejectedCandidate; 16],
}

impl Buffers {
    fn new() -> Self {
        Buffers {
            runs: vec![Run::EMPTY; 1 << 16],
            spots: [Spot::EMPTY; MAX_VIEW_SPOTS + 1],
            rejected: [RejectedCandidate::EMPTY; 16],
        }
    }
}

/// Everything a worker needs, shared.
struct Setup<'a> {
    rig: &'a Rig,
    cameras: &'a [Camera],
    options: &'a PipelineOptions,
    limits: DecodeLimits,
    views: RigViews,
    /// Each camera's gain for its spots' fits: the rig's, the options', or the noise survey's.
    gains: Vec<Option<f64>>,
    /// Each camera's speckle for its spots' covariances: the options' or the survey's.
    speckle: Vec<Option<Speckle>>,
    /// Each camera's centroid covariance scale: 1, or the stereo survey's.
    centroid_scale: Vec<f64>,
}

fn detect(
    setup: &Setup<'_>,
    cam: usize,
    arrived: &Arrived,
    buffers: &mut Buffers,
) -> Result<Vec<PixelSpot>, FrameError> {
    let id = &setup.rig.cameras[cam].id;
    let undecodable = |e: String| {
        FrameError::Decode(format!(
            "camera {id}: topic {}, message {} (log time {} ns): {e}",
            setup.rig.cameras[cam].topic, arrived.index, arrived.log_time
        ))
    };
    let unmeasurable = |e: String| FrameError::Detection {
        camera: id.clone(),
        message: e,
    };
    // Grey raw images are measured in place, in the chunk's buffer; the others converted.
    let mut converted = None;
    let view = match arrived.image.spot_view(&setup.limits, &mut converted) {
        Ok(view) => view,
        Err(e @ ImageError::Unmeasurable(_)) => return Err(unmeasurable(e.to_string())),
        Err(e) => return Err(undecodable(e.to_string())),
    };
    let sensor = &setup.cameras[cam].sensor;
    if view.width() != sensor.width as usize || view.height() != sensor.height as usize {
        return Err(FrameError::Decode(format!(
            "camera {id} ({}): image is {} x {} px, its calibration is for {} x {} px",
            setup.rig.cameras[cam].topic,
            view.width(),
            view.height(),
            sensor.width,
            sensor.height
        )));
    }
    let options = DetectOptions {
        gain_e_per_dn: setup.gains[cam],
        speckle: setup.speckle[cam],
        bloom_guard: setup.rig.cameras[cam].blooming,
        ..setup.options.detect
    };
    let det = detect_spots(
        &view,
        &options,
        &mut buffers.runs,
        &mut buffers.spots,
        &mut buffers.rejected,
    )
    .map_err(|e| FrameError::Detection {
        camera: id.clone(),
        message: e.to_string(),
    })?;
    if det.spots_found > MAX_VIEW_SPOTS {
        return Err(FrameError::Detection {
            camera: id.clone(),
            message: format!(
                "{} blobs, more than the {MAX_VIEW_SPOTS} association considers (stray light \
                 or a threshold too low)",
                det.spots_found
            ),
        });
    }
    let scale = setup.centroid_scale[cam];
    Ok(buffers.spots[..det.spots_found]
        .iter()
        .map(|s| {
            let p = PixelSpot::from(s);
            PixelSpot {
                covariance: p.covariance * scale,
                ..p
            }
        })
        .collect())
}

/// Associates a frame's blobs (given per camera) with the pose, using `previous` when the
/// labels need continuity.
fn associate(
    setup: &Setup<'_>,
    blobs: &[Vec<PixelSpot>],
    previous: Option<&Matrix3<f64>>,
) -> Result<AssociatedFrame, FrameError> {
    setup
        .views
        .associate(setup.cameras, blobs, &setup.options.association, previous)
        .map_err(FrameError::Association)
}

/// Spot-detection buffer sets not in use, recycled from batch to batch.
type Spare = Mutex<Vec<Buffers>>;

/// A buffer set lent from [`Spare`] to one task of a batch, given back when the task is done.
struct Lent<'a> {
    buffers: Option<Buffers>,
    spare: &'a Spare,
}

impl<'a> Lent<'a> {
    fn new(spare: &'a Spare) -> Self {
        let buffers = spare
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .pop()
            .unwrap_or_else(Buffers::new);
        Lent {
            buffers: Some(buffers),
            spare,
        }
    }

    fn buffers(&mut self) -> &mut Buffers {
        self.buffers.as_mut().expect("lent until dropped")
    }
}

impl Drop for Lent<'_> {
    fn drop(&mut self) {
        if let Some(b) = self.buffers.take() {
            self.spare
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .push(b);
        }
    }
}

/// Processes `frames` (the first numbered `first`) in parallel on the current rayon pool, each
/// task with a buffer set lent from `spare`: their records, in frame order.
fn process_batch(
    setup: &Setup<'_>,
    frames: Vec<Pending>,
    first: u64,
    spare: &Spare,
) -> Vec<FrameRecord> {
    frames
        .into_par_iter()
        .enumerate()
        .map_init(
            || Lent::new(spare),
            |lent, (k, f)| process_frame(setup, first + k as u64, &f, lent.buffers()),
        )
        .collect()
}

/// Runs `op` on the calling thread in a rayon scope of `pool` (the current pool when `None`):
/// what `op` spawns runs on the pool, and the scope returns once that is done too.
fn in_scope<'scope, R>(
    pool: Option<&rayon::ThreadPool>,
    op: impl FnOnce(&rayon::Scope<'scope>) -> R,
) -> R {
    match pool {
        Some(p) => p.in_place_scope(op),
        None => rayon::in_place_scope(op),
    }
}

fn process_frame(
    setup: &Setup<'_>,
    index: u64,
    frame: &Pending,
    buffers: &mut Buffers,
) -> FrameRecord {
    let n = setup.cameras.len();
    let mut blobs = vec![Vec::new(); n];
    let result = frame_result(setup, frame, buffers, &mut blobs);
    let number = frame
        .images
        .iter()
        .filter_map(|i| i.as_ref()?.as_ref().ok())
        .map(|a| a.index)
        .max();
    FrameRecord {
        index,
        frame: number.unwrap_or(index),
        stamp_ns: frame.stamp_ns,
        log_time: frame.log_time,
        blobs,
        result,
    }
}

fn frame_result(
    setup: &Setup<'_>,
    frame: &Pending,
    buffers: &mut Buffers,
    blobs: &mut [Vec<PixelSpot>],
) -> Result<AssociatedFrame, FrameError> {
    if let Some(later_ns) = frame.after {
        return Err(FrameError::OutOfOrder { later_ns });
    }
    if let Some(c) = frame.duplicate {
        return Err(FrameError::Duplicate {
            camera: setup.rig.cameras[c].id.clone(),
        });
    }
    if let Some(Err(e)) = frame.images.iter().flatten().find(|r| r.is_err()) {
        return Err(FrameError::Decode(e.clone()));
    }
    let missing: Vec<String> = (0..blobs.len())
        .filter(|&c| frame.images[c].is_none())
        .map(|c| setup.rig.cameras[c].id.clone())
        .collect();
    if !missing.is_empty() {
        return Err(FrameError::Incomplete { missing });
    }
    for (c, slot) in frame.images.iter().enumerate() {
        let Some(Ok(image)) = slot else {
            unreachable!("checked: every camera has a decoded image");
        };
        blobs[c] = detect(setup, c, image, buffers)?;
    }
    associate(setup, blobs, None)
}

/// Processes the frames of `recording` with the rig's cameras `cameras` (calibrated, in the
/// rig's order). Each frame's record is passed to `sink` in stamp order; `progress` is called
/// after every batch. Stops at the first error of the recording, of the sink, or of a frame
/// when `options.on_error` is [`OnError::Stop`].
pub fn process_recording(
    rig: &Rig,
    cameras: &[Camera],
    recording: &Path,
    options: &PipelineOptions,
    sink: &mut dyn FnMut(&FrameRecord) -> Result<(), String>,
    progress: &mut dyn FnMut(&PipelineProgress),
) -> Result<PipelineSummary, PipelineError> {
    options
        .association
        .validate()
        .map_err(|e| PipelineError::Rig(e.to_string()))?;
    if cameras.len() != rig.cameras.len() {
        return Err(PipelineError::Rig(format!(
            "{} camera models for the rig's {} cameras",
            cameras.len(),
            rig.cameras.len()
        )));
    }
    let mut setup = Setup {
        rig,
        cameras,
        options,
        limits: DecodeLimits::default(),
        views: RigViews::new(rig).map_err(PipelineError::Rig)?,
        gains: rig
            .cameras
            .iter()
            .map(|c| c.gain_e_per_dn.or(options.detect.gain_e_per_dn))
            .collect(),
        speckle: vec![options.detect.speckle; rig.cameras.len()],
        centroid_scale: vec![1.0; rig.cameras.len()],
    };
    let rec = Recording::open(recording).map_err(Box::new)?;
    let mut filter = MessageFilter::all().topics(rig.cameras.iter().map(|c| c.topic.clone()));
    if let Some(s) = options.start_ns {
        filter = filter.start(s);
    }
    if let Some(e) = options.end_ns {
        filter = filter.end(e);
    }
    // The calibration sequence's frames, by the log times of its announcements.
    let mut calibration = BTreeSet::new();
    let announced = rec
        .channels()
        .is_none_or(|chs| chs.iter().any(|c| c.topic == rig.topics.marker));
    if announced {
        for msg in rec
            .messages(&MessageFilter::all().topic(rig.topics.marker.clone()))
            .map_err(Box::new)?
        {
            match msg {
                Ok(m) => calibration.insert(m.log_time),
                // Without a summary, whether the topic exists is known only at the end of the
                // scan: a recording without a calibration sequence has nothing to leave out.
                Err(RecordingError::UnknownTopic { .. }) => break,
                Err(e) => return Err(Box::new(e).into()),
            };
        }
    }
    // The surveys read the recording's first images, not the window's: a window's spots are
    // fitted as the whole run's are.
    let unwindowed = MessageFilter::all().topics(rig.cameras.iter().map(|c| c.topic.clone()));
    let input = noise_survey::SurveyInput {
        rig,
        pipeline: options,
        rec: &rec,
        filter: &unwindowed,
        calibration: &calibration,
    };
    let noise = noise_survey::survey(&input, &setup.gains)?;
    for n in &noise {
        if let Some(c) = rig.cameras.iter().position(|rc| rc.id == n.camera) {
            setup.gains[c] = n.gain_e_per_dn;
        }
    }
    let speckle = if options.pool_speckle && options.detect.speckle.is_none() {
        noise_survey::speckle_survey(&input, &setup.gains)?
    } else {
        Vec::new()
    };
    for (c, sp) in speckle.iter().enumerate() {
        setup.speckle[c] = sp.speckle;
    }
    let stereo = if options.stereo_scale {
        noise_survey::stereo_survey(&input, &setup)?
    } else {
        Vec::new()
    };
    for s in &stereo {
        for (&c, &k) in setup.views.screen_cameras[usize::from(s.screen - 1)]
            .iter()
            .zip(&s.scales)
        {
            setup.centroid_scale[c] = k;
        }
    }
    let setup = setup;
    let chunks = rec.chunks_for(&filter);
    let span = (
        chunks.iter().map(|c| c.message_start_time).min(),
        chunks.iter().map(|c| c.message_end_time).max(),
    );
    let fraction = |t: u64| match span {
        (Some(a), Some(b)) if b > a => (t.saturating_sub(a)) as f64 / (b - a) as f64,
        _ => 0.0,
    };
    let topic_index: std::collections::HashMap<&str, usize> = rig
        .cameras
        .iter()
        .enumerate()
        .map(|(i, c)| (c.topic.as_str(), i))
        .collect();
    // A pool of its own when the options ask for a thread count; without one (or should its
    // threads fail to start) the current pool, which changes the batch length, not the results.
    let own_pool = (options.threads > 0)
        .then(|| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(options.threads)
                .build()
                .ok()
        })
        .flatten();
    let pool = own_pool.as_ref();
    let threads = pool.map_or_else(rayon::current_num_threads, |p| p.current_num_threads());
    let batch_len = threads * options.frames_per_worker.max(1);
    let mut summary = PipelineSummary {
        noise,
        speckle,
        stereo,
        ..PipelineSummary::default()
    };
    let mut pending: Vec<Pending> = Vec::new();
    let mut ready: Vec<Pending> = Vec::with_capacity(batch_len);
    let mut previous: Option<Matrix3<f64>> = None;
    let spare: Spare = Mutex::new(Vec::with_capacity(threads));
    let mut last_log = 0u64;
    // The latest stamp of the frames gone out.
    let mut released: Option<i128> = None;
    // Frames handed to the pool so far (the index of the next batch's first frame).
    let mut started = 0u64;

    // A batch's frames go to the pool (`process_batch`, spawned in a scope) while the calling
    // thread reads the next batch: reading (chunk decompression above all) and the frames'
    // processing overlap, and at most two batches are in memory. The sequential part (labels
    // left to the previous frame, counts, the sink, in stamp order) runs on the calling thread
    // in the next scope, while the pool processes the batch after it.
    let mut finish_batch = |mut records: Vec<FrameRecord>,
                            summary: &mut PipelineSummary,
                            previous: &mut Option<Matrix3<f64>>,
                            log_time: u64|
     -> Result<(), PipelineError> {
        if records.is_empty() {
            return Ok(());
        }
        for r in &mut records {
            // Labels the upright rule could not decide follow the previous frame.
            if let (
                Err(FrameError::Association(AssociationError::AmbiguousLabels { .. })),
                Some(p),
            ) = (&r.result, previous.as_ref())
            {
                r.result = associate(&setup, &r.blobs, Some(p));
            }
            summary.frames += 1;
            match &r.result {
                Ok(a) => {
                    summary.posed += 1;
                    let stray = u64::from(a.stray_blobs[0]) + u64::from(a.stray_blobs[1]);
                    summary.stray_frames += u64::from(stray > 0);
                    summary.stray_blobs += stray;
                    *previous = Some(a.pose.attitude.matrix);
                }
                Err(
                    FrameError::Incomplete { .. }
                    | FrameError::Duplicate { .. }
                    | FrameError::OutOfOrder { .. },
                ) => {
                    summary.incomplete += 1;
                }
                Err(FrameError::Decode(_) | FrameError::Detection { .. }) => {
                    summary.decode_errors += 1;
                }
                Err(FrameError::Association(AssociationError::Attitude(_))) => {
                    summary.pose_errors += 1;
                }
                Err(FrameError::Association(_)) => summary.unassociated += 1,
            }
            if options.on_error == OnError::Stop
                && let Err(e @ (FrameError::Decode(_) | FrameError::Detection { .. })) = &r.result
            {
                return Err(PipelineError::Frame {
                    stamp_ns: r.stamp_ns,
                    reason: e.clone(),
                });
            }
            sink(r).map_err(PipelineError::Sink)?;
        }
        progress(&PipelineProgress {
            frames: summary.frames,
            posed: summary.posed,
            fraction: fraction(log_time),
        });
        gyrocal_output::interrupt::check()?;
        Ok(())
    };

    let mut messages = rec.messages(&filter).map_err(Box::new)?;
    // The frames for the pool, with the index of the first and the log time read when they
    // were handed over.
    let mut to_process: Option<(Vec<Pending>, u64, u64)> = None;
    // The records the pool returned, waiting to be finished, with that log time.
    let mut processed: Option<(Vec<FrameRecord>, u64)> = None;
    // Every message has been read and every frame is in `ready` or beyond.
    let mut read_all = false;
    loop {
        let batch = to_process.take();
        let mut records: Option<(Vec<FrameRecord>, u64)> = None;
        in_scope(pool, |scope| -> Result<(), PipelineError> {
            if let Some((frames, first, at)) = batch {
                let (records, setup, spare) = (&mut records, &setup, &spare);
                scope.spawn(move |_| {
                    *records = Some((process_batch(setup, frames, first, spare), at))
                });
            }
            if let Some((done, at)) = processed.take() {
                finish_batch(done, &mut summary, &mut previous, at)?;
            }
            // Reads until a batch is ready or the recording ends.
            while !read_all && ready.len() < batch_len {
                let Some(msg) = messages.next() else {
                    summary.truncated_at = messages.truncated_at();
                    for mut p in pending.drain(..) {
                        match released {
                            Some(last) if p.stamp_ns <= last => p.after = Some(last),
                            _ => released = Some(p.stamp_ns),
                        }
                        ready.push(p);
                    }
                    read_all = true;
                    break;
                };
                let msg: RawMessage = msg.map_err(Box::new)?;
                last_log = msg.log_time;
                if calibration.contains(&msg.log_time) {
                    summary.calibration_images += 1;
                    continue;
                }
                let Some(&cam) = topic_index.get(msg.topic()) else {
                    continue;
                };
                let (stamp, image) = arrive(&msg);
                let tol = i128::from(options.sync_tolerance_ns);
                match pending
                    .iter_mut()
                    .find(|p| (p.stamp_ns - stamp).abs() <= tol)
                {
                    Some(p) => {
                        if p.images[cam].is_some() {
                            p.duplicate = Some(cam);
                        } else {
                            p.images[cam] = Some(image);
                        }
                        p.log_time = p.log_time.min(msg.log_time);
                    }
                    None => {
                        let mut images: Vec<Option<Result<Arrived, String>>> =
                            (0..cameras.len()).map(|_| None).collect();
                        images[cam] = Some(image);
                        pending.push(Pending {
                            stamp_ns: stamp,
                            log_time: msg.log_time,
                            images,
                            duplicate: None,
                            after: None,
                        });
                        pending.sort_by_key(|p| p.stamp_ns);
                    }
                }
                // Complete frames at the front go; so does the oldest when too many are open.
                while let Some(p) = pending.first() {
                    let complete = p.images.iter().all(Option::is_some);
                    if complete || pending.len() > options.max_pending {
                        let mut p = pending.remove(0);
                        match released {
                            Some(last) if p.stamp_ns <= last => p.after = Some(last),
                            _ => released = Some(p.stamp_ns),
                        }
                        ready.push(p);
                    } else {
                        break;
                    }
                }
            }
            Ok(())
        })?;
        processed = records;
        if !ready.is_empty() {
            let frames = std::mem::replace(&mut ready, Vec::with_capacity(batch_len));
            let first = started;
            started += frames.len() as u64;
            to_process = Some((frames, first, last_log));
        }
        if read_all && to_process.is_none() && processed.is_none() {
            return Ok(summary);
        }
    }
}
