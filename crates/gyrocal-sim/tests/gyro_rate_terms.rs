//! The simulated gyro's rate-model terms beyond `K`, `b` and `G` (IEEE Std 952/1431): the
//! scale factors' asymmetry and nonlinearity and the g-squared sensitivity. The simulator's
//! output against the core's model of the same gyro (the 1-g folding of the g-squared matrix),
//! the presets' magnitudes, the draws' order, and the options' checks.

use gyrocal_core::rotation::exp_so3;
use gyrocal_sim::spot_level::gyro_truth;
use gyrocal_sim::{GyroGrade, GyroOptions, MotionState, SimOptions};
use nalgebra::Vector3;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const GRADES: [GyroGrade; 3] = [
    GyroGrade::Consumer,
    GyroGrade::Tactical,
    GyroGrade::Navigation,
];
const DEG_S: f64 = std::f64::consts::PI / 180.0;
const DEG_H: f64 = DEG_S / 3600.0;

fn state(matrix: nalgebra::Matrix3<f64>, rate_body: Vector3<f64>) -> MotionState {
    MotionState {
        angles: [0.0; 3],
        angle_rates: [0.0; 3],
        matrix,
        rate_body,
        origin: Vector3::zeros(),
        velocity: Vector3::zeros(),
    }
}

/// The simulator's output is the core model's: the physical 3 x 6 g-squared matrix folded into
/// the core's 3 x 5 and the bias gives the same output at every attitude of a 1-g field.
#[test]
fn the_simulated_output_is_the_core_models_at_every_attitude_and_rate() {
    let mut rng = StdRng::seed_from_u64(7);
    // Every term non-zero, the new ones well above rounding: a consumer gyro's draws, its
    // g-squared sensitivity 100 times the grade's so that a wrong fold shows at the 1e-2 level.
    let drawn = GyroOptions::preset_drawn(GyroGrade::Consumer, 5);
    let g = GyroOptions {
        g_squared: drawn.g_squared.map(|row| row.map(|v| 100.0 * v)),
        ..drawn
    };
    for v in g.asymmetry.iter().chain(&g.nonlinearity_quadratic) {
        assert!(*v != 0.0);
    }
    for v in g
        .nonlinearity_cubic
        .iter()
        .chain(g.g_squared.iter().flatten())
    {
        assert!(*v != 0.0);
    }
    // The same gyro without the new terms, to show they count.
    let linear = GyroOptions {
        asymmetry: [0.0; 3],
        nonlinearity_quadratic: [0.0; 3],
        nonlinearity_cubic: [0.0; 3],
        g_squared: [[0.0; 6]; 3],
        ..g
    };
    let truth = gyro_truth(&g);
    let mut smallest_effect = f64::INFINITY;
    for _ in 0..1000 {
        let axis = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0));
        let attitude = exp_so3(&(axis * rng.random_range(0.0..std::f64::consts::PI)));
        // Both signs, up to 5 rad/s: the asymmetry and the odd and even powers all count.
        let w = Vector3::from_fn(|_, _| rng.random_range(-5.0..5.0));
        let s = state(attitude, w);
        let f = g.specific_force(&s);
        let (sim, core) = (g.ideal_output(&s), truth.output(&w, &f));
        for i in 0..3 {
            assert!(
                (sim[i] - core[i]).abs() <= 1e-12 * core[i].abs().max(1.0),
                "axis {i}: simulator {} vs core {} at w {w:?}",
                sim[i],
                core[i]
            );
        }
        smallest_effect = smallest_effect.min((sim - linear.ideal_output(&s)).amax());
    }
    assert!(smallest_effect > 1e-6, "{smallest_effect}");
    // Each new term of the core model is the simulator's, the g-squared folded.
    let d = g.g_squared;
    assert_eq!(truth.asymmetry, Vector3::from(g.asymmetry));
    assert_eq!(
        truth.nonlinearity_cubic,
        Vector3::from(g.nonlinearity_cubic)
    );
    for i in 0..3 {
        assert_eq!(truth.g_squared[(i, 0)], d[i][0] - d[i][2]);
        assert_eq!(truth.g_squared[(i, 4)], d[i][5]);
        assert_eq!(truth.bias[i], g.bias[i] + d[i][2] * g.gravity * g.gravity);
    }
}

