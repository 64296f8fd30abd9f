//! Per-session values kept in this process, least recently used out first:
//! the shape of both caches of derived session data (the decoded sessions of
//! the SQL stores, the batch grid sums of the service).

use std::collections::HashMap;

use super::SessionId;

/// Values by session, each with the tick of its last use.
#[derive(Debug)]
pub struct RecentlyUsed<V> {
    clock: u64,
    by_session: HashMap<SessionId, (u64, V)>,
}

impl<V> Default for RecentlyUsed<V> {
    fn default() -> Self {
        Self {
            clock: 0,
            by_session: HashMap::new(),
        }
    }
}

impl<V> RecentlyUsed<V> {
    fn tick(&mut self) -> u64 {
        self.clock += 1;
        self.clock
    }

    /// The value of `id`, now the most recently used.
    pub fn get_mut(&mut self, id: &SessionId) -> Option<&mut V> {
        let now = self.tick();
        let (used, value) = self.by_session.get_mut(id)?;
        *used = now;
        Some(value)
    }

    /// Keep `value` for `id` as the most recently used; the value it replaces.
    pub fn insert(&mut self, id: SessionId, value: V) -> Option<V> {
        let now = self.tick();
        self.by_session.insert(id, (now, value)).map(|(_, v)| v)
    }

    pub fn remove(&mut self, id: &SessionId) -> Option<V> {
        self.by_session.remove(id).map(|(_, v)| v)
    }

    /// Take out the least recently used value.
    pub fn pop_oldest(&mut self) -> Option<V> {
        self.pop_oldest_entry().map(|(_, v)| v)
    }

    /// Take out the least recently used value, with its session.
    pub fn pop_oldest_entry(&mut self) -> Option<(SessionId, V)> {
        let oldest = self
            .by_session
            .iter()
            .min_by_key(|(_, (used, _))| *used)
            .map(|(id, _)| id.clone())?;
        let value = self.remove(&oldest)?;
        Some((oldest, value))
    }

    pub fn contains(&self, id: &SessionId) -> bool {
        self.by_session.contains_key(id)
    }

    pub fn len(&self) -> usize {
        self.by_session.len()
    }

    pub fn is_empty(&self) -> bool {
        self.by_session.is_empty()
    }
}
