//! Scheduling owned by the caller: the core runs no threads of its own.
//!
//! The work that splits (the gyro fit's passes over chunks of the chained intervals, its coarse
//! clock-offset search over candidate offsets) is written as `n` independent jobs whose results
//! are combined in index order, so the result is the same bits whoever runs the jobs, on however
//! many threads. An [`Executor`] runs them: [`Serial`] one after the other on the calling thread;
//! the crates above the core drive a thread pool (rayon) through the same trait.

#[cfg(feature = "alloc")]
use alloc::vec::Vec;

/// Runs `n` independent jobs and returns their results in index order.
///
/// An implementation may run the jobs in any order, on any threads, as long as the returned
/// vector holds `f(0), f(1), ..., f(n - 1)` in that order: the core combines them in index
/// order, so its results do not depend on the executor. With rayon:
///
/// ```ignore
/// struct Rayon;
/// impl Executor for Rayon {
///     fn map<T: Send, F: Fn(usize) -> T + Sync>(&self, n: usize, f: F) -> Vec<T> {
///         use rayon::prelude::*;
///         (0..n).into_par_iter().map(f).collect()
///     }
/// }
/// ```
#[cfg(feature = "alloc")]
pub trait Executor: Sync {
    /// `[f(0), f(1), ..., f(n - 1)]`.
    fn map<T: Send, F: Fn(usize) -> T + Sync>(&self, n: usize, f: F) -> Vec<T>;

    /// Whether the caller wants the work stopped (Ctrl-C): polled between the iterations of a
    /// long computation, which then returns its "stopped" error. Never, by default.
    fn stop_requested(&self) -> bool {
        false
    }
}

/// The jobs one after the other on the calling thread.
#[cfg(feature = "alloc")]
#[derive(Debug, Clone, Copy, Default)]
pub struct Serial;

#[cfg(feature = "alloc")]
impl Executor for Serial {
    fn map<T: Send, F: Fn(usize) -> T + Sync>(&self, n: usize, f: F) -> Vec<T> {
        (0..n).map(f).collect()
    }
}

#[cfg(feature = "alloc")]
impl<E: Executor + ?Sized> Executor for &E {
    fn map<T: Send, F: Fn(usize) -> T + Sync>(&self, n: usize, f: F) -> Vec<T> {
        (**self).map(n, f)
    }

    fn stop_requested(&self) -> bool {
        (**self).stop_requested()
    }
}

/// How the core's own code runs `n` jobs: their results handed to `sink` in index order. The
/// serial form, [`Inline`], needs no allocator (every solver works without one); an [`Executor`]
/// is reached through [`Mapped`].
pub(crate) trait Jobs: Sync {
    fn run<T: Send, F: Fn(usize) -> T + Sync>(&self, n: usize, f: F, sink: impl FnMut(T));

    /// [`Executor::stop_requested`].
    fn stop_requested(&self) -> bool {
        false
    }
}

/// The jobs in order on the calling thread, each result handed on as it comes: no allocation.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Inline;

impl Jobs for Inline {
    #[inline]
    fn run<T: Send, F: Fn(usize) -> T + Sync>(&self, n: usize, f: F, mut sink: impl FnMut(T)) {
        for i in 0..n {
            sink(f(i));
        }
    }
}

/// The jobs through an [`Executor`], its results handed on in index order.
#[cfg(feature = "alloc")]
#[derive(Debug, Clone, Copy)]
pub(crate) struct Mapped<'a, E: ?Sized>(pub(crate) &'a E);

#[cfg(feature = "alloc")]
impl<E: Executor + ?Sized> Jobs for Mapped<'_, E> {
    fn run<T: Send, F: Fn(usize) -> T + Sync>(&self, n: usize, f: F, sink: impl FnMut(T)) {
        self.0.map(n, f).into_iter().for_each(sink);
    }

    fn stop_requested(&self) -> bool {
        self.0.stop_requested()
    }
}
