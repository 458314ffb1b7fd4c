//! `gyrocal inspect`: what a recording holds.

use std::path::PathBuf;

use anyhow::{Result, anyhow, bail};
use gyrocal_mcap::{
    Access, DecodeLimits, Decoded, MessageFilter, RawMessage, Recording, RecordingSummary,
    TopicSummary, decode,
};
use serde_json::{Value, json};

/// Options of `inspect`.
#[derive(Debug, clap::Args)]
#[command(mut_arg("json", |a| a.help("Print the summary as JSON instead of text")))]
pub struct Args {
    /// The MCAP recording.
    pub file: PathBuf,
    #[command(flatten)]
    pub print: crate::flags::Json,
    /// Also decode the first N messages of each decodable topic (images: size and encoding;
    /// IMU: angular velocity), reporting decode errors per message.
    #[arg(long, value_name = "N")]
    pub decode: Option<usize>,
    /// A message that does not decode: `report` it and go on, or `stop` with its error (exit
    /// status 1).
    #[arg(long, default_value = "report", value_parser = ["report", "stop"])]
    pub on_error: String,
}

/// Runs `inspect`.
pub fn run(args: &Args) -> Result<()> {
    // The recording errors already include their causes and name the file: report them as
    // they are (`{:#}` of a chained error would repeat the cause).
    let rec = Recording::open(&args.file).map_err(|e| anyhow!("{e}"))?;
    let summary = rec.summary().map_err(|e| anyhow!("{e}"))?;
    let decoded = match args.decode {
        Some(n) if n > 0 => Some(decode_first(&rec, &summary, n)),
        _ => None,
    };
    if args.on_error == "stop"
        && let Some(d) = &decoded
    {
        for td in d {
            // The decoder's errors name the file, the topic and the message.
            if let Some((_, _, Err(e))) = td.messages.iter().find(|m| m.2.is_err()) {
                bail!("{e}");
            }
            if let Some(e) = &td.read_error {
                bail!("{}: {}: {e}", args.file.display(), td.topic);
            }
        }
    }
    // What reading costs: a sample of each compression's chunks timed on one core.
    let cost = rec
        .decompression_sample(COST_CHUNKS)
        .map_err(|e| anyhow!("{e}"))?;
    if args.print.json {
        let mut v = serde_json::to_value(&summary)?;
        v["reading_cost"] = serde_json::to_value(
            cost.iter()
                .map(|c| {
                    let mut j = serde_json::to_value(c).unwrap_or_default();
                    j["records_bytes_per_s"] = c.rate().into();
                    j
                })
                .collect::<Vec<_>>(),
        )?;
        if let Some(d) = &decoded {
            v["decoded"] = Value::Array(d.iter().map(TopicDecode::to_json).collect());
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_text(&summary);
        print_cost(&summary, &cost);
        if let Some(d) = &decoded {
            print_decoded(d, args.decode.unwrap_or(0));
        }
    }
    Ok(())
}

/// Chunks of each compression timed by `inspect`.
const COST_CHUNKS: usize = 8;

/// One line per compression: the sample's rate and what the whole file's records of that
/// compression would take on one core at it.
fn print_cost(s: &RecordingSummary, cost: &[gyrocal_mcap::DecompressionSample]) {
    for (i, c) in cost.iter().enumerate() {
        let label = if i == 0 { "reading:  " } else { "          " };
        let name = if c.compression.is_empty() {
            "uncompressed"
        } else {
            c.compression.as_str()
        };
        let total = s
            .compression
            .get(&c.compression)
            .map_or(c.records_bytes, |t| t.uncompressed_bytes);
        println!(
            "{label} {name}: {} of {} chunks timed, {} of records at {:.0} MB/s on one core \
             (read, {}checked): the file's {} take {:.2} s on one core",
            c.chunks,
            c.of_chunks,
            bytes(c.records_bytes),
            c.rate() / 1e6,
            if c.compression.is_empty() {
                ""
            } else {
                "decompressed, "
            },
            bytes(total),
            total as f64 / c.rate()
        );
    }
}

fn seconds(ns: u64) -> String {
    format!("{}.{:09}", ns / 1_000_000_000, ns % 1_000_000_000)
}

fn millis(ns: u64) -> String {
    format!("{:.3} ms", ns as f64 * 1e-6)
}

fn bytes(n: u64) -> String {
    if n >= 10 << 20 {
        format!("{:.1} MiB", n as f64 / f64::from(1 << 20))
    } else if n >= 10 << 10 {
        format!("{:.1} KiB", n as f64 / 1024.0)
    } else {
        format!("{n} B")
    }
}

fn decodes_as(t: &TopicSummary) -> String {
    match &t.decodable {
        Some(d) => format!("{} ({:?})", d.message_type.name(), d.wire),
        None => "-".into(),
    }
}

fn print_text(s: &RecordingSummary) {
    println!("file:      {}", s.path.display());
    println!(
        "profile:   {}",
        if s.profile.is_empty() {
            "(none)"
        } else {
            &s.profile
        }
    );
    println!(
        "library:   {}",
        if s.library.is_empty() {
            "(none)"
        } else {
            &s.library
        }
    );
    match &s.access {
        Access::Indexed => println!("access:    indexed (summary, chunk and message indexes)"),
        Access::Linear { reason } => println!("access:    linear scan: {reason}"),
    }
    if !s.has_statistics {
        println!("           (no Statistics record)");
    }
    let span = match (s.start_time, s.end_time) {
        (Some(a), Some(b)) => {
            format!(
                "{} .. {} s log time ({:.3} s)",
                seconds(a),
                seconds(b),
                (b - a) as f64 * 1e-9
            )
        }
        _ => "no messages".into(),
    };
    println!(
        "messages:  {} on {} channels, {span}",
        s.message_count,
        s.topics.len()
    );
    if s.compression.is_empty() {
        println!("chunks:    none");
    }
    for (i, (name, c)) in s.compression.iter().enumerate() {
        let label = if i == 0 { "chunks:   " } else { "          " };
        let name = if name.is_empty() {
            "uncompressed"
        } else {
            name.as_str()
        };
        println!(
            "{label} {name}: {} chunk{}, {} stored for {} of records",
            c.chunks,
            if c.chunks == 1 { "" } else { "s" },
            bytes(c.compressed_bytes),
            bytes(c.uncompressed_bytes)
        );
    }
    if s.attachments > 0 || s.metadata > 0 {
        println!(
            "other:     {} attachments, {} metadata records",
            s.attachments, s.metadata
        );
    }
    for n in &s.notes {
        println!("note:      {n}");
    }
    println!();
    let header = [
        "topic",
        "schema",
        "schema enc",
        "msg enc",
        "count",
        "rate Hz",
        "median period",
        "largest gap",
        ">2x median",
        "decodes as",
    ];
    let rows: Vec<[String; 10]> = s
        .topics
        .iter()
        .map(|t| {
            [
                t.topic.clone(),
                if t.schema_name.is_empty() {
                    "(none)".into()
                } else {
                    t.schema_name.clone()
                },
                t.schema_encoding.clone(),
                t.message_encoding.clone(),
                t.message_count.to_string(),
                t.mean_rate_hz.map_or("-".into(), |r| format!("{r:.3}")),
                t.median_period_ns.map_or("-".into(), millis),
                t.largest_gap_ns.map_or("-".into(), millis),
                if t.message_count < 3 {
                    "-".into()
                } else {
                    t.gaps_over_twice_median.to_string()
                },
                decodes_as(t),
            ]
        })
        .collect();
    let mut widths = header.map(str::len);
    for r in &rows {
        for (w, c) in widths.iter_mut().zip(r) {
            *w = (*w).max(c.chars().count());
        }
    }
    let line = |cells: Vec<&str>| {
        let mut out = String::new();
        for (i, (c, w)) in cells.iter().zip(widths).enumerate() {
            // Numbers right-aligned.
            if (4..9).contains(&i) {
                out.push_str(&format!("{c:>w$}  "));
            } else {
                out.push_str(&format!("{c:<w$}  "));
            }
        }
        out.trim_end().to_owned()
    };
    println!("{}", line(header.to_vec()));
    for r in &rows {
        println!("{}", line(r.iter().map(String::as_str).collect()));
    }
    let disorder: u64 = s.topics.iter().map(|t| t.out_of_order).sum();
    if disorder > 0 {
        println!("\n{disorder} messages have a log time earlier than one before them");
    }
}

/// Results of decoding the first messages of one topic.
struct TopicDecode {
    topic: String,
    /// `(index, log time, description or error)`.
    messages: Vec<(u64, u64, Result<String, String>)>,
    /// An error that stopped reading the topic.
    read_error: Option<String>,
}

impl TopicDecode {
    fn to_json(&self) -> Value {
        json!({
            "topic": self.topic,
            "messages": self.messages.iter().map(|(i, t, r)| match r {
                Ok(d) => json!({ "index": i, "log_time": t, "decoded": d }),
                Err(e) => json!({ "index": i, "log_time": t, "error": e }),
            }).collect::<Vec<_>>(),
            "read_error": self.read_error,
        })
    }
}

fn describe(msg: &RawMessage) -> Result<String, String> {
    let limits = DecodeLimits::default();
    let d = decode(msg).map_err(|e| e.to_string())?;
    Ok(match d {
        Decoded::Image(img) => {
            let grey = match img.to_grey() {
                Ok(g) => format!("grey {}-bit", g.bit_depth()),
                Err(e) => format!("not usable: {e}"),
            };
            format!(
                "Image {}x{} {} step {}, {} bytes ({grey})",
                img.width,
                img.height,
                img.encoding,
                img.step,
                img.data.len()
            )
        }
        Decoded::CompressedImage(c) => {
            let head = format!("CompressedImage {} {} bytes", c.format, c.data.len());
            match c.to_grey(&limits) {
                Ok(g) => format!(
                    "{head}: {}x{} grey {}-bit",
                    g.width(),
                    g.height(),
                    g.bit_depth()
                ),
                // A payload that does not decode is an error of this message.
                Err(e) => {
                    return Err(format!(
                        "{}: topic {}, message {} (log time {} ns): {head}: {e}",
                        msg.file.display(),
                        msg.topic(),
                        msg.index,
                        msg.log_time
                    ));
                }
            }
        }
        Decoded::Imu(imu) => {
            let w = imu.angular_velocity;
            let a = imu.linear_acceleration;
            format!(
                "Imu angular velocity ({}, {}, {}) rad/s, linear acceleration ({}, {}, {}) m/s^2, \
                 stamp {}.{:09}",
                w.x, w.y, w.z, a.x, a.y, a.z, imu.header.stamp.sec, imu.header.stamp.nanosec
            )
        }
        Decoded::CameraInfo(ci) => format!(
            "CameraInfo {}x{} {}, fx {} fy {} cx {} cy {}",
            ci.width, ci.height, ci.distortion_model, ci.k[0], ci.k[4], ci.k[2], ci.k[5]
        ),
    })
}

/// Decodes the first `n` messages of every decodable topic in one pass over the file (each
/// chunk read and decompressed once, whatever the number of topics), stopping as soon as every
/// topic has its `n`.
fn decode_first(rec: &Recording, s: &RecordingSummary, n: usize) -> Vec<TopicDecode> {
    let topics: Vec<&TopicSummary> = s
        .topics
        .iter()
        .filter(|t| t.decodable.is_some() && t.message_count > 0)
        .collect();
    let mut out: Vec<TopicDecode> = topics
        .iter()
        .map(|t| TopicDecode {
            topic: t.topic.clone(),
            messages: Vec::new(),
            read_error: None,
        })
        .collect();
    if topics.is_empty() {
        return out;
    }
    // Several channels may share a topic: each entry keeps to its own channel.
    let slot: std::collections::HashMap<u16, usize> = topics
        .iter()
        .enumerate()
        .map(|(i, t)| (t.channel_id, i))
        .collect();
    let filter = MessageFilter::all().topics(topics.iter().map(|t| t.topic.clone()));
    let mut unfinished = out.len();
    match rec.messages(&filter) {
        Err(e) => {
            for td in &mut out {
                td.read_error = Some(e.to_string());
            }
        }
        Ok(it) => {
            for m in it {
                match m {
                    Ok(m) => {
                        let Some(&i) = slot.get(&m.channel.id) else {
                            continue;
                        };
                        let td = &mut out[i];
                        if td.messages.len() < n {
                            td.messages.push((m.index, m.log_time, describe(&m)));
                            if td.messages.len() == n {
                                unfinished -= 1;
                                if unfinished == 0 {
                                    break;
                                }
                            }
                        }
                    }
                    Err(e) => {
                        // Reading stopped: for every topic that still wanted messages.
                        for (td, t) in out.iter_mut().zip(&topics) {
                            if td.messages.len() < n && (td.messages.len() as u64) < t.message_count
                            {
                                td.read_error = Some(e.to_string());
                            }
                        }
                        break;
                    }
                }
            }
        }
    }
    out
}

fn print_decoded(d: &[TopicDecode], n: usize) {
    println!("\nfirst {n} messages of each decodable topic:");
    if d.is_empty() {
        println!("  (no topic with messages decodes)");
    }
    let mut errors = 0;
    for td in d {
        println!("  {}", td.topic);
        for (i, t, r) in &td.messages {
            match r {
                Ok(s) => println!("    #{i} at {} s: {s}", seconds(*t)),
                Err(e) => {
                    errors += 1;
                    println!("    #{i} at {} s: error: {e}", seconds(*t));
                }
            }
        }
        if let Some(e) = &td.read_error {
            errors += 1;
            println!("    reading stopped: {e}");
        }
    }
    if errors > 0 {
        println!("{errors} messages could not be decoded");
    }
}
