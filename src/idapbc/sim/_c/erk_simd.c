/*
 * idapbc C engine, SIMD across lanes: erk.c's algorithm (diffrax's) on W trajectories at once.
 * Appended by idapbc.engine_c after erk.c when the library is built for a vector target; the
 * generated header adds W (8 with AVX-512, 4 with AVX2), the lane-indexed stage sums
 * STAGE_SUM_V_s(i, l), ERR_SUM_V(i, l), and
 *   static void rhs_v(const double (*y)[W], const double (*prm)[W], double (*f)[W]);
 * the same cse'd expressions as rhs() in a `#pragma omp simd` loop over the lanes, whose
 * transcendentals are libmvec's vector functions (_ZGVeN8v_sin...).
 *
 * State is SoA (y[DIM][W]); each lane has its own step size, accept/reject, samples and events.
 * The stage sums, rhs_v, the error norm, the step factor (libmvec's pow), acceptance, the
 * divergence test and the dense output (erk.c's interpolation, interpolate_v) are element-wise
 * over the lanes, term for term erk.c's; finding and storing samples, the events and refills are
 * per lane.  No operation mixes lanes and every lane goes through the same instructions, so a
 * trajectory's result does not depend on its lane, thread or batch (tested bit for bit).  vmax /
 * vmin (C99's fmax / fmin without a call, which GCC does not vectorise) come with rhs_v.  A lane
 * whose trajectory has finished takes the next one of the shared queue (no lane waits for the
 * slowest); lanes left without work keep computing on stale values that are never read.  The
 * initial field f(y0) and f(y_end) use the scalar rhs(): one evaluation per trajectory, whatever
 * its lane.
 */

/* the step factor's pow, libmvec's vector form (the lanes' factors are computed together) */
#pragma omp declare simd notinbranch simdlen(W)
extern double idapbc_step_pow(double, double) __asm__("pow");

/* erk.c's interpolate, the same operations in the same order, element-wise over the lanes */
static void interpolate_v(double (*y)[W], double (*y1)[W], double (*k)[DIM][W], const double *th,
                          double (*out)[W]) {
#if TSIT5
    double b[7][W] __attribute__((aligned(64)));
#pragma omp simd
    for (int l = 0; l < W; l++) {
        const double t = th[l], t2 = t * t;
        b[0][l] = -1.0530884977290216 * t * (t - 1.3299890189751412) * (t2 - 1.4364028541716351 * t + 0.7139816917074209);
        b[1][l] = 0.1017 * t2 * (t2 - 2.1966568338249754 * t + 1.2949852507374631);
        b[2][l] = 2.490627285651252793 * t2 * (t2 - 2.38535645472061657 * t + 1.57803468208092486);
        b[3][l] = -16.54810288924490272 * (t - 1.21712927295533244) * (t - 0.61620406037800089) * t2;
        b[4][l] = 47.37952196281928122 * (t - 1.203071208372362603) * (t - 0.658047292653547382) * t2;
        b[5][l] = -34.87065786149660974 * (t - 1.2) * (t - 0.666666666666666667) * t2;
        b[6][l] = 2.5 * (t - 1) * (t - 0.6) * t2;
    }
    (void)y1;
    for (int i = 0; i < DIM; i++) {
#pragma omp simd
        for (int l = 0; l < W; l++) {
            double s = 0.0;
            for (int j = 0; j < 7; j++) s += b[j][l] * k[j][i][l];
            out[i][l] = y[i][l] + s;
        }
    }
#else
    for (int i = 0; i < DIM; i++) {
#pragma omp simd
        for (int l = 0; l < W; l++) {
            const double ym = y[i][l] + MID_SUM_V(i, l);
            const double f0 = k[0][i][l], f1 = k[6][i][l];
            const double a = 2 * (f1 - f0) - 8 * (y1[i][l] + y[i][l]) + 16 * ym;
            const double b = 5 * f0 - 3 * f1 + 18 * y[i][l] + 14 * y1[i][l] - 32 * ym;
            const double c = f1 - 4 * f0 - 11 * y[i][l] - 5 * y1[i][l] + 16 * ym;
            const double t = th[l];
            out[i][l] = (((a * t + b) * t + c) * t + f0) * t + y[i][l];
        }
    }
#endif
}

typedef struct {
    long j;       /* trajectory, or -1 when the lane is idle */
    double tprev, tnext;
    long n;
    int sidx;
} lane_t;

