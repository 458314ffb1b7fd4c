//! Per-topic statistics of a recording, computed in one pass with bounded memory.
//!
//! Log times are fed per topic in (nearly) log-time order. A time earlier than the latest seen
//! is counted as out of order and does not make a gap. The median period is the median of the
//! first [`MEDIAN_WINDOW`] intervals (all of them for shorter topics); gaps longer than twice
//! that median are counted over the whole topic.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use crate::decode::Decodable;
use crate::reader::{Access, ChannelInfo};

/// Number of intervals whose median is the nominal period of a topic.
pub const MEDIAN_WINDOW: usize = 65_536;

/// Accumulates the log times of one topic.
#[derive(Debug, Default, Clone)]
pub(crate) struct TopicAccumulator {
    count: u64,
    min: Option<u64>,
    max: u64,
    largest_gap: Option<u64>,
    out_of_order: u64,
    window: Vec<u64>,
    median: Option<u64>,
    long_gaps: u64,
}

impl TopicAccumulator {
    pub(crate) fn count(&self) -> u64 {
        self.count
    }

    pub(crate) fn push(&mut self, t: u64) {
        self.count += 1;
        let Some(min) = self.min else {
            self.min = Some(t);
            self.max = t;
            return;
        };
        if t < self.max {
            self.out_of_order += 1;
            self.min = Some(min.min(t));
            return;
        }
        let gap = t - self.max;
        self.max = t;
        self.largest_gap = Some(self.largest_gap.map_or(gap, |g| g.max(gap)));
        match self.median {
            Some(m) => {
                if gap > m.saturating_mul(2) {
                    self.long_gaps += 1;
                }
            }
            None => {
                self.window.push(gap);
                if self.window.len() >= MEDIAN_WINDOW {
                    self.settle_median();
                }
            }
        }
    }

    fn settle_median(&mut self) {
        if self.median.is_some() || self.window.is_empty() {
            return;
        }
        let mut w = std::mem::take(&mut self.window);
        w.sort_unstable();
        let n = w.len();
        let m = if n % 2 == 1 {
            w[n / 2]
        } else {
            w[n / 2 - 1] / 2 + w[n / 2] / 2 + (w[n / 2 - 1] % 2 + w[n / 2] % 2) / 2
        };
        self.median = Some(m);
        self.long_gaps += w.iter().filter(|&&g| g > m.saturating_mul(2)).count() as u64;
    }
}

/// Statistics of one channel.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TopicSummary {
    /// Channel id.
    pub channel_id: u16,
    /// Topic.
    pub topic: String,
    /// Schema name (`""` without schema).
    pub schema_name: String,
    /// Schema encoding (`""` without schema).
    pub schema_encoding: String,
    /// Message encoding.
    pub message_encoding: String,
    /// Messages on the channel.
    pub message_count: u64,
    /// Earliest log time (ns).
    pub first_log_time: Option<u64>,
    /// Latest log time (ns).
    pub last_log_time: Option<u64>,
    /// `(count - 1) / (last - first)` in Hz, when at least two messages span a positive time.
    pub mean_rate_hz: Option<f64>,
    /// Largest interval between consecutive messages (ns).
    pub largest_gap_ns: Option<u64>,
    /// Median interval (ns), over the first [`MEDIAN_WINDOW`] intervals.
    pub median_period_ns: Option<u64>,
    /// Intervals longer than twice the median period.
    pub gaps_over_twice_median: u64,
    /// Messages whose log time is earlier than one before them.
    pub out_of_order: u64,
    /// What the topic decodes to (`None` when it does not decode).
    pub decodable: Option<Decodable>,
    /// Why the topic does not decode (`None` when it does).
    pub not_decodable: Option<String>,
    /// The channel.
    #[serde(skip)]
    pub channel: Arc<ChannelInfo>,
}

