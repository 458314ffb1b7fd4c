//! The Monte Carlo of the gyro calibration with the image pipeline's noise, at any size:
//! spot-level runs of the binned paper rig with the simulator's gyro of a grade (errors drawn
//! per run). Prints one line per run as it ends (stderr), then the statistics, then checks
//! what the runs must show (a panic names the failed check). `scripts/gyro_monte_carlo.sh` runs
//! it and keeps what it prints in `docs/gyro-monte-carlo.md`; the test
//! `monte_carlo_with_the_pipelines_noise` runs it small.
//!
//! ```text
//! cargo run --release -p gyrocal-sim --example pipeline_monte_carlo -- \
//!     --runs 10 --seconds 600 --grade tactical --rate-noise estimated
//! ```

use gyrocal_sim::GyroGrade;
use gyrocal_test_support::pipeline::pipeline_monte_carlo;
use gyrocal_test_support::study::StudyArgs;

const USAGE: &str = "usage: pipeline_monte_carlo [--runs N (2)] [--seconds S (30)] \
                     [--grade tactical|navigation|consumer (tactical)] \
                     [--rate-noise estimated|known (estimated)]";

fn main() {
    let args = StudyArgs::from_env(USAGE, &["runs", "seconds", "grade", "rate-noise"]);
    let grade = args.grade(GyroGrade::Tactical);
    let known = match args.get("rate-noise", "estimated".to_string()).as_str() {
        "known" => true,
        "estimated" => false,
        other => {
            eprintln!("error: --rate-noise: {other} is neither estimated nor known\n{USAGE}");
            std::process::exit(2);
        }
    };
    let study = pipeline_monte_carlo(args.get("runs", 2), args.get("seconds", 30.0), grade, known);
    study.check();
    println!("checks passed");
}
