//! The batch solver's grid sums of recently flown sessions, kept in this
//! process between leg posts.
//!
//! The sums are derived data: a session is stored without them, so a
//! session read back from SQLite or PostgreSQL would re-sum the whole grid
//! over all its samples on every batch leg. Here they survive between
//! requests, least recently used first out. They check themselves against
//! the legs ([`GridCache`]), so an entry that another replica has overtaken
//! is rebuilt, never wrong: the answers are the same bits with or without it.

use std::collections::HashMap;
use std::sync::{Mutex, MutexGuard, PoisonError};

use crate::storage::SessionId;
use rssi_core::batch::GridCache;

/// Default number of sessions whose grid sums are kept. Each holds 64 bytes
/// per grid cell: 144 KiB with the default 2-D 48 × 48 grid, 36 MiB for 256
/// sessions (a 3-D ROI has a grid per altitude layer).
pub const DEFAULT_GRID_CACHE_SESSIONS: usize = 256;

#[derive(Default)]
struct Entries {
    /// Incremented on every `put`: the last use of each entry.
    clock: u64,
    by_session: HashMap<SessionId, (u64, GridCache)>,
}

/// At most `capacity` sessions' grid sums (0: none kept).
pub struct GridCaches {
    capacity: usize,
    entries: Mutex<Entries>,
}

impl GridCaches {
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity,
            entries: Mutex::new(Entries::default()),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Entries> {
        self.entries.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The sums of `id`, taken out (a concurrent post of the same session then
    /// starts from none, and gets the same answer).
    pub fn take(&self, id: &SessionId) -> Option<GridCache> {
        self.lock().by_session.remove(id).map(|(_, cache)| cache)
    }

    /// Keep the sums of `id`, evicting the least recently kept beyond the capacity.
    pub fn put(&self, id: SessionId, cache: GridCache) {
        if self.capacity == 0 {
            return;
        }
        let mut entries = self.lock();
        entries.clock += 1;
        let clock = entries.clock;
        entries.by_session.insert(id, (clock, cache));
        while entries.by_session.len() > self.capacity {
            let oldest = entries
                .by_session
                .iter()
                .min_by_key(|(_, (used, _))| *used)
                .map(|(id, _)| id.clone());
            match oldest {
                Some(id) => entries.by_session.remove(&id),
                None => break,
            };
        }
    }

    /// Sessions whose sums are kept.
    pub fn len(&self) -> usize {
        self.lock().by_session.len()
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
