//! The one parallel mechanism above the core: rayon's work-stealing pool. The core runs no
//! threads; where its work splits (the gyro fit's passes, its clock-offset search) it takes an
//! [`Executor`], and [`Rayon`] is the one the command line, the viewer and the Python package
//! give it. Results do not depend on the number of threads: the core combines the jobs'
//! results in index order.

use gyrocal_core::gyro::{AttitudeSample, GyroError, GyroFit, GyroFitOptions, GyroSample};
use gyrocal_core::parallel::Executor;
use rayon::prelude::*;

/// The core's jobs on rayon's pool (the current one: a caller's `ThreadPool::install` chooses
/// its size).
#[derive(Debug, Clone, Copy, Default)]
pub struct Rayon;

impl Executor for Rayon {
    fn map<T: Send, F: Fn(usize) -> T + Sync>(&self, n: usize, f: F) -> Vec<T> {
        // `F` is `Sync`, not necessarily `Send`: the workers share it by reference.
        let f = &f;
        (0..n).into_par_iter().map(f).collect()
    }

    /// A Ctrl-C (`gyrocal_output::interrupt`) stops the core's long computations too.
    fn stop_requested(&self) -> bool {
        gyrocal_output::interrupt::requested()
    }
}

/// [`gyrocal_core::gyro::calibrate_gyro`] with its passes on rayon's pool.
pub fn calibrate_gyro(
    att: &[AttitudeSample],
    gyro: &[GyroSample],
    options: &GyroFitOptions,
) -> Result<GyroFit, GyroError> {
    gyrocal_core::gyro::calibrate_gyro_with(att, gyro, options, &Rayon)
}
