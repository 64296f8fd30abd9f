//! A temporary directory for a test's SQLite file, shared by the test crates
//! that need one (included with `#[path]`).

use std::path::PathBuf;

/// A fresh temporary directory, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!(
            "rssi-locator-{tag}-{}-{:016x}",
            std::process::id(),
            rssi_locator::storage::random_u64()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    pub fn sqlite_url(&self) -> String {
        format!("sqlite://{}", self.0.join("rssi-locator.db").display())
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