/* Start trajectory j in lane l (state, parameters, first field, first step). */
static void lane_start(long j, int l, lane_t *L, double (*y)[W], double (*f0)[W], double (*P)[W],
                       const double *y0s, const double *prm, const opts_t *o, double *ys) {
    double ys0[DIM], fs[DIM];
    L->j = j;
    for (int i = 0; i < DIM; i++) y[i][l] = ys0[i] = y0s[j * DIM + i];
    for (int i = 0; i < NP; i++) P[i][l] = prm[j * NP + i];
    rhs(ys0, prm + j * NP, fs);
    for (int i = 0; i < DIM; i++) f0[i][l] = fs[i];
    L->tprev = o->t0;
    L->tnext = fmin(o->t0 + o->dt0, o->t1);
    L->n = 0;
    L->sidx = 0;
    double *out = ys + j * (long)o->samples * DIM;
    for (long i = 0; i < (long)o->samples * DIM; i++) out[i] = INFINITY;
}

/* Lane l's trajectory has stopped: its final state, time, steps, code and f(y_end). */
static void lane_finish(int l, const lane_t *L, double (*y)[W], const double *prm, int code, double *fin,
                        double *fend) {
    const long j = L->j;
    double *fo = fin + j * (DIM + 3), ysafe[DIM];
    int finite = 1;
    for (int i = 0; i < DIM; i++) { fo[i] = y[i][l]; finite &= isfinite(y[i][l]) ? 1 : 0; }
    fo[DIM] = L->tprev;
    fo[DIM + 1] = (double)L->n;
    fo[DIM + 2] = (double)code;
    for (int i = 0; i < DIM; i++) ysafe[i] = finite ? y[i][l] : 0.0;
    rhs(ysafe, prm + j * NP, fend + j * DIM);
}

static long next_index(long *next) {
    long j;
#ifdef _OPENMP
#pragma omp atomic capture
#endif
    j = (*next)++;
    return j;
}

