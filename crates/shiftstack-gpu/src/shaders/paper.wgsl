// The paper's filter (docs/method.md section 2) in the plain reference kernel's form, one
// invocation per pixel and filtered frame k: the weighted mean of the colour over the
// (2r + 1)^2 window in every frame j. The planes are the CPU's
// (`shiftstack_core::paper::planes`) as it stores them: plane p at slot(p) * stride (the
// slots in Params; the guide shares the colour's where it is the colour), sample of frame j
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
    stride: u32,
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
    slot_guide: u32,
    slot_albedo: u32,
    slot_normal: u32,
    slot_depth: u32,
    slot_color: u32,
    slot_penalty: u32,
    // for `prepare_main`: the depth's scale, whether the guide has planes of its own (a
    // tone-mapped guide; else it is the colour), and the output word where the counts go
    depth_scale: f32,
    guide_own: u32,
    counts_at: u32,
    // for `mean_main`: where in `means` the means go (after the frames where those come
    // back too, in the same buffer)
    means_at: u32,
    pad0: u32,
};

@group(0) @binding(0) var<storage, read> planes: array<f32>;
@group(0) @binding(1) var<storage, read> spatial: array<f32>;
// Per frame j, its Sobol point's two unscrambled fractions at 2j and 2j + 1.
@group(0) @binding(2) var<storage, read> points: array<u32>;
@group(0) @binding(3) var<storage, read_write> frames_out: array<f32>;
@group(0) @binding(4) var<uniform> prm: Params;
// Per output pixel from means_at, the mean over the frames of F_k (HDR, RGB) and of its
// tone-mapped values (RGB), written by `mean_main`. Where the frames come back it is the
// buffer of `frames_out`, whose words before means_at are only read here.
@group(0) @binding(5) var<storage, read_write> means: array<f32>;
// `prepare_main`'s input: the strip's rows of every frame as the stack holds them, colour
// (K x rows x W x 3), albedo, normal (the same), then depth (K x rows x W).
@group(0) @binding(6) var<storage, read> raw: array<f32>;
// `prepare_main`'s output: the planes `main` and `tiled_main` read at binding 0.
@group(0) @binding(7) var<storage, read_write> planes_out: array<f32>;
// The output buffer's words at counts_at: the replaced colour samples and the non-finite
// albedo and normal values of the output rows.
@group(0) @binding(8) var<storage, read_write> counts: array<atomic<u32>>;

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

