//! The batch solver's grid sums of recently flown sessions, kept in this
//! process between leg posts.
//!
//! The sums are derived data: a session is stored without them, so a
//! session read back from SQLite or PostgreSQL would re-sum the whole grid
//! over all its samples on every batch leg. Here they survive between
//! requests, least recently used first out. They check themselves against
//! the legs ([`GridCache`]), so an entry that another replica has overtaken
//! is rebuilt, never wrong: the answers are the same bits with or without it.

use std::sync::{Mutex, MutexGuard, PoisonError};

use crate::storage::SessionId;
use crate::storage::recently_used::RecentlyUsed;
use rssi_core::batch::GridCache;

/// Default number of sessions whose grid sums are kept. Each holds 56 bytes
/// per grid cell: 126 KiB with the default 2-D 48 × 48 grid, 31.5 MiB for 256
/// sessions (a 3-D ROI has a grid per altitude layer), and about 72 bytes
/// more per cell whose exact sums a start selection needed (10–321 cells,
/// median 119, over the golden flights' legs: docs/PERFORMANCE.md).
pub const DEFAULT_GRID_CACHE_SESSIONS: usize = 256;

/// At most `capacity` sessions' grid sums (0: none kept).
pub struct GridCaches {
    capacity: usize,
    entries: Mutex<RecentlyUsed<GridCache>>,
}

impl GridCaches {
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity,
            entries: Mutex::new(RecentlyUsed::default()),
        }
    }

    fn lock(&self) -> MutexGuard<'_, RecentlyUsed<GridCache>> {
        self.entries.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The sums of `id`, taken out (a concurrent post of the same session then
    /// starts from none, and gets the same answer).
    pub fn take(&self, id: &SessionId) -> Option<GridCache> {
        self.lock().remove(id)
    }

    /// Keep the sums of `id`, evicting the least recently kept beyond the capacity.
    pub fn put(&self, id: SessionId, cache: GridCache) {
        if self.capacity == 0 {
            return;
        }
        let mut entries = self.lock();
        entries.insert(id, cache);
        while entries.len() > self.capacity && entries.pop_oldest().is_some() {}
    }

    /// Sessions whose sums are kept.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_most_recent_sessions_up_to_its_capacity() {
        let caches = GridCaches::new(2);
        let ids: Vec<SessionId> = (0..3).map(|_| SessionId::generate()).collect();
        for id in &ids {
            caches.put(id.clone(), GridCache::default());
        }
        assert_eq!(caches.len(), 2);
        assert!(caches.take(&ids[0]).is_none(), "the oldest was evicted");
        assert!(caches.take(&ids[2]).is_some());
        assert!(caches.take(&ids[2]).is_none(), "taken out");
        let none = GridCaches::new(0);
        none.put(ids[0].clone(), GridCache::default());
        assert!(none.is_empty());
    }
}
