//! How heavy loops run: serially, on rayon's global pool, or on a pool of a given size.
//! Every path runs the same per-row closure, and each output value is computed by one
//! closure call in a fixed order, so results are bitwise identical for any thread count.

use crate::error::{Error, Result};
use crate::util::simd::Isa;
use crate::util::simd::KernelPath;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// Work done so far, readable from another thread while a filter runs (for progress bars).
#[derive(Debug, Default)]
pub struct Progress {
    done: AtomicUsize,
    total: AtomicUsize,
}

impl Progress {
    pub fn done(&self) -> usize {
        self.done.load(Ordering::Relaxed)
    }

    /// Units of work of the running job (0 before it starts).
    pub fn total(&self) -> usize {
        self.total.load(Ordering::Relaxed)
    }

    pub(crate) fn start(&self, total: usize) {
        self.done.store(0, Ordering::Relaxed);
        self.total.store(total, Ordering::Relaxed);
    }

    pub(crate) fn step(&self) {
        self.done.fetch_add(1, Ordering::Relaxed);
    }
}

/// A kept pool and its number of threads.
type SizedPool = (usize, Arc<rayon::ThreadPool>);

/// The pool of `n` threads, made on first use and kept: a denoise runs four parallel
/// loops, and a new pool for each (two thread starts, and cold stacks) cost 7% of mode
/// noshift's K = 16 denoise at 1 MP against rayon's global pool of the same size. Pools of
/// other sizes are kept beside it, so that a process asks for few distinct counts.
fn pool(n: usize) -> Result<Arc<rayon::ThreadPool>> {
    static POOLS: OnceLock<Mutex<Vec<SizedPool>>> = OnceLock::new();
    // A panic while the lock was held leaves only a complete list behind.
    let mut pools = POOLS.get_or_init(Mutex::default).lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, p)) = pools.iter().find(|(size, _)| *size == n) {
        return Ok(Arc::clone(p));
    }
    let p = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| Error::Threads { threads: n, why: e.to_string() })?,
    );
    pools.push((n, Arc::clone(&p)));
    Ok(p)
}

/// How heavy work runs. `threads`: 0 = rayon's default (all cores), 1 = serial,
/// n = n threads. `progress`, where given, counts finished rows of the filter. `kernel`:
/// which implementation of the weight loop (default: the fastest this CPU supports).
#[derive(Debug, Clone, Default)]
pub struct Exec {
    pub threads: usize,
    pub progress: Option<Arc<Progress>>,
    pub kernel: Option<KernelPath>,
}

impl Exec {
    pub const SERIAL: Exec = Exec { threads: 1, progress: None, kernel: None };

    pub fn with_threads(threads: usize) -> Self {
        Self { threads, ..Self::default() }
    }

    /// The kernel that runs: the requested one, or the best fast path of this CPU. A
    /// requested instruction set this CPU lacks falls back to the baseline path.
    pub fn kernel_path(&self) -> KernelPath {
        match self.kernel {
            Some(KernelPath::Fast(isa)) if !isa.supported() => KernelPath::Fast(Isa::Baseline),
            Some(path) => path,
            None => KernelPath::Fast(Isa::best()),
        }
    }

    pub(crate) fn start(&self, total: usize) {
        if let Some(p) = &self.progress {
            p.start(total);
        }
    }

    pub(crate) fn step(&self) {
        if let Some(p) = &self.progress {
            p.step();
        }
    }

    /// How many threads the work runs on.
    pub fn workers(&self) -> usize {
        match self.threads {
            0 => rayon::current_num_threads(),
            n => n,
        }
    }

    fn run_in_pool<R: Send>(&self, job: impl FnOnce() -> R + Send) -> Result<R> {
        match self.threads {
            0 | 1 => Ok(job()),
            n => Ok(pool(n)?.install(job)),
        }
    }

    /// Calls `f(scratch, index, item)` for every item, with per-worker scratch from `init`.
    pub fn for_each_task<T, S, I, F>(&self, items: Vec<T>, init: I, f: F) -> Result<()>
    where
        T: Send,
        S: Send,
        I: Fn() -> S + Sync + Send,
        F: Fn(&mut S, usize, T) + Sync + Send,
    {
        if self.threads == 1 {
            let mut scratch = init();
            for (i, item) in items.into_iter().enumerate() {
                f(&mut scratch, i, item);
            }
            return Ok(());
        }
        // One scratch per worker thread, made on its first task and reused: rayon's
        // `for_each_init` makes one per split of the work, many more than there are
        // threads, and every new scratch of tens of MB is page faults on both cores.
        self.run_in_pool(|| {
            let scratch: Vec<Mutex<Option<S>>> =
                (0..rayon::current_num_threads() + 1).map(|_| Mutex::new(None)).collect();
            items.into_par_iter().enumerate().for_each(|(i, item)| {
                let slot =
                    rayon::current_thread_index().map_or(scratch.len() - 1, |t| t.min(scratch.len() - 1));
                // Each worker locks only its own slot, so the lock never waits; a task that
                // panicked leaves its scratch poisoned, which is only stale data.
                let mut guard = scratch[slot].lock().unwrap_or_else(|e| e.into_inner());
                let s = guard.get_or_insert_with(&init);
                f(s, i, item)
            })
        })
    }

    /// Calls `f(row_index, row)` for every `row_len`-sized chunk of `out`.
    pub fn for_each_row<F>(&self, out: &mut [f32], row_len: usize, f: F) -> Result<()>
    where
        F: Fn(usize, &mut [f32]) + Sync + Send,
    {
        debug_assert!(row_len > 0 && out.len() % row_len == 0);
        if self.threads == 1 {
            out.chunks_mut(row_len).enumerate().for_each(|(i, row)| f(i, row));
            return Ok(());
        }
        self.run_in_pool(|| out.par_chunks_mut(row_len).enumerate().for_each(|(i, row)| f(i, row)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pool is made once per size and kept; work on it from several threads at once still
    /// runs on that size.
    #[test]
    fn pools_are_kept_per_size() {
        let (a, b, c) = (pool(3).unwrap(), pool(3).unwrap(), pool(5).unwrap());
        assert!(Arc::ptr_eq(&a, &b) && !Arc::ptr_eq(&a, &c));
        assert_eq!((a.current_num_threads(), c.current_num_threads()), (3, 5));
        let sizes: Vec<usize> = std::thread::scope(|s| {
            let runs: Vec<_> = (0..4)
                .map(|_| s.spawn(|| Exec::with_threads(3).run_in_pool(rayon::current_num_threads).unwrap()))
                .collect();
            runs.into_iter().map(|r| r.join().unwrap()).collect()
        });
        assert_eq!(sizes, [3; 4]);
    }
}
