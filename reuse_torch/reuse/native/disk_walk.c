/* The disk query's per-ray kernels on the 4-wide disk BVH, with AVX (README, Method M6 and M13).
 *
 * disk_walk4 is step 1, the C twin of reuse_torch.reuse.bvh.collect_hits_binary: every disk slot crossed by
 * the ray x + t w at tmin < t < tmax with f = |q - h| / R < 1. The 4-wide tree
 * (reuse_torch.reuse.wide_bvh) tests the boxes of a node's four children in
 * one slab test and a leaf's disks four (or, with AVX-512, eight) at a time. Every box and disk
 * computation is the numba walk's, operation for operation, in IEEE double
 * precision (compiled with -ffp-contract=off, never -ffast-math; min and max
 * keep Python's operand order under NaN), so the two walks find the same
 * hits with the same t, f, |q - h|, depth and facing bits; only the order in
 * which a ray's hits are stored differs, and query step 2 sorts them by
 * (depth, disk index).
 *
 * Where the compiler targets AVX-512 (VL and BMI2), record4 stores a leaf group's hits by lane compression instead
 * of one at a time (see there), and a leaf's disks are tested eight at a time (group8_hits); disk_walk_compressed
 * tells which build this is.
 *
 * disk_query4 is steps 1-5 for one ray: the walk, then the C twins of the numba steps 2-5
 * (reuse_torch.reuse.surface_select), see below; disk_select4 runs steps 3-5 alone (for tests).
 * disk_leaves and disk_query4_scan are the same query for a batch of rays that lie close together: one list of
 * leaves for the batch, then each ray's step 1 by a scan of that list (the "leaf lists" section below).
 *
 * Records (int64 arrays built by reuse_torch.reuse.wide_bvh, bvh.hit_buffer and disk_query.query_buffer):
 *   tree[WALK_*]: see the WALK_ indices below;
 *   ray[8]:  x, w, tmin, tmax (doubles);
 *   io[IO_*]: the hit buffer's arrays and capacities, then (query buffer) the arrays of steps 2-5 and the leaf list.
 * The walk returns the number of hits (stored up to io[IO_CAP]), or -1 if the stack
 * would overflow (the caller then runs the numba walk).
 */
#include <immintrin.h>
#include <math.h>
#include <stdint.h>

enum { WALK_FN, WALK_BOXES, WALK_CHILD, WALK_NCHILD, WALK_START, WALK_COUNT, WALK_SOA, WALK_STRIDE, WALK_NODES,
       WALK_QUERY_FN, WALK_DISK_INDEX, WALK_LEAVES_FN, WALK_SCAN_FN };
enum { IO_SLOT, IO_T, IO_F, IO_DIST, IO_Z, IO_BACK, IO_CAP, IO_STACK, IO_STACK_CAP,
       IO_SD, IO_SBACK, IO_SID, IO_KZ, IO_KPOS, IO_ARCS, IO_CONST, IO_RESULT, IO_TOTAL,
       IO_LIST_BOX, IO_LIST_LEAF, IO_LIST_N, IO_LIST_CAP, IO_LIST_OF, IO_LIST_TREE };
/* the query's constants (disk_query.QUERY_CONSTANTS, one definition) and results (disk_query.RESULT_*) */
enum { C_CONFLICT_EPS, C_PLANE_SLACK, C_SHRINK1, C_SHRINK2, C_SHRINK3, C_PI, C_TWO_PI, C_SMALL_LIMIT };
enum { R_KEPT, R_LO, R_HI, R_MERGED, R_SMALL_ACCEPTED, R_ZERO_WEIGHT, R_FIELDS };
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

/* With AVX-512 (VL for 256-bit lanes, BMI2 for pext/pdep), a leaf group's hits are recorded by compressing the
 * passing lanes to the front of each vector and storing whole vectors: no branch per hit, whose outcome (how many
 * of the four lanes hit) the branch predictor cannot know. The lanes' arithmetic is the scalar loop's operation for
 * operation (sqrt, one division, z summed in the same order, NaN failing every comparison), and compression keeps
 * the lanes' order, so the recorded hits are the same bits in the same order (README, Method M13). */
#if defined(__AVX512F__) && defined(__AVX512VL__) && defined(__BMI2__)
#define RECORD_COMPRESSED 1
/* the group's hits (pre-test mask m, slots s .. s + 3) stored from position n on; returns n after them */
static inline __attribute__((always_inline)) int64_t record4(int m, int64_t s, __m256d t, __m256d d2, __m256d num,
                                                             __m256d hx, __m256d hy, __m256d hz, __m256d vwx,
                                                             __m256d vwy, __m256d vwz, const double *RR, int64_t n,
                                                             int64_t *slot_out, double *t_out, double *f_out,
                                                             double *dist_out, double *z_out, uint8_t *back_out) {
    const __m256d dist = _mm256_sqrt_pd(d2), f = _mm256_div_pd(dist, _mm256_loadu_pd(RR + s));
    const __mmask8 k = (__mmask8)m & _mm256_cmp_pd_mask(f, _mm256_set1_pd(1.0), _CMP_LT_OQ);
    if (!k) return n;
    const __m256d z = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(vwx, hx), _mm256_mul_pd(vwy, hy)),
                                    _mm256_mul_pd(vwz, hz));
    const __m256i slot = _mm256_add_epi64(_mm256_set1_epi64x(s), _mm256_setr_epi64x(0, 1, 2, 3));
    _mm256_storeu_si256((__m256i *)(slot_out + n), _mm256_maskz_compress_epi64(k, slot));
    _mm256_storeu_pd(t_out + n, _mm256_maskz_compress_pd(k, t));
    _mm256_storeu_pd(f_out + n, _mm256_maskz_compress_pd(k, f));
    _mm256_storeu_pd(dist_out + n, _mm256_maskz_compress_pd(k, dist));
    _mm256_storeu_pd(z_out + n, _mm256_maskz_compress_pd(k, z));
    /* back = num >= 0 for the kept lanes, one byte each (the four bytes are in the buffer: n + 4 <= cap) */
    const unsigned back = _pext_u32(_mm256_cmp_pd_mask(num, _mm256_setzero_pd(), _CMP_GE_OQ), k);
    const uint32_t bytes = _pdep_u32(back, 0x01010101u);
    __builtin_memcpy(back_out + n, &bytes, 4);
    return n + __builtin_popcount(k);
}
#else
#define RECORD_COMPRESSED 0
#endif

