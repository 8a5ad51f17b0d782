//! Where bag payloads wait between the worker that sealed them and the one assigned to
//! process them. The orchestrator holds only metadata; a queue holds the bytes. The
//! embedded runtime keeps them in memory; the process mode puts them on Redis shards.

use std::collections::HashMap;
use std::sync::Mutex;

/// A store of bag payloads by id.
pub trait RayQueue: Send + Sync {
    /// Store bag `id`.
    fn put(&self, id: u64, bytes: Vec<u8>);
    /// Remove and return bag `id`, if present.
    fn take(&self, id: u64) -> Option<Vec<u8>>;
}

/// Bags in memory.
#[derive(Default)]
pub struct MemQueue {
    bags: Mutex<HashMap<u64, Vec<u8>>>,
}

impl RayQueue for MemQueue {
    fn put(&self, id: u64, bytes: Vec<u8>) {
        if let Ok(mut b) = self.bags.lock() {
            b.insert(id, bytes);
        }
    }

    fn take(&self, id: u64) -> Option<Vec<u8>> {
        self.bags.lock().ok()?.remove(&id)
    }
}
