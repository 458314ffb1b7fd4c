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
                     [--pool-speckle true|false (true: each camera's speckle pooled)] \
                     [--f-numbers N,N,... (none: the speckle from the lens instead of \
                     --contrasts)] [--room DN (0: a dark room)] [--ghost FRACTION (0)] \
                     [--blooming true|false (false)] [--spot-electrons E (the simulator's)] \
                     [--spot-sigma-mm S (the simulator's)] \
                     [--stereo-scale true|false (true: the screens' covariances scaled to their \
                     stereo scatter)]";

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
            "f-numbers",
            "room",
            "ghost",
            "blooming",
            "spot-electrons",
            "spot-sigma-mm",
            "stereo-scale",
        ],
    );
    let base = SpotEffects {
        frames: args.get("frames", 500),
        bin: args.get("bin", 2),
        seed: args.get("seed", 18),
        speckle_grain_px: args.get("grain", 1.0),
        speckle_per_frame: args.get("per-frame", false),
        pool_speckle: args.get("pool-speckle", true),
        stereo_scale: args.get("stereo-scale", true),
        room_light_dn: args.get("room", 0.0),
        ghost_fraction: args.get("ghost", 0.0),
        blooming: args.get("blooming", false),
        spot_electrons: args.get_opt("spot-electrons"),
        spot_sigma_mm: args.get_opt("spot-sigma-mm"),
        ..SpotEffects::default()
    };
    let numbers = |flag: &str, default: &str| -> Vec<f64> {
        let list: String = args.get(flag, default.to_string());
        list.split(',')
            .filter(|c| !c.trim().is_empty())
            .map(|c| {
                c.trim().parse().unwrap_or_else(|_| {
                    eprintln!("error: --{flag}: {c} is not a number\n{USAGE}");
                    std::process::exit(2)
                })
            })
            .collect()
    };
    // Each row's speckle: a contrast and grain as given, or a lens' f-number.
    let f_numbers = numbers("f-numbers", "");
    let speckles: Vec<(String, f64, Option<f64>)> = if f_numbers.is_empty() {
        numbers("contrasts", "0,0.3,0.6")
            .into_iter()
            .map(|c| (c.to_string(), c, None))
            .collect()
    } else {
        f_numbers
            .into_iter()
            .map(|n| (format!("f/{n}"), 0.0, Some(n)))
            .collect()
    };
    let ramp: f64 = args.get("ramp", 40.0);
    println!(
        "bin {}, {} frames at 50 Hz, grain {} px, seed {}, room light {} DN, ghosts {}, \
         blooming {}, spot {:?} e- and {:?} mm (default if None)",
        base.bin,
        base.frames,
        base.speckle_grain_px,
        base.seed,
        base.room_light_dn,
        base.ghost_fraction,
        base.blooming,
        base.spot_electrons,
        base.spot_sigma_mm
    );
    println!(
        "| speckle | footprints | ramp DN | gain | posed / seen | NSE (3) | RMS error y/p/r \" | \
         RMS std y/p/r \" | stray blobs set aside (frames) | lost frames |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for (label, c, f_number) in &speckles {
        for (footprint, ramp_dn) in [(false, 0.0), (true, ramp)] {
            for gain in [true, false] {
                let e = SpotEffects {
                    speckle_contrast: *c,
                    speckle_f_number: *f_number,
                    speckle_grain_px: if f_number.is_some() {
                        1.0
                    } else {
                        base.speckle_grain_px
                    },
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
                    "| {label} | {} | {ramp_dn} | {} | {} / {} | {:.2} | {} | {} | {} ({}) | {} |",
                    if footprint { "yes" } else { "no" },
                    if gain { "given" } else { "estimated" },
                    r.posed,
                    r.seen,
                    r.nse,
                    f(r.rms_error_arcsec),
                    f(r.rms_std_arcsec),
                    r.stray_blobs,
                    r.stray_frames,
                    if lost.is_empty() { "-".into() } else { lost }
                );
                for n in &r.noise {
                    eprintln!("  {}", n.summary());
                }
                for sp in r
                    .speckle
                    .iter()
                    .filter(|sp| sp.spots[1] > 0 || sp.speckle.is_some())
                {
                    eprintln!("  {}", sp.summary());
                }
                for s in &r.stereo {
                    eprintln!("  {}", s.summary());
                }
                eprintln!(
                    "  centroid NSE per camera (2 expected): {}",
                    r.centroid_nse
                        .iter()
                        .map(|(id, v, n)| format!("{id} {v:.2} ({n})"))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
                if let Some(first) = &r.first_failure {
                    eprintln!("  first lost: {first}");
                }
            }
        }
    }
}
