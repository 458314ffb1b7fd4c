//! `gyrocal simulate`: a simulated recording of the rig (calibration markers, then laser spots)
//! with its truth file and the rig it used. See `docs/simulator.md`.

use anyhow::{Result, anyhow, bail};
use gyrocal_io::files::rig::Rig;
use gyrocal_output::WriteError;
use gyrocal_sim::files::{SimulationFiles, simulate_to_files};
use gyrocal_sim::{Compression, GyroGrade, GyroOptions, SimError, SimOptions};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `gyrocal simulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Rig file (TOML, docs/rig.md); each camera needs a `calibration` file (its true model).
    /// Default: the paper's rig with its true cameras.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Output recording (MCAP).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Truth file (JSON). Default: OUTPUT with the extension `.truth.json`.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Length of the spot sequence (s), after the calibration sequence.
    #[arg(long, default_value_t = 10.0)]
    pub duration_s: f64,
    /// Camera frame rate (Hz).
    #[arg(long, default_value_t = 200.0)]
    pub rate_hz: f64,
    /// Seed of the motion and the noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Bits per pixel: 8 (mono8) or 16 (mono16).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u8).range(8..=16))]
    pub bit_depth: u8,
    /// Frames each calibration marker stays lit (0: no calibration sequence).
    #[arg(long, default_value_t = 1)]
    pub frames_per_marker: u32,
    /// Bin the paper rig's pixels N x N (smaller images, same field of view); default rig only.
    #[arg(long, default_value_t = 1)]
    pub bin: u32,
    /// Standard deviation of a laser spot on its screen (mm); default the simulator's.
    #[arg(long)]
    pub spot_sigma_mm: Option<f64>,
    /// Total signal of a laser spot in an image (electrons); default the simulator's.
    #[arg(long)]
    pub spot_electrons: Option<f64>,
    /// Render without shot and read noise.
    #[arg(long)]
    pub no_noise: bool,
    /// Speckle contrast of the laser spots (0: smooth; 0.2 to 0.6 on a matte screen); the
    /// markers, lamps, do not speckle. See docs/simulator.md, "Speckle".
    #[arg(long, default_value_t = 0.0)]
    pub speckle_contrast: f64,
    /// Speckle grain (px).
    #[arg(long, default_value_t = 1.0)]
    pub speckle_grain_px: f64,
    /// Speckle from the lens instead: its working f-number gives each camera's contrast and
    /// grain on its pixels at the lasers' wavelength (binned pixels average more grains).
    #[arg(long, conflicts_with_all = ["speckle_contrast", "speckle_grain_px"])]
    pub speckle_f_number: Option<f64>,
    /// The lasers' wavelength (nm), for --speckle-f-number.
    #[arg(long, default_value_t = 650.0, requires = "speckle_f_number")]
    pub laser_wavelength_nm: f64,
    /// A new speckle pattern every frame (a moving diffuser) instead of one fixed to each
    /// camera's view of its screen.
    #[arg(long)]
    pub speckle_per_frame: bool,
    /// Uneven lighting: a background rising this much (DN) across each image.
    #[arg(long, default_value_t = 0.0)]
    pub background_ramp_dn: f64,
    /// A lit room: an ambient level of a quarter of this (DN) and three lamps' broad glows
    /// peaking at up to it, per camera.
    #[arg(long, default_value_t = 0.0)]
    pub room_light_dn: f64,
    /// Stray reflections: each laser spot's lens ghost, mirrored through the principal point,
    /// with this fraction of its light (0.001 to 0.05 for coated lenses).
    #[arg(long, default_value_t = 0.0)]
    pub ghost_fraction: f64,
    /// A ghost's size over its spot's.
    #[arg(long, default_value_t = 1.5)]
    pub ghost_blur: f64,
    /// A CCD's blooming: charge beyond a pixel's full well spills along its column.
    #[arg(long)]
    pub blooming: bool,
    /// Spots as the beams' footprints (stretched by the beams' incidence on the screens).
    #[arg(long)]
    pub beam_footprint: bool,
    /// Chunk compression: zstd, lz4 or none.
    #[arg(long, default_value = "zstd", value_parser = ["zstd", "lz4", "none"])]
    pub compression: String,
    /// Gyro in the model: a preset grade (errors drawn for the seed) or none.
    #[arg(long, default_value = "none", value_parser = ["consumer", "tactical", "navigation", "none"])]
    pub gyro: String,
    /// Gyro sample rate (Hz); default the preset's (400).
    #[arg(long)]
    pub gyro_rate_hz: Option<f64>,
    /// Gyro clock offset dt (s), added to gyro stamps to give camera time; default 0.0123.
    #[arg(long, allow_negative_numbers = true)]
    pub gyro_clock_offset_s: Option<f64>,
    #[command(flatten)]
    pub replace: crate::flags::Force,
    #[command(flatten)]
    pub progress: crate::flags::Quiet,
}

/// Runs `gyrocal simulate`.
pub fn run(args: &Args) -> Result<()> {
    let rig = match &args.rig {
        Some(p) => {
            if args.bin != 1 {
                bail!("--bin applies to the default (paper) rig only");
            }
            Rig::read(p)?
        }
        None => Rig::paper_binned(args.bin),
    };
    let files = SimulationFiles::new(&rig, &args.output, args.truth.as_deref());
    let options = SimOptions {
        seed: args.seed,
        duration_s: args.duration_s,
        rate_hz: args.rate_hz,
        bit_depth: args.bit_depth,
        frames_per_marker: args.frames_per_marker,
        noise: !args.no_noise,
        speckle_contrast: args.speckle_contrast,
        speckle_grain_px: args.speckle_grain_px,
        speckle_f_number: args.speckle_f_number,
        laser_wavelength_nm: args.laser_wavelength_nm,
        speckle_per_frame: args.speckle_per_frame,
        background_ramp_dn: args.background_ramp_dn,
        room_light_dn: args.room_light_dn,
        ghost_fraction: args.ghost_fraction,
        ghost_blur: args.ghost_blur,
        blooming: args.blooming,
        beam_footprint: args.beam_footprint,
        compression: match args.compression.as_str() {
            "lz4" => Compression::Lz4,
            "none" => Compression::None,
            _ => Compression::Zstd,
        },
        ..SimOptions::default()
    };
    let grade = match args.gyro.as_str() {
        "consumer" => Some(GyroGrade::Consumer),
        "tactical" => Some(GyroGrade::Tactical),
        "navigation" => Some(GyroGrade::Navigation),
        _ => None,
    };
    if grade.is_none() && (args.gyro_rate_hz.is_some() || args.gyro_clock_offset_s.is_some()) {
        bail!("--gyro-rate-hz and --gyro-clock-offset-s need --gyro consumer|tactical|navigation");
    }
    let gyro = grade.map(|g| {
        let preset = GyroOptions::preset_drawn(g, args.seed);
        GyroOptions {
            rate_hz: args.gyro_rate_hz.unwrap_or(preset.rate_hz),
            clock_offset_s: args.gyro_clock_offset_s.unwrap_or(preset.clock_offset_s),
            ..preset
        }
    });
    let options = SimOptions {
        spot_sigma_mm: args.spot_sigma_mm.unwrap_or(options.spot_sigma_mm),
        spot_electrons: args.spot_electrons.unwrap_or(options.spot_electrons),
        gyro,
        ..options
    };
    let started = Instant::now();
    let bar = if args.progress.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "simulate {bar:40} {pos}/{len} frames, {msg} ({elapsed_precise}, eta {eta})",
        )
        .expect("a valid template"),
    );
    let result = simulate_to_files(&rig, &options, &files, args.replace.force, &mut |p| {
        bar.set_length(p.frames_total);
        bar.set_position(p.frames_done);
        bar.set_message(format!("{:.2} s of camera time", p.sim_time_s));
    })
    .map_err(|e| match e {
        SimError::Write(WriteError::Exists { path }) => {
            anyhow!(
                "{} already exists; pass --force to replace it",
                path.display()
            )
        }
        other => {
            anyhow::Error::new(other).context(format!("simulating into {}", args.output.display()))
        }
    })?;
    bar.finish_and_clear();
    if let Some(n) = options.speckle_f_number {
        for c in &rig.cameras {
            let Some(sp) = options.speckle_for(&c.sensor) else {
                continue;
            };
            eprintln!(
                "simulate: camera {}: speckle contrast {:.3}, grain {:.2} px (f/{n} at {} nm: \
                 {:.2} um grains on {:.0} um pixels)",
                c.id,
                sp.contrast,
                sp.grain_px,
                options.laser_wavelength_nm,
                sp.grain_um,
                (c.sensor.dx * c.sensor.dy).sqrt() * 1e3
            );
        }
    }
    eprintln!(
        "simulate: wrote {} ({} calibration + {} spot frames x {} cameras), {}, {} in {:.1} s",
        args.output.display(),
        result.calibration_frames.len(),
        result.frames.len(),
        rig.cameras.len(),
        files.truth.display(),
        files.rig.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