/* one ray's lanes for the box and disk tests (the ray record x, w, tmin, tmax) */
typedef struct {
    __m256d vix, viy, viz, voix, voiy, voiz, vtmin, vtmax, vox, voy, voz, vwx, vwy, vwz;
    double wx, wy, wz;
} RayLanes;

static inline __attribute__((always_inline)) RayLanes ray_lanes(const double *ray) {
    const double ox = ray[0], oy = ray[1], oz = ray[2], wx = ray[3], wy = ray[4], wz = ray[5];
    const double ix = safe_inv(wx), iy = safe_inv(wy), iz = safe_inv(wz);
    const RayLanes r = {_mm256_set1_pd(ix), _mm256_set1_pd(iy), _mm256_set1_pd(iz),
                        _mm256_set1_pd(ox * ix), _mm256_set1_pd(oy * iy), _mm256_set1_pd(oz * iz),
                        _mm256_set1_pd(ray[6]), _mm256_set1_pd(ray[7]), _mm256_set1_pd(ox), _mm256_set1_pd(oy),
                        _mm256_set1_pd(oz), _mm256_set1_pd(wx), _mm256_set1_pd(wy), _mm256_set1_pd(wz), wx, wy, wz};
    return r;
}

/* bvh._box_hit on four boxes B = lo x, y, z, hi x, y, z, four lanes each: the mask of the lanes the ray's
 * segment tmin < t < tmax meets */
static inline __attribute__((always_inline)) int box4(const double *B, const RayLanes *r) {
    __m256d t0 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 0), r->vix), r->voix);
    __m256d t1 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 12), r->vix), r->voix);
    __m256d tn = PYMIN(t0, t1), tf = PYMAX(t0, t1);
    t0 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 4), r->viy), r->voiy);
    t1 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 16), r->viy), r->voiy);
    tn = PYMAX(tn, PYMIN(t0, t1));
    tf = PYMIN(tf, PYMAX(t0, t1));
    t0 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 8), r->viz), r->voiz);
    t1 = _mm256_sub_pd(_mm256_mul_pd(_mm256_loadu_pd(B + 20), r->viz), r->voiz);
    tn = PYMAX(tn, PYMIN(t0, t1));
    tf = PYMIN(tf, PYMAX(t0, t1));
    tn = PYMAX(PYMAX(tn, r->vtmin), _mm256_setzero_pd()); /* max(tn, tmin, 0.0) */
    tf = PYMIN(tf, r->vtmax);
    return _mm256_movemask_pd(_mm256_cmp_pd(tn, tf, _CMP_LE_OQ));
}

/* the tree's leaves and slot table (the record's pointers), and the hit buffer a ray's hits go to */
typedef struct {
    const int64_t *start, *count, *disk_index;
    const double *CX, *CY, *CZ, *NX, *NY, *NZ, *R2, *RR;
} Slots;
typedef struct {
    int64_t *slot;
    double *t, *f, *dist, *z;
    uint8_t *back;
    int64_t cap;
} Hits;

static inline __attribute__((always_inline)) Slots slots_of(const int64_t *tree) {
    const double *soa = (const double *)tree[WALK_SOA];
    const int64_t stride = tree[WALK_STRIDE];
    const Slots d = {(const int64_t *)tree[WALK_START], (const int64_t *)tree[WALK_COUNT],
                     (const int64_t *)tree[WALK_DISK_INDEX], soa + S_CX * stride, soa + S_CY * stride,
                     soa + S_CZ * stride, soa + S_NX * stride, soa + S_NY * stride, soa + S_NZ * stride,
                     soa + S_R2 * stride, soa + S_R * stride};
    return d;
}

static inline __attribute__((always_inline)) Hits hits_of(const int64_t *io) {
    const Hits h = {(int64_t *)io[IO_SLOT], (double *)io[IO_T], (double *)io[IO_F], (double *)io[IO_DIST],
                    (double *)io[IO_Z], (uint8_t *)io[IO_BACK], io[IO_CAP]};
    return h;
}

/* bvh.collect_hits' disk test on slots s .. s + 3 (those below s1): their hits stored from position n on (counted
 * beyond the buffer's capacity, stored up to it); returns n after them */
static inline __attribute__((always_inline)) int64_t group4_hits(const Slots *d, const RayLanes *r, int64_t s,
                                                                  int64_t s1, int64_t n, const Hits *o) {
    const __m256d vox = r->vox, voy = r->voy, voz = r->voz, vwx = r->vwx, vwy = r->vwy, vwz = r->vwz;
    const __m256d vzero = _mm256_setzero_pd();
    const __m256d cx = _mm256_loadu_pd(d->CX + s), cy = _mm256_loadu_pd(d->CY + s), cz = _mm256_loadu_pd(d->CZ + s);
    const __m256d nx = _mm256_loadu_pd(d->NX + s), ny = _mm256_loadu_pd(d->NY + s), nz = _mm256_loadu_pd(d->NZ + s);
    const __m256d hx = _mm256_sub_pd(cx, vox), hy = _mm256_sub_pd(cy, voy), hz = _mm256_sub_pd(cz, voz);
    const __m256d denom = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(vwx, nx), _mm256_mul_pd(vwy, ny)),
                                        _mm256_mul_pd(vwz, nz));
    const __m256d num = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(hx, nx), _mm256_mul_pd(hy, ny)),
                                      _mm256_mul_pd(hz, nz));
    const __m256d t = _mm256_div_pd(num, denom);
    __m256d ok = _mm256_and_pd(_mm256_cmp_pd(t, r->vtmin, _CMP_GT_OQ), _mm256_cmp_pd(t, r->vtmax, _CMP_LT_OQ));
    ok = _mm256_and_pd(ok, _mm256_cmp_pd(denom, vzero, _CMP_NEQ_UQ));
    const __m256d qx = _mm256_sub_pd(_mm256_add_pd(vox, _mm256_mul_pd(t, vwx)), cx);
    const __m256d qy = _mm256_sub_pd(_mm256_add_pd(voy, _mm256_mul_pd(t, vwy)), cy);
    const __m256d qz = _mm256_sub_pd(_mm256_add_pd(voz, _mm256_mul_pd(t, vwz)), cz);
    const __m256d d2 = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(qx, qx), _mm256_mul_pd(qy, qy)),
                                     _mm256_mul_pd(qz, qz));
    /* not (d2 > R^2 MISS_D2_FACTOR): a NaN d2 passes here and fails f < 1 below, as in numba */
    ok = _mm256_andnot_pd(_mm256_cmp_pd(d2, _mm256_loadu_pd(d->R2 + s), _CMP_GT_OQ), ok);
    int m = _mm256_movemask_pd(ok);
    if (s1 - s < 4) m &= (1 << (s1 - s)) - 1;
    if (!m) return n;
