//! The Rust side of the comparisons with other tools (`bench/compare`, `docs/benchmarks.md`):
//! reading recordings, spot detection on exported images, the memory read bandwidth that
//! bounds a one-pass detector, and the codecs alone on a recording's chunks (the floor of
//! reading a compressed recording). Built and driven by `bench/compare/run.sh`; each subcommand
//! prints one JSON object on stdout. Run by hand with
//!
//! ```text
//! cargo bench -p gyrocal-io --bench peers -- read REC.mcap [--topic T]... [--repeat N]
//! cargo bench -p gyrocal-io --bench peers -- export-images RIG.toml REC.mcap CAMERA N OUT.npy
//! cargo bench -p gyrocal-io --bench peers -- detect STACK.npy [--gain E_PER_DN] [--repeat N]
//! cargo bench -p gyrocal-io --bench peers -- bandwidth [--mib 256] [--repeat N]
//! cargo bench -p gyrocal-io --bench peers -- decompress REC.mcap [--threads N] [--repeat N]
//! ```
//!
//! Every timing is the best of `--repeat` runs (default 3): on a shared machine the fastest run
//! is the one least disturbed by other work, and the Python side of each comparison does the
//! same.

use std::collections::BTreeMap;
use std::hint::black_box;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use gyrocal_core::spot::{
    Background, CentroidMethod, DetectOptions, ImageView, Run, Spot, Threshold, detect_spots,
};
use gyrocal_io::files::rig::Rig;
use gyrocal_mcap::{
    ChunkDecompressor, DecodeLimits, Decoded, GreyImage, MessageFilter, Recording, decode,
    decode_grey,
};
use serde_json::json;

type Fallible<T> = Result<T, String>;

