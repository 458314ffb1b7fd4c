//! Min/max decimation of long time series for plotting.
//!
//! An hour of a 1 kHz gyro is 3.6 million samples per axis; a plot a thousand pixels wide can
//! show at most two values per pixel column (its lowest and highest). [`Series`] keeps, beside
//! the samples, a pyramid of per-bucket minima and maxima (buckets of 4, 16, 64, ... samples),
//! so that the points for any visible time range are found in time proportional to the plot's
//! width, not to the number of samples in the range. A spike of one sample survives every
//! level, which plain subsampling would drop.

/// Samples per bucket of one pyramid level over the level below.
const FANOUT: usize = 4;

/// A `(min, max)` pair of one bucket; `(NAN, NAN)` for a bucket of NaNs only.
type MinMax = (f32, f32);

/// One channel of a [`Series`]: a value per sample time and its min/max pyramid.
#[derive(Debug, Clone)]
struct Channel {
    values: Vec<f32>,
    /// `levels[k]` holds one pair per `FANOUT^(k+1)` samples.
    levels: Vec<Vec<MinMax>>,
}

fn merge(a: MinMax, b: MinMax) -> MinMax {
    // `f32::min` and `max` ignore a NaN operand, so missing values (NaN) drop out.
    (a.0.min(b.0), a.1.max(b.1))
}

impl Channel {
    fn new(values: Vec<f32>) -> Self {
        let mut levels: Vec<Vec<MinMax>> = Vec::new();
        let mut below: Vec<MinMax> = values
            .chunks(FANOUT)
            .map(|c| {
                c.iter()
                    .fold((f32::NAN, f32::NAN), |m, &v| merge(m, (v, v)))
            })
            .collect();
        while below.len() > 1 {
            let next: Vec<MinMax> = below
                .chunks(FANOUT)
                .map(|c| c.iter().fold((f32::NAN, f32::NAN), |m, &v| merge(m, v)))
                .collect();
            levels.push(below);
            below = next;
        }
        levels.push(below);
        Channel { values, levels }
    }
}

/// Samples at increasing times with one or more value channels (e.g. three gyro axes).
#[derive(Debug, Clone)]
pub struct Series {
    times: Vec<f64>,
    channels: Vec<Channel>,
}

/// What [`Series::decimate`] returns for one channel: points to draw as a line.
pub type Points = Vec<[f64; 2]>;