#if RECORD_COMPRESSED
    if (n + 4 <= o->cap) /* room for four whole lanes: record the group without a branch per hit */
        return record4(m, s, t, d2, num, hx, hy, hz, vwx, vwy, vwz, d->RR, n, o->slot, o->t, o->f, o->dist, o->z,
                       o->back);
#endif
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
        const double dist = sqrt(d2l[i]), f = dist / d->RR[s + i];
        if (f < 1.0) {
            if (n < o->cap) {
                o->slot[n] = s + i;
                o->t[n] = tl[i];
                o->f[n] = f;
                o->dist[n] = dist;
                o->z[n] = r->wx * hxl[i] + r->wy * hyl[i] + r->wz * hzl[i];
                o->back[n] = numl[i] >= 0.0;
            }
            n++;
        }
    }
    return n;
}

#if RECORD_COMPRESSED
/* group4_hits on slots s .. s + 7 at once, in 512-bit lanes, where eight slots are free in the buffer (else as two
 * groups of four): the same operations lane by lane, and compression keeps the lanes' order, so the same hits in
 * the same order. It has no branch on whether the group hit: a group without a hit stores its (empty) compressed
 * lanes at position n and leaves n as it was. Which groups hit nothing follows no pattern a branch predictor can
 * learn, and the lanes' sqrt and division cost less than its misses did (README, Method M13, "the disk test without
 * branches"). */
static inline __attribute__((always_inline)) int64_t group8_hits(const Slots *d, const RayLanes *r, int64_t s,
                                                                  int64_t s1, int64_t n, const Hits *o) {
    if (n + 8 > o->cap) {
        n = group4_hits(d, r, s, s1, n, o);
        return s + 4 < s1 ? group4_hits(d, r, s + 4, s1, n, o) : n;
    }
    const __m512d vox = _mm512_broadcastsd_pd(_mm256_castpd256_pd128(r->vox));
    const __m512d voy = _mm512_broadcastsd_pd(_mm256_castpd256_pd128(r->voy));
    const __m512d voz = _mm512_broadcastsd_pd(_mm256_castpd256_pd128(r->voz));
    const __m512d vwx = _mm512_set1_pd(r->wx), vwy = _mm512_set1_pd(r->wy), vwz = _mm512_set1_pd(r->wz);
    const __m512d vtmin = _mm512_broadcastsd_pd(_mm256_castpd256_pd128(r->vtmin));
    const __m512d vtmax = _mm512_broadcastsd_pd(_mm256_castpd256_pd128(r->vtmax));
    const __m512d vzero = _mm512_setzero_pd();
    const __m512d cx = _mm512_loadu_pd(d->CX + s), cy = _mm512_loadu_pd(d->CY + s), cz = _mm512_loadu_pd(d->CZ + s);
    const __m512d nx = _mm512_loadu_pd(d->NX + s), ny = _mm512_loadu_pd(d->NY + s), nz = _mm512_loadu_pd(d->NZ + s);
    const __m512d hx = _mm512_sub_pd(cx, vox), hy = _mm512_sub_pd(cy, voy), hz = _mm512_sub_pd(cz, voz);
    const __m512d denom = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(vwx, nx), _mm512_mul_pd(vwy, ny)),
                                        _mm512_mul_pd(vwz, nz));
    const __m512d num = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(hx, nx), _mm512_mul_pd(hy, ny)),
                                      _mm512_mul_pd(hz, nz));
    const __m512d t = _mm512_div_pd(num, denom);
    __mmask8 ok = _mm512_cmp_pd_mask(t, vtmin, _CMP_GT_OQ) & _mm512_cmp_pd_mask(t, vtmax, _CMP_LT_OQ) &
                  _mm512_cmp_pd_mask(denom, vzero, _CMP_NEQ_UQ);
    const __m512d qx = _mm512_sub_pd(_mm512_add_pd(vox, _mm512_mul_pd(t, vwx)), cx);
    const __m512d qy = _mm512_sub_pd(_mm512_add_pd(voy, _mm512_mul_pd(t, vwy)), cy);
    const __m512d qz = _mm512_sub_pd(_mm512_add_pd(voz, _mm512_mul_pd(t, vwz)), cz);
    const __m512d d2 = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(qx, qx), _mm512_mul_pd(qy, qy)),
                                     _mm512_mul_pd(qz, qz));
    ok &= (__mmask8)~_mm512_cmp_pd_mask(d2, _mm512_loadu_pd(d->R2 + s), _CMP_GT_OQ); /* a NaN d2 passes, as above */
    if (s1 - s < 8) ok &= (__mmask8)((1u << (s1 - s)) - 1);
    const __m512d dist = _mm512_sqrt_pd(d2), f = _mm512_div_pd(dist, _mm512_loadu_pd(d->RR + s));
    const __mmask8 k = ok & _mm512_cmp_pd_mask(f, _mm512_set1_pd(1.0), _CMP_LT_OQ);
    const __m512d z = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(vwx, hx), _mm512_mul_pd(vwy, hy)),
                                    _mm512_mul_pd(vwz, hz));
    const __m512i slot = _mm512_add_epi64(_mm512_set1_epi64(s), _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 6, 7));
    _mm512_storeu_si512((void *)(o->slot + n), _mm512_maskz_compress_epi64(k, slot));
    _mm512_storeu_pd(o->t + n, _mm512_maskz_compress_pd(k, t));
    _mm512_storeu_pd(o->f + n, _mm512_maskz_compress_pd(k, f));
    _mm512_storeu_pd(o->dist + n, _mm512_maskz_compress_pd(k, dist));
    _mm512_storeu_pd(o->z + n, _mm512_maskz_compress_pd(k, z));
    /* back = num >= 0 for the kept lanes, one byte each (the eight bytes are in the buffer: n + 8 <= cap) */
    const uint64_t back = _pext_u64(_mm512_cmp_pd_mask(num, vzero, _CMP_GE_OQ), k);
    const uint64_t bytes = _pdep_u64(back, 0x0101010101010101ull);
    __builtin_memcpy(o->back + n, &bytes, 8);
    return n + __builtin_popcount(k);
}
#define LEAF_GROUP 8
#define GROUP_HITS group8_hits

