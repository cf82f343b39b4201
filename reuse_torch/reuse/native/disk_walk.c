/* Step 1 of the disk query on the 4-wide disk BVH, with AVX (README, Method M6.7 and M13).
 *
 * The C twin of reuse_torch.reuse.bvh.collect_hits_binary: every disk slot crossed by
 * the ray x + t w at tmin < t < tmax with f = |q - h| / R < 1. The 4-wide tree
 * (reuse_torch.reuse.wide_bvh) tests the boxes of a node's four children in
 * one slab test and a leaf's disks four at a time. Every box and disk
 * computation is the numba walk's, operation for operation, in IEEE double
 * precision (compiled with -ffp-contract=off, never -ffast-math; min and max
 * keep Python's operand order under NaN), so the two walks find the same
 * hits with the same t, f, |q - h|, depth and facing bits; only the order in
 * which a ray's hits are stored differs, and query step 2 sorts them by
 * (depth, disk index).
 *
 * Records (int64 arrays built by reuse_torch.reuse.wide_bvh and bvh.hit_buffer):
 *   tree[WALK_*]: see the WALK_ indices below;
 *   ray[8]:  x, w, tmin, tmax (doubles);
 *   io[IO_*]: the hit buffer's arrays and capacities.
 * Returns the number of hits (stored up to io[IO_CAP]), or -1 if the stack
 * would overflow (the caller then runs the numba walk).
 */
#include <immintrin.h>
#include <math.h>
#include <stdint.h>

enum { WALK_FN, WALK_BOXES, WALK_CHILD, WALK_NCHILD, WALK_START, WALK_COUNT, WALK_SOA, WALK_STRIDE, WALK_NODES };
enum { IO_SLOT, IO_T, IO_F, IO_DIST, IO_Z, IO_BACK, IO_CAP, IO_STACK, IO_STACK_CAP };
/* soa rows: centre x, y, z, normal x, y, z, R^2 MISS_D2_FACTOR (the product bvh.py's pre-test uses, computed
 * there, so the factor has one definition), R */
enum { S_CX, S_CY, S_CZ, S_NX, S_NY, S_NZ, S_R2, S_R };

/* Python's min(a, b) is b if b < a else a; _mm256_min_pd(x, y) is x < y ? x : y */
#define PYMIN(a, b) _mm256_min_pd((b), (a))
#define PYMAX(a, b) _mm256_max_pd((b), (a))

static inline double safe_inv(double d) {
    /* bvh._safe_inv: a zero direction component gives huge, not infinite, slab distances */
    if (fabs(d) > 1e-30) return 1.0 / d;
    return d >= 0.0 ? 1e30 : -1e30;
}