impl Series {
    /// A series from sample times (s, non-decreasing) and one value vector per channel, each as
    /// long as `times`. NaN values are gaps.
    ///
    /// # Panics
    /// If a channel's length differs from the times' (a programming error of the caller).
    pub fn new(times: Vec<f64>, channels: Vec<Vec<f32>>) -> Self {
        for c in &channels {
            assert_eq!(
                c.len(),
                times.len(),
                "channel length differs from the times'"
            );
        }
        Series {
            channels: channels.into_iter().map(Channel::new).collect(),
            times,
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// Number of channels.
    pub fn channels(&self) -> usize {
        self.channels.len()
    }

    /// The sample times (s).
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Channel `c`'s values.
    pub fn values(&self, c: usize) -> &[f32] {
        &self.channels[c].values
    }

    /// The first and last time, if any.
    pub fn span(&self) -> Option<(f64, f64)> {
        Some((*self.times.first()?, *self.times.last()?))
    }

    /// Index of the last sample at or before `t` (or 0).
    pub fn index_at(&self, t: f64) -> usize {
        self.times.partition_point(|&x| x <= t).saturating_sub(1)
    }

    /// The sample range `[i0, i1)` covering `[t0, t1]`, one sample beyond each end so that the
    /// line reaches the plot's edges.
    fn range(&self, t0: f64, t1: f64) -> (usize, usize) {
        let n = self.times.len();
        let i0 = self.times.partition_point(|&x| x < t0).saturating_sub(1);
        let i1 = (self.times.partition_point(|&x| x <= t1) + 1).min(n);
        (i0, i1.max(i0))
    }

    /// The pyramid level (0 = the samples themselves) whose buckets over `n` samples give at
    /// most `max_points` points (two per bucket), and its bucket size.
    fn level_for(n: usize, max_points: usize) -> (usize, usize) {
        let mut level = 0;
        let mut size = 1;
        while n / size > max_points.max(2) / if level == 0 { 1 } else { 2 } {
            level += 1;
            size *= FANOUT;
        }
        (level, size)
    }

    /// Points of channel `c` over `[t0, t1]`, at most about `max_points` of them: the samples
    /// themselves if few enough, else each bucket's minimum (at the bucket's first time) and
    /// maximum (at its middle time). NaN values are left out.
    pub fn decimate(&self, c: usize, t0: f64, t1: f64, max_points: usize) -> Points {
        let ch = &self.channels[c];
        let (i0, i1) = self.range(t0, t1);
        let (level, size) = Self::level_for(i1 - i0, max_points);
        let mut out = Vec::new();
        if level == 0 {
            for i in i0..i1 {
                let v = ch.values[i];
                if v.is_finite() {
                    out.push([self.times[i], f64::from(v)]);
                }
            }
            return out;
        }
        let buckets = &ch.levels[level - 1];
        for b in i0 / size..i1.div_ceil(size).min(buckets.len()) {
            let (lo, hi) = buckets[b];
            if !lo.is_finite() {
                continue;
            }
            let first = b * size;
            let mid = (first + size / 2).min(self.times.len() - 1);
            out.push([self.times[first], f64::from(lo)]);
            out.push([self.times[mid], f64::from(hi)]);
        }
        out
    }

    /// A band between channels `lower` and `upper` over `[t0, t1]` (e.g. value -+ 1 sigma):
    /// times, the lower channel's minima and the upper channel's maxima per bucket, at most
    /// about `max_points` of each.
    pub fn decimate_band(
        &self,
        lower: usize,
        upper: usize,
        t0: f64,
        t1: f64,
        max_points: usize,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (lo_ch, hi_ch) = (&self.channels[lower], &self.channels[upper]);
        let (i0, i1) = self.range(t0, t1);
        // One point per bucket here (a band has no zig-zag to keep), so twice the buckets.
        let (level, size) = Self::level_for(i1 - i0, max_points * 2);
        let (mut ts, mut lows, mut highs) = (Vec::new(), Vec::new(), Vec::new());
        let mut push = |t: f64, lo: f32, hi: f32| {
            if lo.is_finite() && hi.is_finite() {
                ts.push(t);
                lows.push(f64::from(lo));
                highs.push(f64::from(hi));
            }
        };
        if level == 0 {
            for i in i0..i1 {
                push(self.times[i], lo_ch.values[i], hi_ch.values[i]);
            }
        } else {
            let (lb, hb) = (&lo_ch.levels[level - 1], &hi_ch.levels[level - 1]);
            for b in i0 / size..i1.div_ceil(size).min(lb.len()) {
                let mid = (b * size + size / 2).min(self.times.len() - 1);
                push(self.times[mid], lb[b].0, hb[b].1);
            }
        }
        (ts, lows, highs)
    }

    /// Bytes held (samples and pyramids), for the memory budget.
    pub fn heap_bytes(&self) -> usize {
        self.times.capacity() * 8
            + self
                .channels
                .iter()
                .map(|c| {
                    c.values.capacity() * 4
                        + c.levels.iter().map(|l| l.capacity() * 8).sum::<usize>()
                })
                .sum::<usize>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(n: usize) -> Series {
        let t: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
        let v: Vec<f32> = (0..n).map(|i| (i as f32 * 0.01).sin()).collect();
        Series::new(t, vec![v])
    }

    #[test]
    fn few_samples_are_returned_as_they_are() {
        let s = ramp(100);
        let p = s.decimate(0, 0.0, 1.0, 1000);
        assert_eq!(p.len(), 100);
        assert_eq!(p[10], [s.times()[10], f64::from(s.values(0)[10])]);
    }

    #[test]
    fn many_samples_are_bounded_and_keep_extremes() {
        let n = 1_000_000;
        let t: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
        let mut v = vec![0.0f32; n];
        v[123_457] = 5.0; // a one-sample spike
        v[800_001] = -7.0;
        let s = Series::new(t, vec![v]);
        let p = s.decimate(0, 0.0, 1000.0, 2000);
        assert!(p.len() <= 2100, "{} points", p.len());
        assert!(p.len() >= 500, "{} points", p.len());
        let max = p.iter().map(|q| q[1]).fold(f64::MIN, f64::max);
        let min = p.iter().map(|q| q[1]).fold(f64::MAX, f64::min);
        assert_eq!(max, 5.0);
        assert_eq!(min, -7.0);
        // The points are in time order.
        assert!(p.windows(2).all(|w| w[0][0] <= w[1][0]));
    }

    #[test]
    fn a_zoomed_range_returns_only_its_samples() {
        let s = ramp(1_000_000);
        let p = s.decimate(0, 100.0, 100.5, 2000);
        // 0.5 s at 1 kHz: 501 samples plus one beyond each end.
        assert_eq!(p.len(), 503);
        assert!(p[0][0] < 100.0 && p[p.len() - 1][0] > 100.5);
    }

    #[test]
    fn nan_values_are_gaps() {
        let t: Vec<f64> = (0..10).map(f64::from).collect();
        let mut v: Vec<f32> = (0..10).map(|i| i as f32).collect();
        v[3] = f32::NAN;
        let s = Series::new(t, vec![v]);
        let p = s.decimate(0, 0.0, 9.0, 100);
        assert_eq!(p.len(), 9);
        assert!(p.iter().all(|q| q[0] != 3.0));
    }

    #[test]
    fn band_spans_lower_minima_and_upper_maxima() {
        let n = 100_000;
        let t: Vec<f64> = (0..n).map(|i| i as f64).collect();
        let lo: Vec<f32> = (0..n).map(|i| -1.0 - (i % 7) as f32).collect();
        let hi: Vec<f32> = (0..n).map(|i| 1.0 + (i % 5) as f32).collect();
        let s = Series::new(t, vec![lo, hi]);
        let (ts, l, h) = s.decimate_band(0, 1, 0.0, n as f64, 500);
        assert!(ts.len() <= 1100 && ts.len() > 100, "{}", ts.len());
        assert_eq!(l.iter().copied().fold(f64::MAX, f64::min), -7.0);
        assert_eq!(h.iter().copied().fold(f64::MIN, f64::max), 5.0);
    }

    #[test]
    fn index_at_finds_the_sample_at_or_before() {
        let s = ramp(10);
        assert_eq!(s.index_at(-1.0), 0);
        assert_eq!(s.index_at(0.0035), 3);
        assert_eq!(s.index_at(1.0), 9);
    }
}
