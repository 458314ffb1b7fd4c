//! What the paper's free swing resolves of the rate model's further terms (the scale factors'
//! asymmetry and nonlinearity, the g-squared term): spot-level runs of the binned paper rig
//! with the simulator's gyro of a grade (errors drawn per run, these terms among them), fitted
//! with the full rate model and with the static one. `scripts/rate_model_monte_carlo.sh` runs
//! it and keeps what it prints in `docs/rate-model-monte-carlo.md`; the test
//! `the_free_swing_resolves_the_rate_terms_it_claims` runs it small.
//!
//! ```text
//! cargo run --release -p gyrocal-sim --example rate_model_monte_carlo -- \
//!     --runs 6 --seconds 600 --grade consumer
//! ```

use gyrocal_sim::GyroGrade;
use gyrocal_test_support::rate_model::rate_model_study;
use gyrocal_test_support::study::StudyArgs;

const USAGE: &str = "usage: rate_model_monte_carlo [--runs N (2)] [--seconds S (60)] \
                     [--grade tactical|navigation|consumer (consumer)]";

fn main() {
    let args = StudyArgs::from_env(USAGE, &["runs", "seconds", "grade"]);
    let grade = args.grade(GyroGrade::Consumer);
    rate_model_study(args.get("runs", 2), args.get("seconds", 60.0), grade);
}
