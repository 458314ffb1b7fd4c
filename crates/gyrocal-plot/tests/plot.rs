//! The gyro report's PNG plots: they decode, have the size asked for, draw their curves where
//! the data put them, stay fast on long series, and refuse bad input and existing files.

use gyrocal_io::gyro::{AllanReport, NoiseValue};
use gyrocal_output::WriteError;
use gyrocal_plot::{
    ALLAN_SIZE, AXIS_COLORS, AllanPlot, AxisNoise, BACKGROUND, PlotArea, PlotError, RESIDUALS_SIZE,
    RenderError, ResidualPlot, check_plot_paths, decimate_min_max, model_adev, write_allan_png,
    write_residuals_png,
};

const DEG_H: f64 = 180.0 / std::f64::consts::PI * 3600.0;
const ARCSEC: f64 = std::f64::consts::PI / 180.0 / 3600.0;

/// An Allan plot of pure angle random walk, `N / sqrt(tau)` with `N = n[axis]` (rad/sqrt(s)),
/// over octave-spaced averaging times from 0.01 s, with its exact model.
fn arw_plot(n: [f64; 3]) -> AllanPlot {
    let taus: Vec<f64> = (0..13).map(|k| 0.01 * 2f64.powi(k)).collect();
    AllanPlot {
        adev_rad_s: taus
            .iter()
            .map(|t| std::array::from_fn(|a| n[a] / t.sqrt()))
            .collect(),
        taus_s: taus,
        model_avar: std::array::from_fn(|a| Some([0.0, n[a] * n[a], 0.0, 0.0])),
        noise: std::array::from_fn(|a| AxisNoise {
            angle_random_walk_deg_sqrt_h: Some(n[a].to_degrees() * 60.0),
            bias_instability_deg_h: Some(0.1),
            bias_instability_upper_bound: true,
            rate_random_walk_deg_h_sqrt_h: None,
        }),
    }
}

/// The pixels of exactly `color` inside `area` (column, row).
fn pixels_of(img: &image::RgbImage, area: &PlotArea, color: [u8; 3]) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    for row in area.top_px.max(0) as u32..=area.bottom_px as u32 {
        for col in area.left_px.max(0) as u32..=area.right_px as u32 {
            if img.get_pixel(col, row).0 == color {
                out.push((col, row));
            }
        }
    }
    out
}

fn non_background(img: &image::RgbImage, area: &PlotArea) -> usize {
    let mut n = 0;
    for row in area.top_px as u32..=area.bottom_px as u32 {
        for col in area.left_px as u32..=area.right_px as u32 {
            n += usize::from(img.get_pixel(col, row).0 != BACKGROUND);
        }
    }
    n
}