fn main() -> ExitCode {
    // `cargo bench` passes `--bench`; `cargo test --benches` runs the target with no argument.
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let Some((command, rest)) = args.split_first() else {
        eprintln!("{USAGE}");
        return ExitCode::SUCCESS;
    };
    let result = match command.as_str() {
        "read" => read(rest),
        "export-images" => export_images(rest),
        "detect" => detect(rest),
        "bandwidth" => bandwidth(rest),
        "decompress" => decompress(rest),
        other => Err(format!("unknown subcommand `{other}`\n{USAGE}")),
    };
    match result {
        Ok(value) => {
            println!("{value}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("peers: {e}");
            ExitCode::FAILURE
        }
    }
}

const USAGE: &str = "usage: peers read REC.mcap [--topic T]... [--repeat N]
       peers export-images RIG.toml REC.mcap CAMERA_ID N OUT.npy
       peers detect STACK.npy [--gain E_PER_DN] [--repeat N]
       peers bandwidth [--mib M] [--repeat N]
       peers decompress REC.mcap [--threads N] [--repeat N]
(driven by bench/compare/run.sh; each prints one JSON object)";

/// Positional arguments and `--name value` options.
struct Args {
    positional: Vec<String>,
    options: BTreeMap<String, Vec<String>>,
}

fn parse(args: &[String], known: &[&str]) -> Fallible<Args> {
    let mut out = Args {
        positional: Vec::new(),
        options: BTreeMap::new(),
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if let Some(name) = a.strip_prefix("--") {
            if !known.contains(&name) {
                return Err(format!("unknown option `{a}`\n{USAGE}"));
            }
            let value = it
                .next()
                .ok_or_else(|| format!("option `{a}` needs a value"))?;
            out.options
                .entry(name.to_owned())
                .or_default()
                .push(value.clone());
        } else {
            out.positional.push(a.clone());
        }
    }
    Ok(out)
}

impl Args {
    fn number<T: std::str::FromStr>(&self, name: &str, default: T) -> Fallible<T> {
        match self.options.get(name).and_then(|v| v.last()) {
            None => Ok(default),
            Some(s) => s
                .parse()
                .map_err(|_| format!("option `--{name}`: `{s}` is not a valid number")),
        }
    }

    fn exactly(&self, n: usize, what: &str) -> Fallible<&[String]> {
        if self.positional.len() == n {
            Ok(&self.positional)
        } else {
            Err(format!(
                "expected {n} arguments ({what}), got {}\n{USAGE}",
                self.positional.len()
            ))
        }
    }
}

/// Best (smallest) duration in seconds of `repeat` runs of `f`, and the last run's result.
fn best_of<T>(repeat: usize, mut f: impl FnMut() -> Fallible<T>) -> Fallible<(f64, T)> {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..repeat.max(1) {
        let t0 = Instant::now();
        let value = f()?;
        best = best.min(t0.elapsed().as_secs_f64());
        last = Some(value);
    }
    Ok((best, last.expect("at least one run")))
}

/// Opens the recording and decodes every message of the chosen topics (all when none), as
/// the Python `mcap` reader with `mcap-ros2-support` does on the other side.
fn read(args: &[String]) -> Fallible<serde_json::Value> {
    let a = parse(args, &["topic", "repeat"])?;
    let path = PathBuf::from(&a.exactly(1, "the recording")?[0]);
    let topics = a.options.get("topic").cloned().unwrap_or_default();
    let repeat = a.number("repeat", 3)?;
    let (seconds, (counts, bytes)) = best_of(repeat, || {
        let rec = Recording::open(&path).map_err(|e| e.to_string())?;
        let filter = if topics.is_empty() {
            MessageFilter::all()
        } else {
            MessageFilter::all().topics(topics.iter().cloned())
        };
        let mut counts: BTreeMap<&'static str, u64> = BTreeMap::new();
        let mut bytes = 0u64;
        for msg in rec.messages(&filter).map_err(|e| e.to_string())? {
            let msg = msg.map_err(|e| e.to_string())?;
            bytes += msg.data.len() as u64;
            let kind = match decode(&msg).map_err(|e| e.to_string())? {
                Decoded::Image(img) => {
                    black_box(&img.data);
                    "Image"
                }
                Decoded::CompressedImage(img) => {
                    black_box(&img.data);
                    "CompressedImage"
                }
                Decoded::Imu(imu) => {
                    black_box(&imu);
                    "Imu"
                }
                Decoded::CameraInfo(info) => {
                    black_box(&info);
                    "CameraInfo"
                }
            };
            *counts.entry(kind).or_default() += 1;
        }
        Ok((counts, bytes))
    })?;
    let messages: u64 = counts.values().sum();
    if messages == 0 {
        return Err(format!(
            "{}: no decodable message on {topics:?}",
            path.display()
        ));
    }
    Ok(json!({
        "file": path.display().to_string(),
        "topics": topics,
        "messages": messages,
        "by_type": counts,
        "payload_bytes": bytes,
        "seconds": seconds,
        "us_per_message": seconds * 1e6 / messages as f64,
    }))
}

/// Writes the first `N` images of one camera of a recording as an `(N, height, width)` `.npy`
/// stack (uint8 or little-endian uint16), so that OpenCV and the detector read the same pixels.
fn export_images(args: &[String]) -> Fallible<serde_json::Value> {
    let a = parse(args, &[])?;
    let p = a.exactly(5, "rig, recording, camera id, count, output")?;
    let (rig_path, rec_path, camera, out) = (Path::new(&p[0]), &p[1], &p[2], Path::new(&p[4]));
    let n: usize = p[3]
        .parse()
        .map_err(|_| format!("image count `{}` is not a number", p[3]))?;
    let rig = Rig::read(rig_path).map_err(|e| e.to_string())?;
    let cam = rig
        .cameras
        .iter()
        .find(|c| &c.id == camera)
        .ok_or_else(|| format!("{}: no camera `{camera}`", rig_path.display()))?;
    let rec = Recording::open(rec_path).map_err(|e| e.to_string())?;
    let filter = MessageFilter::all().topic(cam.topic.clone());
    let mut images = Vec::new();
    for msg in rec.messages(&filter).map_err(|e| e.to_string())? {
        if images.len() == n {
            break;
        }
        let msg = msg.map_err(|e| e.to_string())?;
        images.push(decode_grey(&msg, &DecodeLimits::default()).map_err(|e| e.to_string())?);
    }
    let Some(first) = images.first() else {
        return Err(format!("{rec_path}: no image on topic `{}`", cam.topic));
    };
    let (w, h, bits) = (first.width(), first.height(), first.bit_depth());
    if let Some(i) = images
        .iter()
        .position(|g| (g.width(), g.height(), g.bit_depth()) != (w, h, bits))
    {
        return Err(format!(
            "{rec_path}: image {i} of `{}` differs in size or depth from the first",
            cam.topic
        ));
    }
    let descr = if bits == 8 { "|u1" } else { "<u2" };
    let file = std::fs::File::create(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut wr = BufWriter::new(file);
    let shape = [images.len(), h as usize, w as usize];
    write_npy_header(&mut wr, descr, &shape).map_err(|e| format!("{}: {e}", out.display()))?;
    for g in &images {
        let result = match g {
            GreyImage::Mono8 { pixels, .. } => wr.write_all(pixels),
            GreyImage::Mono16 { pixels, .. } => {
                let bytes: Vec<u8> = pixels.iter().flat_map(|v| v.to_le_bytes()).collect();
                wr.write_all(&bytes)
            }
        };
        result.map_err(|e| format!("{}: {e}", out.display()))?;
    }
    wr.flush().map_err(|e| format!("{}: {e}", out.display()))?;
    Ok(json!({
        "file": out.display().to_string(),
        "images": images.len(),
        "width": w,
        "height": h,
        "bit_depth": bits,
        "gain_e_per_dn": cam.gain_e_per_dn,
    }))
}

/// NumPy format 1.0: magic, version, header length, then a dict padded to 64 bytes.
fn write_npy_header(w: &mut impl Write, descr: &str, shape: &[usize]) -> std::io::Result<()> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let mut header = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': ({}), }}",
        dims.join(", ")
    );
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    w.write_all(b"\x93NUMPY\x01\x00")?;
    w.write_all(&(header.len() as u16).to_le_bytes())?;
    w.write_all(header.as_bytes())
}

