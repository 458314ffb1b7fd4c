//! The Monte Carlo of the gyro calibration with the image pipeline's noise, at any size: runs
//! of the binned paper rig with the simulator's gyro of a grade (errors drawn per run), the
//! attitude from the spot level (the pipeline's centroid bounds drawn; the default) or from
//! rendered images through the whole image pipeline (`--source rendered`, with speckle and the
//! other real-world effects). Prints one line per run as it ends (stderr), then the statistics,
//! then checks what the runs must show (a panic names the failed check).
//! `scripts/gyro_monte_carlo.sh` runs it and keeps what it prints in `docs/gyro-monte-carlo.md`;
//! the tests `monte_carlo_with_the_pipelines_noise` and `monte_carlo_on_speckled_images` run it
//! small.
//!
//! ```text
//! cargo run --release -p gyrocal-sim --example pipeline_monte_carlo -- \
//!     --runs 10 --seconds 600 --grade tactical --rate-noise estimated
//! cargo run --release -p gyrocal-sim --example pipeline_monte_carlo -- \
//!     --source rendered --speckle 0.3 --runs 12 --seconds 20
//! ```

use gyrocal_sim::GyroGrade;
use gyrocal_test_support::pipeline::{Source, monte_carlo};
use gyrocal_test_support::rendered::SpotEffects;
use gyrocal_test_support::study::StudyArgs;

const USAGE: &str = "usage: pipeline_monte_carlo [--runs N (2)] [--seconds S (30)] \
                     [--grade tactical|navigation|consumer (tactical)] \
                     [--rate-noise estimated|known (estimated)] \
                     [--source spot-level|rendered (spot-level)] rendered only: [--bin B (2)] \
                     [--speckle CONTRAST (0)] [--grain PX (1)] [--per-frame true|false (false)] \
                     [--pool-speckle true|false (true)] \
                     [--ramp DN (0)] [--footprints true|false (false)] \
                     [--gain given|estimated (given)]";

fn fail(message: String) -> ! {
    eprintln!("error: {message}\n{USAGE}");
    std::process::exit(2);
}

fn main() {
    let args = StudyArgs::from_env(
        USAGE,
        &[
            "runs",
            "seconds",
            "grade",
            "rate-noise",
            "source",
            "bin",
            "speckle",
            "grain",
            "per-frame",
            "pool-speckle",
            "ramp",
            "footprints",
            "gain",
        ],
    );
    let grade = args.grade(GyroGrade::Tactical);
    let known = match args.get("rate-noise", "estimated".to_string()).as_str() {
        "known" => true,
        "estimated" => false,
        other => fail(format!(
            "--rate-noise: {other} is neither estimated nor known"
        )),
    };
    let source = match args.get("source", "spot-level".to_string()).as_str() {
        "spot-level" => Source::SpotLevel,
        "rendered" => Source::Rendered(SpotEffects {
            bin: args.get("bin", 2),
            speckle_contrast: args.get("speckle", 0.0),
            speckle_grain_px: args.get("grain", 1.0),
            speckle_per_frame: args.get("per-frame", false),
            pool_speckle: args.get("pool-speckle", true),
            background_ramp_dn: args.get("ramp", 0.0),
            beam_footprint: args.get("footprints", false),
            gain_given: match args.get("gain", "given".to_string()).as_str() {
                "given" => true,
                "estimated" => false,
                other => fail(format!("--gain: {other} is neither given nor estimated")),
            },
            ..SpotEffects::default()
        }),
        other => fail(format!(
            "--source: {other} is neither spot-level nor rendered"
        )),
    };
    let study = monte_carlo(
        source,
        args.get("runs", 2),
        args.get("seconds", 30.0),
        grade,
        known,
    );
    study.check();
    println!("checks passed");
}
