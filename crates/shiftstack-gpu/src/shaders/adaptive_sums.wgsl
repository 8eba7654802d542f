// Mode adaptive's window sums (docs/adaptive.md, step 3), one invocation per pixel of the
// region: for every offset of the (2R + 1)^2 window, in the CPU's order (dy, then dx), the
// weights of the three candidates and their sums of the demodulated colour e and of the
// weights. The planes are the CPU's (`shiftstack_core::adaptive::AdaptivePlanes`).

struct Params {
    width: u32,
    image_height: u32,
    first_row: u32,
    stride: u32,
    pad: u32,
    region_start: u32,
    region_rows: u32,
    radius: i32,
    patch_radius: i32,
    alpha: f32,
    inv_k2_0: f32,
    inv_k2_1: f32,
    patch_norm: f32,
    weight_min: f32,
    dist_max: f32,
    var_eps: f32,
};

// PLANES, E, VE, FEAT, FV, INV (the planes' layout) and SUMS are the core's, prepended
// by device.rs.

@group(0) @binding(0) var<storage, read> planes: array<f32>;
@group(0) @binding(1) var<storage, read_write> sums: array<f32>;
@group(0) @binding(2) var<uniform> prm: Params;

// Plane `pl` of image row y at padded column xp (0 is the first padding value).
fn plane(pl: u32, y: u32, xp: u32) -> f32 {
    return planes[((y - prm.first_row) * PLANES + pl) * prm.stride + xp];
}

// The colour term of pixel (xx, yy) against its neighbour at (dx, dy), rows clamped to
// the image and columns read from the replicated padding, as the CPU's colour_terms.
fn colour_term(xx: u32, yy: u32, dx: i32, dy: i32) -> f32 {
    let yq = u32(clamp(i32(yy) + dy, 0, i32(prm.image_height) - 1));
    let xp = prm.pad + xx;
    let xq = u32(i32(xp) + dx);
    var acc = 0.0;
    for (var ch = 0u; ch < 3u; ch++) {
        let d = plane(E + ch, yy, xp) - plane(E + ch, yq, xq);
        let b = plane(VE + ch, yy, xp) + plane(VE + ch, yq, xq);
        acc += (d * d - prm.alpha * b) / max(b, prm.var_eps);
    }
    return acc / 3.0;
}

fn feature_distance(x: u32, y: u32, dx: i32, yq: u32) -> f32 {
    let xp = prm.pad + x;
    let xq = u32(i32(xp) + dx);
    var ph = 0.0;
    for (var f = 0u; f < 3u; f++) {
        let first = FEAT + 3u * f;
        let n = select(3u, 1u, f == 2u);
        var dd = 0.0;
        for (var ch = first; ch < first + n; ch++) {
            let d = plane(ch, y, xp) - plane(ch, yq, xq);
            dd += d * d;
        }
        let fvp = plane(FV + f, y, xp);
        let fvq = plane(FV + f, yq, xq);
        let d = dd * (1.0 / f32(n)) - (fvp + min(fvp, fvq));
        ph = max(ph, d * plane(INV + f, y, xp));
    }
    return ph;
}

// Weights use the built-in exp. The CPU's polynomial (util::simd::exp_neg) rounds by
// adding and subtracting 1.5 * 2^23, which shader compilers may fold away (lavapipe does:
// weights then differ by up to a factor sqrt 2).
fn kept(w: f32) -> f32 {
    return select(0.0, w, w >= prm.weight_min);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let x = id.x;
    if (x >= prm.width || id.y >= prm.region_rows) {
        return;
    }
    let y = prm.region_start + id.y;
    let w = i32(prm.width);
    let h = i32(prm.image_height);
    let f = prm.patch_radius;
    var acc: array<f32, SUMS>;
    for (var i = 0u; i < SUMS; i++) {
        acc[i] = 0.0;
    }
    for (var dy = -prm.radius; dy <= prm.radius; dy++) {
        let yqi = i32(y) + dy;
        if (yqi < 0 || yqi >= h) {
            continue;
        }
        let yq = u32(yqi);
        for (var dx = -prm.radius; dx <= prm.radius; dx++) {
            let xqi = i32(x) + dx;
            if (xqi < 0 || xqi >= w) {
                continue;
            }
            // patch mean of the colour terms: rows y-f..y+f, each a sum over columns
            var dist = 0.0;
            for (var n = -f; n <= f; n++) {
                let ty = u32(clamp(i32(y) + n, 0, h - 1));
                var hsum = 0.0;
                for (var m = 0; m <= 2 * f; m++) {
                    let tx = u32(clamp(i32(x) + m - f, 0, w - 1));
                    let t = colour_term(tx, ty, dx, dy);
                    hsum = select(hsum + t, t, m == 0);
                }
                dist = select(dist + hsum, hsum, n == -f);
            }
            dist *= prm.patch_norm;
            let phi = feature_distance(x, y, dx, yq);
            let wts = array<f32, 3>(
                kept(exp(-min(max(dist * prm.inv_k2_0, phi), prm.dist_max))),
                kept(exp(-min(max(dist * prm.inv_k2_1, phi), prm.dist_max))),
                kept(exp(-min(phi, prm.dist_max))),
            );
            let xq = u32(i32(prm.pad + x) + dx);
            let e = vec3<f32>(plane(E, yq, xq), plane(E + 1u, yq, xq), plane(E + 2u, yq, xq));
            for (var c = 0u; c < 3u; c++) {
                acc[4u * c] += wts[c] * e.x;
                acc[4u * c + 1u] += wts[c] * e.y;
                acc[4u * c + 2u] += wts[c] * e.z;
                acc[4u * c + 3u] += wts[c];
            }
        }
    }
    for (var s = 0u; s < SUMS; s++) {
        sums[(id.y * SUMS + s) * prm.width + x] = acc[s];
    }
}
