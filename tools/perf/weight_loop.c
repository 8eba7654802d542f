/* The weight of mode shift (crates/shiftstack-core/src/kernels/weight.rs, `weights_begin` and
 * `weights_end`: the same operations in the same order) timed alone, in ticks of the
 * time-stamp counter per 16 weights (one vector of pairs), to see how far the kernel is
 * from what the weight itself costs on this core (docs/performance.md: what bounds mode
 * shift). Throwaway-grade C with AVX-512 intrinsics, not part of the build:
 *
 *     gcc -O2 -mavx512f -mfma tools/perf/weight_loop.c -o /tmp/weight_loop && /tmp/weight_loop
 *
 * Rows: the weights of K = 16 centre chunks against one partner chunk, everything in L1,
 * computed two at a time and software-pipelined as the kernel does ("pipelined 2"), one at
 * a time, or four at a time; without the two square roots (wrong weights: timing only);
 * with both roots from vrsqrt14ps and a Newton step (no divider); the kernel's visit (the
 * pipelined weights, then each centre's sums and the partner's, two passes) for K = 16
 * and K = 4; and a 32-row band of K = 4 planes 1024 wide laid out as the kernel's (partners
 * read unaligned, their sums added into the band's buffer). Each figure is the best of 60
 * rounds, each round timing every row once: the machine's phases move all of them
 * together (run it two or three times and take the fastest run). */
#include <immintrin.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <x86intrin.h>

typedef __m512 V;
enum { KMAX = 16, W = 1024, S = 1056, ROWS = 38, PAD = 16 };

typedef struct { V c[3], a[3], n[3], z; } F;
typedef struct { V x, p; } Stage;

static float centre[KMAX][10][16] __attribute__((aligned(64)));
static float partner[10][16] __attribute__((aligned(64)));
static float wbuf[KMAX][16] __attribute__((aligned(64)));
static float csum[KMAX][4][16] __attribute__((aligned(64)));
static float nsp[KMAX];
static float *planes, *sums;
static int K = 16;

static inline F load(const float *p, int s) {
    F f;
    for (int i = 0; i < 3; i++) {
        f.c[i] = _mm512_loadu_ps(p + i * s);
        f.a[i] = _mm512_loadu_ps(p + (3 + i) * s);
        f.n[i] = _mm512_loadu_ps(p + (6 + i) * s);
    }
    f.z = _mm512_loadu_ps(p + 9 * s);
    return f;
}
static inline F centre_chunk(int k) { return load(&centre[k][0][0], 16); }
static inline V dist2(const V *u, const V *v) {
    V d0 = _mm512_sub_ps(u[0], v[0]), d1 = _mm512_sub_ps(u[1], v[1]), d2 = _mm512_sub_ps(u[2], v[2]);
    return _mm512_fmadd_ps(d2, d2, _mm512_fmadd_ps(d1, d1, _mm512_mul_ps(d0, d0)));
}
static inline V root(V v, int rsqrt) {
    if (!rsqrt) return _mm512_sqrt_ps(v);
    V y = _mm512_rsqrt14_ps(v), s = _mm512_mul_ps(v, y), h = _mm512_mul_ps(y, _mm512_set1_ps(0.5f));
    return _mm512_fmadd_ps(s, _mm512_fnmadd_ps(s, h, _mm512_set1_ps(0.5f)), s);
}
/* k_tex = 0.002, k_col = 0.1, z_max = n_max = 0.1, as the paper's defaults. */
static inline __attribute__((always_inline)) Stage begin(const F *c, const F *q, float base, int roots) {
    Stage st;
    V x = _mm512_fmadd_ps(dist2(c->c, q->c), _mm512_set1_ps(-50.f),
                          _mm512_fmadd_ps(dist2(c->a, q->a), _mm512_set1_ps(-125000.f), _mm512_set1_ps(base)));
    st.x = _mm512_max_ps(x, _mm512_set1_ps(-80.f));
    V fz = _mm512_max_ps(_mm512_fnmadd_ps(_mm512_abs_ps(_mm512_sub_ps(c->z, q->z)), _mm512_set1_ps(10.f), _mm512_set1_ps(1.f)), _mm512_setzero_ps());
    V dn = dist2(c->n, q->n);
    V fn = _mm512_fnmadd_ps(roots ? root(dn, roots == 2) : dn, _mm512_set1_ps(10.f), _mm512_set1_ps(1.f));
    st.p = _mm512_mul_ps(fz, fn);
    return st;
}
static inline __attribute__((always_inline)) V end(Stage st, int roots) {
    V t = _mm512_fmadd_ps(st.x, _mm512_set1_ps(1.44269504f), _mm512_set1_ps(12583039.f));
    V n = _mm512_sub_ps(t, _mm512_set1_ps(12583039.f));
    V r = _mm512_fnmadd_ps(n, _mm512_set1_ps(-2.12194440e-4f), _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693359375f), st.x));
    V r2 = _mm512_mul_ps(r, r);
    V lo = _mm512_fmadd_ps(_mm512_fmadd_ps(r, _mm512_set1_ps(0.16667114f), _mm512_set1_ps(0.4999923f)), r2, _mm512_add_ps(r, _mm512_set1_ps(1.f)));
    V hi = _mm512_fmadd_ps(r, _mm512_set1_ps(0.008312522f), _mm512_set1_ps(0.041890148f));
    V e = _mm512_mul_ps(_mm512_fmadd_ps(hi, _mm512_mul_ps(r2, r2), lo), _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_castps_si512(t), 23)));
    V w = _mm512_mul_ps(e, roots ? root(st.p, roots == 2) : st.p);
    return _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(w, _mm512_set1_ps(1e-30f), _CMP_GE_OQ), w);
}

