/* SIMD C peer (issue 13): the quarter car, VIC on soft soil, as a skilled C programmer
 * would write it for throughput.  Same physics as peers.py (one classical RK4 step per
 * control period over (z_s, v_s, z_u, v_u), controller force and road sample held,
 * tire-soil contact re-solved at each RK4 stage, VIC with unit-delayed |a_s|).
 *
 * Layout: structure of arrays over a block of BLOCK roads; one OpenMP thread per block;
 * `#pragma omp simd` over the roads of a block, innermost, so every lane is one road.
 * The roads arrive row-major (road, time); each block transposes CHUNK periods at a time
 * into a (time, lane) buffer so the vector loop reads contiguous lanes.
 *
 * Contact: z0 is the root in (0, q) of r(z) = C z^m + k_t z - k_t q.  Exactly two Newton
 * steps per solve, warm-started from the road's previous solution, with no bracket, no
 * bisection fallback and no convergence test (jaxsus keeps all three).  r is increasing and
 * convex, so Newton from any z > 0 stays positive; it is accurate because consecutive
 * solves differ by ~1e-4 m.  z^(m-1) = exp((m-1) log z): with -ffast-math and OpenMP, glibc
 * declares vector exp/log (libmvec) and gcc calls them on whole vectors.
 *
 * Build: cc -O3 -march=native -ffast-math -fopenmp -shared -fPIC (peer_simd.py does it).
 */
#include <math.h>
#include <stdint.h>

#ifndef BLOCK
#define BLOCK 16 /* roads per block: two AVX-512 or four AVX2 vectors of doubles */
#endif
#ifndef NEWTON_STEPS
#define NEWTON_STEPS 2 /* per contact solve; fixed, no convergence test */
#endif
#define CHUNK 256 /* periods transposed at a time: 32 KiB buffer at BLOCK 16 */

/* indices into the packed parameter vector (peers._pack) */
enum { MS, MU, KS, CS, KT, WS, QS, CB, MEXP, ZSTAT, CSKY };

static inline double clip(double x, double lo, double hi) { return fmin(fmax(x, lo), hi); }

/* Two Newton steps on r(z) = Cb z^m + kt (z - q) from z.  q is floored at a tiny positive
 * value so that lanes off the ground (whose result is discarded) stay finite. */
static inline double newton2(double q, double z, double kt, double Cb, double m, double m1) {
    q = fmax(q, 1e-300);
    for (int it = 0; it < NEWTON_STEPS; it++) {
        double zm1 = exp(m1 * log(z));
        double r = Cb * zm1 * z + kt * (z - q);
        double dr = m * Cb * zm1 + kt;
        z -= r / dr;
    }
    return z;
}

int peer_simd_block(void) { return BLOCK; }

/* roads: (n, N) row-major; p: packed vehicle/soil (peers._pack); vp: 16 VIC parameters;
 * out: (n, 6) metrics.  Returns 0. */