int64_t disk_walk4(const int64_t *tree, const double *ray, const int64_t *io) {
    const double *boxes = (const double *)tree[WALK_BOXES];
    const int64_t *child = (const int64_t *)tree[WALK_CHILD], *nchild = (const int64_t *)tree[WALK_NCHILD];
    const int64_t *start = (const int64_t *)tree[WALK_START], *count = (const int64_t *)tree[WALK_COUNT];
    const double *soa = (const double *)tree[WALK_SOA];
    const int64_t stride = tree[WALK_STRIDE];
    const double *CX = soa + S_CX * stride, *CY = soa + S_CY * stride, *CZ = soa + S_CZ * stride;
    const double *NX = soa + S_NX * stride, *NY = soa + S_NY * stride, *NZ = soa + S_NZ * stride;
    const double *R2 = soa + S_R2 * stride, *RR = soa + S_R * stride;
    int64_t *slot_out = (int64_t *)io[IO_SLOT], *stack = (int64_t *)io[IO_STACK];
    double *t_out = (double *)io[IO_T], *f_out = (double *)io[IO_F], *dist_out = (double *)io[IO_DIST];
    double *z_out = (double *)io[IO_Z];
    uint8_t *back_out = (uint8_t *)io[IO_BACK];
    const int64_t cap = io[IO_CAP], stack_cap = io[IO_STACK_CAP];
    const double ox = ray[0], oy = ray[1], oz = ray[2], wx = ray[3], wy = ray[4], wz = ray[5];
    const double tmin = ray[6], tmax = ray[7];
    if (tree[WALK_NODES] == 0) return 0;

    const double ix = safe_inv(wx), iy = safe_inv(wy), iz = safe_inv(wz);
    const __m256d vix = _mm256_set1_pd(ix), viy = _mm256_set1_pd(iy), viz = _mm256_set1_pd(iz);
    const __m256d voix = _mm256_set1_pd(ox * ix), voiy = _mm256_set1_pd(oy * iy), voiz = _mm256_set1_pd(oz * iz);
    const __m256d vtmin = _mm256_set1_pd(tmin), vtmax = _mm256_set1_pd(tmax), vzero = _mm256_setzero_pd();
    const __m256d vox = _mm256_set1_pd(ox), voy = _mm256_set1_pd(oy), voz = _mm256_set1_pd(oz);
    const __m256d vwx = _mm256_set1_pd(wx), vwy = _mm256_set1_pd(wy), vwz = _mm256_set1_pd(wz);
    int64_t n = 0, sp = 0;
    stack[sp++] = 0;
    while (sp > 0) {
        const int64_t node = stack[--sp];
        if (node >= 0) {
            /* bvh._box_hit on four children: boxes [node] = lo x, y, z, hi x, y, z, four lanes each */
            const double *B = boxes + 24 * node;
            __m256d t0 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 0), vix), voix);
            __m256d t1 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 12), vix), voix);
            __m256d tn = PYMIN(t0, t1), tf = PYMAX(t0, t1);
            t0 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 4), viy), voiy);
            t1 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 16), viy), voiy);
            tn = PYMAX(tn, PYMIN(t0, t1));
            tf = PYMIN(tf, PYMAX(t0, t1));
            t0 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 8), viz), voiz);
            t1 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 20), viz), voiz);
            tn = PYMAX(tn, PYMIN(t0, t1));
            tf = PYMIN(tf, PYMAX(t0, t1));
            tn = PYMAX(PYMAX(tn, vtmin), vzero); /* max(tn, tmin, 0.0) */
            tf = PYMIN(tf, vtmax);
            int m = _mm256_movemask_pd(_mm256_cmp_pd(tn, tf, _CMP_LE_OQ)) & ((1 << nchild[node]) - 1);
            if (sp + 4 > stack_cap) return -1;
            const int64_t *ch = child + 4 * node;
            while (m) {
                const int i = __builtin_ctz(m);
                m &= m - 1;
                stack[sp++] = ch[i];
                if (ch[i] >= 0) _mm_prefetch((const char *)(boxes + 24 * ch[i]), _MM_HINT_T0);
            }
            continue;
        }
        /* a leaf (~binary node index): bvh.collect_hits' disk test, four slots at a time */
        const int64_t leaf = ~node, s0 = start[leaf], s1 = s0 + count[leaf];
        for (int64_t s = s0; s < s1; s += 4) {
            const __m256d cx = _mm256_loadu_pd(CX + s), cy = _mm256_loadu_pd(CY + s), cz = _mm256_loadu_pd(CZ + s);
            const __m256d nx = _mm256_loadu_pd(NX + s), ny = _mm256_loadu_pd(NY + s), nz = _mm256_loadu_pd(NZ + s);
            const __m256d hx = _mm256_sub_pd(cx, vox), hy = _mm256_sub_pd(cy, voy), hz = _mm256_sub_pd(cz, voz);
            const __m256d denom = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(vwx, nx), _mm256_mul_pd(vwy, ny)),
                                                _mm256_mul_pd(vwz, nz));
            const __m256d num = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(hx, nx), _mm256_mul_pd(hy, ny)),
                                              _mm256_mul_pd(hz, nz));
            const __m256d t = _mm256_div_pd(num, denom);
            __m256d ok = _mm256_and_pd(_mm256_cmp_pd(t, vtmin, _CMP_GT_OQ), _mm256_cmp_pd(t, vtmax, _CMP_LT_OQ));
            ok = _mm256_and_pd(ok, _mm256_cmp_pd(denom, vzero, _CMP_NEQ_UQ));
            const __m256d qx = _mm256_sub_pd(_mm256_add_pd(vox, _mm256_mul_pd(t, vwx)), cx);
            const __m256d qy = _mm256_sub_pd(_mm256_add_pd(voy, _mm256_mul_pd(t, vwy)), cy);
            const __m256d qz = _mm256_sub_pd(_mm256_add_pd(voz, _mm256_mul_pd(t, vwz)), cz);
            const __m256d d2 = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(qx, qx), _mm256_mul_pd(qy, qy)),
                                             _mm256_mul_pd(qz, qz));
            /* not (d2 > R^2 MISS_D2_FACTOR): a NaN d2 passes here and fails f < 1 below, as in numba */
            ok = _mm256_andnot_pd(_mm256_cmp_pd(d2, _mm256_loadu_pd(R2 + s), _CMP_GT_OQ), ok);
            int m = _mm256_movemask_pd(ok);
            if (s1 - s < 4) m &= (1 << (s1 - s)) - 1;
            if (!m) continue;
            double tl[4], d2l[4], numl[4], hxl[4], hyl[4], hzl[4];
            _mm256_storeu_pd(tl, t);
            _mm256_storeu_pd(d2l, d2);
            _mm256_storeu_pd(numl, num);
            _mm256_storeu_pd(hxl, hx);
            _mm256_storeu_pd(hyl, hy);
            _mm256_storeu_pd(hzl, hz);
            while (m) {
                const int i = __builtin_ctz(m);
                m &= m - 1;
                const double dist = sqrt(d2l[i]), f = dist / RR[s + i];
                if (f < 1.0) {
                    if (n < cap) {
                        slot_out[n] = s + i;
                        t_out[n] = tl[i];
                        f_out[n] = f;
                        dist_out[n] = dist;
                        z_out[n] = wx * hxl[i] + wy * hyl[i] + wz * hzl[i];
                        back_out[n] = numl[i] >= 0.0;
                    }
                    n++;
                }
            }
        }
    }
    return n;
}