fn at(slot: u32, i: u32) -> f32 {
    return planes[slot * prm.stride + i];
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

// A sample's features, as the weight reads them.
struct Sample {
    ar: vec3<f32>,
    gr: vec3<f32>,
    nx: vec3<f32>,
    z: f32,
    pen: f32,
};

fn sample_at(i: u32) -> Sample {
    var pen = 0.0;
    if (prm.penalty != 0u) {
        pen = at(prm.slot_penalty, i);
    }
    return Sample(rgb(prm.slot_albedo, i), rgb(prm.slot_guide, i), rgb(prm.slot_normal, i), at(prm.slot_depth, i), pen);
}

// The weight of neighbour q for centre c (docs/method.md section 2), 0 where it is cut.
fn weight(spatial_e: f32, c: Sample, q: Sample) -> f32 {
    var e = spatial_e + prm.inv_2ktex2 * dist2(c.ar, q.ar) + prm.inv_2kcol2 * dist2(c.gr, q.gr);
    if (prm.penalty != 0u) {
        e += q.pen;
    }
    if (e > prm.exponent_max) {
        return 0.0;
    }
    let dz = abs(c.z - q.z);
    if (!(dz < prm.z_max)) {
        return 0.0;
    }
    let dn = sqrt(dist2(c.nx, q.nx));
    if (!(dn < prm.n_max)) {
        return 0.0;
    }
    let w = exp(-e) * sqrt(1.0 - dz / prm.z_max) * sqrt(1.0 - dn / prm.n_max);
    return select(0.0, w, w >= prm.weight_min);
}

// The window of pixel (x, y), cut at the image's borders: (x0, x1, y0, y1).
fn window_of(x: u32, y: u32) -> vec4<u32> {
    let r = prm.radius;
    return vec4<u32>(select(0u, x - r, x >= r), min(x + r, prm.width - 1u), select(0u, y - r, y >= r),
        min(y + r, prm.image_height - 1u));
}

// Pixel (x, y)'s own offset in frame k where offsets are per pixel, else 0 (unused).
fn own_offset(k: u32, x: u32, y: u32) -> vec2<f32> {
    if (prm.per_pixel != 0u) {
        return sobol_offset(k, pixel_seeds(x, y));
    }
    return vec2<f32>(0.0, 0.0);
}

// The spatial exponent of centre frame k against neighbour frame j at window position
// (ix, iy): from the table, or from the centre's offset ok and the neighbour's oj where
// offsets are per pixel.
fn spatial_exponent(k: u32, j: u32, ix: u32, iy: u32, oj: vec2<f32>, ok: vec2<f32>) -> f32 {
    if (prm.per_pixel != 0u) {
        let r = f32(prm.radius);
        let o = vec2<f32>(f32(ix) - r, f32(iy) - r) + oj - ok;
        return dot(o, o) * prm.inv_2sigma2;
    }
    let d = 2u * prm.radius + 1u;
    return spatial[((k * d + iy) * d + ix) * prm.frames + j];
}

// Writes the filtered colour of frame k at output row `row`, column x: the weighted mean,
// or the centre sample c's own colour where every weight was cut.
fn store_frame(k: u32, row: u32, x: u32, c: u32, num: vec3<f32>, den: f32) {
    var v = rgb(prm.slot_color, c);
    if (den > 0.0) {
        v = num / den;
    }
    let o = ((k * prm.out_rows + row) * prm.width + x) * 3u;
    frames_out[o] = v.x;
    frames_out[o + 1u] = v.y;
    frames_out[o + 2u] = v.z;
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
    let c = index(x, y, k);
    let win = window_of(x, y);
    let ok = own_offset(k, x, y);
    let centre = sample_at(c);
    var num = vec3<f32>(0.0, 0.0, 0.0);
    var den = 0.0;
    for (var qy = win.z; qy <= win.w; qy++) {
        let iy = qy + r - y;
        for (var qx = win.x; qx <= win.y; qx++) {
            let ix = qx + r - x;
            var seeds = vec2<u32>(0u, 0u);
            if (prm.per_pixel != 0u) {
                seeds = pixel_seeds(qx, qy);
            }
            for (var j = 0u; j < prm.frames; j++) {
                let q = index(qx, qy, j);
                var oj = vec2<f32>(0.0, 0.0);
                if (prm.per_pixel != 0u) {
                    oj = sobol_offset(j, seeds);
                }
                let w = weight(spatial_exponent(k, j, ix, iy, oj, ok), centre, sample_at(q));
                if (w > 0.0) {
                    den += w;
                    num += w * rgb(prm.slot_color, q);
                }
            }
        }
    }
    store_frame(k, id.y, x, c, num, den);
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
// instead of 3 K where the frames stay on the card, and the CPU does not average them
// where they come back.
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
    let o = prm.means_at + (id.y * prm.width + x) * 6u;
    means[o] = hdr.x * inv;
    means[o + 1u] = hdr.y * inv;
    means[o + 2u] = hdr.z * inv;
    means[o + 3u] = ldr.x * inv;
    means[o + 4u] = ldr.y * inv;
    means[o + 5u] = ldr.z * inv;
}

// The same filter for radii up to TILED_RADIUS, a workgroup per 8 x 8 block of pixels and
// one frame k: for each frame j its invocations first copy the block's (8 + 2r)^2
// neighbour samples (features, colour, and with per-pixel offsets each sample's offset)
// into workgroup memory, then every pixel weighs its window from there. Each sample is
// read from the planes once per block and frame instead of once per pixel. The sums run
// frame by frame, then over the window (`main`'s run over the window, then the frames).
// TILED_RADIUS is prepended by device.rs (the Rust side picks this kernel by it).
const TILE: u32 = 8u;
const TILE_SIDE: u32 = TILE + 2u * TILED_RADIUS;
const TILE_SAMPLES: u32 = TILE_SIDE * TILE_SIDE;
// Per sample: albedo 0..2, guide 3..5, normal 6..8, depth 9, penalty 10, colour 11..13,
// offset 14..15, each value a run of TILE_SAMPLES.
const TILE_VALUES: u32 = 16u;
var<workgroup> tile: array<f32, TILE_VALUES * TILE_SAMPLES>;

fn tile_at(v: u32, i: u32) -> f32 {
    return tile[v * TILE_SAMPLES + i];
}

fn tile_rgb(v: u32, i: u32) -> vec3<f32> {
    return vec3<f32>(tile_at(v, i), tile_at(v + 1u, i), tile_at(v + 2u, i));
}

@compute @workgroup_size(8, 8, 1)
fn tiled_main(
    @builtin(global_invocation_id) id: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(workgroup_id) group: vec3<u32>,
) {
    let k = id.z;
    // Invocations past the image or the rows still copy their share of the samples:
    // every invocation reaches every barrier.
    let live = id.x < prm.width && id.y < prm.out_rows;
    let x = min(id.x, prm.width - 1u);
    let y = prm.out_start + min(id.y, prm.out_rows - 1u);
    let r = prm.radius;
    let side = TILE + 2u * r;
    let bx = i32(group.x * TILE) - i32(r);
    let by = i32(prm.out_start + group.y * TILE) - i32(r);
    let last_row = i32(prm.first_row + prm.rows) - 1;
    let win = window_of(x, y);
    let c = index(x, y, k);
    let centre = sample_at(c);
    let ok = own_offset(k, x, y);
    let me = lid.y * TILE + lid.x;
    var num = vec3<f32>(0.0, 0.0, 0.0);
    var den = 0.0;
    for (var j = 0u; j < prm.frames; j++) {
        for (var i = me; i < side * side; i += TILE * TILE) {
            let tx = u32(clamp(bx + i32(i % side), 0, i32(prm.width) - 1));
            let ty = u32(clamp(by + i32(i / side), i32(prm.first_row), last_row));
            let q = index(tx, ty, j);
            let s = sample_at(q);
            let col = rgb(prm.slot_color, q);
            let o = own_offset(j, tx, ty);
            let vals = array<f32, TILE_VALUES>(
                s.ar.x, s.ar.y, s.ar.z, s.gr.x, s.gr.y, s.gr.z, s.nx.x, s.nx.y, s.nx.z, s.z, s.pen,
                col.x, col.y, col.z, o.x, o.y,
            );
            for (var v = 0u; v < TILE_VALUES; v++) {
                tile[v * TILE_SAMPLES + i] = vals[v];
            }
        }
        workgroupBarrier();
        if (live) {
            for (var qy = win.z; qy <= win.w; qy++) {
                let iy = qy + r - y;
                for (var qx = win.x; qx <= win.y; qx++) {
                    let ix = qx + r - x;
                    let t = u32(i32(qy) - by) * side + u32(i32(qx) - bx);
                    let oj = vec2<f32>(tile_at(14u, t), tile_at(15u, t));
                    let spatial_e = spatial_exponent(k, j, ix, iy, oj, ok);
                    let q = Sample(tile_rgb(0u, t), tile_rgb(3u, t), tile_rgb(6u, t), tile_at(9u, t),
                        tile_at(10u, t));
                    let w = weight(spatial_e, centre, q);
                    if (w > 0.0) {
                        den += w;
                        num += w * tile_rgb(11u, t);
                    }
                }
            }
        }
        workgroupBarrier();
    }
    if (!live) {
        return;
    }
    store_frame(k, id.y, x, c, num, den);
}

// Whether v is neither infinite nor NaN, by its bits (a shader compiler may assume that
// comparisons never see a NaN).
fn finite(v: f32) -> bool {
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

// The core's `usable`: a finite colour value within COLOR_MAX.
fn usable(c: f32) -> bool {
    return finite(c) && abs(c) <= COLOR_MAX;
}

// The core's `normalise_depth`: a miss (not finite and positive) at 1 + z_max.
fn normalise_depth(d: f32) -> f32 {
    if (finite(d) && d > 0.0) {
        return d / prm.depth_scale;
    }
    return 1.0 + prm.z_max;
}

// A non-finite albedo or normal value as 0; `bad` counts it.
fn clean(v: f32, bad: ptr<function, u32>) -> f32 {
    if (finite(v)) {
        return v;
    }
    *bad += 1u;
    return 0.0;
}

var<workgroup> group_counts: array<atomic<u32>, 2>;

// Mode shift's features on the card, as the core's `fill_frames` makes them (its `sample`
// for each frame's pixel of the strip's rows): a colour with an unusable channel is 0,
// non-finite albedo and normal values are 0, depth normalised, the guide the colour or
// its tone-mapped value. One invocation per pixel (x, row) and frame (z); the counts of
// the output rows are summed in the workgroup, then added to the output's.
@compute @workgroup_size(64, 1, 1)
fn prepare_main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let x = id.x;
    let row = id.y;
    let j = id.z;
    // Invocations past the row still reach the barriers.
    let live = x < prm.width;
    let y = prm.first_row + row;
    let counted = live && y >= prm.out_start && y < prm.out_start + prm.out_rows;
    if (live) {
        let n = prm.frames * prm.rows * prm.width;
        let p = (j * prm.rows + row) * prm.width + x;
        var color = vec3<f32>(raw[3u * p], raw[3u * p + 1u], raw[3u * p + 2u]);
        let ok = usable(color.x) && usable(color.y) && usable(color.z);
        if (!ok) {
            color = vec3<f32>(0.0, 0.0, 0.0);
        }
        var aux = 0u;
        let a = 3u * (n + p);
        let albedo = vec3<f32>(clean(raw[a], &aux), clean(raw[a + 1u], &aux), clean(raw[a + 2u], &aux));
        let m = 3u * (2u * n + p);
        let normal = vec3<f32>(clean(raw[m], &aux), clean(raw[m + 1u], &aux), clean(raw[m + 2u], &aux));
        let depth = normalise_depth(raw[9u * n + p]);
        let i = index(x, y, j);
        let s = prm.stride;
        for (var c = 0u; c < 3u; c++) {
            planes_out[(prm.slot_albedo + c) * s + i] = albedo[c];
            planes_out[(prm.slot_normal + c) * s + i] = normal[c];
            planes_out[(prm.slot_color + c) * s + i] = color[c];
            if (prm.guide_own != 0u) {
                planes_out[(prm.slot_guide + c) * s + i] = tonemap(color[c]);
            }
        }
        planes_out[prm.slot_depth * s + i] = depth;
        if (counted) {
            if (!ok) {
                atomicAdd(&group_counts[0], 1u);
            }
            if (aux > 0u) {
                atomicAdd(&group_counts[1], aux);
            }
        }
    }
    workgroupBarrier();
    if (li == 0u) {
        let bad = atomicLoad(&group_counts[0]);
        let bad_aux = atomicLoad(&group_counts[1]);
        if (bad > 0u) {
            atomicAdd(&counts[prm.counts_at], bad);
        }
        if (bad_aux > 0u) {
            atomicAdd(&counts[prm.counts_at + 1u], bad_aux);
        }
    }
}
