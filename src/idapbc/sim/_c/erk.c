/*
 * idapbc C engine: explicit Runge-Kutta (Tsit5 or Dopri5) with diffrax's step control, one
 * trajectory per OpenMP work item.  Appended by idapbc.engine_c to a generated header that
 * defines DIM, NP (varying plant parameters per trajectory), NPOST, NMON, the tableau read from
 * diffrax (A, E, CMID, TSIT5, and their non-zero terms as STAGE_SUM_s, ERR_SUM, MID_SUM), the step-control constants (SAFETY, FACMIN, FACMAX, EXPONENT) and
 *   static void rhs(const double *y, const double *prm, double *f);   closed-loop field
 *   static void post(const double *y, const double *prm, double *o);  u, H, Hd
 *   static void mon(const double *y, const double *prm, double *o);   dH/dt, claimed dissipation, R
 *   static void vdf(const double *q, const double *unused, double *o); Vd, grad Vd, Hessian (NQ, NVD)
 * all printed from the same SymPy expressions the JAX engine integrates (sympy.cse + ccode).
 *
 * The algorithm is diffrax's (its tableau and step control as data in src/idapbc/sim/_butcher.py): first step dt0
 * (clipped to t1), RMS error norm with atol + rtol max(|y0|, |y1|) (NaN errors count as inf, a
 * NaN y1 is replaced by y0 in the scale), factor = clip(SAFETY err^-EXPONENT, [1, FACMAX] after
 * an accepted and [FACMIN, SAFETY] after a rejected step), diffrax's _clip_to_end with the
 * 100-ULP floor, dense output at the sample times, a divergence event (|y| > bound or
 * non-finite after a step) and a step budget counting accepted and rejected steps.
 * Unsaved samples are +inf, as in diffrax.
 */
#include <math.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif

enum { OK = 0, MAX_STEPS = 1, DIVERGED = 2 };

static void interpolate(const double *y, const double *y1, double k[7][DIM], double th, double *out) {
#if TSIT5
    /* Tsitouras' continuous extension (idapbc._butcher.tsit5_weights), term for term */
    const double t = th, t2 = t * t;
    const double b[7] = {
        -1.0530884977290216 * t * (t - 1.3299890189751412) * (t2 - 1.4364028541716351 * t + 0.7139816917074209),
        0.1017 * t2 * (t2 - 2.1966568338249754 * t + 1.2949852507374631),
        2.490627285651252793 * t2 * (t2 - 2.38535645472061657 * t + 1.57803468208092486),
        -16.54810288924490272 * (t - 1.21712927295533244) * (t - 0.61620406037800089) * t2,
        47.37952196281928122 * (t - 1.203071208372362603) * (t - 0.658047292653547382) * t2,
        -34.87065786149660974 * (t - 1.2) * (t - 0.666666666666666667) * t2,
        2.5 * (t - 1) * (t - 0.6) * t2};
    (void)y1;
    for (int i = 0; i < DIM; i++) {
        double s = 0.0;
        for (int j = 0; j < 7; j++) s += b[j] * k[j][i];
        out[i] = y[i] + s;
    }
#else
    /* Shampine's 4th-order dense output of Dormand-Prince (c_mid, idapbc._butcher) */
    for (int i = 0; i < DIM; i++) {
        const double ym = y[i] + MID_SUM(i);
        const double f0 = k[0][i], f1 = k[6][i];
        const double a = 2 * (f1 - f0) - 8 * (y1[i] + y[i]) + 16 * ym;
        const double b = 5 * f0 - 3 * f1 + 18 * y[i] + 14 * y1[i] - 32 * ym;
        const double c = f1 - 4 * f0 - 11 * y[i] - 5 * y1[i] + 16 * ym;
        out[i] = (((a * th + b) * th + c) * th + f0) * th + y[i];
    }
#endif
}

typedef struct {
    double t0, t1, rtol, atol, bound, dt0;
    long max_steps;
    int samples;
} opts_t;

