//! Atomic file writes: a reader never sees a half-written checkpoint or result (the
//! implementation, shared with `trajdata`'s cache, lives in the `fsio` crate).

pub use fsio::{DirLock, LockError, atomic_write, remove_stale_temporaries};
