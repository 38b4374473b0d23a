//! One resizable rayon pool for the whole core: every parallel operation runs inside it.

use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::{Arc, RwLock};

static POOL: RwLock<Option<Arc<ThreadPool>>> = RwLock::new(None);

/// The CPUs this process may use.
fn cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Threads per CPU beyond which every thread-count setter refuses (Rust and Python).
const MAX_THREADS_PER_CPU: usize = 4;

/// The largest thread count any setter accepts: 4 × the CPUs this process may use.
pub fn max_threads() -> usize {
    MAX_THREADS_PER_CPU * cpus()
}

fn build(n: usize) -> Result<Arc<ThreadPool>, String> {
    ThreadPoolBuilder::new()
        .num_threads(n)
        .thread_name(|i| format!("d4rt-geometry-{i}"))
        .build()
        .map(Arc::new)
        .map_err(|e| e.to_string())
}

fn current() -> Arc<ThreadPool> {
    if let Some(p) = POOL.read().unwrap_or_else(|e| e.into_inner()).as_ref() {
        return p.clone();
    }
    let mut slot = POOL.write().unwrap_or_else(|e| e.into_inner());
    if slot.is_none() {
        // A pool of the default size; if even that fails, fall back to one thread.
        let pool = build(cpus())
            .or_else(|_| build(1))
            .expect("cannot start any rayon thread");
        *slot = Some(pool);
    }
    slot.as_ref().cloned().expect("pool was just set")
}

/// Use `1 <= n <= max_threads()` threads for all later parallel work (the pool is
/// rebuilt); otherwise a one-line error and the pool is left as it was.
pub fn set_num_threads(n: usize) -> Result<(), String> {
    if n == 0 {
        return Err("n must be >= 1".into());
    }
    if n > max_threads() {
        return Err(format!(
            "n must be <= {} ({MAX_THREADS_PER_CPU} × the {} CPUs of this machine), got {n}",
            max_threads(),
            cpus()
        ));
    }
    let pool = build(n).map_err(|e| format!("n: cannot start {n} threads: {e}"))?;
    *POOL.write().unwrap_or_else(|e| e.into_inner()) = Some(pool);
    Ok(())
}

/// Threads in the current pool (the machine's available parallelism by default).
pub fn num_threads() -> usize {
    current().current_num_threads()
}

/// Run `f` inside the pool (rayon parallel iterators in `f` use its threads).
pub fn install<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    current().install(f)
}