#[test]
fn allan_png_decodes_and_an_arw_curve_has_slope_minus_one_half() {
    let n = [1e-4, 1e-3, 1e-2];
    let plot = arw_plot(n);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("allan.png");
    write_allan_png(&path, &plot, false).unwrap();
    let img = image::open(&path).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), ALLAN_SIZE);
    // The same drawing, with the chart's coordinate mapping.
    let r = plot.render(ALLAN_SIZE.0, ALLAN_SIZE.1).unwrap();
    assert_eq!(r.image, img, "the PNG holds exactly the rendered picture");
    assert_eq!(r.areas.len(), 1);
    let area = r.areas[0];
    let inside = (area.right_px - area.left_px) as usize * (area.bottom_px - area.top_px) as usize;
    let drawn = non_background(&img, &area);
    assert!(
        drawn > inside / 100,
        "{drawn} of {inside} pixels drawn in the plot area"
    );
    for (axis, color) in AXIS_COLORS.iter().enumerate() {
        let count = pixels_of(&img, &area, *color).len();
        assert!(count > 500, "axis {axis}: {count} pixels of its colour");
    }
    // The x curve (the lowest) lies well below the legend in the upper right; keep to the rows
    // under it, and check that the whole curve is there so the check covers it.
    let legend_bottom = area.top_px as f64 + 100.0;
    let tau_lo = plot.taus_s[0];
    let tau_hi = *plot.taus_s.last().unwrap();
    let expected = |tau: f64| area.pixel(tau, n[0] / tau.sqrt() * DEG_H);
    assert!(expected(tau_lo).1 > legend_bottom + 10.0);
    let (c0, _) = expected(tau_lo);
    let (c1, _) = expected(tau_hi);
    let px: Vec<(f64, f64)> = pixels_of(&img, &area, AXIS_COLORS[0])
        .into_iter()
        .map(|(c, r)| (c as f64, r as f64))
        .filter(|p| p.1 > legend_bottom)
        .collect();
    // Every pixel of the curve is on the line N / sqrt(tau) (within the 2-pixel stroke and the
    // 3-pixel markers), found through the chart's own mapping of the data.
    let column_tau = |c: f64| {
        let f = (c - area.left_px as f64) / (area.right_px - area.left_px) as f64;
        10f64.powf(area.x_range.0.log10() + f * (area.x_range.1.log10() - area.x_range.0.log10()))
    };
    let mut worst: f64 = 0.0;
    for &(c, row) in &px {
        assert!(
            c >= c0 - 4.0 && c <= c1 + 4.0,
            "pixel at column {c} outside the curve's taus"
        );
        let want = expected(column_tau(c)).1;
        worst = worst.max((row - want).abs());
    }
    assert!(
        worst <= 4.5,
        "a pixel of the x curve is {worst} px off the line"
    );
    // The curve covers its whole range of columns.
    let mut cols: Vec<u32> = px.iter().map(|p| p.0 as u32).collect();
    cols.sort_unstable();
    cols.dedup();
    let span = (c1 - c0) as usize;
    assert!(
        cols.len() * 10 >= span * 9,
        "{} of {span} columns",
        cols.len()
    );
    // The fitted slope in pixels: -1/2 decade of ADEV per decade of tau.
    let m = px.len() as f64;
    let mx = px.iter().map(|p| p.0).sum::<f64>() / m;
    let my = px.iter().map(|p| p.1).sum::<f64>() / m;
    let sxy: f64 = px.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = px.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let slope = sxy / sxx;
    let per_decade_x =
        (area.right_px - area.left_px) as f64 / (area.x_range.1.log10() - area.x_range.0.log10());
    let per_decade_y =
        (area.bottom_px - area.top_px) as f64 / (area.y_range.1.log10() - area.y_range.0.log10());
    // Rows grow downwards: a falling curve has a positive slope in pixels.
    let want = 0.5 * per_decade_y / per_decade_x;
    assert!(
        (slope / want - 1.0).abs() < 0.03,
        "slope {slope} px/px, expected {want}"
    );
}

#[test]
fn allan_model_curve_is_drawn_apart_from_the_data() {
    // Data of ARW alone; a model with a rate random walk added rises above it at long taus,
    // so its lighter pixels must appear where the data's do not.
    let mut plot = arw_plot([1e-4, 1e-3, 1e-2]);
    let n2 = 1e-8;
    plot.model_avar[0] = Some([0.0, n2, 0.0, 1e-6]);
    let r = plot.render(ALLAN_SIZE.0, ALLAN_SIZE.1).unwrap();
    let area = r.areas[0];
    let tau = *plot.taus_s.last().unwrap();
    let (c, row) = area.pixel(
        tau * 0.98,
        model_adev(&[0.0, n2, 0.0, 1e-6], tau * 0.98) * DEG_H,
    );
    let light = gyrocal_plot::MODEL_COLORS[0];
    let found = (-3i32..=3).any(|dc| {
        (-3i32..=3).any(|dr| {
            r.image
                .get_pixel((c as i32 + dc) as u32, (row as i32 + dr) as u32)
                .0
                == light
        })
    });
    assert!(found, "no model pixel near ({c}, {row})");
    // Without models the lighter colour is absent.
    plot.model_avar = [None; 3];
    let r = plot.render(ALLAN_SIZE.0, ALLAN_SIZE.1).unwrap();
    assert!(pixels_of(&r.image, &r.areas[0], light).is_empty());
}

