//! The Monte Carlo of the gyro estimator on the analytic tactical scenario, at any size: a
//! fixed tactical gyro at 400 Hz against an attitude at 100 Hz with 5" isotropic noise. Prints
//! the statistics, then checks what the runs must show (a panic names the failed check).
//! `scripts/gyro_monte_carlo.sh` runs it and keeps what it prints in `docs/gyro-monte-carlo.md`;
//! the test `monte_carlo_of_the_tactical_scenario` runs it small.
//!
//! ```text
//! cargo run --release -p gyrocal-core --example tactical_monte_carlo -- --runs 100 --seconds 600
//! ```

use gyrocal_test_support::gyro::tactical_monte_carlo;
use gyrocal_test_support::study::StudyArgs;

const USAGE: &str = "usage: tactical_monte_carlo [--runs N (2)] [--seconds S (40)]";

fn main() {
    let args = StudyArgs::from_env(USAGE, &["runs", "seconds"]);
    let study = tactical_monte_carlo(args.get("runs", 2), args.get("seconds", 40.0));
    study.check();
    println!("checks passed");
}
