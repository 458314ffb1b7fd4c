//! # gyrocal-output
//!
//! Every file gyrocal writes goes through here, so that a reader never sees a half-written
//! file, an existing file is replaced only when the caller says so, and a run stopped by Ctrl-C
//! leaves each output either absent or complete.
//!
//! - [`write`]: atomic writes (a temporary file beside the destination, renamed into place).
//! - [`interrupt`]: the process-wide stop request that long loops poll.

pub mod interrupt;
pub mod write;

pub use write::{WriteError, write_atomic};
