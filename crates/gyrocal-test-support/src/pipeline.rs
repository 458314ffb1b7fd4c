//! The Monte Carlo of the gyro calibration with the attitude noise the image pipeline produces
//! (`gyrocal-sim`'s tests `monte_carlo_with_the_pipelines_noise` and
//! `monte_carlo_on_speckled_images`, example `pipeline_monte_carlo`): runs of the binned paper
//! rig with the simulator's gyro of a grade, its errors drawn per run, the attitude from the
//! spot level or from rendered images (speckle and the other real-world effects).

use crate::rendered::{SpotEffects, rendered_gyro_run};
use gyrocal_core::gyro::{
    AttitudeSample, GyroFitOptions, GyroModel, GyroSample, N_PARAMS, RateNoise, TIME_OFFSET_INDEX,
};
use gyrocal_core::rotation::log_so3;
use gyrocal_io::files::rig::Rig;
use gyrocal_io::gyro::{GyroReadStats, check_gyro, fit_gyro};
use gyrocal_sim::spot_level::{SpotLevelRun, simulate_spot_level};
use gyrocal_sim::{Compression, GyroGrade, GyroOptions, SimOptions};
use nalgebra::Matrix3;

const DEG: f64 = std::f64::consts::PI / 180.0;
const DEG_H: f64 = DEG / 3600.0;

/// The rig of the spot-level runs: the paper's, binned 2 x 2.
pub fn rig() -> Rig {
    Rig::paper_binned(2)
}

/// The simulator's options of a spot-level run: `seconds` at 100 Hz, no calibration
/// sequence, no compression, the given gyro.
pub fn options(seed: u64, seconds: f64, gyro: GyroOptions) -> SimOptions {
    SimOptions {
        seed,
        duration_s: seconds,
        rate_hz: 100.0,
        frames_per_marker: 0,
        compression: Compression::None,
        gyro: Some(gyro),
        ..SimOptions::default()
    }
}

/// Mean normalised squared error of measured attitudes against the truth (3 expected), and the
/// RMS of the reported standard deviation (arcsec).
pub fn attitude_nse(att: &[AttitudeSample], truth: &[Matrix3<f64>]) -> (f64, f64) {
    let mut nse = 0.0;
    let mut var = 0.0;
    for (a, b) in att.iter().zip(truth) {
        // B_meas = exp(-[e x]) B: e = -log(B_meas B^T).
        let e = -log_so3(&(a.matrix * b.transpose()));
        let inv = a.covariance.try_inverse().unwrap();
        nse += (e.transpose() * inv * e)[(0, 0)];
        var += a.covariance.trace() / 3.0;
    }
    let n = att.len() as f64;
    (nse / n, (var / n).sqrt() / DEG * 3600.0)
}

/// Summary statistics over the runs of one grade.
#[derive(Debug, Clone, Default)]
pub struct Stats {
    pub runs: usize,
    pub within3: usize,
    pub total: usize,
    pub worst: f64,
    pub nse: f64,
    pub sf_z: [f64; 3],
    pub dt_worst: f64,
    pub arw_worst: f64,
    pub sd: Vec<f64>,
    pub frames: usize,
    pub without_pose: usize,
    pub lost: usize,
    pub att_sd_arcsec: f64,
    pub att_nse: f64,
    pub rate_noise_bounded: usize,
    pub autocorrelation_mean: f64,
    pub autocorrelation_worst: f64,
    pub bi_axes: usize,
    pub bi_seen: usize,
    pub bi_within: usize,
    pub bi_ratio: f64,
    pub rrw_resolved: usize,
    pub rrw_within: usize,
}

impl Stats {
    fn merge(&mut self, o: &Stats) {
        self.runs += o.runs;
        self.within3 += o.within3;
        self.total += o.total;
        self.worst = self.worst.max(o.worst);
        self.nse += o.nse;
        for i in 0..3 {
            self.sf_z[i] += o.sf_z[i];
        }
        self.dt_worst = self.dt_worst.max(o.dt_worst);
        self.arw_worst = self.arw_worst.max(o.arw_worst);
        if self.sd.is_empty() {
            self.sd = vec![0.0; N_PARAMS];
        }
        for (a, b) in self.sd.iter_mut().zip(&o.sd) {
            *a += b;
        }
        self.frames += o.frames;
        self.without_pose += o.without_pose;
        self.lost += o.lost;
        self.att_sd_arcsec += o.att_sd_arcsec;
        self.att_nse += o.att_nse;
        self.rate_noise_bounded += o.rate_noise_bounded;
        self.autocorrelation_mean += o.autocorrelation_mean;
        self.autocorrelation_worst = self.autocorrelation_worst.max(o.autocorrelation_worst);
        self.bi_axes += o.bi_axes;
        self.bi_seen += o.bi_seen;
        self.bi_within += o.bi_within;
        self.bi_ratio += o.bi_ratio;
        self.rrw_resolved += o.rrw_resolved;
        self.rrw_within += o.rrw_within;
    }
}

