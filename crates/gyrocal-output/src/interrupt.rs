//! Stopping a long run cleanly (Ctrl-C): the front end's signal handler calls [`request`];
//! long loops (the pipeline's frames, the simulator's frames) poll [`requested`] and return an
//! error, and every output is refused at the moment it would be renamed into place, so an
//! interrupted run leaves each output either absent (its temporary file deleted as the error
//! unwinds) or complete. An existing file is never touched by a run that was interrupted
//! before replacing it.
//!
//! One flag for the process: a signal is process-wide, and so is the wish to stop.

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Asks every long loop to stop and every output not yet in place to be abandoned. Returns
/// whether a stop had already been requested (a second Ctrl-C: the caller may exit at once).
pub fn request() -> bool {
    REQUESTED.swap(true, Ordering::SeqCst)
}

/// Whether a stop was requested.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

/// Withdraws a request (for a host that handles the interruption and goes on, as an
/// interactive Python session does).
pub fn clear() {
    REQUESTED.store(false, Ordering::SeqCst);
}

/// The error of work stopped by a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("interrupted: stopped before finishing (outputs not yet in place were not written)")]
pub struct Interrupted;

/// `Err(Interrupted)` once a stop was requested.
pub fn check() -> Result<(), Interrupted> {
    if requested() {
        Err(Interrupted)
    } else {
        Ok(())
    }
}
