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

// PLANES, E, VE, FEAT, FV, INV (the planes' layout), SUMS and MAX_PATCH (the largest
// patch radius) are the core's, prepended by device.rs.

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

// A workgroup is a TILE x TILE block of pixels. For each offset it first computes the
// colour terms of the block and its apron of f pixels (clamped to the image, as the
// patch's pixels are) into workgroup memory, once each, then every pixel sums its patch
// from there: (TILE + 2f)^2 colour terms per offset instead of (2f + 1)^2 per pixel
// (100 against 576 for the block at f = 1). The sums are the per-pixel loop's, in its
// order.
const TILE: u32 = 8u;
const SIDE_MAX: u32 = TILE + 2u * MAX_PATCH;
var<workgroup> terms: array<f32, SIDE_MAX * SIDE_MAX>;

@compute @workgroup_size(8, 8, 1)
fn main(
    @builtin(global_invocation_id) id: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) group: vec3<u32>,
) {
    let x = id.x;
    // Invocations past the image or the region still fill their share of the block's
    // terms: every invocation reaches every barrier.
    let live = x < prm.width && id.y < prm.region_rows;
    let y = prm.region_start + id.y;
    let w = i32(prm.width);
    let h = i32(prm.image_height);
    let f = prm.patch_radius;
    let side = TILE + 2u * u32(f);
    // The block's first pixel, and the rows its apron may read (those the patches of the
    // region's pixels read, within the image).
    let bx = i32(group.x * TILE) - f;
    let by = i32(prm.region_start + group.y * TILE) - f;
    let row_lo = max(i32(prm.region_start) - f, 0);
    let row_hi = min(i32(prm.region_start + prm.region_rows) - 1 + f, h - 1);
    let me = lid.y * TILE + lid.x;
    var acc: array<f32, SUMS>;
    for (var i = 0u; i < SUMS; i++) {
        acc[i] = 0.0;
    }
    for (var dy = -prm.radius; dy <= prm.radius; dy++) {
        for (var dx = -prm.radius; dx <= prm.radius; dx++) {
            for (var i = me; i < side * side; i += TILE * TILE) {
                let tx = u32(clamp(bx + i32(i % side), 0, w - 1));
                let ty = u32(clamp(by + i32(i / side), row_lo, row_hi));
                terms[i] = colour_term(tx, ty, dx, dy);
            }
            workgroupBarrier();
            let yqi = i32(y) + dy;
            let xqi = i32(x) + dx;
            if (live && yqi >= 0 && yqi < h && xqi >= 0 && xqi < w) {
                let yq = u32(yqi);
                // patch mean of the colour terms: rows y-f..y+f, each a sum over columns
                var dist = 0.0;
                for (var n = 0u; n <= 2u * u32(f); n++) {
                    var hsum = 0.0;
                    for (var m = 0u; m <= 2u * u32(f); m++) {
                        let t = terms[(lid.y + n) * side + lid.x + m];
                        hsum = select(hsum + t, t, m == 0u);
                    }
                    dist = select(dist + hsum, hsum, n == 0u);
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
            workgroupBarrier();
        }
    }
    if (live) {
        for (var s = 0u; s < SUMS; s++) {
            sums[(id.y * SUMS + s) * prm.width + x] = acc[s];
        }
    }
}
