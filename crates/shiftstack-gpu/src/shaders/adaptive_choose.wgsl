// Mode adaptive's per-pixel choice (docs/adaptive.md, step 4) from the window sums, in
// the CPU's order (`shiftstack_core::adaptive::finish`): entry point `scores` gives every
// pixel of the region the relative SURE of each candidate; `pick` averages them over the
// (2s + 1)^2 window (rows and columns clamped as the CPU does, column sums first) and
// writes each output pixel's least candidate's value (HDR, RGB) and its index.

struct Params {
    width: u32,
    first_row: u32,
    stride: u32,
    pad: u32,
    region_start: u32,
    region_rows: u32,
    out_start: u32,
    out_rows: u32,
    select_radius: i32,
    rel_eps: f32,
    select_norm: f32,
    // +infinity, the CPU's starting score (a WGSL literal cannot be infinite)
    infinity: f32,
};

// PLANES, MU, V, S (the planes' layout), SUMS and CANDIDATES are the core's, prepended by
// device.rs.

@group(0) @binding(0) var<storage, read> planes: array<f32>;
@group(0) @binding(1) var<storage, read> sums: array<f32>;
@group(0) @binding(2) var<storage, read_write> scores: array<f32>;
@group(0) @binding(3) var<storage, read_write> picked: array<f32>;
@group(0) @binding(4) var<uniform> prm: Params;

fn plane(pl: u32, y: u32, x: u32) -> f32 {
    return planes[((y - prm.first_row) * PLANES + pl) * prm.stride + prm.pad + x];
}

fn sum(ri: u32, s: u32, x: u32) -> f32 {
    return sums[(ri * SUMS + s) * prm.width + x];
}

// Channel ch of filtered candidate c (< CANDIDATES - 1) at region row ri: the weighted
// mean of the demodulated colour, modulated back.
fn candidate(c: u32, ch: u32, ri: u32, x: u32) -> f32 {
    let y = prm.region_start + ri;
    return plane(S + ch, y, x) * (sum(ri, 4u * c + ch, x) / sum(ri, 4u * c + 3u, x));
}

@compute @workgroup_size(64, 1, 1)
fn scores_main(@builtin(global_invocation_id) id: vec3<u32>) {
    let x = id.x;
    let ri = id.y;
    if (x >= prm.width || ri >= prm.region_rows) {
        return;
    }
    let y = prm.region_start + ri;
    var sure: array<f32, CANDIDATES>;
    var lum0 = 0.0;
    for (var c = 0u; c < CANDIDATES; c++) {
        sure[c] = 0.0;
        for (var ch = 0u; ch < 3u; ch++) {
            let v = plane(V + ch, y, x);
            if (c + 1u == CANDIDATES) {
                sure[c] += v;
            } else {
                let value = candidate(c, ch, ri, x);
                let d = value - plane(MU + ch, y, x);
                sure[c] += d * d - v + 2.0 * v / sum(ri, 4u * c + 3u, x);
                if (c == 0u) {
                    lum0 += value;
                }
            }
        }
    }
    lum0 = lum0 / 3.0;
    let norm = lum0 * lum0 + prm.rel_eps;
    for (var c = 0u; c < CANDIDATES; c++) {
        scores[(ri * CANDIDATES + c) * prm.width + x] = sure[c] / norm;
    }
}

@compute @workgroup_size(64, 1, 1)
fn pick_main(@builtin(global_invocation_id) id: vec3<u32>) {
    let x = id.x;
    let oi = id.y;
    if (x >= prm.width || oi >= prm.out_rows) {
        return;
    }
    let ri = prm.out_start + oi - prm.region_start;
    let r = prm.select_radius;
    let last_row = i32(prm.region_rows) - 1;
    let last_col = i32(prm.width) - 1;
    var best_score = prm.infinity;
    var best = 0u;
    for (var c = 0u; c < CANDIDATES; c++) {
        var s = 0.0;
        for (var nx = -r; nx <= r; nx++) {
            let xx = u32(clamp(i32(x) + nx, 0, last_col));
            var col = 0.0;
            for (var ny = -r; ny <= r; ny++) {
                let yy = u32(clamp(i32(ri) + ny, 0, last_row));
                col += scores[(yy * CANDIDATES + c) * prm.width + xx];
            }
            s += col;
        }
        // strictly less: ties keep the earlier candidate
        if (s * prm.select_norm < best_score) {
            best_score = s * prm.select_norm;
            best = c;
        }
    }
    let o = (oi * prm.width + x) * 4u;
    let y = prm.region_start + ri;
    for (var ch = 0u; ch < 3u; ch++) {
        if (best + 1u == CANDIDATES) {
            picked[o + ch] = plane(MU + ch, y, x);
        } else {
            picked[o + ch] = candidate(best, ch, ri, x);
        }
    }
    picked[o + 3u] = f32(best);
}