#define PYMIN8(a, b) _mm512_min_pd((b), (a))
#define PYMAX8(a, b) _mm512_max_pd((b), (a))
/* box4 on eight boxes: the lanes of the two groups of four at B (lo x, y, z, hi x, y, z, four lanes each) and
 * B + 24, with box4's operations per lane; bit i of the mask is the first group's lane i, bit 4 + i the second's */
static inline __attribute__((always_inline)) int box8(const double *B, const RayLanes *r) {
#define LANES8(c) _mm512_insertf64x4(_mm512_castpd256_pd512(_mm256_loadu_pd(B + (c))), _mm256_loadu_pd(B + 24 + (c)), 1)
    const __m512d vix = _mm512_broadcast_f64x4(r->vix), viy = _mm512_broadcast_f64x4(r->viy),
                  viz = _mm512_broadcast_f64x4(r->viz), voix = _mm512_broadcast_f64x4(r->voix),
                  voiy = _mm512_broadcast_f64x4(r->voiy), voiz = _mm512_broadcast_f64x4(r->voiz);
    __m512d t0 = _mm512_sub_pd(_mm512_mul_pd(LANES8(0), vix), voix);
    __m512d t1 = _mm512_sub_pd(_mm512_mul_pd(LANES8(12), vix), voix);
    __m512d tn = PYMIN8(t0, t1), tf = PYMAX8(t0, t1);
    t0 = _mm512_sub_pd(_mm512_mul_pd(LANES8(4), viy), voiy);
    t1 = _mm512_sub_pd(_mm512_mul_pd(LANES8(16), viy), voiy);
    tn = PYMAX8(tn, PYMIN8(t0, t1));
    tf = PYMIN8(tf, PYMAX8(t0, t1));
    t0 = _mm512_sub_pd(_mm512_mul_pd(LANES8(8), viz), voiz);
    t1 = _mm512_sub_pd(_mm512_mul_pd(LANES8(20), viz), voiz);
    tn = PYMAX8(tn, PYMIN8(t0, t1));
    tf = PYMIN8(tf, PYMAX8(t0, t1));
    tn = PYMAX8(PYMAX8(tn, _mm512_broadcast_f64x4(r->vtmin)), _mm512_setzero_pd()); /* max(tn, tmin, 0.0) */
    tf = PYMIN8(tf, _mm512_broadcast_f64x4(r->vtmax));
    return _mm512_cmp_pd_mask(tn, tf, _CMP_LE_OQ);
#undef LANES8
}

/* the leaf list's boxes are tested eight at a time (two of its groups of four) */
#define LIST_GROUP 8
#else
#define LEAF_GROUP 4
#define GROUP_HITS group4_hits

#define LIST_GROUP 4
#endif

/* the mask of the list's leaves g .. g + LIST_GROUP - 1 (of n_list; g a multiple of LIST_GROUP) that the ray's
 * segment meets; with groups of eight, a last group of four or fewer takes box4, so no box is read past the list's
 * last group of four (the list's groups of four are laid out as a wide node's lanes) */
static inline __attribute__((always_inline)) int list_group_mask(const double *list_box, int64_t g, int64_t n_list,
                                                                  const RayLanes *r) {
    const double *B = list_box + 24 * (g / 4);
#if LIST_GROUP == 8
    int m = n_list - g > 4 ? box8(B, r) : box4(B, r);
#else
    int m = box4(B, r);
#endif
    if (n_list - g < LIST_GROUP) m &= (1 << (n_list - g)) - 1;
    return m;
}

/* the disk test on binary leaf b's slots, a group at a time (four slots, or eight with AVX-512) */
static inline __attribute__((always_inline)) int64_t leaf_hits(const Slots *d, const RayLanes *r, int64_t b,
                                                                int64_t n, const Hits *o) {
    const int64_t s0 = d->start[b], s1 = s0 + d->count[b];
    if (s1 <= s0) return n;
    /* the disk indices, which step 2 reads for the hits: fetched while the slots are tested */
    _mm_prefetch((const char *)(d->disk_index + s0), _MM_HINT_T0);
    _mm_prefetch((const char *)(d->disk_index + s1 - 1), _MM_HINT_T0);
    for (int64_t s = s0; s < s1; s += LEAF_GROUP) n = GROUP_HITS(d, r, s, s1, n, o);
    return n;
}

