//! Cooperative cancellation of a solve (issue 12): a solve that outlives its
//! time limit stops early instead of holding its CPU and its permit.
//!
//! The caller (the service's solver pool) runs the solve inside
//! [`with_cancel`] on its thread; the long loops of the core (PSO
//! iterations, LM evaluations, batch multistarts, grid updates) ask
//! [`cancelled`] and stop at the next safe point. A cancelled solve returns
//! an answer of no value, which the caller must discard: cancellation is
//! only ever asked for once the caller has given up on the result. Without a
//! flag (every use outside the service) nothing changes, bit for bit.

use std::cell::RefCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Shared between the thread that solves and the one that gives up on it.
#[derive(Debug, Clone, Default)]
pub struct CancelFlag(Arc<AtomicBool>);

impl CancelFlag {
    pub fn new() -> Self {
        Self::default()
    }

    /// Ask the solve to stop at its next check.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::Relaxed);
    }

    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

thread_local! {
    static CURRENT: RefCell<Option<CancelFlag>> = const { RefCell::new(None) };
}

/// Resets the thread's flag when `with_cancel` ends, also by a panic.
struct Reset(Option<CancelFlag>);

impl Drop for Reset {
    fn drop(&mut self) {
        let previous = self.0.take();
        CURRENT.with(|c| *c.borrow_mut() = previous);
    }
}

/// Run `work` on this thread with `flag` as its cancellation flag.
pub fn with_cancel<T>(flag: &CancelFlag, work: impl FnOnce() -> T) -> T {
    let previous = CURRENT.with(|c| c.borrow_mut().replace(flag.clone()));
    let _reset = Reset(previous);
    work()
}

/// Whether the solve running on this thread was asked to stop.
pub fn cancelled() -> bool {
    CURRENT.with(|c| c.borrow().as_ref().is_some_and(CancelFlag::is_cancelled))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flag_is_seen_inside_only() {
        let flag = CancelFlag::new();
        assert!(!cancelled());
        with_cancel(&flag, || {
            assert!(!cancelled());
            flag.cancel();
            assert!(cancelled());
        });
        assert!(!cancelled());
    }
}
