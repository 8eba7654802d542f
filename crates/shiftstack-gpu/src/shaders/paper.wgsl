// The paper's filter (docs/method.md section 2) in the plain reference kernel's form, one
// invocation per pixel and filtered frame k: the weighted mean of the colour over the
// (2r + 1)^2 window in every frame j. The planes are the CPU's
// (`shiftstack_core::paper::planes`), logical plane p at p * plane_len, sample of frame j
// at pixel (x, y) at ((y - first_row) * width + x) * frames + j.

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
};

// GR, AR, NX, Z, CR and PEN (the planes' order) are the core's, prepended by device.rs.

@group(0) @binding(0) var<storage, read> planes: array<f32>;
@group(0) @binding(1) var<storage, read> spatial: array<f32>;
@group(0) @binding(2) var<storage, read_write> frames_out: array<f32>;
@group(0) @binding(3) var<uniform> prm: Params;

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
    var num = vec3<f32>(0.0, 0.0, 0.0);
    var den = 0.0;
    for (var qy = y0; qy <= y1; qy++) {
        let iy = qy + r - y;
        for (var qx = x0; qx <= x1; qx++) {
            let ix = qx + r - x;
            for (var j = 0u; j < prm.frames; j++) {
                let q = index(qx, qy, j);
                var e = spatial[((k * d + iy) * d + ix) * prm.frames + j]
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