/* K centres against partner q into wbuf: `group` pairs at a time, pipelined or not. */
static inline __attribute__((always_inline)) void weights(const F *q, int group, int pipelined, int roots) {
    if (!pipelined) {
        for (int i = 0; i < K; i += group)
            for (int g = 0; g < group; g++) {
                F c = centre_chunk(i + g);
                _mm512_store_ps(wbuf[i + g], end(begin(&c, q, nsp[i + g], roots), roots));
            }
        return;
    }
    Stage pend[4];
    for (int g = 0; g < group; g++) { F c = centre_chunk(g); pend[g] = begin(&c, q, nsp[g], roots); }
    for (int i = group; i < K; i += group) {
        V w[4];
        Stage next[4];
        for (int g = 0; g < group; g++) w[g] = end(pend[g], roots);
        for (int g = 0; g < group; g++) { F c = centre_chunk(i + g); next[g] = begin(&c, q, nsp[i + g], roots); }
        for (int g = 0; g < group; g++) { _mm512_store_ps(wbuf[i - group + g], w[g]); pend[g] = next[g]; }
    }
    for (int g = 0; g < group; g++) _mm512_store_ps(wbuf[K - group + g], end(pend[g], roots));
}

/* The second pass: each centre's sums (in L1) and the partner's, added at `ps`. */
static inline __attribute__((always_inline)) void add_sums(const F *q, float *ps, int s) {
    V q0 = _mm512_setzero_ps(), q1 = q0, q2 = q0, q3 = q0;
    for (int k = 0; k < K; k++) {
        V w = _mm512_load_ps(wbuf[k]);
        _mm512_store_ps(csum[k][0], _mm512_add_ps(_mm512_load_ps(csum[k][0]), w));
        for (int ch = 0; ch < 3; ch++) _mm512_store_ps(csum[k][1 + ch], _mm512_fmadd_ps(w, q->c[ch], _mm512_load_ps(csum[k][1 + ch])));
        q0 = _mm512_add_ps(q0, w);
        q1 = _mm512_fmadd_ps(w, _mm512_load_ps(centre[k][0]), q1);
        q2 = _mm512_fmadd_ps(w, _mm512_load_ps(centre[k][1]), q2);
        q3 = _mm512_fmadd_ps(w, _mm512_load_ps(centre[k][2]), q3);
    }
    V acc[4] = {q0, q1, q2, q3};
    for (int p = 0; p < 4; p++) _mm512_storeu_ps(ps + p * s, _mm512_add_ps(_mm512_loadu_ps(ps + p * s), acc[p]));
}

static float one_sums[4][16] __attribute__((aligned(64)));
typedef void (*Run)(int);
#define VARIANT(name, group, pipelined, roots, sums)                          \
    static __attribute__((noinline)) void name(int reps) {                    \
        F q = load(&partner[0][0], 16);                                       \
        for (int i = 0; i < reps; i++) {                                      \
            weights(&q, group, pipelined, roots);                             \
            if (sums) add_sums(&q, &one_sums[0][0], 16);                      \
        }                                                                     \
    }
VARIANT(pipelined2, 2, 1, 1, 0)
VARIANT(single, 1, 0, 1, 0)
VARIANT(pipelined4, 4, 1, 1, 0)
VARIANT(no_roots, 2, 1, 0, 0)
VARIANT(rsqrt_roots, 2, 1, 2, 0)
VARIANT(visit, 2, 1, 1, 1)

