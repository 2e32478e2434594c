//! Work that can take long (planning, file imports, geometry checks,
//! password hashing) runs here: on tokio's blocking threads, never on the
//! async workers that answer every other request, and bounded.
//!
//! A [`Pool`] lets `permits` jobs run at once and `queue` more wait; a job
//! beyond that is refused at once with a 503 and `Retry-After` rather than
//! held (each waiting request holds its body, up to the 10 MiB limit). The
//! server has two pools: one for CPU work (a core fewer than the machine
//! has) and one for argon2 checks (19 MiB of memory each).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use axum::http::StatusCode;
use tokio::sync::Semaphore;

use crate::http::ApiError;

/// A bounded set of blocking jobs.
#[derive(Clone)]
pub struct Pool {
    what: &'static str,
    running: Arc<Semaphore>,
    /// Jobs running or waiting.
    admitted: Arc<AtomicUsize>,
    limit: usize,
}

/// Releases a job's place when it ends, however it ends.
struct Admitted(Arc<AtomicUsize>);

impl Drop for Admitted {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

impl Pool {
    /// `permits` jobs at once (at least one), `queue` more waiting.
    pub fn new(what: &'static str, permits: usize, queue: usize) -> Self {
        let permits = permits.max(1);
        Self {
            what,
            running: Arc::new(Semaphore::new(permits)),
            admitted: Arc::default(),
            limit: permits + queue,
        }
    }

    /// Runs `f` on a blocking thread once a permit is free; a 503 when the
    /// queue is full.
    pub async fn run<T, F>(&self, f: F) -> Result<T, ApiError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        let before = self.admitted.fetch_add(1, Ordering::AcqRel);
        let place = Admitted(self.admitted.clone());
        if before >= self.limit {
            return Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                format!(
                    "the server is busy with {} ({before} waiting or running): try again shortly",
                    self.what
                ),
            )
            .retry_after(1));
        }
        let permit = self
            .running
            .clone()
            .acquire_owned()
            .await
            .map_err(|_| ApiError::internal("the work pool is closed"))?;
        tokio::task::spawn_blocking(move || {
            let _held = (permit, place);
            f()
        })
        .await
        .map_err(|e| {
            tracing::error!(job = self.what, "failed: {e}");
            ApiError::internal(format!("{} failed", self.what))
        })
    }
}

/// The server's pools.
#[derive(Clone)]
pub struct Pools {
    /// Planning, imports, geometry: one fewer at once than there are cores
    /// (at least one), so that a core is left for the async workers that
    /// answer everyone else.
    pub cpu: Pool,
    /// Password checks (argon2id, 19 MiB each).
    pub password: Pool,
}

impl Pools {
    pub fn new(password_checks: usize) -> Self {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        Self {
            cpu: Pool::new("planning and imports", cores.saturating_sub(1), 16),
            password: Pool::new("password checks", password_checks, 64),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_full_queue_is_refused_and_places_come_back() {
        let pool = Pool::new("tests", 1, 1);
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let rx = Arc::new(std::sync::Mutex::new(rx));
        let blocker = |rx: Arc<std::sync::Mutex<std::sync::mpsc::Receiver<()>>>| {
            move || {
                rx.lock().unwrap().recv().unwrap();
                7
            }
        };
        let (p1, p2) = (pool.clone(), pool.clone());
        let a = tokio::spawn({
            let rx = rx.clone();
            async move { p1.run(blocker(rx)).await }
        });
        // Wait until the first job holds its place.
        while pool.admitted.load(Ordering::Acquire) < 1 {
            tokio::task::yield_now().await;
        }
        let b = tokio::spawn({
            let rx = rx.clone();
            async move { p2.run(blocker(rx)).await }
        });
        while pool.admitted.load(Ordering::Acquire) < 2 {
            tokio::task::yield_now().await;
        }
        let e = pool.run(|| 0).await.expect_err("queue full");
        assert_eq!(e.status, StatusCode::SERVICE_UNAVAILABLE);
        tx.send(()).unwrap();
        tx.send(()).unwrap();
        assert_eq!(a.await.unwrap().unwrap(), 7);
        assert_eq!(b.await.unwrap().unwrap(), 7);
        assert_eq!(pool.run(|| 3).await.unwrap(), 3);
        assert_eq!(pool.admitted.load(Ordering::Acquire), 0);
    }
}
