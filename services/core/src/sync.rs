//! Locking shared by the services' callbacks and tasks.

use std::sync::{Mutex, MutexGuard};

/// Locks `m`, taking over a poisoned lock: a poisoned lock only means that a callback or
/// task panicked while holding it, and every state kept behind one of ours (counters,
/// flags, what a subscriber heard) is valid between any two of its updates.
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}