/// A stack of images read from a `.npy` file written by [`export_images`] (or NumPy).
struct Stack {
    shape: [usize; 3],
    u8: Option<Vec<u8>>,
    u16: Option<Vec<u16>>,
}

fn read_npy(path: &Path) -> Fallible<Stack> {
    let bad = |what: &str| format!("{}: {what}", path.display());
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| bad(&e.to_string()))?;
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("not a .npy file"));
    }
    let (header_len, start) = match bytes[6] {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(&format!("unsupported .npy version {v}"))),
    };
    let header = bytes
        .get(start..start + header_len)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad("truncated or non-text header"))?;
    if header.contains("'fortran_order': True") {
        return Err(bad("Fortran-order arrays are not supported"));
    }
    let shape_text = header
        .split("'shape': (")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad("header has no shape"))?;
    let dims: Vec<usize> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| bad(&format!("bad dimension `{s}`"))))
        .collect::<Fallible<_>>()?;
    let [n, h, w] = dims[..] else {
        return Err(bad(&format!(
            "expected 3 dimensions (N, H, W), got {dims:?}"
        )));
    };
    let data = &bytes[start + header_len..];
    let count = n * h * w;
    if header.contains("'|u1'") || header.contains("'<u1'") {
        let pixels = data
            .get(..count)
            .ok_or_else(|| bad("data shorter than its shape"))?;
        Ok(Stack {
            shape: [n, h, w],
            u8: Some(pixels.to_vec()),
            u16: None,
        })
    } else if header.contains("'<u2'") {
        let raw = data
            .get(..2 * count)
            .ok_or_else(|| bad("data shorter than its shape"))?;
        let pixels = raw
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect();
        Ok(Stack {
            shape: [n, h, w],
            u8: None,
            u16: Some(pixels),
        })
    } else {
        Err(bad(
            "only uint8 and little-endian uint16 stacks are supported",
        ))
    }
}