#[test]
fn residuals_png_has_three_panels_and_keeps_a_one_sample_spike_of_an_hour_at_200_hz() {
    // An hour at 200 Hz: x a slow sine of 2 arcsec, y zero but one sample of 50 arcsec, z a
    // ramp. Decimated min/max per column, the spike must still be drawn.
    let n = 3600 * 200;
    let t: Vec<f64> = (0..n).map(|i| i as f64 / 200.0).collect();
    let spike = n / 3 + 17;
    let residual: Vec<[f64; 3]> = t
        .iter()
        .enumerate()
        .map(|(i, &t)| {
            [
                2.0 * ARCSEC * (2.0 * std::f64::consts::PI * t / 600.0).sin(),
                if i == spike { 50.0 * ARCSEC } else { 0.0 },
                (t / 3600.0 - 0.5) * ARCSEC,
            ]
        })
        .collect();
    let plot = ResidualPlot {
        t_s: t.clone(),
        residual_rad: residual,
        accumulated: true,
    };
    // Drawn once (an hour is the slow case): the PNG decodes to exactly that picture.
    let r = plot.render(RESIDUALS_SIZE.0, RESIDUALS_SIZE.1).unwrap();
    let img = image::load_from_memory(&r.png().unwrap())
        .unwrap()
        .to_rgb8();
    assert_eq!((img.width(), img.height()), RESIDUALS_SIZE);
    assert_eq!(r.image, img);
    assert_eq!(r.areas.len(), 3);
    // Panels stacked top to bottom, each with its axis' curve.
    for w in r.areas.windows(2) {
        assert!(w[0].bottom_px < w[1].top_px, "{:?}", r.areas);
    }
    for (axis, area) in r.areas.iter().enumerate() {
        assert_eq!(area.x_range, (0.0, t[n - 1]));
        assert!(
            pixels_of(&img, area, AXIS_COLORS[axis]).len() > 200,
            "axis {axis}"
        );
        assert!(non_background(&img, area) > 2000);
    }
    // x: the sine reaches +-2 arcsec, the panel's range is symmetric around it.
    let ax = r.areas[0];
    assert!((ax.y_range.1 - 2.2).abs() < 0.01, "{:?}", ax.y_range);
    let rows: Vec<u32> = pixels_of(&img, &ax, AXIS_COLORS[0])
        .iter()
        .map(|p| p.1)
        .collect();
    let (top, bottom) = (*rows.iter().min().unwrap(), *rows.iter().max().unwrap());
    assert!(
        (top as f64 - ax.pixel(0.0, 2.0).1).abs() <= 1.5,
        "top row {top}"
    );
    assert!(
        (bottom as f64 - ax.pixel(0.0, -2.0).1).abs() <= 1.5,
        "bottom row {bottom}"
    );
    // y: the one-sample spike is drawn at its column up to its value.
    let ay = r.areas[1];
    let (col, row) = ay.pixel(t[spike], 50.0);
    let hit = pixels_of(&img, &ay, AXIS_COLORS[1])
        .iter()
        .any(|&(c, r)| (c as f64 - col).abs() <= 2.0 && (r as f64 - row).abs() <= 1.5);
    assert!(hit, "the spike at ({col}, {row}) is not drawn");
}

#[test]
fn decimation_keeps_every_column_extreme_in_time_order() {
    let t: Vec<f64> = (0..10_000).map(|i| i as f64).collect();
    let v: Vec<f64> = t
        .iter()
        .map(|&t| (t * 0.37).sin() * (1.0 + t / 1e4))
        .collect();
    let d = decimate_min_max(&t, &v, (0.0, 9_999.0), 100);
    assert!(d.len() <= 200 && d.len() >= 190, "{}", d.len());
    assert!(d.windows(2).all(|w| w[0].0 <= w[1].0), "out of time order");
    // Each column's min and max survive.
    for c in 0..100 {
        let lo = c as f64 * 99.99;
        let hi = lo + 99.99;
        let col: Vec<f64> = t
            .iter()
            .zip(&v)
            .filter(|(t, _)| **t >= lo && **t < hi)
            .map(|p| *p.1)
            .collect();
        let kept: Vec<f64> = d
            .iter()
            .filter(|p| p.0 >= lo && p.0 < hi)
            .map(|p| p.1)
            .collect();
        let max = col.iter().copied().fold(f64::MIN, f64::max);
        let min = col.iter().copied().fold(f64::MAX, f64::min);
        assert!(kept.contains(&max) && kept.contains(&min), "column {c}");
    }
    // A short series is kept whole.
    assert_eq!(
        decimate_min_max(&t[..150], &v[..150], (0.0, 149.0), 100).len(),
        150
    );
}

