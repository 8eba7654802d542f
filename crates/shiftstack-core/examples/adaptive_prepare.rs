//! Seconds of mode adaptive's preparation (the 28 planes of means, variances and
//! demodulation that the window sums, on the CPU or on a card, start from) of a stack,
//! and of the same stack with crops (half its frames rendered again only in the image's
//! central quarter, as `render --until --tiles` leaves them), side by side in one run;
//! best of three.
//!
//!     cargo run --release -p shiftstack-core --example adaptive_prepare [-- WxHxK [THREADS...]]

use shiftstack_core::{adaptive, AdaptiveParams, Exec, StackView};

fn main() {
    let mut args = std::env::args().skip(1);
    let size = args.next().unwrap_or_else(|| "1920x1080x16".into());
    let dims: Vec<usize> = size.split('x').map(|v| v.parse().expect("size: WxHxK")).collect();
    let [w, h, k] = dims[..] else { panic!("size: WxHxK") };
    let threads: Vec<usize> = args.map(|t| t.parse().expect("threads: a number")).collect();
    let threads = if threads.is_empty() { vec![1, 0] } else { threads };
    let n = k * h * w;
    // a noisy stack: the preparation's time does not depend on the values
    let mut state = 0x2545_f491_u32;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        (state >> 8) as f32 / (1 << 24) as f32
    };
    let color: Vec<f32> = (0..3 * n).map(|_| next()).collect();
    let albedo: Vec<f32> = (0..3 * n).map(|_| next()).collect();
    let normal: Vec<f32> = (0..3 * n).map(|_| next()).collect();
    let depth: Vec<f32> = (0..n).map(|_| 1.0 + next()).collect();
    let offsets: Vec<[f32; 2]> = (0..k).map(|j| [(j as f32 + 0.5) / k as f32 - 0.5, 0.0]).collect();
    let (w4, h4) = (w as u32 / 4, h as u32 / 4);
    let crops: Vec<[u32; 4]> = (0..k)
        .map(|j| {
            if j < k.div_ceil(2) {
                [0, 0, w as u32, h as u32]
            } else {
                [w4, h4, w as u32 - w4, h as u32 - h4]
            }
        })
        .collect();
    let stack = StackView::new(k, h, w, &color, &albedo, &normal, &depth, &offsets).expect("stack");
    let cropped = stack.with_crops(&crops).expect("crops");
    let p = AdaptiveParams::default();
    let scale = shiftstack_core::depth_scale(&depth);
    println!("{w}x{h}, K = {k}: seconds, best of 3");
    for t in threads {
        let exec = Exec::with_threads(t);
        let best = |view: &StackView| {
            (0..3)
                .map(|_| {
                    let start = std::time::Instant::now();
                    adaptive::prepare(view, &p, 0.1, scale, 0..h, &exec).expect("prepare");
                    start.elapsed().as_secs_f64()
                })
                .fold(f64::INFINITY, f64::min)
        };
        let (whole, part) = (best(&stack), best(&cropped));
        let label = if t == 0 { "all".to_string() } else { t.to_string() };
        println!("threads {label:>3}: no crops {whole:.3}, crops {part:.3}");
    }
}