static inline size_t at(int y, int j) { return ((size_t)(y * K + j) * 10) * S + PAD; }
static inline size_t sums_at(int y, int j) { return ((size_t)(y * K + j) * 4) * S + PAD; }
/* One 32-row band: every centre chunk against the forward offsets' partners (24 of r = 3's
 * 49, every partner frame), as the kernel's loops visit them. */
static __attribute__((noinline)) void band(int reps) {
    for (int rep = 0; rep < reps; rep++)
        for (int y = 3; y < 35; y++)
            for (int xc = 0; xc < W; xc += 16) {
                for (int k = 0; k < K; k++)
                    for (int p = 0; p < 10; p++) _mm512_store_ps(centre[k][p], _mm512_loadu_ps(planes + at(y, k) + p * S + xc));
                for (int dy = 0; dy <= 3; dy++)
                    for (int dx = -3; dx <= 3; dx++) {
                        if (dy == 0 && dx <= 0) continue;
                        for (int j = 0; j < K; j++) {
                            F q = load(planes + at(y + dy, j) + xc + dx, S);
                            weights(&q, 2, 1, 1);
                            add_sums(&q, sums + sums_at(y + dy, j) + xc + dx, S);
                        }
                    }
            }
}

/* Ticks per 16 weights of one call of `run`. */
static double ticks(Run run, int reps, double vectors_per_rep) {
    unsigned long long t = __rdtsc();
    run(reps);
    return (double)(__rdtsc() - t) / (reps * vectors_per_rep);
}

int main(void) {
    srand(1);
    /* Colours random, albedo, normals and depths near each other: every weight computed
     * and none cut off, as on the bench's synthetic stack. */
    for (int k = 0; k < KMAX; k++) {
        nsp[k] = -0.1f * k;
        for (int l = 0; l < 16; l++) {
            for (int p = 0; p < 3; p++) centre[k][p][l] = rand() / (float)RAND_MAX;
            for (int p = 3; p < 6; p++) centre[k][p][l] = 0.5f;
            centre[k][6][l] = centre[k][7][l] = 0.f;
            centre[k][8][l] = 1.f;
            centre[k][9][l] = 0.5f;
        }
    }
    for (int l = 0; l < 16; l++) {
        for (int p = 0; p < 3; p++) partner[p][l] = rand() / (float)RAND_MAX;
        for (int p = 3; p < 6; p++) partner[p][l] = 0.5f + 1e-4f * (l % 3);
        partner[6][l] = 0.01f * (l % 4);
        partner[7][l] = 0.f;
        partner[8][l] = 1.f;
        partner[9][l] = 0.5f + 0.001f * l;
    }
    size_t np = (size_t)ROWS * 4 * 10 * S, ns = (size_t)ROWS * 4 * 4 * S;
    planes = aligned_alloc(64, np * 4 + 4096);
    sums = aligned_alloc(64, ns * 4 + 4096);
    K = 4;
    for (int y = 0; y < ROWS; y++)
        for (int j = 0; j < K; j++)
            for (int p = 0; p < 10; p++)
                for (int x = 0; x < S; x++)
                    planes[at(y, j) - PAD + p * S + x] = p < 3 ? (x % 7) * 0.1f : p < 6 ? 0.5f : (p == 8 || p == 9) ? 1.f : 0.f;
    memset(sums, 0, ns * 4);
    struct { const char *name; Run run; int k, reps; double best; } rows[] = {
        {"pipelined 2 (the kernel's)", pipelined2, 16, 4000, 1e30}, {"one at a time", single, 16, 4000, 1e30},
        {"pipelined 4", pipelined4, 16, 4000, 1e30}, {"without the roots (wrong)", no_roots, 16, 4000, 1e30},
        {"roots from rsqrt14 + Newton", rsqrt_roots, 16, 4000, 1e30}, {"visit: weights and sums", visit, 16, 4000, 1e30},
        {"visit: weights and sums", visit, 4, 4000, 1e30}, {"a 32-row band, 1024 wide", band, 4, 1, 1e30},
    };
    enum { NROWS = sizeof rows / sizeof rows[0] };
    /* Every row once per round, so that all of them see the machine's same phases; the
     * best of 60 rounds each. */
    for (int round = 0; round < 60; round++)
        for (int i = 0; i < NROWS; i++) {
            K = rows[i].k;
            double vectors = rows[i].run == band ? 32.0 * (W / 16) * 24 * K * K : K;
            double t = ticks(rows[i].run, rows[i].reps, vectors);
            if (t < rows[i].best) rows[i].best = t;
        }
    printf("ticks of the time-stamp counter per 16 weights, best of 60 rounds\n");
    for (int i = 0; i < NROWS; i++) printf("  K = %-2d %-30s %6.2f\n", rows[i].k, rows[i].name, rows[i].best);
    return 0;
}
