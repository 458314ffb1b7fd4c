//! Tsai calibration against Willson's published results (tests/data/willson-tsai).

use gyrocal_core::calibration::{
    CalibrationError, CalibrationOptions, InitialValues, Param, ParamSet, Variant, calibrate_tsai,
};
use gyrocal_core::rotation::rotation_from_tsai_euler;
use gyrocal_test_support::{data_dir, star_i};

const DEG: f64 = std::f64::consts::PI / 180.0;

fn load(name: &str) -> (Vec<[f64; 3]>, Vec<[f64; 2]>) {
    let path = data_dir().join("willson-tsai").join(name);
    let text = std::fs::read_to_string(&path).unwrap();
    let (mut w, mut i) = (Vec::new(), Vec::new());
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|s| s.parse().unwrap())
            .collect();
        w.push([v[0], v[1], v[2]]);
        i.push([v[3], v[4]]);
    }
    (w, i)
}

/// Willson's starting centre (nccal.log).
fn willson_centre() -> InitialValues {
    InitialValues {
        cx: Some(258.0),
        cy: Some(204.0),
        ..Default::default()
    }
}

#[test]
fn noncoplanar_full_optimisation_matches_willson() {
    let (w, i) = load("ncc_cd.dat");
    let opts = CalibrationOptions {
        initial: willson_centre(),
        ..Default::default()
    };
    let cal = calibrate_tsai(&w, &i, &star_i(), &opts).unwrap();
    assert_eq!(cal.variant, Variant::NonCoplanar);
    let c = &cal.camera;
    let s = cal.std();
    let (rx, ry, rz) = c.euler_angles();
    eprintln!(
        "f {} +- {}  k1 {} +- {}  cx {} +- {} cy {} +- {} sx {} +- {}",
        c.f, s.f, c.kappa1, s.kappa1, c.cx, s.cx, c.cy, s.cy, c.sx, s.sx
    );
    eprintln!(
        "T {} +- {} {} {}; R {} {} {} +- {} {} {} deg",
        c.translation,
        s.tx,
        s.ty,
        s.tz,
        rx / DEG,
        ry / DEG,
        rz / DEG,
        s.rx / DEG,
        s.ry / DEG,
        s.rz / DEG
    );
    eprintln!("stats {:?} iterations {}", cal.stats, cal.iterations);
    assert!(cal.stats.rms_px <= 0.08946, "rms {}", cal.stats.rms_px);
    let within = |name: &str, got: f64, want: f64, sd: f64| {
        assert!(
            sd > 0.0 && (got - want).abs() <= sd,
            "{name}: {got} vs Willson {want}, sd {sd}"
        );
    };
    within("f", c.f, 69.974574, s.f);
    within("kappa1", c.kappa1, -6.067097e-4, s.kappa1);
    within("cx", c.cx, 262.410939, s.cx);
    within("cy", c.cy, 212.453329, s.cy);
    within("sx", c.sx, 1.000175, s.sx);
    within("tx", c.translation.x, -100.268888, s.tx);
    within("ty", c.translation.y, -85.323235, s.ty);
    within("tz", c.translation.z, 1999.761873, s.tz);
    within("rx", rx, 29.993684 * DEG, s.rx);
    within("ry", ry, 1.001943 * DEG, s.ry);
    within("rz", rz, 2.005366 * DEG, s.rz);
    let ratio = c.translation.z / c.f;
    assert!((ratio - 28.58).abs() < 0.01, "Tz/f {ratio}");
    assert!(s.tz_over_f > 0.0 && s.tz_over_f < 0.01);
    // Willson's own parameters give 2.401149 px^2; a pixel-space fit can only do better.
    assert!(cal.stats.sse_px2 <= 2.401149);
}

