//! The clock rate the core really runs at, for the benchmark's fraction of vector peak.
//!
//! `/proc/cpuinfo`'s "cpu MHz" is often the nominal clock (in a virtual machine, the host's
//! time-stamp counter: 2100 MHz on the development machine, whose cores run at 2.3-3.0 GHz
//! by this measurement, varying within minutes), so a peak computed from it is too low and
//! the fraction of it reached too high. Timing a chain of dependent instructions of known latency gives the
//! clock: on x86-64 64-bit `imul` (3 cycles on every Intel core since Sandy Bridge and every
//! AMD Zen), on aarch64 register `add` (1 cycle). Not `add` with an immediate on x86-64:
//! recent Intel cores (Golden Cove) fold those at register renaming, several per cycle, and
//! the chain then read 8-12 GHz on the development machine.

#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
use std::time::Instant;

/// Dependent instructions per iteration of the timed loop (its own counter and branch run
/// beside the chain, on other ports).
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
const CHAIN: u64 = 64;

/// Cycles of latency of one instruction of the chain.
#[cfg(target_arch = "x86_64")]
const LATENCY: u64 = 3;
#[cfg(target_arch = "aarch64")]
const LATENCY: u64 = 1;

/// One instruction of the chain: `x * one` on x86-64, `x + one` on aarch64.
#[cfg(target_arch = "x86_64")]
macro_rules! step {
    () => {
        "imul {x}, {one}"
    };
}
#[cfg(target_arch = "aarch64")]
macro_rules! step {
    () => {
        "add {x}, {x}, {one}"
    };
}

/// Runs `iterations` blocks of [`CHAIN`] dependent instructions on `x` (see `step`);
/// returns the chain's end so that it is not optimised away.
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
fn chain(iterations: u64, x: u64, one: u64) -> u64 {
    let mut x = x;
    for _ in 0..iterations {
        // SAFETY: register arithmetic only: no memory, no stack, no flags anyone reads.
        unsafe {
            std::arch::asm!(".rept 64", step!(), ".endr", x = inout(reg) x, one = in(reg) one, options(nomem, nostack));
        }
    }
    x
}

/// The clock rate of the calling thread's core in Hz: the best of `rounds` timings of
/// `iterations` x 64 dependent instructions (a descheduled or throttled moment only makes a
/// timing slower, so the best is the closest). `None` if a timing was too short to read.
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
pub fn measured_clock_hz(iterations: u64, rounds: usize) -> Option<f64> {
    if iterations == 0 {
        return None;
    }
    let mut best = f64::INFINITY;
    for _ in 0..rounds.max(1) {
        let t = Instant::now();
        std::hint::black_box(timed_chain(iterations));
        best = best.min(t.elapsed().as_secs_f64());
    }
    (best > 0.0 && best.is_finite()).then(|| iterations as f64 * (CHAIN * LATENCY) as f64 / best)
}

/// Architectures without the chain: no measurement.
#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
pub fn measured_clock_hz(_iterations: u64, _rounds: usize) -> Option<f64> {
    None
}

/// The chain with opaque inputs: on x86-64 from 7, multiplying by 1 (so it ends at 7); on
/// aarch64 from 0, adding 1 (so it ends at the count of additions).
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
fn timed_chain(iterations: u64) -> u64 {
    use std::hint::black_box;
    let start = if cfg!(target_arch = "x86_64") { 7 } else { 0 };
    chain(black_box(iterations), black_box(start), black_box(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The chain computes what it says (so it ran), and the clock it gives is a plausible
    /// one for a CPU (a busy machine can only make it lower).
    #[test]
    #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
    fn measured_clock_is_plausible() {
        let expected = if cfg!(target_arch = "x86_64") { 7 } else { 3 * CHAIN };
        assert_eq!(timed_chain(3), expected);
        let hz = measured_clock_hz(100_000, 5).expect("a clock");
        assert!((1e8..2e10).contains(&hz), "{hz} Hz");
        assert_eq!(measured_clock_hz(0, 1), None);
    }

    #[test]
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    fn no_clock_without_a_chain() {
        assert_eq!(measured_clock_hz(1000, 1), None);
    }
}