/// Detects the spots of every image of a stack, one image after another on one core, with the
/// pipeline's options (background estimate, Gaussian fit, the rig's gain) and with the
/// cheapest path (fixed background, moments), which does the work of the OpenCV chain.
fn detect(args: &[String]) -> Fallible<serde_json::Value> {
    let a = parse(args, &["gain", "repeat", "level", "noise"])?;
    let path = PathBuf::from(&a.exactly(1, "the .npy stack")?[0]);
    let repeat = a.number("repeat", 3)?;
    let gain: f64 = a.number("gain", f64::NAN)?;
    let stack = read_npy(&path)?;
    let [n, h, w] = stack.shape;
    let bpp = if stack.u8.is_some() { 1 } else { 2 };
    let view = |i: usize| -> Fallible<ImageView<'_>> {
        let r = match (&stack.u8, &stack.u16) {
            (Some(p), _) => ImageView::new_u8(&p[i * w * h..(i + 1) * w * h], w, h, w),
            (_, Some(p)) => ImageView::new_u16(&p[i * w * h..(i + 1) * w * h], w, h, w),
            _ => unreachable!("a stack holds one of the two"),
        };
        r.map_err(|e| format!("{}: image {i}: {e}", path.display()))
    };
    let pipeline = DetectOptions {
        gain_e_per_dn: gain.is_finite().then_some(gain),
        ..DetectOptions::default()
    };
    // The level and noise of the fixed background: the estimate the default options make of
    // the first image, as a caller with a calibrated camera would give them.
    let level: f64 = a.number("level", f64::NAN)?;
    let noise: f64 = a.number("noise", f64::NAN)?;
    let mut runs = vec![Run::EMPTY; 1 << 16];
    let mut spots = vec![Spot::EMPTY; 64];
    let (level, noise) = if level.is_finite() && noise.is_finite() {
        (level, noise)
    } else {
        let d = detect_spots(&view(0)?, &pipeline, &mut runs, &mut spots, &mut [])
            .map_err(|e| format!("{}: image 0: {e}", path.display()))?;
        let first = spots[..d.spots_written].first().ok_or_else(|| {
            format!(
                "{}: no spot in image 0 to take the background from",
                path.display()
            )
        })?;
        (first.background, first.noise)
    };
    let cheapest = DetectOptions {
        background: Background::Fixed {
            level_dn: level,
            noise_dn: noise,
        },
        threshold: Threshold::default(),
        centroid: CentroidMethod::Moments,
        ..pipeline
    };
    let mut results = serde_json::Map::new();
    for (name, options) in [("pipeline", pipeline), ("fixed_moments", cheapest)] {
        let (seconds, (found, centroids)) = best_of(repeat, || {
            let mut found = 0usize;
            let mut centroids = Vec::with_capacity(n);
            for i in 0..n {
                let d = detect_spots(&view(i)?, &options, &mut runs, &mut spots, &mut [])
                    .map_err(|e| format!("{}: image {i}: {e}", path.display()))?;
                found += d.spots_found;
                centroids.push(
                    spots[..d.spots_written]
                        .iter()
                        .map(|s| [s.centroid.x, s.centroid.y])
                        .collect::<Vec<_>>(),
                );
            }
            Ok((found, centroids))
        })?;
        let bytes = (n * w * h * bpp) as f64;
        results.insert(
            name.into(),
            json!({
                "seconds": seconds,
                "ms_per_image": seconds * 1e3 / n as f64,
                "gb_per_s": bytes / seconds / 1e9,
                "spots": found,
                "centroids": centroids,
            }),
        );
    }
    Ok(json!({
        "file": path.display().to_string(),
        "images": n,
        "width": w,
        "height": h,
        "bytes_per_pixel": bpp,
        "background": {"level": level, "noise": noise},
        "results": results,
    }))
}