int peer_simd_vic_soft(const double *restrict roads, int64_t n, int64_t N, double dt,
                       const double *restrict p, const double *restrict vp,
                       double *restrict out, int nthreads) {
    const double ms = p[MS], kt = p[KT], Ws = p[WS], qs = p[QS], ks = p[KS], cs = p[CS];
    const double Cb = p[CB], m = p[MEXP], m1 = m - 1.0, ims = 1.0 / p[MS], imu = 1.0 / p[MU];
    const double ikt = 1.0 / kt, h = dt, hh = 0.5 * dt, h6 = dt / 6.0;
    const int64_t nblk = (n + BLOCK - 1) / BLOCK;

#pragma omp parallel for num_threads(nthreads) schedule(static)
    for (int64_t b = 0; b < nblk; b++) {
        const int64_t j0 = b * BLOCK;
        double zs[BLOCK] __attribute__((aligned(64))), vs[BLOCK] __attribute__((aligned(64)));
        double zu[BLOCK] __attribute__((aligned(64))), vu[BLOCK] __attribute__((aligned(64)));
        double ap[BLOCK] __attribute__((aligned(64))), zg[BLOCK] __attribute__((aligned(64)));
        double zeq[BLOCK] __attribute__((aligned(64)));
        double acc[6][BLOCK] __attribute__((aligned(64)));
        double buf[CHUNK][BLOCK] __attribute__((aligned(64)));
        for (int j = 0; j < BLOCK; j++) {
            /* lanes past the last road repeat it; their results are not written */
            const int64_t jj = j0 + j < n ? j0 + j : n - 1;
            zeq[j] = roads[jj * N] - p[ZSTAT];
            zs[j] = zu[j] = zeq[j];
            vs[j] = vu[j] = ap[j] = 0.0;
            zg[j] = p[ZSTAT];
            for (int c = 0; c < 6; c++) acc[c][j] = 0.0;
        }
        for (int64_t k0 = 0; k0 < N; k0 += CHUNK) {
            const int T = (int)(N - k0 < CHUNK ? N - k0 : CHUNK);
            for (int j = 0; j < BLOCK; j++) {
                const double *row = roads + (j0 + j < n ? j0 + j : n - 1) * N + k0;
                for (int t = 0; t < T; t++) buf[t][j] = row[t];
            }
            for (int t = 0; t < T; t++) {
#pragma omp simd
                for (int j = 0; j < BLOCK; j++) {
                    const double zr = buf[t][j];
                    const double zs1 = zs[j], vs1 = vs[j], zu1 = zu[j], vu1 = vu[j];
                    /* VIC force from the period-start state, held over the period */
                    const double defl = zs1 - zu1, d = fabs(defl), a = ap[j];
                    const double fe1 = ks * defl + cs * (vs1 - vu1);
                    const double Kd = clip(vp[2] + vp[3] * d, vp[14], vp[15]);
                    const double Md = clip(vp[0] + vp[4] * a - vp[5] * (d - vp[8]), vp[10], vp[11]);
                    const double Cd = clip(vp[1] - vp[6] * (d - vp[8]) + vp[7] * (a - vp[9]),
                                           vp[12], vp[13]);
                    const double rm = ms / Md;
                    const double F = (1.0 - rm) * fe1 - rm * (Cd * vs1 + Kd * (zs1 - zeq[j]));
                    /* contact at the period start: the metrics' sample and RK4 stage 1 */
                    double z = zg[j];
                    double q = qs + zr - zu1;
                    double zn = newton2(q, z, kt, Cb, m, m1);
                    z = q > 0.0 ? zn : z;
                    const double W1 = q > 0.0 ? kt * (q - zn) : 0.0;
                    const double a1 = (F - fe1) * ims, b1 = (fe1 - F + (W1 - Ws)) * imu;
                    const double tire = (W1 - Ws) * ikt, pw = F * (vs1 - vu1);
                    acc[0][j] += a1 * a1;
                    acc[1][j] += defl * defl;
                    acc[2][j] = fmax(acc[2][j], d);
                    acc[3][j] += tire * tire;
                    acc[4][j] += fabs(pw);
                    acc[5][j] += fmax(pw, 0.0);
                    ap[j] = fabs(a1);
                    /* stage 2 */
                    const double zs2 = zs1 + hh * vs1, vs2 = vs1 + hh * a1;
                    const double zu2 = zu1 + hh * vu1, vu2 = vu1 + hh * b1;
                    q = qs + zr - zu2;
                    zn = newton2(q, z, kt, Cb, m, m1);
                    z = q > 0.0 ? zn : z;
                    const double W2 = q > 0.0 ? kt * (q - zn) : 0.0;
                    const double fe2 = ks * (zs2 - zu2) + cs * (vs2 - vu2);
                    const double a2 = (F - fe2) * ims, b2 = (fe2 - F + (W2 - Ws)) * imu;
                    /* stage 3 */
                    const double zs3 = zs1 + hh * vs2, vs3 = vs1 + hh * a2;
                    const double zu3 = zu1 + hh * vu2, vu3 = vu1 + hh * b2;
                    q = qs + zr - zu3;
                    zn = newton2(q, z, kt, Cb, m, m1);
                    z = q > 0.0 ? zn : z;
                    const double W3 = q > 0.0 ? kt * (q - zn) : 0.0;
                    const double fe3 = ks * (zs3 - zu3) + cs * (vs3 - vu3);
                    const double a3 = (F - fe3) * ims, b3 = (fe3 - F + (W3 - Ws)) * imu;
                    /* stage 4 */
                    const double zs4 = zs1 + h * vs3, vs4 = vs1 + h * a3;
                    const double zu4 = zu1 + h * vu3, vu4 = vu1 + h * b3;
                    q = qs + zr - zu4;
                    zn = newton2(q, z, kt, Cb, m, m1);
                    z = q > 0.0 ? zn : z;
                    const double W4 = q > 0.0 ? kt * (q - zn) : 0.0;
                    const double fe4 = ks * (zs4 - zu4) + cs * (vs4 - vu4);
                    const double a4 = (F - fe4) * ims, b4 = (fe4 - F + (W4 - Ws)) * imu;
                    zg[j] = z;
                    zs[j] = zs1 + h6 * (vs1 + 2.0 * vs2 + 2.0 * vs3 + vs4);
                    vs[j] = vs1 + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
                    zu[j] = zu1 + h6 * (vu1 + 2.0 * vu2 + 2.0 * vu3 + vu4);
                    vu[j] = vu1 + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
                }
            }
        }
        for (int j = 0; j < BLOCK && j0 + j < n; j++) {
            double *o = out + (j0 + j) * 6;
            o[0] = sqrt(acc[0][j] / N);
            o[1] = sqrt(acc[1][j] / N);
            o[2] = acc[2][j];
            o[3] = sqrt(acc[3][j] / N);
            o[4] = acc[4][j] / N;
            o[5] = acc[5][j] / N;
        }
    }
    return 0;
}
