//! Long calls (`simulate`, `read_recording`, `calibrate_gyro`) run on a worker thread while the
//! calling thread, which holds the GIL only briefly, polls Python's signal handlers every
//! ~50 ms and reports progress: Ctrl-C then raises `KeyboardInterrupt` within a poll, not when
//! the work ends, and a progress callback runs on the caller's thread, never on the worker.
//!
//! On an interrupt the worker is asked to stop through `gyrocal_output::interrupt` (the flag the
//! simulator's and the pipeline's loops poll between frames, the gyro fit between its
//! iterations, and every output checks before it is renamed into place), and the caller waits
//! for it, so nothing is left half written and nothing runs on.

use crate::convert::value_error;
use pyo3::exceptions::{PyTypeError, PyUserWarning};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::Duration;

/// How often the caller looks at signals and progress.
const POLL: Duration = Duration::from_millis(50);

/// Progress shared between the worker (which stores it) and the caller (which reports it).
#[derive(Debug, Default)]
pub(crate) struct Counter {
    done: AtomicU64,
    total: AtomicU64,
}

impl Counter {
    /// Records `done` of `total` (called by the worker, as often as it likes).
    pub(crate) fn set(&self, done: u64, total: u64) {
        self.total.store(total, Ordering::Relaxed);
        self.done.store(done, Ordering::Relaxed);
    }

    fn get(&self) -> (u64, u64) {
        (
            self.done.load(Ordering::Relaxed),
            self.total.load(Ordering::Relaxed),
        )
    }
}

/// What the `progress` argument asked for.
pub(crate) enum Reporter {
    /// Nothing (None or False).
    Silent,
    /// A callable, called as `progress(done, total)`.
    Callback(Py<PyAny>),
    /// A tqdm bar (`progress=True` with tqdm installed), created at the first report.
    Bar {
        desc: &'static str,
        unit: &'static str,
        bar: Option<Py<PyAny>>,
    },
}

impl Reporter {
    /// The `progress` argument: None or False (silent), True (a tqdm bar, or a warning and
    /// nothing when tqdm is not installed) or a callable taking (done, total).
    pub(crate) fn from_arg(
        obj: Option<&Bound<'_, PyAny>>,
        desc: &'static str,
        unit: &'static str,
    ) -> PyResult<Self> {
        let Some(obj) = obj.filter(|o| !o.is_none()) else {
            return Ok(Reporter::Silent);
        };
        if let Ok(b) = obj.cast::<PyBool>() {
            if !b.is_true() {
                return Ok(Reporter::Silent);
            }
            let py = obj.py();
            if py.import("tqdm.auto").is_err() {
                // A progress bar is a convenience: its absence must not stop the work.
                PyErr::warn(
                    py,
                    &py.get_type::<PyUserWarning>(),
                    c"progress=True shows a tqdm bar, but tqdm is not installed (pip install tqdm); going on without one",
                    1,
                )?;
                return Ok(Reporter::Silent);
            }
            return Ok(Reporter::Bar {
                desc,
                unit,
                bar: None,
            });
        }
        if obj.is_callable() {
            return Ok(Reporter::Callback(obj.clone().unbind()));
        }
        Err(PyTypeError::new_err(format!(
            "progress must be None, True, False or a callable taking (done, total); got {}",
            crate::convert::describe(obj)
        )))
    }

    fn report(&mut self, py: Python<'_>, done: u64, total: u64) -> PyResult<()> {
        match self {
            Reporter::Silent => Ok(()),
            Reporter::Callback(f) => f.call1(py, (done, total)).map(drop),
            Reporter::Bar { desc, unit, bar } => {
                let bar = match bar {
                    Some(b) => b.bind(py).clone(),
                    None => {
                        let kwargs = PyDict::new(py);
                        kwargs.set_item("total", total)?;
                        kwargs.set_item("desc", *desc)?;
                        kwargs.set_item("unit", *unit)?;
                        let b = py
                            .import("tqdm.auto")?
                            .getattr("tqdm")?
                            .call((), Some(&kwargs))?;
                        *bar = Some(b.clone().unbind());
                        b
                    }
                };
                bar.setattr("total", total)?;
                let n: u64 = bar.getattr("n")?.extract()?;
                bar.call_method1("update", (done.saturating_sub(n),))?;
                Ok(())
            }
        }
    }

    fn close(&mut self, py: Python<'_>) {
        if let Reporter::Bar { bar: Some(b), .. } = self {
            // Closing only redraws the bar: a failure there must not hide the call's outcome.
            let _ = b.call_method0(py, "close");
        }
    }
}

/// Runs `work` on a worker thread, polling signals and reporting progress from the calling
/// thread; returns its result, or the exception a signal handler (Ctrl-C: KeyboardInterrupt)
/// or the progress callback raised. A panic of the worker is resumed on the calling thread,
/// where pyo3 turns it into an exception.
pub(crate) fn run<T: Send + 'static>(
    py: Python<'_>,
    mut reporter: Reporter,
    work: impl FnOnce(&Counter) -> T + Send + 'static,
) -> PyResult<T> {
    let counter = Arc::new(Counter::default());
    let (tx, rx) = mpsc::channel();
    let worker = {
        let counter = Arc::clone(&counter);
        std::thread::Builder::new()
            .name("gyrocal-call".into())
            .spawn(move || {
                // The receiver is gone only when the caller abandoned the work.
                let _ = tx.send(work(&counter));
            })
            .map_err(|e| value_error(format!("cannot start a worker thread: {e}")))?
    };
    let mut reported = (u64::MAX, u64::MAX);
    let mut rx = rx;
    let outcome = loop {
        // The receiver is not Sync: it goes to the detached closure and back.
        let (got, back) = py.detach(move || (rx.recv_timeout(POLL), rx));
        rx = back;
        match got {
            Ok(value) => break Ok(value),
            Err(RecvTimeoutError::Disconnected) => {
                // The worker ended without a result: it panicked.
                match worker.join() {
                    Err(payload) => std::panic::resume_unwind(payload),
                    Ok(()) => break Err(value_error("the worker thread ended without a result")),
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
        }
        let now = counter.get();
        let checked = py.check_signals().and_then(|()| {
            if now != reported && now.1 > 0 {
                reported = now;
                reporter.report(py, now.0, now.1)
            } else {
                Ok(())
            }
        });
        if let Err(e) = checked {
            let first = !gyrocal_output::interrupt::request();
            // Waits for the worker to notice (between two frames), so that no output is
            // left half written; its own "interrupted" error is dropped for the signal's.
            py.detach(move || {
                let _ = rx.recv();
            });
            if first {
                gyrocal_output::interrupt::clear();
            }
            reporter.close(py);
            return Err(e);
        }
    };
    // The last report says the work is complete, whatever the worker's last count was.
    let (_, total) = counter.get();
    let finished = match &outcome {
        Ok(_) if total > 0 && reported != (total, total) => reporter.report(py, total, total),
        _ => Ok(()),
    };
    reporter.close(py);
    finished?;
    outcome
}
