//! Latency and throughput of the instructions that bound mode shift's kernel
//! (docs/performance.md, "What bounds mode shift"): 16-lane fused multiply-add and square root, in ticks of the time-stamp
//! counter and in core cycles (by `measured_clock_hz`). x86-64 with AVX-512F only.
//! The loops are assembly: AVX-512 intrinsics are stable only from Rust 1.89 (the crate's
//! minimum is 1.80), and lane-by-lane loops over arrays kept them in memory, timing the
//! stores instead of the instructions.
//!
//!     cargo run --release -p shiftstack-core --example port_timings

#[cfg(target_arch = "x86_64")]
mod timings {
    use std::arch::x86_64::_rdtsc;

    const N: usize = 100_000;

    /// Ticks per instruction of `f`, which runs `count` instructions; best of 5.
    fn ticks(count: usize, f: impl Fn()) -> f64 {
        let mut best = f64::INFINITY;
        for _ in 0..5 {
            // SAFETY: reading the time-stamp counter has no effect on memory.
            let t = unsafe { _rdtsc() };
            f();
            let dt = unsafe { _rdtsc() } - t;
            best = best.min(dt as f64 / count as f64);
        }
        best
    }

    /// 1.5 and 1.0, broadcast into the registers the loops run on (no denormal or special
    /// value ever enters them).
    static START: [f32; 2] = [1.5, 1.0];

    /// `n` x 64 dependent `vfmadd213ps` on zmm0 (x * 1 + 0 stays 1.5).
    #[target_feature(enable = "avx512f")]
    unsafe fn fma_latency(n: usize) {
        std::arch::asm!(
            "vbroadcastss zmm0, [{p}]", "vbroadcastss zmm1, [{p} + 4]", "vxorps zmm2, zmm2, zmm2",
            "2:", ".rept 64", "vfmadd213ps zmm0, zmm1, zmm2", ".endr", "dec {n}", "jnz 2b",
            n = inout(reg) n => _, p = in(reg) START.as_ptr(),
            out("zmm0") _, out("zmm1") _, out("zmm2") _, options(nostack),
        );
    }

    /// `n` x 8 x 12 `vfmadd213ps` in 12 independent chains (zmm0-zmm11).
    #[target_feature(enable = "avx512f")]
    unsafe fn fma_throughput(n: usize) {
        std::arch::asm!(
            "vbroadcastss zmm0, [{p}]", "vbroadcastss zmm12, [{p} + 4]", "vxorps zmm13, zmm13, zmm13",
            "vmovaps zmm1, zmm0", "vmovaps zmm2, zmm0", "vmovaps zmm3, zmm0", "vmovaps zmm4, zmm0",
            "vmovaps zmm5, zmm0", "vmovaps zmm6, zmm0", "vmovaps zmm7, zmm0", "vmovaps zmm8, zmm0",
            "vmovaps zmm9, zmm0", "vmovaps zmm10, zmm0", "vmovaps zmm11, zmm0",
            "2:", ".rept 8",
            "vfmadd213ps zmm0, zmm12, zmm13", "vfmadd213ps zmm1, zmm12, zmm13",
            "vfmadd213ps zmm2, zmm12, zmm13", "vfmadd213ps zmm3, zmm12, zmm13",
            "vfmadd213ps zmm4, zmm12, zmm13", "vfmadd213ps zmm5, zmm12, zmm13",
            "vfmadd213ps zmm6, zmm12, zmm13", "vfmadd213ps zmm7, zmm12, zmm13",
            "vfmadd213ps zmm8, zmm12, zmm13", "vfmadd213ps zmm9, zmm12, zmm13",
            "vfmadd213ps zmm10, zmm12, zmm13", "vfmadd213ps zmm11, zmm12, zmm13",
            ".endr", "dec {n}", "jnz 2b",
            n = inout(reg) n => _, p = in(reg) START.as_ptr(),
            out("zmm0") _, out("zmm1") _, out("zmm2") _, out("zmm3") _, out("zmm4") _,
            out("zmm5") _, out("zmm6") _, out("zmm7") _, out("zmm8") _, out("zmm9") _,
            out("zmm10") _, out("zmm11") _, out("zmm12") _, out("zmm13") _, options(nostack),
        );
    }

    /// `n` x 16 dependent `vsqrtps` on zmm0 (from 1.5: never 0, 1 or a denormal).
    #[target_feature(enable = "avx512f")]
    unsafe fn sqrt_latency(n: usize) {
        std::arch::asm!(
            "vbroadcastss zmm0, [{p}]",
            "2:", ".rept 16", "vsqrtps zmm0, zmm0", ".endr", "vbroadcastss zmm0, [{p}]", "dec {n}", "jnz 2b",
            n = inout(reg) n => _, p = in(reg) START.as_ptr(), out("zmm0") _, options(nostack),
        );
    }

    /// `n` x 8 `vsqrtps` in 8 independent chains (zmm0-zmm7), restarted from 1.5 each time.
    #[target_feature(enable = "avx512f")]
    unsafe fn sqrt_throughput(n: usize) {
        std::arch::asm!(
            "vbroadcastss zmm8, [{p}]",
            "2:",
            "vsqrtps zmm0, zmm8", "vsqrtps zmm1, zmm8", "vsqrtps zmm2, zmm8", "vsqrtps zmm3, zmm8",
            "vsqrtps zmm4, zmm8", "vsqrtps zmm5, zmm8", "vsqrtps zmm6, zmm8", "vsqrtps zmm7, zmm8",
            "dec {n}", "jnz 2b",
            n = inout(reg) n => _, p = in(reg) START.as_ptr(),
            out("zmm0") _, out("zmm1") _, out("zmm2") _, out("zmm3") _, out("zmm4") _,
            out("zmm5") _, out("zmm6") _, out("zmm7") _, out("zmm8") _, options(nostack),
        );
    }

    pub fn run() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            println!("no AVX-512F on this CPU: nothing to time");
            return;
        }
        let hz = shiftstack_core::measured_clock_hz(200_000, 5);
        // SAFETY (all four): AVX-512F was detected above.
        // SAFETY (all four): AVX-512F was detected above; the loops touch registers only.
        let rows = [
            ("zmm fma, latency (1 chain)", ticks(64 * N, || unsafe { fma_latency(N) })),
            ("zmm fma, throughput (12 chains)", ticks(96 * N, || unsafe { fma_throughput(N) })),
            ("zmm sqrt, latency (1 chain)", ticks(16 * N / 8, || unsafe { sqrt_latency(N / 8) })),
            ("zmm sqrt, throughput (8 chains)", ticks(8 * N / 8, || unsafe { sqrt_throughput(N / 8) })),
        ];
        // The counter's rate: ticks over a timed sleep-free interval.
        let (t0, i0) = (unsafe { _rdtsc() }, std::time::Instant::now());
        while i0.elapsed().as_millis() < 100 {}
        let tsc_hz = (unsafe { _rdtsc() } - t0) as f64 / i0.elapsed().as_secs_f64();
        println!(
            "time-stamp counter {:.2} GHz, core clock {}",
            tsc_hz / 1e9,
            hz.map_or("not measured".into(), |h| format!("{:.2} GHz (measured_clock_hz)", h / 1e9))
        );
        for (name, t) in rows {
            let cycles = hz.map_or(String::new(), |h| format!(", {:.2} core cycles", t * h / tsc_hz));
            println!("{name}: {t:.2} ticks per instruction{cycles}");
        }
    }
}

fn main() {
    #[cfg(target_arch = "x86_64")]
    timings::run();
    #[cfg(not(target_arch = "x86_64"))]
    println!("x86-64 only");
}
