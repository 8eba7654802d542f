// The paper's filter (docs/method.md section 2) in the plain reference kernel's form, one
// invocation per pixel and filtered frame k: the weighted mean of the colour over the
// (2r + 1)^2 window in every frame j. The planes are the CPU's
// (`shiftstack_core::paper::planes`), logical plane p at p * plane_len, sample of frame j
// at pixel (x, y) at ((y - first_row) * width + x) * frames + j. With per-pixel offsets
// (per_pixel = 1) each pair's spatial exponent comes from the two pixels' own scrambled
// Sobol points, computed here exactly as the core's `offsets::sobol_offset` (integer
// arithmetic, then a conversion exact in f32).

struct Params {
    width: u32,
    image_height: u32,
    first_row: u32,
    rows: u32,
    frames: u32,
    out_start: u32,
    out_rows: u32,
    radius: u32,
    plane_len: u32,
    penalty: u32,
    inv_2ktex2: f32,
    inv_2kcol2: f32,
    z_max: f32,
    n_max: f32,
    exponent_max: f32,
    weight_min: f32,
    per_pixel: u32,
    seed: u32,
    inv_2sigma2: f32,
    // the tone-mapping curve (0 srgb, 1 reinhard, 2 aces) and exposure, for `mean_main`
    curve: u32,
    exposure: f32,
    pad0: u32,
    pad1: u32,
};

// GR, AR, NX, Z, CR and PEN (the planes' order) are the core's, prepended by device.rs.

@group(0) @binding(0) var<storage, read> planes: array<f32>;
@group(0) @binding(1) var<storage, read> spatial: array<f32>;
// Per frame j, its Sobol point's two unscrambled fractions at 2j and 2j + 1.
@group(0) @binding(2) var<storage, read> points: array<u32>;
@group(0) @binding(3) var<storage, read_write> frames_out: array<f32>;
@group(0) @binding(4) var<uniform> prm: Params;
// Per output pixel, the mean over the frames of F_k (HDR, RGB) and of its tone-mapped
// values (RGB), written by `mean_main`.
@group(0) @binding(5) var<storage, read_write> means: array<f32>;

// The finaliser of MurmurHash3 (the core's `mix32`); u32 products wrap in WGSL.
fn mix32(h0: u32) -> u32 {
    var h = h0;
    h ^= h >> 16u;
    h *= 0x85ebca6bu;
    h ^= h >> 13u;
    h *= 0xc2b2ae35u;
    return h ^ (h >> 16u);
}

// Owen scrambling of a 32-bit fraction (the core's `owen_scramble`).
fn owen(x: u32, seed: u32) -> u32 {
    var v = reverseBits(x) + seed;
    v ^= v * 0x6c50b47cu;
    v ^= v * 0xb82f1e52u;
    v ^= v * 0xc7afe638u;
    v ^= v * 0x8d22f6e6u;
    return reverseBits(v);
}

// The scrambling seeds of pixel (x, y)'s two dimensions (the core's `pixel_seeds`).
fn pixel_seeds(x: u32, y: u32) -> vec2<u32> {
    let h = mix32(prm.seed ^ mix32((x * 0x8da6b343u) ^ mix32(y * 0xd8163841u)));
    return vec2<u32>(mix32(h ^ 0x68e31da4u), mix32(h ^ 0xb5297a4du));
}

fn centred(bits: u32) -> f32 {
    return f32(bits >> 8u) * (1.0 / 16777216.0) - 0.5;
}

// Frame j's offset at the pixel of `seeds`.
fn sobol_offset(j: u32, seeds: vec2<u32>) -> vec2<f32> {
    return vec2<f32>(centred(owen(points[2u * j], seeds.x)), centred(owen(points[2u * j + 1u], seeds.y)));
}

fn at(p: u32, i: u32) -> f32 {
    return planes[p * prm.plane_len + i];
}

fn rgb(p: u32, i: u32) -> vec3<f32> {
    return vec3<f32>(at(p, i), at(p + 1u, i), at(p + 2u, i));
}

fn dist2(a: vec3<f32>, b: vec3<f32>) -> f32 {
    let d = a - b;
    return d.x * d.x + d.y * d.y + d.z * d.z;
}