/// The fixed presets' largest errors are the magnitudes; the draws have them as standard
/// deviations; the magnitudes are the stated data-sheet values.
#[test]
fn presets_carry_the_terms_at_their_grades_magnitudes() {
    for grade in GRADES {
        let m = grade.magnitudes();
        let fixed = GyroOptions::preset(grade);
        // Relative to the magnitudes, the per-axis terms in units of K_ii.
        let asym = |g: &GyroOptions, i: usize| g.asymmetry[i] / (0.5 * m.asymmetry * g.k[i][i]);
        let quad = |g: &GyroOptions, i: usize| {
            g.nonlinearity_quadratic[i] / (m.nonlinearity_quadratic * g.k[i][i])
        };
        let cubic = |g: &GyroOptions, i: usize| {
            g.nonlinearity_cubic[i] / (m.nonlinearity_cubic * g.k[i][i])
        };
        let relative = |g: &GyroOptions| -> Vec<f64> {
            (0..3)
                .flat_map(|i| [asym(g, i), quad(g, i), cubic(g, i)])
                .chain(g.g_squared.iter().flatten().map(|v| v / m.g_squared))
                .collect()
        };
        let r = relative(&fixed);
        for (what, part) in [
            ("asymmetry", [r[0], r[3], r[6]].to_vec()),
            ("quadratic", [r[1], r[4], r[7]].to_vec()),
            ("cubic", [r[2], r[5], r[8]].to_vec()),
            ("g-squared", r[9..].to_vec()),
        ] {
            let top = part.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            assert!((top - 1.0).abs() < 1e-12, "{grade:?} {what}: {part:?}");
            assert!(part.iter().all(|v| *v != 0.0), "{grade:?} {what}: {part:?}");
        }
        // Draws: the same for a seed, different between seeds, of unit spread in units of the
        // magnitudes (30 seeds x 27 elements: the RMS within 10 % is 4 sigma).
        assert_eq!(
            GyroOptions::preset_drawn(grade, 1),
            GyroOptions::preset_drawn(grade, 1)
        );
        let (a, b) = (
            GyroOptions::preset_drawn(grade, 1),
            GyroOptions::preset_drawn(grade, 2),
        );
        assert_ne!(a.asymmetry, b.asymmetry);
        assert_ne!(a.nonlinearity_quadratic, b.nonlinearity_quadratic);
        assert_ne!(a.nonlinearity_cubic, b.nonlinearity_cubic);
        assert_ne!(a.g_squared, b.g_squared);
        let z: Vec<f64> = (0..30)
            .flat_map(|seed| relative(&GyroOptions::preset_drawn(grade, seed)))
            .collect();
        let rms = (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt();
        assert!((rms - 1.0).abs() < 0.1, "{grade:?}: RMS {rms}");
        assert!(z.iter().all(|v| v.abs() < 5.0), "{grade:?}");
        // The nonlinearities reach the same share of the full scale (the range) each.
        let fs = m.range;
        let (q, c) = (
            m.nonlinearity_quadratic * fs,
            m.nonlinearity_cubic * fs * fs,
        );
        assert!((q / c - 1.0).abs() < 1e-12, "{grade:?}: {q} vs {c}");
    }
    // The data-sheet values: ppm, ppm per deg/s, ppm per (deg/s)^2, deg/h/g^2.
    let g2 = gyrocal_sim::STANDARD_GRAVITY * gyrocal_sim::STANDARD_GRAVITY;
    for (grade, want) in [
        (GyroGrade::Consumer, [1000.0, 2.0, 0.004, 36.0]),
        (GyroGrade::Tactical, [50.0, 0.3, 3e-4, 0.1]),
        (GyroGrade::Navigation, [5.0, 0.02, 4e-5, 0.001]),
    ] {
        let m = grade.magnitudes();
        let got = [
            m.asymmetry * 1e6,
            m.nonlinearity_quadratic * 1e6 * DEG_S,
            m.nonlinearity_cubic * 1e6 * DEG_S * DEG_S,
            m.g_squared * g2 / DEG_H,
        ];
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g / w - 1.0).abs() < 1e-12,
                "{grade:?}: {got:?} vs {want:?}"
            );
        }
    }
    // Consumer: 0.1 % of 500 deg/s from each nonlinearity, 0.01 deg/s/g^2.
    let c = GyroGrade::Consumer.magnitudes();
    assert!((c.nonlinearity_quadratic * c.range - 1e-3).abs() < 1e-15);
    assert!((c.g_squared * g2 / DEG_S - 0.01).abs() < 1e-15);
}

