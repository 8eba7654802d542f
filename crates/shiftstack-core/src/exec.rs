//! How heavy loops run: serially, on rayon's global pool, or on a pool of a given size.
//! Every path runs the same per-row closure, and each output value is computed by one
//! closure call in a fixed order, so results are bitwise identical for any thread count.

use crate::error::{Error, Result};
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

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

/// How heavy work runs. `threads`: 0 = rayon's default (all cores), 1 = serial,
/// n = n threads. `progress`, where given, counts finished rows of the filter.
#[derive(Debug, Clone, Default)]
pub struct Exec {
    pub threads: usize,
    pub progress: Option<Arc<Progress>>,
}

impl Exec {
    pub const SERIAL: Exec = Exec {
        threads: 1,
        progress: None,
    };

    pub fn with_threads(threads: usize) -> Self {
        Self {
            threads,
            progress: None,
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

    /// Calls `f(row_index, row)` for every `row_len`-sized chunk of `out`.
    pub fn for_each_row<F>(&self, out: &mut [f32], row_len: usize, f: F) -> Result<()>
    where
        F: Fn(usize, &mut [f32]) + Sync + Send,
    {
        debug_assert!(row_len > 0 && out.len() % row_len == 0);
        match self.threads {
            1 => out
                .chunks_mut(row_len)
                .enumerate()
                .for_each(|(i, row)| f(i, row)),
            0 => out
                .par_chunks_mut(row_len)
                .enumerate()
                .for_each(|(i, row)| f(i, row)),
            n => {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .map_err(|e| Error::Threads {
                        threads: n,
                        why: e.to_string(),
                    })?;
                pool.install(|| {
                    out.par_chunks_mut(row_len)
                        .enumerate()
                        .for_each(|(i, row)| f(i, row))
                });
            }
        }
        Ok(())
    }
}