impl TopicSummary {
    pub(crate) fn new(channel: Arc<ChannelInfo>, mut a: TopicAccumulator) -> Self {
        a.settle_median();
        let (first, last) = match a.min {
            Some(min) => (Some(min), Some(a.max)),
            None => (None, None),
        };
        let mean_rate_hz = match (first, last) {
            (Some(f), Some(l)) if a.count >= 2 && l > f => {
                Some((a.count - 1) as f64 / ((l - f) as f64 * 1e-9))
            }
            _ => None,
        };
        TopicSummary {
            channel_id: channel.id,
            topic: channel.topic.clone(),
            schema_name: channel.schema_name().to_owned(),
            schema_encoding: channel.schema_encoding().to_owned(),
            message_encoding: channel.message_encoding.clone(),
            message_count: a.count,
            first_log_time: first,
            last_log_time: last,
            mean_rate_hz,
            largest_gap_ns: a.largest_gap,
            median_period_ns: a.median,
            gaps_over_twice_median: a.long_gaps,
            out_of_order: a.out_of_order,
            decodable: channel.decodable().ok(),
            not_decodable: channel.decodable().err().map(|e| e.to_string()),
            channel,
        }
    }
}

/// Chunks of one compression.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct CompressionSummary {
    /// Number of chunks.
    pub chunks: u64,
    /// Their compressed size (bytes).
    pub compressed_bytes: u64,
    /// Their uncompressed size (bytes).
    pub uncompressed_bytes: u64,
}

impl CompressionSummary {
    pub(crate) fn add(&mut self, compressed: u64, uncompressed: u64) {
        self.chunks += 1;
        self.compressed_bytes = self.compressed_bytes.saturating_add(compressed);
        self.uncompressed_bytes = self.uncompressed_bytes.saturating_add(uncompressed);
    }
}

/// Summary of a recording.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecordingSummary {
    /// The file.
    pub path: PathBuf,
    /// Header profile.
    pub profile: String,
    /// Header library.
    pub library: String,
    /// How messages are reached.
    pub access: Access,
    /// Whether the summary has a Statistics record.
    pub has_statistics: bool,
    /// Attachments in the file.
    pub attachments: u64,
    /// Metadata records in the file.
    pub metadata: u64,
    /// Messages in the file.
    pub message_count: u64,
    /// Earliest log time (ns).
    pub start_time: Option<u64>,
    /// Latest log time (ns).
    pub end_time: Option<u64>,
    /// One entry per channel, sorted by topic.
    pub topics: Vec<TopicSummary>,
    /// Chunks by compression (`""` is uncompressed).
    pub compression: BTreeMap<String, CompressionSummary>,
    /// Remarks about inconsistencies found.
    pub notes: Vec<String>,
}

impl RecordingSummary {
    pub(crate) fn new(
        path: PathBuf,
        profile: String,
        library: String,
        access: Access,
        has_statistics: bool,
        attachments: u64,
        metadata: u64,
        topics: Vec<TopicSummary>,
        compression: BTreeMap<String, CompressionSummary>,
        notes: Vec<String>,
    ) -> Self {
        let message_count = topics.iter().map(|t| t.message_count).sum();
        let start_time = topics.iter().filter_map(|t| t.first_log_time).min();
        let end_time = topics.iter().filter_map(|t| t.last_log_time).max();
        RecordingSummary {
            path,
            profile,
            library,
            access,
            has_statistics,
            attachments,
            metadata,
            message_count,
            start_time,
            end_time,
            topics,
            compression,
            notes,
        }
    }

    /// The entry of `topic` (the first, if several channels share it).
    pub fn topic(&self, topic: &str) -> Option<&TopicSummary> {
        self.topics.iter().find(|t| t.topic == topic)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_median_and_disorder() {
        let mut a = TopicAccumulator::default();
        // 10 ms period, one dropped sample (20 ms), one 50 ms gap, one out-of-order time.
        for t in [0u64, 10, 20, 30, 50, 60, 110, 105, 120] {
            a.push(t * 1_000_000);
        }
        assert_eq!(a.count(), 9);
        a.settle_median();
        assert_eq!(a.median, Some(10_000_000));
        assert_eq!(a.largest_gap, Some(50_000_000));
        assert_eq!(a.out_of_order, 1);
        // 20 ms is not more than twice 10 ms; 50 ms is.
        assert_eq!(a.long_gaps, 1);
        assert_eq!((a.min, a.max), (Some(0), 120_000_000));
    }

    #[test]
    fn long_topics_stream_after_the_window() {
        let mut a = TopicAccumulator::default();
        let mut t = 0u64;
        for i in 0..(MEDIAN_WINDOW as u64 + 10) {
            t += if i % 1000 == 999 { 30 } else { 10 };
            a.push(t);
        }
        assert!(a.window.is_empty());
        assert_eq!(a.median, Some(10));
        assert_eq!(a.long_gaps, (MEDIAN_WINDOW as u64 + 10) / 1000);
    }
}