fn index(x: u32, y: u32, j: u32) -> u32 {
    return ((y - prm.first_row) * prm.width + x) * prm.frames + j;
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let x = id.x;
    let k = id.z;
    if (x >= prm.width || id.y >= prm.out_rows || k >= prm.frames) {
        return;
    }
    let y = prm.out_start + id.y;
    let r = prm.radius;
    let d = 2u * r + 1u;
    let c = index(x, y, k);
    let x0 = select(0u, x - r, x >= r);
    let x1 = min(x + r, prm.width - 1u);
    let y0 = select(0u, y - r, y >= r);
    let y1 = min(y + r, prm.image_height - 1u);
    let ac = rgb(AR, c);
    let gc = rgb(GR, c);
    let nc = rgb(NX, c);
    let zc = at(Z, c);
    var ok = vec2<f32>(0.0, 0.0);
    if (prm.per_pixel != 0u) {
        ok = sobol_offset(k, pixel_seeds(x, y));
    }
    var num = vec3<f32>(0.0, 0.0, 0.0);
    var den = 0.0;
    for (var qy = y0; qy <= y1; qy++) {
        let iy = qy + r - y;
        for (var qx = x0; qx <= x1; qx++) {
            let ix = qx + r - x;
            var seeds = vec2<u32>(0u, 0u);
            if (prm.per_pixel != 0u) {
                seeds = pixel_seeds(qx, qy);
            }
            for (var j = 0u; j < prm.frames; j++) {
                let q = index(qx, qy, j);
                var spatial_e: f32;
                if (prm.per_pixel != 0u) {
                    let o = vec2<f32>(f32(ix) - f32(r), f32(iy) - f32(r)) + sobol_offset(j, seeds) - ok;
                    spatial_e = dot(o, o) * prm.inv_2sigma2;
                } else {
                    spatial_e = spatial[((k * d + iy) * d + ix) * prm.frames + j];
                }
                var e = spatial_e
                    + prm.inv_2ktex2 * dist2(ac, rgb(AR, q))
                    + prm.inv_2kcol2 * dist2(gc, rgb(GR, q));
                if (prm.penalty != 0u) {
                    e += at(PEN, q);
                }
                if (e > prm.exponent_max) {
                    continue;
                }
                let dz = abs(zc - at(Z, q));
                if (!(dz < prm.z_max)) {
                    continue;
                }
                let dn = sqrt(dist2(nc, rgb(NX, q)));
                if (!(dn < prm.n_max)) {
                    continue;
                }
                let w = exp(-e) * sqrt(1.0 - dz / prm.z_max) * sqrt(1.0 - dn / prm.n_max);
                if (w < prm.weight_min) {
                    continue;
                }
                den += w;
                num += w * rgb(CR, q);
            }
        }
    }
    var v = rgb(CR, c);
    if (den > 0.0) {
        v = num / den;
    }
    let o = ((k * prm.out_rows + id.y) * prm.width + x) * 3u;
    frames_out[o] = v.x;
    frames_out[o + 1u] = v.y;
    frames_out[o + 2u] = v.z;
}

// The core's `Tonemap::channel` for a finite value: the exposure, the operator's curve to
// [0, 1], then the sRGB transfer curve (here with the built-in pow; the CPU's series is
// within 4e-7 of it).
fn tonemap(c: f32) -> f32 {
    let x = max(c * prm.exposure, 0.0);
    var lin = min(x, 1.0);
    if (prm.curve == 1u) {
        lin = x / (1.0 + x);
    } else if (prm.curve == 2u) {
        let a = min(x, 1e4);
        lin = clamp((a * (2.51 * a + 0.03)) / (a * (2.43 * a + 0.59) + 0.14), 0.0, 1.0);
    }
    if (lin >= 1.0) {
        return 1.0;
    }
    if (lin <= 0.0031308) {
        return 12.92 * lin;
    }
    return 1.055 * pow(lin, 1.0 / 2.4) - 0.055;
}

// The means over the K filtered frames of each output pixel, so that 6 floats come back
// instead of 3 K (the frames stay on the card when they are not asked for).
@compute @workgroup_size(64, 1, 1)
fn mean_main(@builtin(global_invocation_id) id: vec3<u32>) {
    let x = id.x;
    if (x >= prm.width || id.y >= prm.out_rows) {
        return;
    }
    var hdr = vec3<f32>(0.0, 0.0, 0.0);
    var ldr = vec3<f32>(0.0, 0.0, 0.0);
    for (var k = 0u; k < prm.frames; k++) {
        let o = ((k * prm.out_rows + id.y) * prm.width + x) * 3u;
        let v = vec3<f32>(frames_out[o], frames_out[o + 1u], frames_out[o + 2u]);
        hdr += v;
        ldr += vec3<f32>(tonemap(v.x), tonemap(v.y), tonemap(v.z));
    }
    let inv = 1.0 / f32(prm.frames);
    let o = (id.y * prm.width + x) * 6u;
    means[o] = hdr.x * inv;
    means[o + 1u] = hdr.y * inv;
    means[o + 2u] = hdr.z * inv;
    means[o + 3u] = ldr.x * inv;
    means[o + 4u] = ldr.y * inv;
    means[o + 5u] = ldr.z * inv;
}