/// Where a Monte Carlo's attitude comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Source {
    /// The spot level: the pipeline's centroid bounds drawn for the spots of the 2 x 2 binned
    /// rig at 100 Hz ([`rig`], [`options`]).
    SpotLevel,
    /// Images rendered with these effects (their `frames` and `seed` replaced by the run's) at
    /// 50 Hz and measured by the image pipeline with the true cameras.
    Rendered(SpotEffects),
}

/// One run's data: the measured attitude with its truth, the gyro's samples and its true
/// error model, and the frames' counts.
#[derive(Debug, Clone)]
pub struct GyroRun {
    /// The attitude of every posed frame (time from the first, camera clock).
    pub attitude: Vec<AttitudeSample>,
    /// Their true world-to-body matrices.
    pub true_attitude: Vec<Matrix3<f64>>,
    /// The gyro's samples (time from the same epoch, gyro clock).
    pub gyro: Vec<GyroSample>,
    /// The gyro's error model, its bias the constant one plus the drift's mean over the posed
    /// frames: what a constant-bias calibration is compared with.
    pub truth: GyroModel,
    /// Frames simulated.
    pub frames: usize,
    /// Frames without a pose.
    pub without_pose: usize,
    /// Of those, the frames whose four spots were all seen: the pipeline lost them.
    pub lost: usize,
}

impl From<SpotLevelRun> for GyroRun {
    fn from(run: SpotLevelRun) -> GyroRun {
        GyroRun {
            truth: run.effective_gyro_truth().expect("a gyro"),
            attitude: run.attitude,
            true_attitude: run.true_attitude,
            gyro: run.gyro,
            frames: run.frames,
            without_pose: run.frames_without_pose,
            lost: run.frames_lost,
        }
    }
}

fn one_run(source: &Source, grade: GyroGrade, known: bool, seed: u64, seconds: f64, s: &mut Stats) {
    // The static model's own estimator under the pipeline's noise: a gyro it describes exactly
    // (the further terms' effect on it is the rate-model study's).
    let gyro = GyroOptions::preset_drawn(grade, seed).without_rate_terms();
    let run: GyroRun = match source {
        Source::SpotLevel => simulate_spot_level(&rig(), &options(seed, seconds, gyro))
            .unwrap()
            .into(),
        Source::Rendered(e) => rendered_gyro_run(e, seed, seconds, gyro),
    };
    let truth = run.truth;
    // The rate noise from the data, or the datasheet's (the simulated one) when asked: a
    // navigation gyro's is below what the attitude's noise lets the fit resolve.
    let q = gyro.arw_rad_sqrt_s * gyro.arw_rad_sqrt_s;
    let o = GyroFitOptions {
        rate_noise_psd: known.then_some(q),
        // Rendered runs are short (a rendered minute costs minutes), too short for the search
        // over the whole overlap to tell the periodic motion's offsets apart: bounded as a lab
        // would (`--max-time-offset-s`), well beyond the simulated offsets of a few ms.
        max_time_offset_s: matches!(source, Source::Rendered(_)).then_some(0.5),
        ..GyroFitOptions::default()
    };
    let result = fit_gyro(&run.attitude, &run.gyro, GyroReadStats::default(), &o).unwrap();
    let f = result.fit;
    s.rate_noise_bounded += usize::from(f.rate_noise == RateNoise::UpperBound);
    if let Some(a) = f.autocorrelation {
        let free: Vec<usize> = (0..N_PARAMS).filter(|&p| f.terms.free(p)).collect();
        s.autocorrelation_mean += free.iter().map(|&p| a[p]).sum::<f64>() / free.len() as f64;
        s.autocorrelation_worst = free
            .iter()
            .map(|&p| a[p])
            .fold(s.autocorrelation_worst, f64::max);
    }
    // The bias instability and rate random walk read from the residuals' Allan deviation,
    // against the simulated ones: how often the truth is inside the reported 1-sigma interval.
    if let Some(a) = &result.allan {
        let bi_truth = gyro.bias_instability_rad_s / DEG_H;
        let rrw_truth = gyro.rrw_rad_s_sqrt_s / DEG_H * 60.0;
        for axis in 0..3 {
            let b = &a.bias_instability_deg_h[axis];
            s.bi_axes += 1;
            s.bi_seen += usize::from(a.bias_instability_seen[axis]);
            s.bi_within += usize::from(b.lower <= bi_truth && bi_truth <= b.upper);
            s.bi_ratio += b.value / bi_truth;
            if let Some(r) = &a.rate_random_walk_deg_h_sqrt_h[axis] {
                s.rrw_resolved += 1;
                s.rrw_within += usize::from(r.lower <= rrw_truth && rrw_truth <= r.upper);
            }
        }
    }
    let e = f.model.to_vector() - truth.with_bias_epoch(f.model.bias_epoch_s).to_vector();
    let sd = f.std().to_vector();
    for p in (0..N_PARAMS).filter(|&p| f.terms.free(p)) {
        let z = e[p] / sd[p];
        s.within3 += usize::from(z.abs() < 3.0);
        s.total += 1;
        s.worst = s.worst.max(z.abs());
    }
    for i in 0..3 {
        s.sf_z[i] += e[4 * i] / sd[4 * i];
    }
    s.nse += check_gyro(&f, &truth).unwrap().0;
    s.dt_worst = s.dt_worst.max(e[TIME_OFFSET_INDEX].abs());
    s.arw_worst = s
        .arw_worst
        .max((f.rate_noise_psd.sqrt() / gyro.arw_rad_sqrt_s - 1.0).abs());
    if s.sd.is_empty() {
        s.sd = vec![0.0; N_PARAMS];
    }
    for p in 0..N_PARAMS {
        s.sd[p] += sd[p];
    }
    s.frames += run.frames;
    s.without_pose += run.without_pose;
    s.lost += run.lost;
    let (att_nse, att_sd) = attitude_nse(&run.attitude, &run.true_attitude);
    s.att_nse += att_nse;
    s.att_sd_arcsec += att_sd;
    s.runs += 1;
}