#[test]
fn existing_files_are_kept_unless_forced_and_bad_paths_are_named() {
    let plot = arw_plot([1e-4, 2e-4, 3e-4]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("allan.png");
    std::fs::write(&path, b"not a plot").unwrap();
    let e = write_allan_png(&path, &plot, false).unwrap_err();
    assert!(
        matches!(e, PlotError::Write(WriteError::Exists { .. })),
        "{e}"
    );
    assert!(e.to_string().contains("allan.png") && e.to_string().contains("--force"));
    assert_eq!(std::fs::read(&path).unwrap(), b"not a plot");
    assert!(check_plot_paths(dir.path(), false).is_err());
    assert!(check_plot_paths(dir.path(), true).is_ok());
    write_allan_png(&path, &plot, true).unwrap();
    assert!(image::open(&path).is_ok());
    // Only the plot: no temporary file left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    let missing = dir.path().join("no/such/dir/residuals.png");
    let res = ResidualPlot {
        t_s: vec![0.0, 0.01, 0.02],
        residual_rad: vec![[0.0; 3], [1e-6; 3], [-1e-6; 3]],
        accumulated: false,
    };
    let e = write_residuals_png(&missing, &res, false).unwrap_err();
    assert!(e.to_string().contains("no/such/dir/residuals.png"), "{e}");
}

#[test]
fn nan_empty_and_mismatched_inputs_are_clear_errors_naming_the_value() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("allan.png");
    let mut plot = arw_plot([1e-4, 2e-4, 3e-4]);
    plot.adev_rad_s[2][1] = f64::NAN;
    let e = write_allan_png(&path, &plot, false).unwrap_err();
    let s = e.to_string();
    assert!(
        s.contains("allan.png") && s.contains("adev_rad_s[2][y]"),
        "{s}"
    );
    assert!(!path.exists(), "nothing written on error");
    plot.adev_rad_s[2][1] = 0.0;
    let s = plot.render(800, 600).unwrap_err().to_string();
    assert!(s.contains("log axis"), "{s}");

    let mut plot = arw_plot([1e-4, 2e-4, 3e-4]);
    plot.taus_s.swap(3, 4);
    assert!(matches!(
        plot.render(800, 600),
        Err(RenderError::NotIncreasing {
            what: "taus_s",
            index: 4,
            ..
        })
    ));
    let mut plot = arw_plot([1e-4, 2e-4, 3e-4]);
    plot.adev_rad_s.pop();
    assert!(matches!(
        plot.render(800, 600),
        Err(RenderError::Length { .. })
    ));
    let mut plot = arw_plot([1e-4, 2e-4, 3e-4]);
    plot.model_avar[2] = Some([0.0, f64::NAN, 0.0, 0.0]);
    assert!(
        plot.render(800, 600)
            .unwrap_err()
            .to_string()
            .contains("model_avar[z][1]")
    );
    let plot = AllanPlot {
        taus_s: vec![],
        adev_rad_s: vec![],
        model_avar: [None; 3],
        noise: Default::default(),
    };
    assert!(matches!(
        plot.render(800, 600),
        Err(RenderError::Empty { what: "taus_s" })
    ));
    assert!(matches!(
        arw_plot([1e-4; 3]).render(100, 100),
        Err(RenderError::Size { .. })
    ));

    let res = ResidualPlot {
        t_s: vec![0.0, 0.01, 0.02],
        residual_rad: vec![[0.0; 3], [f64::INFINITY, 0.0, 0.0], [0.0; 3]],
        accumulated: true,
    };
    let s = res.render(800, 600).unwrap_err().to_string();
    assert!(s.contains("residual_rad[1][x]"), "{s}");
    let res = ResidualPlot {
        t_s: vec![],
        residual_rad: vec![],
        accumulated: false,
    };
    assert!(matches!(
        res.render(800, 600),
        Err(RenderError::Empty { what: "t_s" })
    ));
    // A single residual still draws (a record of two attitude samples).
    let res = ResidualPlot {
        t_s: vec![0.005],
        residual_rad: vec![[1e-6, -1e-6, 0.0]],
        accumulated: true,
    };
    assert!(res.render(800, 600).is_ok());
}

