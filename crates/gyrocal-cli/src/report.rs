//! Human-readable tables.

use gyrocal_core::camera::Camera;
use gyrocal_io::CameraFile;
use std::fmt::Write;

/// The table of parameters with standard deviations (and the truth, when known), then the
/// residual statistics.
pub fn calibration_table(file: &CameraFile, truth: Option<&Camera>) -> String {
    let c = &file.camera;
    let mut s = String::new();
    let rec = file.calibration.as_ref();
    if let Some(r) = rec {
        let _ = writeln!(
            s,
            "Tsai calibration ({} variant), {} points, {} rejected, {} iterations",
            r.variant,
            r.n_points,
            r.rejected.len(),
            r.iterations
        );
    }
    let deg = 180.0 / std::f64::consts::PI;
    let (rx, ry, rz) = c.euler_angles();
    let std = rec.map(|r| r.std);
    let t = truth.map(|t| {
        let (a, b, g) = t.euler_angles();
        [
            t.f,
            t.kappa1,
            t.cx,
            t.cy,
            t.sx,
            t.translation.x,
            t.translation.y,
            t.translation.z,
            a * deg,
            b * deg,
            g * deg,
            t.translation.z / t.f,
        ]
    });
    let sd = std.map(|s| {
        [
            s.f,
            s.kappa1,
            s.cx,
            s.cy,
            s.sx,
            s.tx,
            s.ty,
            s.tz,
            s.rx * deg,
            s.ry * deg,
            s.rz * deg,
            s.tz_over_f,
        ]
    });
    let rows: [(&str, &str, f64); 12] = [
        ("f", "mm", c.f),
        ("kappa1", "1/mm^2", c.kappa1),
        ("cx", "px", c.cx),
        ("cy", "px", c.cy),
        ("sx", "", c.sx),
        ("Tx", "mm", c.translation.x),
        ("Ty", "mm", c.translation.y),
        ("Tz", "mm", c.translation.z),
        ("Rx", "deg", rx * deg),
        ("Ry", "deg", ry * deg),
        ("Rz", "deg", rz * deg),
        ("Tz/f", "", c.translation.z / c.f),
    ];
    let _ = write!(s, "{:<8} {:>16} {:>13}", "param", "value", "std");
    if t.is_some() {
        let _ = write!(s, " {:>16} {:>9}", "truth", "err/std");
    }
    let _ = writeln!(s, "  unit");
    for (k, (name, unit, v)) in rows.iter().enumerate() {
        let sdv = sd.map(|a| a[k]).unwrap_or(f64::NAN);
        let _ = write!(
            s,
            "{:<8} {:>16} {:>13}",
            name,
            fmt(*v),
            if sdv > 0.0 {
                fmt(sdv)
            } else {
                "fixed".to_owned()
            }
        );
        if let Some(tv) = t {
            let z = if sdv > 0.0 {
                format!("{:+.2}", (v - tv[k]) / sdv)
            } else {
                "-".to_owned()
            };
            let _ = write!(s, " {:>16} {:>9}", fmt(tv[k]), z);
        }
        let _ = writeln!(s, "  {unit}");
    }
    if let Some(r) = rec {
        let st = &r.stats;
        let _ = writeln!(
            s,
            "reprojection error over {} points: rms {:.5} px, mean {:.5} px, std {:.5} px, max {:.5} px, sum of squares {:.6} px^2; noise estimate {:.5} px per coordinate",
            st.n, st.rms_px, st.mean_px, st.std_px, st.max_px, st.sse_px2, r.sigma_px
        );
    }
    s
}

fn fmt(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.6e}")
    } else {
        format!("{v:.6}")
    }
}