/// The new terms are drawn after `K`, `b` and `G`: a seed's `K`, `b` and `G` are what they were
/// before the terms existed (the values of the code before them).
#[test]
fn the_old_draws_are_unchanged() {
    let d = GyroOptions::preset_drawn(GyroGrade::Tactical, 1);
    assert_eq!(
        d.k,
        [
            [
                0.9998204282452139,
                -0.0006556841942899973,
                0.001083558110591726
            ],
            [
                -0.0004434678476341565,
                0.9996892020952032,
                0.00018799794348856692
            ],
            [
                -0.0006716049339606659,
                0.0003578165080405246,
                1.0004048268731078
            ]
        ]
    );
    assert_eq!(
        d.bias,
        [
            2.46506932045866e-6,
            -1.0976855330288671e-6,
            -1.3124154354520743e-6
        ]
    );
    assert_eq!(
        d.g_sensitivity,
        [
            [
                -3.670180294401787e-7,
                -6.641468157327597e-7,
                8.35315924021677e-8
            ],
            [
                -6.115567744787501e-7,
                -3.104485520116832e-7,
                -2.7878871323622226e-7
            ],
            [
                1.0980795369807572e-7,
                -5.918188522747148e-7,
                6.021184388995202e-8
            ]
        ]
    );
}

/// A NaN in any new term is refused, naming the field and the element; the fields are
/// optional in the serde form, and a g-squared matrix of the wrong shape is refused.
#[test]
fn the_terms_are_validated_by_name_and_default_to_zero() {
    let ok = GyroOptions::preset(GyroGrade::Tactical);
    ok.validate().unwrap();
    let nan = f64::NAN;
    let cases = [
        (
            "gyro.asymmetry",
            "element [1]",
            GyroOptions {
                asymmetry: [0.0, nan, 0.0],
                ..ok
            },
        ),
        (
            "gyro.nonlinearity_quadratic",
            "element [2]",
            GyroOptions {
                nonlinearity_quadratic: [0.0, 0.0, nan],
                ..ok
            },
        ),
        (
            "gyro.nonlinearity_cubic",
            "element [0]",
            GyroOptions {
                nonlinearity_cubic: [nan, 0.0, 0.0],
                ..ok
            },
        ),
        (
            "gyro.g_squared",
            "element [2][4]",
            GyroOptions {
                g_squared: {
                    let mut d = ok.g_squared;
                    d[2][4] = f64::INFINITY;
                    d
                },
                ..ok
            },
        ),
    ];
    for (field, element, g) in cases {
        let e = g.validate().unwrap_err().to_string();
        assert!(e.contains(&format!("`{field}`")), "{field}: {e}");
        assert!(e.contains(element), "{field}: {e}");
        let sim = SimOptions {
            gyro: Some(g),
            ..SimOptions::default()
        };
        let e = sim.validate().unwrap_err().to_string();
        assert!(e.contains(&format!("`{field}`")), "{field}: {e}");
    }
    let parsed: GyroOptions =
        serde_json::from_str(r#"{"asymmetry": [1e-4, 0, 0], "g_squared": [[0, 0, 1e-6, 0, 0, 0], [0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0]]}"#)
            .unwrap();
    let mut want = GyroOptions {
        asymmetry: [1e-4, 0.0, 0.0],
        ..GyroOptions::default()
    };
    want.g_squared[0][2] = 1e-6;
    assert_eq!(parsed, want);
    assert_eq!(GyroOptions::default().g_squared, [[0.0; 6]; 3]);
    assert!(serde_json::from_str::<GyroOptions>(r#"{"g_squared": [[0, 0, 0, 0, 0]]}"#).is_err());
}