#[test]
fn the_plot_of_a_report_refits_a_model_that_follows_its_curve() {
    use gyrocal_core::gyro::allan::{fit_noise, octave_factors, overlapping_adev_from_angle};
    // The angle of a white rate noise of 1e-3 rad/s per 10 ms sample (ARW 1e-4 rad/sqrt(s)),
    // through the report's own steps.
    let tau0 = 0.01;
    let n = 20_001;
    let mut angle = vec![0.0; n];
    let mut seed = 7u64;
    for i in 1..n {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let u = (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
        angle[i] = angle[i - 1] + tau0 * 1e-3 * 12f64.sqrt() * u;
    }
    let mut m = [0; 64];
    let k = octave_factors(n, &mut m);
    let (mut taus, mut adev, mut counts) = ([0.0; 64], [0.0; 64], [0; 64]);
    let k = overlapping_adev_from_angle(&angle, tau0, &m[..k], &mut taus, &mut adev, &mut counts)
        .unwrap();
    let fit = fit_noise(&taus[..k], &adev[..k], &counts[..k], n).unwrap();
    let arw = fit.angle_random_walk.unwrap();
    let value = |v: f64| NoiseValue {
        value: v,
        lower: v,
        upper: v,
        tau_s: 1.0,
    };
    let report = AllanReport {
        taus_s: taus[..k].to_vec(),
        adev_rad_s: adev[..k].iter().map(|&a| [a; 3]).collect(),
        angle_random_walk_deg_sqrt_h: [Some(value(arw.value.to_degrees() * 60.0)); 3],
        bias_instability_deg_h: [value(0.5); 3],
        bias_instability_seen: [false; 3],
        rate_random_walk_deg_h_sqrt_h: [None; 3],
        white_angle_arcsec: [None; 3],
    };
    let plot = AllanPlot::from_report(&report, n);
    for axis in 0..3 {
        let c = plot.model_avar[axis].expect("refitted");
        assert_eq!(c, fit.coefficients, "the report's own fit, axis {axis}");
        assert!(plot.noise[axis].bias_instability_upper_bound);
    }
    // The model follows the measured curve where it has many degrees of freedom.
    let c = plot.model_avar[0].unwrap();
    for i in 0..k - 3 {
        let r = model_adev(&c, taus[i]) / adev[i];
        assert!((r - 1.0).abs() < 0.15, "tau {}: model / data {r}", taus[i]);
    }
    assert!(plot.render(ALLAN_SIZE.0, ALLAN_SIZE.1).is_ok());
}

#[test]
fn residual_lines_stop_at_a_gap() {
    // 1 s at 100 Hz, nothing for a second (intervals the fit left out), then 1 s more.
    let t: Vec<f64> = (0..100)
        .map(|i| i as f64 * 0.01)
        .chain((0..100).map(|i| 2.0 + i as f64 * 0.01))
        .collect();
    let plot = ResidualPlot {
        residual_rad: t.iter().map(|_| [ARCSEC, -ARCSEC, 0.5 * ARCSEC]).collect(),
        t_s: t,
        accumulated: false,
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("residuals.png");
    write_residuals_png(&path, &plot, false).unwrap();
    let img = image::open(&path).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), RESIDUALS_SIZE);
    let r = plot.render(RESIDUALS_SIZE.0, RESIDUALS_SIZE.1).unwrap();
    assert_eq!(r.image, img);
    for (axis, area) in r.areas.iter().enumerate() {
        let (gap_start, _) = area.pixel(1.05, 0.0);
        let (gap_end, _) = area.pixel(1.95, 0.0);
        let px = pixels_of(&r.image, area, AXIS_COLORS[axis]);
        assert!(px.len() > 100, "axis {axis}");
        let inside = px
            .iter()
            .filter(|p| (p.0 as f64) > gap_start && (p.0 as f64) < gap_end)
            .count();
        assert_eq!(inside, 0, "axis {axis}: a line drawn across the gap");
    }
}
