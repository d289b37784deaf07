//! File writes that a crash or a hostile path cannot turn into damage.
//!
//! - [`atomic_write`]: a reader never sees a half-written checkpoint or result; a path that
//!   is a symbolic link is written through to its target (the link stays), and a device or
//!   FIFO is written into, never replaced by a regular file.
//! - [`DirLock`]: a directory (a training run) belongs to one process at a time; the lock
//!   goes with the process, so a killed run can be resumed at once.

mod lock;
mod write;

pub use lock::{DirLock, LockError, remove_stale_temporaries};
pub use write::{atomic_write, resolve_links};