/// What the Monte Carlo showed: the statistics summed over its runs.
#[derive(Debug, Clone)]
pub struct PipelineMonteCarlo {
    /// Where the attitude came from.
    pub source: Source,
    /// The sums over the runs.
    pub stats: Stats,
    /// Mean NSE over the runs.
    pub mean_nse: f64,
}

/// The Monte Carlo with the pipeline's noise: `runs` spot-level runs (seeds 2000, 2001, ...) of
/// `seconds` with a gyro of `grade`, fitted with the rate noise estimated or, with
/// `known_rate_noise`, given its simulated value. Prints one line per run as it ends (stderr),
/// then the statistics (`grade ...` to `typical std ...`).
pub fn pipeline_monte_carlo(
    runs: usize,
    seconds: f64,
    grade: GyroGrade,
    known_rate_noise: bool,
) -> PipelineMonteCarlo {
    monte_carlo(Source::SpotLevel, runs, seconds, grade, known_rate_noise)
}

/// [`pipeline_monte_carlo`] with the attitude from `source`; rendered runs print, after the
/// frames' line, the attitude's own mean NSE (3 expected).
pub fn monte_carlo(
    source: Source,
    runs: usize,
    seconds: f64,
    grade: GyroGrade,
    known_rate_noise: bool,
) -> PipelineMonteCarlo {
    // One run per core; each is sequential but for the fit's own passes (and, rendered, the
    // simulator's cameras and the pipeline's batches).
    let results: Vec<(usize, Stats)> = crate::study::in_parallel(runs, |r| {
        let mut one = Stats::default();
        one_run(
            &source,
            grade,
            known_rate_noise,
            2000 + r as u64,
            seconds,
            &mut one,
        );
        // One line per run as it ends: a long study stopped part way still tells what its
        // finished runs showed.
        eprintln!(
            "run {r}: within 3 sigma {} of {}, NSE {:.2}, scale-factor error / std {:.3} {:.3} \
             {:.3}, clock offset error {:.3} us, ARW error {:.1} %, std factors mean {:.3} \
             largest {:.3}",
            one.within3,
            one.total,
            one.nse,
            one.sf_z[0],
            one.sf_z[1],
            one.sf_z[2],
            one.dt_worst * 1e6,
            one.arw_worst * 100.0,
            one.autocorrelation_mean,
            one.autocorrelation_worst
        );
        (r, one)
    });
    let mut s = Stats::default();
    for (_, one) in &results {
        s.merge(one);
    }
    let n = s.runs as f64;
    let k = 22.0;
    let mean_nse = s.nse / n;
    let sd: Vec<f64> = s.sd.iter().map(|x| x / n).collect();
    let rate_noise = if known_rate_noise {
        "the simulated rate noise given"
    } else {
        "rate noise estimated"
    };
    println!(
        "grade {} ({runs} runs of {seconds} s, {rate_noise})",
        grade.name()
    );
    if let Source::Rendered(e) = &source {
        println!(
            "rendered: {} x {} binned, 50 Hz, speckle contrast {} grain {} px ({}), background \
             ramp {} DN, footprints {}, gain {}, speckle {}",
            e.bin,
            e.bin,
            e.speckle_contrast,
            e.speckle_grain_px,
            if e.speckle_per_frame {
                "a new pattern every frame"
            } else {
                "fixed to the screen"
            },
            e.background_ramp_dn,
            if e.beam_footprint { "yes" } else { "no" },
            if e.gain_given { "given" } else { "estimated" },
            if e.pool_speckle {
                "pooled per camera"
            } else {
                "measured per spot"
            }
        );
    }
    println!(
        "frames {} (posed {:.3} %, lost with every spot seen {}), attitude std {:.2} arcsec RMS",
        s.frames,
        100.0 * (1.0 - s.without_pose as f64 / s.frames as f64),
        s.lost,
        s.att_sd_arcsec / n
    );
    if matches!(source, Source::Rendered(_)) {
        println!(
            "attitude mean NSE {:.3} (3 expected); rate noise only bounded (below what the \
             attitude resolves) in {} of {runs} runs",
            s.att_nse / n,
            s.rate_noise_bounded
        );
    }
    println!(
        "within 3 sigma: {:.4} ({} of {}); worst |error|/std {:.2}",
        s.within3 as f64 / s.total as f64,
        s.within3,
        s.total,
        s.worst
    );
    println!("mean NSE {mean_nse:.2} ({k} parameters)");
    println!(
        "mean scale-factor error / std: {:.3} {:.3} {:.3} (std of this mean {:.3})",
        s.sf_z[0] / n,
        s.sf_z[1] / n,
        s.sf_z[2] / n,
        1.0 / n.sqrt()
    );
    println!("worst clock offset error {:.2} us", s.dt_worst * 1e6);
    println!("worst ARW error {:.1} %", s.arw_worst * 100.0);
    println!(
        "bias instability: minimum seen on {} of {} axes, truth within the 1-sigma interval on \
         {}, mean estimate / truth {:.2}; rate random walk resolved on {}, truth within its \
         interval on {}",
        s.bi_seen,
        s.bi_axes,
        s.bi_within,
        s.bi_ratio / s.bi_axes.max(1) as f64,
        s.rrw_resolved,
        s.rrw_within
    );
    println!(
        "std grown for the attitude errors' autocorrelation: mean factor {:.3}, largest {:.3}",
        s.autocorrelation_mean / n,
        s.autocorrelation_worst
    );
    println!(
        "typical std: scale factor {:.2} ppm, misalignment {:.2} arcsec, bias {:.4} deg/h, \
         g-sensitivity {:.4} deg/h/g, clock offset {:.3} us",
        sd[0] * 1e6,
        sd[1] / DEG * 3600.0,
        sd[9] / DEG_H,
        sd[12] / DEG_H * 9.80665,
        sd[TIME_OFFSET_INDEX] * 1e6
    );
    PipelineMonteCarlo {
        source,
        stats: s,
        mean_nse,
    }
}