/* One trajectory: ys (samples x DIM), fin = y_end (DIM), t_end, steps, code; fend = f(y_end). */
static void integrate(const double *y0, const double *prm, const opts_t *o, double *ys, double *fin, double *fend) {
    double y[DIM], y1[DIM], yi[DIM], f0[DIM], f1[DIM], k[7][DIM];
    const double t0 = o->t0, t1 = o->t1;
    const int S = o->samples;
    double floor_t1 = t1; /* diffrax rounds a step ending within 100 ULP of t1 onto t1 */
    for (int i = 0; i < 100; i++) floor_t1 = nextafter(floor_t1, -INFINITY);
    for (long i = 0; i < (long)S * DIM; i++) ys[i] = INFINITY;
    memcpy(y, y0, sizeof y);
    rhs(y, prm, f0);
    double tprev = t0, tnext = fmin(t0 + o->dt0, t1);
    int sidx = 0, code = OK;
    long n = 0;
    while (1) {
        const double dt = tnext - tprev;
        for (int i = 0; i < DIM; i++) k[0][i] = f0[i] * dt;
        /* the stage sums are unrolled with only the non-zero coefficients (STAGE_SUM_s, generated) */
#define STAGE(s)                                                              \
    for (int i = 0; i < DIM; i++) yi[i] = y[i] + STAGE_SUM_##s(i);            \
    rhs(yi, prm, f1);                                                         \
    for (int i = 0; i < DIM; i++) k[s + 1][i] = f1[i] * dt;
        STAGE(0) STAGE(1) STAGE(2) STAGE(3) STAGE(4) STAGE(5)
#undef STAGE
        memcpy(y1, yi, sizeof y1); /* FSAL: the last stage input is the solution, f1 its field */
        int nan1 = 0;
        for (int i = 0; i < DIM; i++) nan1 |= isnan(y1[i]);
        double sq = 0.0;
        for (int i = 0; i < DIM; i++) {
            double e = ERR_SUM(i);
            if (isnan(e)) e = INFINITY;
            const double yc = nan1 ? y[i] : y1[i];
            const double sc = e / (o->atol + fmax(fabs(y[i]), fabs(yc)) * o->rtol);
            sq += sc * sc;
        }
        const double err = sqrt(sq) / sqrt((double)DIM);
        const int keep = err < 1.0;
        double fac = SAFETY * pow(1.0 / err, EXPONENT);
        fac = keep ? fmin(fmax(fac, 1.0), FACMAX) : fmin(fmax(fac, FACMIN), SAFETY);
        double ntprev = keep ? tnext : tprev;
        double ntnext = ntprev + dt * fac;
        ntprev = fmin(ntprev, t1);
        if (ntnext > floor_t1) ntnext = keep ? t1 : ntprev + 0.5 * (t1 - ntprev);
        if (keep) {
            while (sidx < S) {
                const double ts = sidx == S - 1 ? t1 : t0 + (t1 - t0) * sidx / (S - 1);
                if (!(ts <= tnext)) break;
                const int same = tprev == tnext;
                const double th = (same ? 0.0 : ts - tprev) / (same ? 1.0 : dt);
                interpolate(y, y1, k, th, ys + (long)sidx * DIM);
                sidx++;
            }
            memcpy(y, y1, sizeof y);
            memcpy(f0, f1, sizeof f0);
        }
        tprev = ntprev;
        tnext = ntnext;
        n++;
        double mx = 0.0;
        int finite = 1;
        for (int i = 0; i < DIM; i++) { mx = fmax(mx, fabs(y[i])); finite &= isfinite(y[i]) ? 1 : 0; }
        if (mx > o->bound || !finite) { code = DIVERGED; break; }
        if (tprev >= t1) break;
        if (n >= o->max_steps) { code = MAX_STEPS; break; }
    }
    memcpy(fin, y, sizeof y);
    fin[DIM] = tprev;
    fin[DIM + 1] = (double)n;
    fin[DIM + 2] = (double)code;
    double ysafe[DIM];
    int finite = 1;
    for (int i = 0; i < DIM; i++) finite &= isfinite(y[i]) ? 1 : 0;
    for (int i = 0; i < DIM; i++) ysafe[i] = finite ? y[i] : 0.0;
    rhs(ysafe, prm, fend);
}

int idapbc_abi(void) { return 4; }
int idapbc_dim(void) { return DIM; }
int idapbc_np(void) { return NP; }
int idapbc_npost(void) { return NPOST; }
int idapbc_nmon(void) { return NMON; }
int idapbc_openmp(void) {
#ifdef _OPENMP
    return 1;
#else
    return 0;
#endif
}

