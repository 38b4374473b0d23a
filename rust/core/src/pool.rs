//! One resizable rayon pool for the whole core: every parallel operation runs inside it.

use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::{Arc, RwLock};

/// The pool and the process that started it: a forked child inherits the parent's pool
/// without its threads, so it starts its own (of the same size) on first use.
static POOL: RwLock<Option<(u32, Arc<ThreadPool>)>> = RwLock::new(None);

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
    let pid = std::process::id();
    if let Some((owner, p)) = POOL.read().unwrap_or_else(|e| e.into_inner()).as_ref() {
        if *owner == pid {
            return p.clone();
        }
    }
    let mut slot = POOL.write().unwrap_or_else(|e| e.into_inner());
    match slot.take() {
        Some((owner, p)) if owner == pid => *slot = Some((owner, p)),
        inherited => {
            // A pool of the parent's size (default: one thread per CPU); if even that fails,
            // one thread. The parent's pool is leaked: its threads do not exist here.
            let size = inherited
                .as_ref()
                .map_or_else(cpus, |(_, p)| p.current_num_threads());
            std::mem::forget(inherited);
            let pool = build(size)
                .or_else(|_| build(1))
                .expect("cannot start any rayon thread");
            *slot = Some((pid, pool));
        }
    }
    slot.as_ref()
        .map(|(_, p)| p.clone())
        .expect("pool was just set")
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
    *POOL.write().unwrap_or_else(|e| e.into_inner()) = Some((std::process::id(), pool));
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