impl PipelineMonteCarlo {
    /// Checks what the runs must show (panics otherwise): no frame lost with every spot seen
    /// (at the spot level; of rendered images at most 5 %), every estimate within 4.5 sigma,
    /// the NSE within the chi-square's 99.9 % range (or 20 %), the clock offset within a tenth
    /// of the spot level's frame period.
    pub fn check(&self) {
        let (s, mean_nse) = (&self.stats, self.mean_nse);
        let n = s.runs as f64;
        let k = 22.0;
        match self.source {
            Source::SpotLevel => assert_eq!(s.lost, 0, "frames lost with every spot seen"),
            Source::Rendered(_) => {
                let seen = s.frames - s.without_pose + s.lost;
                assert!(
                    s.lost as f64 <= 0.05 * seen as f64,
                    "{} of {seen} frames lost with every spot seen",
                    s.lost
                );
            }
        }
        assert!(s.worst < 4.5, "worst {}", s.worst);
        // Mean of `runs` chi-square(22) variables: 22 +- 6.6 / sqrt(runs); 99.9 % within 3.3 of it.
        let spread = 3.3 * (2.0 * k / n).sqrt();
        assert!(
            (mean_nse - k).abs() < spread.max(0.2 * k),
            "mean NSE {mean_nse}"
        );
        // A tenth of the 10 ms frame period.
        assert!(s.dt_worst < 1e-3, "clock offset error {} s", s.dt_worst);
    }
}
