//! How heavy loops run: serially, on rayon's global pool, or on a pool of a given size.
//! Every path runs the same per-row closure, and each output value is computed by one
//! closure call in a fixed order, so results are bitwise identical for any thread count.

use crate::error::{Error, Result};
use rayon::prelude::*;

/// Thread count for heavy work: 0 = rayon's default (all cores), 1 = serial, n = n threads.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Exec {
    pub threads: usize,
}

impl Exec {
    pub const SERIAL: Exec = Exec { threads: 1 };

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