/* One worker: W lanes fed from the shared queue *next until N trajectories are done. */
static void lanes_worker(long N, long *next, const double *y0s, const double *prm, const opts_t *o, double *ys,
                         double *fin, double *fend) {
    double y[DIM][W] __attribute__((aligned(64))), yi[DIM][W] __attribute__((aligned(64)));
    double f0[DIM][W] __attribute__((aligned(64))), f1[DIM][W] __attribute__((aligned(64)));
    double k[7][DIM][W] __attribute__((aligned(64))), P[NP][W] __attribute__((aligned(64)));
    double dtv[W] __attribute__((aligned(64)));
    lane_t L[W];
    const double t0 = o->t0, t1 = o->t1;
    const int S = o->samples;
    double floor_t1 = t1; /* diffrax rounds a step ending within 100 ULP of t1 onto t1 */
    for (int i = 0; i < 100; i++) floor_t1 = nextafter(floor_t1, -INFINITY);
    memset(y, 0, sizeof y);
    memset(f0, 0, sizeof f0);
    memset(P, 0, sizeof P);
    int active = 0;
    for (int l = 0; l < W; l++) {
        const long j = next_index(next);
        L[l].j = -1;
        L[l].tprev = L[l].tnext = 0.0;
        if (j < N) { lane_start(j, l, &L[l], y, f0, P, y0s, prm, o, ys); active++; }
    }
    while (active) {
        for (int l = 0; l < W; l++) dtv[l] = L[l].tnext - L[l].tprev;
        for (int i = 0; i < DIM; i++) {
#pragma omp simd
            for (int l = 0; l < W; l++) k[0][i][l] = f0[i][l] * dtv[l];
        }
        /* as erk.c's STAGE, lane-wise: the same operations in the same order */
#define STAGE_V(s)                                                                \
    for (int i = 0; i < DIM; i++) {                                               \
        _Pragma("omp simd") for (int l = 0; l < W; l++) yi[i][l] = y[i][l] + STAGE_SUM_V_##s(i, l); \
    }                                                                             \
    rhs_v((const double(*)[W])yi, (const double(*)[W])P, f1);                     \
    for (int i = 0; i < DIM; i++) {                                               \
        _Pragma("omp simd") for (int l = 0; l < W; l++) k[s + 1][i][l] = f1[i][l] * dtv[l]; \
    }
        STAGE_V(0) STAGE_V(1) STAGE_V(2) STAGE_V(3) STAGE_V(4) STAGE_V(5)
#undef STAGE_V
        /* erk.c's step control, lane-wise (element-wise, as the stages): the error norm, the
         * factor (pow: libmvec's), the next step; yi is y1 and f1 its field */
        double sq[W] __attribute__((aligned(64)));
        double ntp[W] __attribute__((aligned(64))), ntn[W] __attribute__((aligned(64)));
        double mx[W] __attribute__((aligned(64))), tp[W] __attribute__((aligned(64))), tn[W] __attribute__((aligned(64)));
        int nan1[W] __attribute__((aligned(64))), keep[W] __attribute__((aligned(64))), fin_[W] __attribute__((aligned(64)));
        for (int l = 0; l < W; l++) { tp[l] = L[l].tprev; tn[l] = L[l].tnext; }
#pragma omp simd
        for (int l = 0; l < W; l++) { sq[l] = 0.0; nan1[l] = 0; }
        for (int i = 0; i < DIM; i++) {
#pragma omp simd
            for (int l = 0; l < W; l++) nan1[l] |= isnan(yi[i][l]) ? 1 : 0;
        }
        for (int i = 0; i < DIM; i++) {
#pragma omp simd
            for (int l = 0; l < W; l++) {
                double e = ERR_SUM_V(i, l);
                e = isnan(e) ? INFINITY : e;
                const double yc = nan1[l] ? y[i][l] : yi[i][l];
                const double sc = e / (o->atol + vmax(fabs(y[i][l]), fabs(yc)) * o->rtol);
                sq[l] += sc * sc;
            }
        }
        /* two loops: GCC's if-conversion gives up on a loop with a call and selects */
#pragma omp simd
        for (int l = 0; l < W; l++) {
            const double err = sqrt(sq[l]) / sqrt((double)DIM);
            sq[l] = err;
            mx[l] = SAFETY * idapbc_step_pow(1.0 / err, EXPONENT);
        }
#pragma omp simd
        for (int l = 0; l < W; l++) {
            const int kp = sq[l] < 1.0;
            double f = mx[l];
            const double lo = kp ? 1.0 : FACMIN, hi = kp ? FACMAX : SAFETY;
            f = vmin(vmax(f, lo), hi);
            const double tnl = tn[l], tpl = tp[l];
            double a = kp ? tnl : tpl;
            double b = a + dtv[l] * f;
            a = vmin(a, t1);
            const double half = a + 0.5 * (t1 - a), last = kp ? t1 : half;
            b = b > floor_t1 ? last : b;
            keep[l] = kp;
            ntp[l] = a;
            ntn[l] = b;
        }
        /* the samples this step covers: th per lane (scalar), erk.c's interpolation element-wise
         * over the lanes (interpolate_v), the lanes with a sample store theirs; again while any
         * lane has another sample in its step */
        while (1) {
            double th[W] __attribute__((aligned(64)));
            int want[W], any = 0;
            for (int l = 0; l < W; l++) {
                const lane_t *A = &L[l];
                want[l] = 0;
                th[l] = 0.0;
                if (A->j < 0 || !keep[l] || A->sidx >= S) continue;
                const int sidx = A->sidx;
                const double ts = sidx == S - 1 ? t1 : t0 + (t1 - t0) * sidx / (S - 1);
                if (!(ts <= A->tnext)) continue;
                const int same = A->tprev == A->tnext;
                th[l] = (same ? 0.0 : ts - A->tprev) / (same ? 1.0 : dtv[l]);
                want[l] = any = 1;
            }
            if (!any) break;
            double iv[DIM][W] __attribute__((aligned(64)));
            interpolate_v(y, yi, k, th, iv);
            for (int l = 0; l < W; l++) {
                if (!want[l]) continue;
                double *out = ys + (L[l].j * (long)S + L[l].sidx) * DIM;
                for (int i = 0; i < DIM; i++) out[i] = iv[i][l];
                L[l].sidx++;
            }
        }
        /* accepted lanes move on (FSAL); then the divergence test's max |y| and finiteness */
        for (int i = 0; i < DIM; i++) {
#pragma omp simd
            for (int l = 0; l < W; l++) {
                y[i][l] = keep[l] ? yi[i][l] : y[i][l];
                f0[i][l] = keep[l] ? f1[i][l] : f0[i][l];
            }
        }
#pragma omp simd
        for (int l = 0; l < W; l++) { mx[l] = 0.0; fin_[l] = 1; }
        for (int i = 0; i < DIM; i++) {
#pragma omp simd
            for (int l = 0; l < W; l++) { mx[l] = vmax(mx[l], fabs(y[i][l])); fin_[l] &= isfinite(y[i][l]) ? 1 : 0; }
        }
        /* per lane: events, then a finished lane takes the next trajectory */
        for (int l = 0; l < W; l++) {
            lane_t *A = &L[l];
            if (A->j < 0) continue;
            A->tprev = ntp[l];
            A->tnext = ntn[l];
            A->n++;
            int code = -1;
            if (mx[l] > o->bound || !fin_[l]) code = DIVERGED;
            else if (A->tprev >= t1) code = OK;
            else if (A->n >= o->max_steps) code = MAX_STEPS;
            if (code < 0) continue;
            lane_finish(l, A, y, prm, code, fin, fend);
            const long j = next_index(next);
            if (j < N) lane_start(j, l, A, y, f0, P, y0s, prm, o, ys);
            else { A->j = -1; active--; }
        }
    }
}

