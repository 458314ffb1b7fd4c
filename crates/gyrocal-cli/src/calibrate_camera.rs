//! `gyrocal calibrate-camera`.

use anyhow::{Context, Result, bail};
use gyrocal_core::Sensor;
use gyrocal_core::calibration::{
    CalibrationOptions, InitialValues, Param, ParamSet, RobustLoss, Variant, calibrate_tsai,
};
use gyrocal_io::{CameraFile, read_point_file, read_sensor_file};
use gyrocal_output::write_atomic;
use std::path::PathBuf;

/// Options of `calibrate-camera`.
#[derive(Debug, clap::Args)]
#[command(mut_arg("force", |a| a.help("Replace the output file if it exists")))]
#[command(mut_arg("json", |a| a.help("Print machine-readable JSON (the camera file's content) instead of the table")))]
pub struct Args {
    /// Point file: one `xw yw zw u v` line per marker (world mm, image pixels); `#` comments.
    pub points: PathBuf,
    /// Sensor description (TOML with ncx, nfx, dx, dy, width, height, optional cx, cy).
    #[arg(long, conflicts_with_all = ["ncx", "nfx", "dx", "dy", "width", "height"])]
    pub sensor: Option<PathBuf>,
    /// Sensor elements per line (data sheet).
    #[arg(long, requires_all = ["nfx", "dx", "dy", "width", "height"])]
    pub ncx: Option<f64>,
    /// Pixels per line as sampled by the frame grabber.
    #[arg(long)]
    pub nfx: Option<f64>,
    /// Element pitch along x (mm).
    #[arg(long)]
    pub dx: Option<f64>,
    /// Element pitch along y (mm).
    #[arg(long)]
    pub dy: Option<f64>,
    /// Image width (pixels).
    #[arg(long)]
    pub width: Option<u32>,
    /// Image height (pixels).
    #[arg(long)]
    pub height: Option<u32>,
    /// Starting image centre x (pixels); default the sensor file's, else the image's centre.
    #[arg(long)]
    pub cx: Option<f64>,
    /// Starting image centre y (pixels).
    #[arg(long)]
    pub cy: Option<f64>,
    /// Calibration variant; `auto` chooses from the target's shape.
    #[arg(long, value_enum, default_value_t = VariantArg::Auto)]
    pub variant: VariantArg,
    /// Parameters to hold at their initial values, comma-separated, from: rotation, tx, ty,
    /// tz, f, kappa1, cx, cy, sx. Example: `--fix cx,cy` (Willson's basic stage also fixes
    /// rotation, tx, ty and sx).
    #[arg(long, value_delimiter = ',')]
    pub fix: Vec<String>,
    /// Robust loss `huber:SCALE_PX` or `cauchy:SCALE_PX`; points beyond the rejection
    /// distance are reported and left out of the final fit.
    #[arg(long)]
    pub robust: Option<String>,
    /// Rejection distance after a robust fit (pixels); default three times the loss's scale.
    #[arg(long, requires = "robust")]
    pub reject_px: Option<f64>,
    /// Iteration limit of the refinement.
    #[arg(long, default_value_t = 200)]
    pub max_iterations: u32,
    /// Keep the given world origin for the linear stage even when it is degenerate (an error
    /// then), instead of moving the working origin to a target point.
    #[arg(long)]
    pub no_recentre: bool,
    /// Write the camera (with its uncertainty and residuals) to this JSON file.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    #[command(flatten)]
    pub replace: crate::flags::Force,
    #[command(flatten)]
    pub print: crate::flags::Json,
}

/// `--variant` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum VariantArg {
    /// Choose from the target's shape.
    Auto,
    /// Points spanning a volume.
    NonCoplanar,
    /// Points on a plane.
    Coplanar,
}

pub fn run(args: &Args) -> Result<()> {
    let points = read_point_file(&args.points)?;
    let (sensor, file_centre) = match (&args.sensor, args.ncx) {
        (Some(path), _) => {
            let f = read_sensor_file(path)?;
            (f.sensor, (f.cx, f.cy))
        }
        (None, Some(ncx)) => {
            // clap's `requires_all` guarantees the rest are present.
            let s = Sensor {
                ncx,
                nfx: args.nfx.context("--nfx is required with --ncx")?,
                dx: args.dx.context("--dx is required with --ncx")?,
                dy: args.dy.context("--dy is required with --ncx")?,
                width: args.width.context("--width is required with --ncx")?,
                height: args.height.context("--height is required with --ncx")?,
            };
            s.validate()?;
            (s, (None, None))
        }
        (None, None) => bail!(
            "give the sensor constants: --sensor FILE, or --ncx --nfx --dx --dy --width --height"
        ),
    };
    let mut fixed = ParamSet::EMPTY;
    for name in &args.fix {
        let p = Param::from_name(name.trim()).with_context(|| {
            format!("unknown parameter `{name}` in --fix; use rotation, tx, ty, tz, f, kappa1, cx, cy, sx")
        })?;
        fixed = fixed.with(p);
    }
    let robust = args.robust.as_deref().map(parse_robust).transpose()?;
    let options = CalibrationOptions {
        variant: match args.variant {
            VariantArg::Auto => None,
            VariantArg::NonCoplanar => Some(Variant::NonCoplanar),
            VariantArg::Coplanar => Some(Variant::Coplanar),
        },
        fixed,
        initial: InitialValues {
            cx: args.cx.or(file_centre.0),
            cy: args.cy.or(file_centre.1),
            ..Default::default()
        },
        robust,
        reject_px: args.reject_px,
        max_iterations: args.max_iterations,
        recentre_origin: !args.no_recentre,
    };
    let cal = calibrate_tsai(&points.world, &points.image, &sensor, &options)
        .with_context(|| format!("calibrating from {}", args.points.display()))?;
    let file = CameraFile::calibrated(&cal, &points.world, &points.image);
    if let Some(out) = &args.output {
        write_atomic(out, file.to_json().as_bytes(), args.replace.force)?;
    }
    if args.print.json {
        println!("{}", file.to_json());
    } else {
        print!("{}", crate::report::calibration_table(&file, None));
        for &i in file
            .calibration
            .as_ref()
            .map(|c| c.rejected.as_slice())
            .unwrap_or(&[])
        {
            println!(
                "rejected: point {} (line {} of {})",
                i,
                points.lines[i],
                args.points.display()
            );
        }
        if let Some(out) = &args.output {
            println!("camera written to {}", out.display());
        }
    }
    Ok(())
}

fn parse_robust(s: &str) -> Result<RobustLoss> {
    let (kind, scale) = s
        .split_once(':')
        .with_context(|| format!("--robust `{s}`: expected huber:SCALE_PX or cauchy:SCALE_PX"))?;
    let scale_px: f64 = scale
        .parse()
        .with_context(|| format!("--robust `{s}`: scale `{scale}` is not a number"))?;
    match kind.to_ascii_lowercase().as_str() {
        "huber" => Ok(RobustLoss::Huber { scale_px }),
        "cauchy" => Ok(RobustLoss::Cauchy { scale_px }),
        other => bail!("--robust `{s}`: unknown loss `{other}`; use huber or cauchy"),
    }
}
