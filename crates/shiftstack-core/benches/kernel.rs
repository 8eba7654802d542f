//! Criterion benches of the filter: every kernel path on small synthetic stacks.
//! Run with `cargo bench -p shiftstack-core` (or `make bench` for the full comparison
//! with OIDN).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use shiftstack_core::{denoise, offsets, Exec, FilterParams, Isa, KernelPath, Mode, StackView};

struct Synthetic {
    k: usize,
    n: usize,
    color: Vec<f32>,
    albedo: Vec<f32>,
    normal: Vec<f32>,
    depth: Vec<f32>,
    offsets: Vec<[f32; 2]>,
}

fn synthetic(k: usize, n: usize) -> Synthetic {
    let px = k * n * n;
    let mut state = 0x2545_f491_u64;
    let color = (0..px * 3)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect();
    let normal = (0..px).flat_map(|_| [0.0, 0.0, 1.0]).collect();
    Synthetic {
        k,
        n,
        color,
        albedo: vec![0.5; px * 3],
        normal,
        depth: vec![1.0; px],
        offsets: offsets::hammersley(k).unwrap().into_iter().map(|o| [o[0] as f32, o[1] as f32]).collect(),
    }
}

fn bench_paths(c: &mut Criterion) {
    let mut group = c.benchmark_group("shift_r3");
    group.sample_size(10);
    for (k, n) in [(4, 64), (16, 32)] {
        let s = synthetic(k, n);
        let view =
            StackView::new(s.k, s.n, s.n, &s.color, &s.albedo, &s.normal, &s.depth, &s.offsets).unwrap();
        group.throughput(Throughput::Elements((k * k * 49 * n * n) as u64));
        let mut paths = vec![KernelPath::Reference];
        paths.extend(Isa::available().into_iter().map(KernelPath::Fast));
        for path in paths {
            let exec = Exec { threads: 1, kernel: Some(path), ..Exec::default() };
            group.bench_with_input(BenchmarkId::new(path.name(), format!("K{k}_{n}px")), &view, |b, v| {
                b.iter(|| denoise(v, Mode::Shift, &FilterParams::default(), &exec).unwrap())
            });
        }
    }
    group.finish();
}

/// Mode adaptive (search radius 7): its cost is per pixel and window offset, hardly per frame.
fn bench_adaptive(c: &mut Criterion) {
    let mut group = c.benchmark_group("adaptive_R7");
    group.sample_size(10);
    for (k, n) in [(4, 64), (16, 64)] {
        let s = synthetic(k, n);
        let view =
            StackView::new(s.k, s.n, s.n, &s.color, &s.albedo, &s.normal, &s.depth, &s.offsets).unwrap();
        group.throughput(Throughput::Elements((n * n) as u64));
        for isa in Isa::available() {
            let exec = Exec { threads: 1, kernel: Some(KernelPath::Fast(isa)), ..Exec::default() };
            group.bench_with_input(BenchmarkId::new(isa.name(), format!("K{k}_{n}px")), &view, |b, v| {
                b.iter(|| denoise(v, Mode::Adaptive, &FilterParams::default(), &exec).unwrap())
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_paths, bench_adaptive);
criterion_main!(benches);