int idapbc_lanes(void) { return W; }

/* idapbc_run's interface and results (bit-identical whatever the lane, thread or batch). */
void idapbc_run_simd(long N, const double *y0s, const double *prm, double t0, double t1, int samples, double rtol,
                     double atol, long max_steps, double bound, double dt0, int threads, double *ys, double *fin,
                     double *fend) {
    const opts_t o = {t0, t1, rtol, atol, bound, dt0, max_steps, samples};
    long next = 0;
#ifdef _OPENMP
    if (N > W && threads != 1) {
        if (threads > 0) omp_set_num_threads(threads);
#pragma omp parallel
        lanes_worker(N, &next, y0s, prm, &o, ys, fin, fend);
        return;
    }
#endif
    (void)threads;
    lanes_worker(N, &next, y0s, prm, &o, ys, fin, fend);
}

/* f at R rows of states y (R x DIM), parameter row r / per: rhs_v over blocks of W rows (the
 * last block padded with its first row); serial.  For benchmarks/bench_c_simd.py (the field's
 * share of a step) and checks: each row's values are those the integrator's rhs_v gives it. */
void idapbc_rhs_lanes(long R, long per, const double *y, const double *prm, double *out) {
    double yb[DIM][W] __attribute__((aligned(64))), pb[NP][W] __attribute__((aligned(64)));
    double fb[DIM][W] __attribute__((aligned(64)));
    for (long r0 = 0; r0 < R; r0 += W) {
        for (int l = 0; l < W; l++) {
            const long r = r0 + l < R ? r0 + l : r0;
            for (int i = 0; i < DIM; i++) yb[i][l] = y[r * DIM + i];
            for (int i = 0; i < NP; i++) pb[i][l] = prm[(r / per) * NP + i];
        }
        rhs_v((const double(*)[W])yb, (const double(*)[W])pb, fb);
        for (int l = 0; l < W && r0 + l < R; l++)
            for (int i = 0; i < DIM; i++) out[(r0 + l) * DIM + i] = fb[i][l];
    }
}

/* idapbc_post / idapbc_mon with the lanes' functions (post_v, mon_v: libmvec), W rows at a time:
 * the same row layout and NaN rows for non-finite states; each row's values are independent of
 * its block (the lanes do not mix).  Scalar rows where the outputs have no vector form. */
#define ROWS_V(NAME, FN, WIDTH)                                                                   \
    void NAME(long R, long per, const double *y, const double *prm, double *out) {                 \
        const long B = (R + W - 1) / W;                                                            \
        _Pragma("omp parallel for schedule(static) if (R >= 4096)")                              \
        for (long b = 0; b < B; b++) {                                                             \
            double yb[DIM][W] __attribute__((aligned(64))), pb[NP][W] __attribute__((aligned(64)));  \
            double ob[WIDTH][W] __attribute__((aligned(64)));                                      \
            int fin[W];                                                                            \
            for (int l = 0; l < W; l++) {                                                          \
                const long r = b * W + l;                                                          \
                int f = r < R;                                                                     \
                for (int i = 0; i < DIM; i++) f &= f && isfinite(y[r * DIM + i]) ? 1 : 0;         \
                fin[l] = f;                                                                        \
                for (int i = 0; i < DIM; i++) yb[i][l] = f ? y[r * DIM + i] : 0.0;                 \
                for (int i = 0; i < NP; i++) pb[i][l] = r < R ? prm[(r / per) * NP + i] : 0.0;     \
            }                                                                                      \
            FN((const double(*)[W])yb, (const double(*)[W])pb, ob);                                \
            for (int l = 0; l < W && b * W + l < R; l++)                                           \
                for (int i = 0; i < WIDTH; i++) out[(b * W + l) * WIDTH + i] = fin[l] ? ob[i][l] : NAN; \
        }                                                                                          \
    }
#if HAVE_POST_V
ROWS_V(idapbc_post_v, post_v, NPOST)
#else
void idapbc_post_v(long R, long per, const double *y, const double *prm, double *out) { idapbc_post(R, per, y, prm, out); }
#endif
#if HAVE_MON_V
ROWS_V(idapbc_mon_v, mon_v, NMON)
#else
void idapbc_mon_v(long R, long per, const double *y, const double *prm, double *out) { idapbc_mon(R, per, y, prm, out); }
#endif