/* N trajectories: y0s (N x DIM), prm (N x NP), ys (N x samples x DIM), fin (N x (DIM + 3)),
 * fend (N x DIM).  Dates: t in [t0, t1]; threads <= 0: OpenMP's default. */
void idapbc_run(long N, const double *y0s, const double *prm, double t0, double t1, int samples, double rtol,
                double atol, long max_steps, double bound, double dt0, int threads, double *ys, double *fin,
                double *fend) {
    const opts_t o = {t0, t1, rtol, atol, bound, dt0, max_steps, samples};
#ifdef _OPENMP
    if (N > 1 && threads != 1) {
        if (threads > 0) omp_set_num_threads(threads);
#pragma omp parallel for schedule(dynamic, 8)
        for (long j = 0; j < N; j++)
            integrate(y0s + j * DIM, prm + j * NP, &o, ys + j * (long)samples * DIM, fin + j * (DIM + 3), fend + j * DIM);
        return;
    }
#endif
    (void)threads;
    for (long j = 0; j < N; j++)
        integrate(y0s + j * DIM, prm + j * NP, &o, ys + j * (long)samples * DIM, fin + j * (DIM + 3), fend + j * DIM);
}

/* Outputs at R rows of states y (R x DIM); row r uses parameter row r / per (prm: (R / per) x NP).
 * Non-finite rows give NaN (as the JAX engine, which evaluates at 0 and masks). */
static void rows(void (*fn)(const double *, const double *, double *), int width, long R, long per,
                 const double *y, const double *prm, double *out) {
    /* rows are independent: parallel across them gives the same values as a serial loop */
#ifdef _OPENMP
#pragma omp parallel for schedule(static) if (R >= 4096)
#endif
    for (long r = 0; r < R; r++) {
        int finite = 1;
        for (int i = 0; i < DIM; i++) finite &= isfinite(y[r * DIM + i]) ? 1 : 0;
        if (!finite) {
            for (int i = 0; i < width; i++) out[r * width + i] = NAN;
            continue;
        }
        fn(y + r * DIM, prm + (r / per) * NP, out + r * width);
    }
}

void idapbc_post(long R, long per, const double *y, const double *prm, double *out) { rows(post, NPOST, R, per, y, prm, out); }
void idapbc_mon(long R, long per, const double *y, const double *prm, double *out) { rows(mon, NMON, R, per, y, prm, out); }
/* The design's Vd, grad Vd, Hessian at R points q (R x NQ): out (R x NVD). */
void idapbc_vd(long R, const double *q, double *out) {
    for (long r = 0; r < R; r++) vdf(q + r * NQ, (const double *)0, out + r * NVD);
}
void idapbc_rhs(long R, long per, const double *y, const double *prm, double *out) { rows(rhs, DIM, R, per, y, prm, out); }

/* numpy.remainder(a, b) for float64 (npy_divmod: fmod, then Python's sign convention). */
static double py_remainder(double a, double b) {
    double mod = fmod(a, b);
    if (mod != 0.0 || isnan(mod)) {
        if ((b < 0) != (mod < 0)) mod += b;
    } else {
        mod = copysign(0.0, b);
    }
    return mod;
}

/* |q - q_e| with angle coordinates wrapped to [-pi, pi), at R rows of y (row r at y + r * stride,
 * q its first nq entries): idapbc.metrics.error_norm term for term, i.e. e = q - q_e, angles
 * (wrap_angle) remainder(e + pi, 2 pi) - pi, then numpy.linalg.norm's sqrt of the squares added
 * in coordinate order, as numpy's reduction over a short last axis does.  Bit-identical to NumPy
 * for nq <= 4 (checked by tests/test_engine_c.py; engine_c falls back to NumPy beyond); NaN rows
 * stay NaN. */
void idapbc_qerr(long R, long stride, int nq, const double *y, const double *qe, const double *angle,
                 double *out) {
    const double two_pi = 2 * M_PI;
#ifdef _OPENMP
#pragma omp parallel for schedule(static) if (R >= 4096)
#endif
    for (long r = 0; r < R; r++) {
        const double *q = y + r * stride;
        double acc = 0.0;
        for (int i = 0; i < nq; i++) {
            double e = q[i] - qe[i];
            if (angle[i] != 0.0) e = py_remainder(e + M_PI, two_pi) - M_PI;
            acc = i == 0 ? e * e : acc + e * e;
        }
        out[r] = sqrt(acc);
    }
}
