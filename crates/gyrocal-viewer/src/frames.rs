//! One frame's heavy data, read on demand: a camera's image from the recording and the
//! frame's spots and blobs from the attitude result. Both are read through the MCAP index
//! (a time window reads only the chunk that holds it) on a worker thread, so that scrubbing
//! never waits for a decode; the worker always serves the newest request and drops the ones
//! overtaken while it was busy. Only the frame on screen is held in memory.

use gyrocal_io::pipeline::output::SPOTS_TOPIC;
use gyrocal_mcap::results::{ResultMessage, Spots};
use gyrocal_mcap::{DecodeLimits, GreyImage, MessageFilter, Recording, decode_grey};
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};

/// A frame to fetch.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameRequest {
    /// Log time of the frame (ns).
    pub t_ns: i128,
    /// Image topic of the camera to show, if any.
    pub image_topic: Option<String>,
    /// Half the window searched around `t_ns` for the nearest message (ns).
    pub window_ns: u64,
}

/// One spot of a frame, from `/gyrocal/spots`.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameSpot {
    /// `A1`, `A2`, `B1` or `B2`.
    pub name: String,
    /// Its screen (1 or 2).
    pub screen: u8,
    /// Triangulated position (mm).
    pub position_mm: [f64; 3],
}

/// The spots of a frame and the blobs each camera saw.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameSpots {
    /// Log time of the message (ns).
    pub t_ns: i128,
    /// The four spots.
    pub spots: Vec<FrameSpot>,
    /// Per camera id, the detected centroids (pixels).
    pub blobs: Vec<(String, Vec<[f64; 2]>)>,
}

/// A decoded camera image, as 8-bit grey scaled to its bit depth.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameImage {
    /// Topic.
    pub topic: String,
    /// Log time (ns).
    pub t_ns: i128,
    /// Width, height (pixels).
    pub size: [usize; 2],
    /// Grey levels, row after row (16-bit images stretched to their brightest pixel).
    pub grey: Vec<u8>,
    /// Largest raw value in the image (for the caption).
    pub max_value: u16,
    /// Bit depth of the raw image.
    pub bit_depth: u32,
}

/// What the worker sends back.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameReply {
    /// The request served.
    pub request: FrameRequest,
    /// The spots, if the attitude result has them at that time (`Err` names the problem).
    pub spots: Option<Result<FrameSpots, String>>,
    /// The image, if one was asked for.
    pub image: Option<Result<FrameImage, String>>,
}

/// The worker's handle: send requests, poll replies.
#[derive(Debug)]
pub struct FrameWorker {
    tx: Sender<FrameRequest>,
    rx: Receiver<FrameReply>,
    last: Option<FrameRequest>,
    pending: bool,
}

impl FrameWorker {
    /// Starts a worker for these files; `repaint` is called after each reply.
    pub fn spawn(
        attitude: Option<PathBuf>,
        recording: Option<PathBuf>,
        repaint: impl Fn() + Send + 'static,
    ) -> Self {
        let (tx, req_rx) = channel::<FrameRequest>();
        let (rep_tx, rx) = channel();
        std::thread::Builder::new()
            .name("gyrocal-viewer-frames".into())
            .spawn(move || {
                let open = |p: &Option<PathBuf>| {
                    p.as_ref()
                        .map(|p| Recording::open(p).map_err(|e| e.to_string()))
                };
                let att = open(&attitude);
                let rec = open(&recording);
                while let Ok(mut req) = req_rx.recv() {
                    // Serve only the newest request.
                    loop {
                        match req_rx.try_recv() {
                            Ok(r) => req = r,
                            Err(TryRecvError::Empty) => break,
                            Err(TryRecvError::Disconnected) => return,
                        }
                    }
                    let reply = serve(&req, att.as_ref(), rec.as_ref());
                    if rep_tx.send(reply).is_err() {
                        return;
                    }
                    repaint();
                }
            })
            .expect("spawning the frame worker");
        FrameWorker {
            tx,
            rx,
            last: None,
            pending: false,
        }
    }

    /// Asks for `req` unless it is the one last asked for.
    pub fn request(&mut self, req: FrameRequest) {
        if self.last.as_ref() == Some(&req) {
            return;
        }
        self.pending = self.tx.send(req.clone()).is_ok();
        self.last = Some(req);
    }

    /// Replies that arrived, newest last.
    pub fn poll(&mut self) -> Vec<FrameReply> {
        let replies: Vec<FrameReply> = self.rx.try_iter().collect();
        if replies
            .last()
            .is_some_and(|r| Some(&r.request) == self.last.as_ref())
        {
            self.pending = false;
        }
        replies
    }

    /// Whether the last request has not been answered yet.
    pub fn pending(&self) -> bool {
        self.pending
    }
}