/// Single-core memory read bandwidth: the sum of a buffer much larger than the caches, with
/// eight independent accumulators so that the loop is bound by memory, not by the adds.
fn bandwidth(args: &[String]) -> Fallible<serde_json::Value> {
    let a = parse(args, &["mib", "repeat"])?;
    a.exactly(0, "none")?;
    let mib: usize = a.number("mib", 256)?;
    let repeat = a.number("repeat", 5)?;
    let words = mib << 17;
    let buf: Vec<u64> = (0..words as u64).collect();
    let (seconds, sum) = best_of(repeat, || {
        let mut acc = [0u64; 8];
        for c in black_box(&buf).chunks_exact(8) {
            for k in 0..8 {
                acc[k] = acc[k].wrapping_add(c[k]);
            }
        }
        Ok(acc.iter().fold(0u64, |s, v| s.wrapping_add(*v)))
    })?;
    black_box(sum);
    Ok(json!({
        "mib": mib,
        "seconds": seconds,
        "gb_per_s": (words * 8) as f64 / seconds / 1e9,
    }))
}

/// The floor of reading a compressed recording: every chunk's records decompressed by the codec
/// (libzstd, liblz4) and nothing else, the chunks dealt round-robin to `--threads` threads
/// (default: every core), each decompressing into one buffer it reuses. The compressed bytes
/// are read into memory first and not timed (the file is in the page cache for the pipeline it
/// is compared with, whose reading is timed).
fn decompress(args: &[String]) -> Fallible<serde_json::Value> {
    let a = parse(args, &["threads", "repeat"])?;
    let path = PathBuf::from(&a.exactly(1, "the recording")?[0]);
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let threads: usize = a.number("threads", cores)?;
    let repeat = a.number("repeat", 3)?;
    let rec = Recording::open(&path).map_err(|e| e.to_string())?;
    let mut file = std::fs::File::open(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut chunks = Vec::new();
    for c in rec.chunks() {
        // The records are the last `compressed_size` bytes of the chunk record (whose length
        // counts its opcode and length prefix).
        let end = c.offset + c.length;
        let mut data = vec![0u8; c.compressed_size as usize];
        std::io::Seek::seek(&mut file, std::io::SeekFrom::Start(end - c.compressed_size))
            .and_then(|_| file.read_exact(&mut data))
            .map_err(|e| format!("{}: chunk at {}: {e}", path.display(), c.offset))?;
        chunks.push((c, data));
    }
    let compression: std::collections::BTreeSet<&str> =
        chunks.iter().map(|(c, _)| c.compression.as_str()).collect();
    if chunks.is_empty() || compression.contains("") {
        return Err(format!(
            "{}: needs a recording with compressed chunks (found {compression:?})",
            path.display()
        ));
    }
    let records: u64 = chunks.iter().map(|(c, _)| c.uncompressed_size).sum();
    let (seconds, ()) = best_of(repeat, || {
        std::thread::scope(|s| {
            let workers: Vec<_> = (0..threads.max(1))
                .map(|k| {
                    let chunks = &chunks;
                    s.spawn(move || -> Fallible<()> {
                        let mut codec = ChunkDecompressor::default();
                        let mut out = Vec::new();
                        for (c, data) in chunks.iter().skip(k).step_by(threads.max(1)) {
                            out.resize(c.uncompressed_size as usize, 0);
                            codec
                                .decompress(&c.compression, data, &mut out, false)
                                .map_err(|e| format!("chunk at {}: {e}", c.offset))?;
                            black_box(&out);
                        }
                        Ok(())
                    })
                })
                .collect();
            workers
                .into_iter()
                .try_for_each(|w| w.join().map_err(|_| "a thread panicked".to_owned())?)
        })
    })?;
    Ok(json!({
        "file": path.display().to_string(),
        "compression": compression.into_iter().collect::<Vec<_>>(),
        "chunks": chunks.len(),
        "threads": threads,
        "records_bytes": records,
        "seconds": seconds,
        "gb_per_s": records as f64 / seconds / 1e9,
    }))
}
