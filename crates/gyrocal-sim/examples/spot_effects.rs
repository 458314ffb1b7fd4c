//! The rendered pipeline on spots with real-world effects: speckle, the beams' oblique
//! footprints, a background ramp, with and without the gain in the rig file, at any binning.
//! Prints one row per case: the frames posed of those with every spot seen, the mean rotation
//! NSE (3 expected), the RMS error and reported std per axis, and why frames were lost.
//! `docs/pipeline.md` ("Speckle") keeps its table; `tests/speckle_pipeline.rs` runs cases small.
//!
//! ```text
//! cargo run --release -p gyrocal-sim --example spot_effects -- --frames 500 --bin 2
//! ```

use gyrocal_test_support::rendered::{SpotEffects, rendered_attitude};
use gyrocal_test_support::study::StudyArgs;

const USAGE: &str = "usage: spot_effects [--frames N (500)] [--bin B (2)] [--seed S (18)] \
                     [--grain PX (1)] [--contrasts C,C,... (0,0.3,0.6)] [--ramp DN (40)] \
                     [--per-frame true|false (false: the speckle fixed to the screens)] \
                     [--pool-speckle true|false (true: each camera's speckle pooled)]";

fn main() {
    let args = StudyArgs::from_env(
        USAGE,
        &[
            "frames",
            "bin",
            "seed",
            "grain",
            "contrasts",
            "ramp",
            "per-frame",
            "pool-speckle",
        ],
    );
    let base = SpotEffects {
        frames: args.get("frames", 500),
        bin: args.get("bin", 2),
        seed: args.get("seed", 18),
        speckle_grain_px: args.get("grain", 1.0),
        speckle_per_frame: args.get("per-frame", false),
        pool_speckle: args.get("pool-speckle", true),
        ..SpotEffects::default()
    };
    let contrasts: Vec<f64> = args
        .get("contrasts", "0,0.3,0.6".to_string())
        .split(',')
        .map(|c| {
            c.trim().parse().unwrap_or_else(|_| {
                eprintln!("error: --contrasts: {c} is not a number\n{USAGE}");
                std::process::exit(2)
            })
        })
        .collect();
    let ramp: f64 = args.get("ramp", 40.0);
    println!(
        "bin {}, {} frames at 50 Hz, grain {} px, seed {}",
        base.bin, base.frames, base.speckle_grain_px, base.seed
    );
    println!(
        "| speckle | footprints | ramp DN | gain | posed / seen | NSE (3) | RMS error y/p/r \" | \
         RMS std y/p/r \" | lost frames |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for &c in &contrasts {
        for (footprint, ramp_dn) in [(false, 0.0), (true, ramp)] {
            for gain in [true, false] {
                let e = SpotEffects {
                    speckle_contrast: c,
                    beam_footprint: footprint,
                    background_ramp_dn: ramp_dn,
                    gain_given: gain,
                    ..base
                };
                let r = rendered_attitude(&e);
                let f = |v: [f64; 3]| format!("{:.1} / {:.1} / {:.1}", v[0], v[1], v[2]);
                let lost = r
                    .failures
                    .iter()
                    .map(|(k, n)| format!("{n}: {k}"))
                    .collect::<Vec<_>>()
                    .join("; ");
                println!(
                    "| {c} | {} | {ramp_dn} | {} | {} / {} | {:.2} | {} | {} | {} |",
                    if footprint { "yes" } else { "no" },
                    if gain { "given" } else { "estimated" },
                    r.posed,
                    r.seen,
                    r.nse,
                    f(r.rms_error_arcsec),
                    f(r.rms_std_arcsec),
                    if lost.is_empty() { "-".into() } else { lost }
                );
                for n in &r.noise {
                    eprintln!("  {}", n.summary());
                }
                for sp in r.speckle.iter().filter(|sp| sp.spots[1] > 0) {
                    eprintln!("  {}", sp.summary());
                }
                if let Some(first) = &r.first_failure {
                    eprintln!("  first lost: {first}");
                }
            }
        }
    }
}