/* Step 1 by the 4-wide walk from the root */
static inline __attribute__((always_inline)) int64_t walk4(const int64_t *tree, const double *ray,
                                                            const int64_t *io) {
    const double *boxes = (const double *)tree[WALK_BOXES];
    const int64_t *child = (const int64_t *)tree[WALK_CHILD], *nchild = (const int64_t *)tree[WALK_NCHILD];
    int64_t *stack = (int64_t *)io[IO_STACK];
    const int64_t stack_cap = io[IO_STACK_CAP];
    if (tree[WALK_NODES] == 0) return 0;
    const Slots d = slots_of(tree);
    const Hits o = hits_of(io);
    const RayLanes r = ray_lanes(ray);
    int64_t n = 0, sp = 0;
    stack[sp++] = 0;
    while (sp > 0) {
        const int64_t node = stack[--sp];
        if (node >= 0) {
            int m = box4(boxes + 24 * node, &r) & ((1 << nchild[node]) - 1);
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
        n = leaf_hits(&d, &r, ~node, n, &o); /* a leaf (~binary node index) */
    }
    return n;
}

/* ------------------------------------------------------------------------------------------------------------
 * Step 1 for a batch of rays that lie close together (README, Method M13, "leaf lists"): disk_leaves lists, once
 * for the batch, every leaf whose box overlaps a box holding all the batch's segments; then each ray's step 1 is
 * leaf_scan, its slab test on those leaves' boxes four at a time (no stack, no inner nodes) and the disk test on
 * the leaves it meets. A leaf the walk reaches has a box the segment meets, so it is in the list (the batch box is
 * padded far beyond the slab test's rounding); a leaf whose own box test passes has ancestors whose tests pass (the
 * test is monotone in the box). So the scan tests the very leaves the walk tests, with the same operations: the
 * same hits, in another order, which step 2's sort removes.
 * ------------------------------------------------------------------------------------------------------------ */

/* The leaves whose boxes overlap box [6] (lo x, y, z, hi x, y, z) into the list io[IO_LIST_BOX] (groups of four
 * lanes, as a node's boxes) and io[IO_LIST_LEAF] (binary leaf indices); returns their number, which it also
 * stores in io[IO_LIST_N], or -1 (stored too) if they exceed io[IO_LIST_CAP] or the stack would overflow. The
 * list keeps the box (io[IO_LIST_OF]) and the tree (io[IO_LIST_TREE]) it was made for, which leaf_scan checks. */
int64_t disk_leaves(const int64_t *tree, const double *box, int64_t *io) {
    const double *boxes = (const double *)tree[WALK_BOXES];
    const int64_t *child = (const int64_t *)tree[WALK_CHILD], *nchild = (const int64_t *)tree[WALK_NCHILD];
    int64_t *stack = (int64_t *)io[IO_STACK], *leaf_out = (int64_t *)io[IO_LIST_LEAF];
    double *box_out = (double *)io[IO_LIST_BOX], *list_of = (double *)io[IO_LIST_OF];
    const int64_t stack_cap = io[IO_STACK_CAP], cap = io[IO_LIST_CAP];
    for (int c = 0; c < 6; c++) list_of[c] = box[c];
    io[IO_LIST_TREE] = (int64_t)tree;
    __m256d lo[3], hi[3];
    for (int a = 0; a < 3; a++) lo[a] = _mm256_set1_pd(box[a]), hi[a] = _mm256_set1_pd(box[3 + a]);
    int64_t n = 0, sp = 0;
    if (tree[WALK_NODES] > 0) stack[sp++] = 0;
    while (sp > 0) {
        const int64_t node = stack[--sp];
        const double *B = boxes + 24 * node;
        __m256d ok = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
        for (int a = 0; a < 3; a++) { /* child lo <= box hi and child hi >= box lo on every axis */
            ok = _mm256_and_pd(ok, _mm256_cmp_pd(_mm256_loadu_pd(B + 4 * a), hi[a], _CMP_LE_OQ));
            ok = _mm256_and_pd(ok, _mm256_cmp_pd(_mm256_loadu_pd(B + 12 + 4 * a), lo[a], _CMP_GE_OQ));
        }
        int m = _mm256_movemask_pd(ok) & ((1 << nchild[node]) - 1);
        if (sp + 4 > stack_cap) return io[IO_LIST_N] = -1;
        const int64_t *ch = child + 4 * node;
        while (m) {
            const int i = __builtin_ctz(m);
            m &= m - 1;
            if (ch[i] >= 0) {
                stack[sp++] = ch[i];
                continue;
            }
            if (n == cap) return io[IO_LIST_N] = -1;
            double *L = box_out + 24 * (n / 4) + n % 4;
            for (int c = 0; c < 6; c++) L[4 * c] = B[4 * c + i]; /* the leaf's lanes of lo x .. hi z */
            leaf_out[n++] = ~ch[i];
        }
    }
    return io[IO_LIST_N] = n;
}

/* does the list's box hold the segment x + t w, tmin <= t <= tmax? (its ends, computed as disk_query.batch_box
 * computes them; a NaN fails) */
static inline int box_holds(const double *box, const double *ray) {
    for (int a = 0; a < 3; a++) {
        const double p0 = ray[a] + ray[6] * ray[3 + a], p1 = ray[a] + ray[7] * ray[3 + a];
        if (!(p0 >= box[a] && p0 <= box[3 + a] && p1 >= box[a] && p1 <= box[3 + a])) return 0;
    }
    return 1;
}

/* list entries whose met leaves are gathered at a time (a multiple of LIST_GROUP): longer lists take several chunks.
 * Below the longest lists (a batch of 64 rays lists 44 leaves on average, 1 % of batches more than 170), so renders
 * and the leaf-list tests take the chunked route too (disk_met_chunk tells the tests the size). */
enum { MET_CHUNK = 64 };

/* The leaves of list entries g0 .. g1 - 1 (g0 a multiple of LIST_GROUP) whose boxes the ray's segment meets, in list
 * order, into met; returns their number. With AVX-512 a group's met leaves are compressed into place, with no
 * branch per met leaf: how many of a group's boxes a ray meets (0-2 of 8, mostly) follows no pattern the branch
 * predictor can learn (README, Method M13, "the met leaves first"). */
static inline __attribute__((always_inline)) int64_t met_leaves(const double *list_box, const int64_t *list_leaf,
                                                                 int64_t g0, int64_t g1, int64_t n_list,
                                                                 const RayLanes *r, int64_t *met) {
    int64_t nm = 0;
    for (int64_t g = g0; g < g1; g += LIST_GROUP) {
        int m = list_group_mask(list_box, g, n_list, r);
#if LIST_GROUP == 8
        /* only the met lanes are read, and eight stored at nm <= g - g0 stay inside met [MET_CHUNK] */
        const __m512i leaf = _mm512_maskz_loadu_epi64((__mmask8)m, list_leaf + g);
        _mm512_storeu_si512((void *)(met + nm), _mm512_maskz_compress_epi64((__mmask8)m, leaf));
        nm += __builtin_popcount(m);
#else
        while (m) {
            met[nm++] = list_leaf[g + __builtin_ctz(m)];
            m &= m - 1;
        }
#endif
    }
    return nm;
}

/* Step 1 by the scan of the leaf list io[IO_LIST_*] that disk_leaves made for a box holding this ray's segment: the
 * leaves it meets (met_leaves), then the disk test on each one's slots, leaf by leaf in list order (the slots, their
 * order and each slot's operations are those of the former scan, which merged adjacent leaves' slots). The walk
 * where there is no list (it overflowed), or the list was made for another tree or a box that does not hold this
 * ray's segment (a caller's mistake: the answer stays the walk's) */
static inline __attribute__((always_inline)) int64_t leaf_scan(const int64_t *tree, const double *ray,
                                                                const int64_t *io) {
    const double *list_box = (const double *)io[IO_LIST_BOX];
    const int64_t *list_leaf = (const int64_t *)io[IO_LIST_LEAF], n_list = io[IO_LIST_N];
    if (n_list < 0 || io[IO_LIST_TREE] != (int64_t)tree || !box_holds((const double *)io[IO_LIST_OF], ray))
        return walk4(tree, ray, io);
    const Slots d = slots_of(tree);
    const Hits o = hits_of(io);
    const RayLanes r = ray_lanes(ray);
    int64_t met[MET_CHUNK], n = 0;
    for (int64_t g0 = 0; g0 < n_list; g0 += MET_CHUNK) {
        const int64_t nm = met_leaves(list_box, list_leaf, g0, g0 + MET_CHUNK < n_list ? g0 + MET_CHUNK : n_list,
                                      n_list, &r, met);
        for (int64_t j = 0; j < nm; j++) n = leaf_hits(&d, &r, met[j], n, &o);
    }
    return n;
}

int64_t disk_walk4(const int64_t *tree, const double *ray, const int64_t *io) { return walk4(tree, ray, io); }

/* MET_CHUNK, for tests that check lists longer than one chunk */
int64_t disk_met_chunk(void) { return MET_CHUNK; }

/* 1 if this build records a leaf group's hits by compression (AVX-512), else 0: for tests */
int64_t disk_walk_compressed(void) { return RECORD_COMPRESSED; }


/* ------------------------------------------------------------------------------------------------------------
 * Steps 2-5 of the disk query: the C twins of reuse_torch.reuse.surface_select._sorted_hits and _select_surface
 * (and of the functions it calls), operation for operation, so the same bits. A kept hit's row of sd [cap, 8] is
 * (centre 3, normal 3, R, f).
 * ------------------------------------------------------------------------------------------------------------ */
enum { D_C = 0, D_N = 3, D_R = 6, D_F = 7 };
#define SD(k, c) sd[8 * (k) + (c)]

static inline double pymin(double a, double b) { return b < a ? b : a; } /* numba's min(a, b): Python's rule */
static inline double pymax(double a, double b) { return b > a ? b : a; }

/* Step 2 (_sorted_hits): drop near back faces, sort by (z, disk index), gather from the slot table.
 *
 * The order must be _sorted_hits' (an insertion sort by (z, disk index), stable). sorted_hits ranks the kept hits
 * by counting instead, rank(a) = #{b : z_b < z_a}: no data-dependent branch (where the insertion sort's inner loop
 * stops depends on the depths), and the loop vectorises. Where all depths are distinct numbers there is one
 * ascending order, so the two agree; where the ranks are not a permutation (two equal depths, a NaN depth), or
 * there are more than RANK_MAX hits, the insertion sort itself runs. */
enum { RANK_MAX = 64 };
_Static_assert(RANK_MAX <= 64, "the ranks placed are one 64-bit mask");
_Static_assert(MET_CHUNK % LIST_GROUP == 0, "met_leaves starts at a group");

/* the arrays step 2 reads (the walk's hits, the slot table) and writes (the sorted hits) */
typedef struct {
    int64_t stride;
    const int64_t *disk_index, *slot;
    const double *soa, *z, *f;
    const uint8_t *back;
    double *k_z, *sd;
    uint8_t *sback;
    int64_t *sid, *k_pos;
} Step2;

static inline Step2 step2_arrays(const int64_t *tree, const int64_t *io) {
    const Step2 a = {tree[WALK_STRIDE], (const int64_t *)tree[WALK_DISK_INDEX], (const int64_t *)io[IO_SLOT],
                     (const double *)tree[WALK_SOA], (const double *)io[IO_Z], (const double *)io[IO_F],
                     (const uint8_t *)io[IO_BACK], (double *)io[IO_KZ], (double *)io[IO_SD],
                     (uint8_t *)io[IO_SBACK], (int64_t *)io[IO_SID], (int64_t *)io[IO_KPOS]};
    return a;
}

/* is the walk's hit i dropped? (a near back face: its back is towards the ray, closer than its radius) */
static inline int culled(const Step2 *a, int64_t i) {
    return a->back[i] && a->z[i] < a->soa[S_R * a->stride + a->slot[i]];
}

/* the kept hits' rows of sd, in sorted order (k_pos: the sorted hits' walk positions) */
static int64_t gather_hits(const Step2 *a, int64_t nk) {
    double *sd = a->sd;
    for (int64_t k = 0; k < nk; k++) {
        const int64_t i = a->k_pos[k], s = a->slot[i];
        for (int c = 0; c < 6; c++) SD(k, c) = a->soa[c * a->stride + s]; /* centre, normal: rows S_CX .. S_NZ */
        SD(k, D_R) = a->soa[S_R * a->stride + s];
        SD(k, D_F) = a->f[i];
    }
    return nk;
}

/* _sorted_hits' own algorithm, operation for operation */
static int64_t insertion_sorted_hits(const Step2 *a, int64_t n) {
    double *k_z = a->k_z;
    int64_t *sid = a->sid, *k_pos = a->k_pos;
    uint8_t *sback = a->sback;
    int64_t nk = 0;
    for (int64_t i = 0; i < n; i++) {
        if (culled(a, i)) continue;
        const double z_i = a->z[i];
        const int64_t id_i = a->disk_index[a->slot[i]];
        int64_t j = nk - 1;
        while (j >= 0 && (k_z[j] > z_i || (k_z[j] == z_i && sid[j] > id_i))) {
            k_z[j + 1] = k_z[j], sid[j + 1] = sid[j], k_pos[j + 1] = k_pos[j], sback[j + 1] = sback[j];
            j--;
        }
        k_z[j + 1] = z_i, sid[j + 1] = id_i, k_pos[j + 1] = i, sback[j + 1] = a->back[i];
        nk++;
    }
    return gather_hits(a, nk);
}

/* rank(zh) = #{b < nk : cz[b] < zh}, a vector of depths at a time: the mask of a vector's comparisons, counted (no
 * reduction across lanes, no scalar remainder whose length varies from ray to ray). cz is padded with +inf to whole
 * vectors: +inf < zh holds for no zh, and a NaN compares false on either side, as in the scalar count (README,
 * Method M13, "ranks by counting masks"). */
#if RECORD_COMPRESSED
#define RANK_LANES 8
static inline int64_t rank_of(const double *cz, int64_t nk, double zh) {
    const __m512d v = _mm512_set1_pd(zh);
    int64_t r = 0;
    for (int64_t b = 0; b < nk; b += 8) r += __builtin_popcount(_mm512_cmp_pd_mask(_mm512_loadu_pd(cz + b), v, _CMP_LT_OQ));
    return r;
}
#else
#define RANK_LANES 4
static inline int64_t rank_of(const double *cz, int64_t nk, double zh) {
    const __m256d v = _mm256_set1_pd(zh);
    int64_t r = 0;
    for (int64_t b = 0; b < nk; b += 4)
        r += __builtin_popcount(_mm256_movemask_pd(_mm256_cmp_pd(_mm256_loadu_pd(cz + b), v, _CMP_LT_OQ)));
    return r;
}
#endif
_Static_assert(RANK_MAX % 8 == 0, "the depths padded to whole vectors fit cz [RANK_MAX]");

static int64_t sorted_hits(const int64_t *tree, const int64_t *io, int64_t n) {
    const Step2 a = step2_arrays(tree, io);
    if (n > RANK_MAX) return insertion_sorted_hits(&a, n);
    double cz[RANK_MAX];
    int64_t cpos[RANK_MAX], nk = 0;
    for (int64_t i = 0; i < n; i++) { /* the cull, in walk order */
        if (culled(&a, i)) continue;
        cz[nk] = a.z[i], cpos[nk] = i;
        nk++;
    }
    for (int64_t b = nk; b < (nk + RANK_LANES - 1) / RANK_LANES * RANK_LANES; b++) cz[b] = INFINITY;
    uint64_t placed = 0; /* bit r: some hit has rank r */
    for (int64_t h = 0; h < nk; h++) {
        const int64_t r = rank_of(cz, nk, cz[h]);
        placed |= 1ull << r;
        const int64_t i = cpos[h];
        a.k_z[r] = cz[h], a.sid[r] = a.disk_index[a.slot[i]], a.k_pos[r] = i, a.sback[r] = a.back[i];
    }
    const uint64_t every_rank = nk == 64 ? ~0ull : (1ull << nk) - 1;
    if (placed != every_rank) return insertion_sorted_hits(&a, n);
    return gather_hits(&a, nk);
}

/* _conflict */
static int conflict(const double *sd, const double *K, int64_t a, int64_t b, int back_a, int back_b) {
    const double dx = SD(b, D_C) - SD(a, D_C), dy = SD(b, D_C + 1) - SD(a, D_C + 1), dz = SD(b, D_C + 2) - SD(a, D_C + 2);
    if (fabs(SD(a, D_N) * dx + SD(a, D_N + 1) * dy + SD(a, D_N + 2) * dz) < pymin(SD(a, D_R), SD(b, D_R))) return 0;
    const double length = sqrt(dx * dx + dy * dy + dz * dz);
    double ux = 0.0, uy = 0.0, uz = 0.0;
    if (length > 0.0) ux = dx / length, uy = dy / length, uz = dz / length;
    const double sgn_a = back_a ? -1.0 : 1.0, sgn_b = back_b ? -1.0 : 1.0;
    const double c_a = sgn_a * SD(a, D_N) * ux + sgn_a * SD(a, D_N + 1) * uy + sgn_a * SD(a, D_N + 2) * uz;
    const double c_b = -(sgn_b * SD(b, D_N) * ux + sgn_b * SD(b, D_N + 1) * uy + sgn_b * SD(b, D_N + 2) * uz);
    const double eps = K[C_CONFLICT_EPS];
    if (c_a >= -eps && c_b >= -eps) return 0;
    return !(c_a <= eps && c_b <= eps);
}

/* _one_plane */
static int one_plane(const double *sd, const double *K, int64_t first, int64_t nk) {
    const double fx = SD(first, D_N), fy = SD(first, D_N + 1), fz = SD(first, D_N + 2);
    const double gx = SD(first, D_C), gy = SD(first, D_C + 1), gz = SD(first, D_C + 2);
    double lo = fx * gx + fy * gy + fz * gz, hi = lo;
    double r_min = SD(first, D_R), dev2 = 0.0, ext2 = 0.0, mag = 0.0;
    for (int64_t k = first; k < nk; k++) {
        const double p = fx * SD(k, D_C) + fy * SD(k, D_C + 1) + fz * SD(k, D_C + 2);
        lo = pymin(lo, p), hi = pymax(hi, p), r_min = pymin(r_min, SD(k, D_R));
        const double ax = SD(k, D_N) - fx, ay = SD(k, D_N + 1) - fy, az = SD(k, D_N + 2) - fz;
        const double bx = SD(k, D_C) - gx, by = SD(k, D_C + 1) - gy, bz = SD(k, D_C + 2) - gz;
        dev2 = pymax(dev2, ax * ax + ay * ay + az * az), ext2 = pymax(ext2, bx * bx + by * by + bz * bz);
        mag = pymax(pymax(pymax(mag, fabs(SD(k, D_C))), fabs(SD(k, D_C + 1))), fabs(SD(k, D_C + 2)));
    }
    const double slack = K[C_PLANE_SLACK];
    const double bound = (hi - lo) + 2.0 * sqrt(dev2 * ext2) * (1.0 + slack) + slack * mag;
    return bound < r_min;
}

/* _surface_end and _first_conflict */
static int64_t surface_end(const double *sd, const uint8_t *sback, const double *K, int64_t first, int64_t nk) {
    if (one_plane(sd, K, first, nk)) return nk;
    for (int64_t b = first + 1; b < nk; b++)
        for (int64_t a = first; a < b; a++)
            if (conflict(sd, K, a, b, sback[a], sback[b])) return b;
    return nk;
}

/* _wrap */
static inline double wrap(double a, double two_pi) {
    while (a < 0.0) a += two_pi;
    while (a >= two_pi) a -= two_pi;
    return a;
}

/* numba_math.onb (Duff et al. 2017) */
static inline void onb(double nx, double ny, double nz, double t[3], double b[3]) {
    const double sign = nz >= 0.0 ? 1.0 : -1.0, a = -1.0 / (sign + nz), bb = nx * ny * a;
    t[0] = 1.0 + sign * nx * nx * a, t[1] = sign * bb, t[2] = -sign * nx;
    b[0] = bb, b[1] = sign + ny * ny * a, b[2] = -ny;
}

/* _covers: do the shrunken footprints of sorted hits lo..hi (1-3 disks) cover the ray? */
static int covers(const double *sd, const double *K, double *arc_start, double *arc_width, int64_t lo, int64_t hi,
                  const double *ray) {
    const double ox = ray[0], oy = ray[1], oz = ray[2], pi = K[C_PI], two_pi = K[C_TWO_PI];
    const int64_t m = hi - lo;
    const double shrink = m == 1 ? K[C_SHRINK1] : (m == 2 ? K[C_SHRINK2] : K[C_SHRINK3]);
    for (int64_t i = lo; i < hi; i++)
        if (SD(i, D_F) < shrink) return 1;
    double e1[3], e2[3], ta[3], tb[3];
    onb(ray[3], ray[4], ray[5], e1, e2);
    for (int64_t i = 0; i < m; i++) {
        const int64_t k = lo + i;
        const double hx = SD(k, D_C) - ox, hy = SD(k, D_C + 1) - oy, hz = SD(k, D_C + 2) - oz;
        const double cx = hx * e1[0] + hy * e1[1] + hz * e1[2], cy = hx * e2[0] + hy * e2[1] + hz * e2[2];
        onb(SD(k, D_N), SD(k, D_N + 1), SD(k, D_N + 2), ta, tb);
        const double rr = shrink * SD(k, D_R);
        const double ux = rr * (ta[0] * e1[0] + ta[1] * e1[1] + ta[2] * e1[2]);
        const double uy = rr * (ta[0] * e2[0] + ta[1] * e2[1] + ta[2] * e2[2]);
        const double vx = rr * (tb[0] * e1[0] + tb[1] * e1[1] + tb[2] * e1[2]);
        const double vy = rr * (tb[0] * e2[0] + tb[1] * e2[1] + tb[2] * e2[2]);
        const double big_a = cx * vy - cy * vx, big_b = -(cx * uy - cy * ux), big_c = ux * vy - uy * vx;
        const double rho = sqrt(big_a * big_a + big_b * big_b);
        if (rho <= fabs(big_c)) return 1;
        const double phi = atan2(big_b, big_a), delta = acos(-big_c / rho);
        const double th1 = phi + delta, th2 = phi - delta;
        const double g1 = atan2(cy + cos(th1) * uy + sin(th1) * vy, cx + cos(th1) * ux + sin(th1) * vx);
        const double g2 = atan2(cy + cos(th2) * uy + sin(th2) * vy, cx + cos(th2) * ux + sin(th2) * vx);
        const double d = wrap(g2 - g1, two_pi);
        if (d <= pi) arc_start[i] = g1, arc_width[i] = d;
        else arc_start[i] = g2, arc_width[i] = two_pi - d;
    }
    for (int64_t i = 0; i < m; i++) {
        int fits = 1;
        for (int64_t j = 0; j < m; j++)
            if (wrap(arc_start[j] - arc_start[i], two_pi) + arc_width[j] >= pi) {
                fits = 0;
                break;
            }
        if (fits) return 0;
    }
    return 1;
}

/* _select_surface: the accepted surface lo..hi with normaliser total (lo = hi = -1: unsupported) */
static void select_surface(const int64_t *io, const double *ray, int64_t nk, int64_t *res, double *total_out) {
    const double *sd = (const double *)io[IO_SD], *K = (const double *)io[IO_CONST];
    const uint8_t *sback = (const uint8_t *)io[IO_SBACK];
    double *arcs = (double *)io[IO_ARCS];
    const int64_t small = (int64_t)K[C_SMALL_LIMIT];
    int64_t first = 0, merged_from = 0;
    while (first < nk) {
        const int64_t end = surface_end(sd, sback, K, first, nk);
        if (end < nk && end - merged_from < small) {
            if (covers(sd, K, arcs, arcs + (small - 1), merged_from, end, ray)) {
                res[R_SMALL_ACCEPTED]++;
            } else {
                res[R_MERGED]++;
                first = end;
                continue;
            }
        }
        double total = 0.0;
        for (int64_t i = merged_from; i < end; i++) total += 1.0 - SD(i, D_F);
        if (total > 0.0) {
            res[R_LO] = merged_from, res[R_HI] = end, *total_out = total;
            return;
        }
        res[R_ZERO_WEIGHT]++;
        merged_from = end;
        first = end;
    }
    res[R_LO] = -1, res[R_HI] = -1, *total_out = 0.0;
}

/* The query buffer's result [R_FIELDS] and total, zeroed (what a ray with no surface reports); returns the result */
static int64_t *cleared_result(const int64_t *io) {
    int64_t *res = (int64_t *)io[IO_RESULT];
    for (int i = 0; i < R_FIELDS; i++) res[i] = 0;
    *(double *)io[IO_TOTAL] = 0.0;
    return res;
}

/* Steps 2-5 after step 1 found n hits (stored up to io[IO_CAP]; n < 0: the walk refused the ray); returns n */
static int64_t query_steps(const int64_t *tree, const double *ray, const int64_t *io, int64_t *res, int64_t n) {
    if (n < 0 || n > io[IO_CAP]) return n;
    const int64_t nk = sorted_hits(tree, io, n);
    res[R_KEPT] = nk;
    select_surface(io, ray, nk, res, (double *)io[IO_TOTAL]);
    return n;
}

/* Steps 1-5 of the disk query for one ray: the walk, then sorted_hits and select_surface.
 *
 * io is the query buffer's record (disk_query.query_buffer): the hit buffer's fields, then the step-2 arrays
 * (sd, sback, sid and the sort's scratch), the arcs scratch [2, SMALL_LIMIT - 1], the constants, the
 * result [R_FIELDS] (int64) and the total [1] (double), then the leaf list of disk_leaves. Returns the walk's
 * answer: the number of hits (nothing else computed if it exceeds io[IO_CAP]) or -1 (the caller runs the numba twin).
 */
int64_t disk_query4(const int64_t *tree, const double *ray, const int64_t *io) {
    int64_t *res = cleared_result(io);
    return query_steps(tree, ray, io, res, walk4(tree, ray, io));
}

/* disk_query4 with step 1 by leaf_scan of the list disk_leaves made last (its box must hold this ray's segment) */
int64_t disk_query4_scan(const int64_t *tree, const double *ray, const int64_t *io) {
    int64_t *res = cleared_result(io);
    return query_steps(tree, ray, io, res, leaf_scan(tree, ray, io));
}

/* Steps 3-5 alone on the nk = *kept hits already in the query buffer's sd and sback (results as disk_query4's):
 * the selection's entry point for tests, which fill sd with arbitrary hits and compare it with its numba twin. */
int64_t disk_select4(const int64_t *kept, const double *ray, const int64_t *io) {
    if (*kept < 0 || *kept > io[IO_CAP]) return -2; /* more hits than the buffer holds: nothing to select from */
    int64_t *res = cleared_result(io);
    res[R_KEPT] = *kept;
    select_surface(io, ray, *kept, res, (double *)io[IO_TOTAL]);
    return res[R_LO];
}