fn window(req: &FrameRequest) -> (u64, u64) {
    let t = req.t_ns.max(0) as u64;
    (
        t.saturating_sub(req.window_ns),
        t.saturating_add(req.window_ns),
    )
}

fn serve(
    req: &FrameRequest,
    att: Option<&Result<Recording, String>>,
    rec: Option<&Result<Recording, String>>,
) -> FrameReply {
    let (start, end) = window(req);
    let spots = att.map(|a| {
        let a = a.as_ref().map_err(Clone::clone)?;
        read_spots(a, req.t_ns, start, end)
    });
    let image = req.image_topic.as_ref().map(|topic| {
        let r = rec
            .ok_or_else(|| "no recording found beside the file (pass --recording)".to_owned())?
            .as_ref()
            .map_err(Clone::clone)?;
        read_image(r, topic, req.t_ns, start, end)
    });
    FrameReply {
        request: req.clone(),
        spots,
        image,
    }
}

/// The message of `topic` nearest to `t_ns` within `[start, end]`.
fn nearest(
    rec: &Recording,
    topic: &str,
    t_ns: i128,
    start: u64,
    end: u64,
) -> Result<Option<gyrocal_mcap::RawMessage>, String> {
    let has = rec
        .channels()
        .is_none_or(|c| c.iter().any(|c| c.topic == topic));
    if !has {
        return Err(format!("{}: no topic {topic}", rec.path().display()));
    }
    let mut best: Option<gyrocal_mcap::RawMessage> = None;
    for m in rec
        .messages(&MessageFilter::all().topic(topic).start(start).end(end))
        .map_err(|e| e.to_string())?
    {
        let m = m.map_err(|e| e.to_string())?;
        let d = (i128::from(m.log_time) - t_ns).abs();
        if best
            .as_ref()
            .is_none_or(|b| d < (i128::from(b.log_time) - t_ns).abs())
        {
            best = Some(m);
        }
    }
    Ok(best)
}

fn read_spots(rec: &Recording, t_ns: i128, start: u64, end: u64) -> Result<FrameSpots, String> {
    let Some(m) = nearest(rec, SPOTS_TOPIC, t_ns, start, end)? else {
        return Ok(FrameSpots {
            t_ns,
            ..FrameSpots::default()
        });
    };
    let bad = |what: &str| {
        format!(
            "{}: {SPOTS_TOPIC} message {} (log time {} ns): {what}",
            rec.path().display(),
            m.index,
            m.log_time
        )
    };
    let v = Spots::decode_message(&m.data).map_err(|e| bad(&e))?;
    let spots = v
        .spots
        .iter()
        .map(|s| FrameSpot {
            name: s.name.clone(),
            screen: u8::try_from(s.screen).unwrap_or(0),
            position_mm: [s.x_mm, s.y_mm, s.z_mm],
        })
        .collect();
    let blobs = v
        .cameras
        .iter()
        .map(|c| {
            (
                c.camera.clone(),
                c.blobs.iter().map(|b| [b.u_px, b.v_px]).collect(),
            )
        })
        .collect();
    Ok(FrameSpots {
        t_ns: i128::from(m.log_time),
        spots,
        blobs,
    })
}

fn read_image(
    rec: &Recording,
    topic: &str,
    t_ns: i128,
    start: u64,
    end: u64,
) -> Result<FrameImage, String> {
    let m = nearest(rec, topic, t_ns, start, end)?.ok_or_else(|| {
        format!(
            "{}: no image on {topic} within {:.1} ms of this time",
            rec.path().display(),
            (end - start) as f64 * 0.5e-6
        )
    })?;
    let grey = decode_grey(&m, &DecodeLimits::default()).map_err(|e| e.to_string())?;
    let (w, h) = (grey.width() as usize, grey.height() as usize);
    let depth = grey.bit_depth();
    // 16-bit images are stretched to their brightest pixel: a 12-bit camera's spots would
    // otherwise show at a sixteenth of full scale.
    let (out, max_value) = match &grey {
        GreyImage::Mono8 { pixels, .. } => (
            pixels.clone(),
            u16::from(pixels.iter().copied().max().unwrap_or(0)),
        ),
        GreyImage::Mono16 { pixels, .. } => {
            let max = pixels.iter().copied().max().unwrap_or(0);
            let scale = 255.0 / f32::from(max.max(1));
            (
                pixels
                    .iter()
                    .map(|&v| (f32::from(v) * scale) as u8)
                    .collect(),
                max,
            )
        }
    };
    Ok(FrameImage {
        topic: topic.to_owned(),
        t_ns: i128::from(m.log_time),
        size: [w, h],
        grey: out,
        max_value,
        bit_depth: depth,
    })
}