#[test]
fn basic_stage_with_fixed_centre_matches_willson() {
    let (w, i) = load("ncc_cd.dat");
    let fixed = [
        Param::Rotation,
        Param::Tx,
        Param::Ty,
        Param::Cx,
        Param::Cy,
        Param::Sx,
    ]
    .into_iter()
    .fold(ParamSet::EMPTY, ParamSet::with);
    let opts = CalibrationOptions {
        initial: willson_centre(),
        fixed,
        ..Default::default()
    };
    let cal = calibrate_tsai(&w, &i, &star_i(), &opts).unwrap();
    let c = &cal.camera;
    eprintln!(
        "basic: f {} k1 {} T {} sx {} stats {:?}",
        c.f, c.kappa1, c.translation, c.sx, cal.stats
    );
    assert_eq!((c.cx, c.cy), (258.0, 204.0));
    assert!((c.f - 68.1686).abs() <= 0.005 * 68.1686, "f {}", c.f);
    assert_eq!(cal.free.count(), 3);
    assert_eq!(cal.std().cx, 0.0);
    // The linear stage reproduces Willson's sx, Rx, Ry, Tx and Ty of that stage. Rz differs by
    // 0.004 deg because Willson orthonormalises by reading Euler angles off chosen matrix
    // elements, where we take the nearest rotation matrix.
    let lin = &cal.initial_camera;
    assert!((lin.sx - 1.000158).abs() < 2e-6, "sx {}", lin.sx);
    let (rx, ry, rz) = lin.euler_angles();
    assert!(
        (rx / DEG - 29.843070).abs() < 1e-5
            && (ry / DEG - 1.103189).abs() < 1e-5
            && (rz / DEG - 2.001919).abs() < 5e-3,
        "{} {} {}",
        rx / DEG,
        ry / DEG,
        rz / DEG
    );
    // Willson's printed Tx of this stage is b4 |Ty| without the division by sx of eq. (24)
    // (Tx * sx here); Ty agrees to the printed digits.
    assert!(
        (lin.translation.x * lin.sx + 97.408705).abs() < 1e-5,
        "Tx {}",
        lin.translation.x
    );
    assert!(
        (lin.translation.y + 79.794913).abs() < 1e-5,
        "Ty {}",
        lin.translation.y
    );
}

#[test]
fn coplanar_matches_willson() {
    let (w, i) = load("cc_cd.dat");
    let opts = CalibrationOptions {
        initial: willson_centre(),
        ..Default::default()
    };
    let cal = calibrate_tsai(&w, &i, &star_i(), &opts).unwrap();
    assert_eq!(cal.variant, Variant::Coplanar);
    let c = &cal.camera;
    let s = cal.std();
    let (rx, ry, rz) = c.euler_angles();
    eprintln!(
        "coplanar: f {} +- {} k1 {} cx {} cy {} T {} R {} {} {} stats {:?}",
        c.f,
        s.f,
        c.kappa1,
        c.cx,
        c.cy,
        c.translation,
        rx / DEG,
        ry / DEG,
        rz / DEG,
        cal.stats
    );
    assert_eq!(c.sx, 1.0);
    assert!(s.f > 5.0 && s.f < 30.0, "sd f {}", s.f);
    assert!((c.f - 257.13).abs() <= s.f, "f {} sd {}", c.f, s.f);
    assert!(
        (c.translation.z / c.f - 24.436).abs() < 0.02,
        "Tz/f {}",
        c.translation.z / c.f
    );
    assert!(cal.stats.sse_px2 <= 1.213781 + 1e-9);
    let _ = rotation_from_tsai_euler(rx, ry, rz);
}

#[test]
fn coplanar_data_refused_by_noncoplanar_solver() {
    let (w, i) = load("cc_cd.dat");
    let opts = CalibrationOptions {
        variant: Some(Variant::NonCoplanar),
        ..Default::default()
    };
    let err = calibrate_tsai(&w, &i, &star_i(), &opts).unwrap_err();
    assert!(
        matches!(err, CalibrationError::CoplanarPoints { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("use the coplanar variant"));
}

#[test]
fn noncoplanar_data_refused_by_coplanar_solver() {
    let (w, i) = load("ncc_cd.dat");
    let opts = CalibrationOptions {
        variant: Some(Variant::Coplanar),
        ..Default::default()
    };
    let err = calibrate_tsai(&w, &i, &star_i(), &opts).unwrap_err();
    assert!(matches!(err, CalibrationError::NotCoplanar { .. }), "{err}");
}
