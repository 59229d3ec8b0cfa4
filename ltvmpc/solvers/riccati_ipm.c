/* Riccati-structured primal-dual interior-point solver for the stage-wise QP of an MPC horizon.
 *
 * Part of ltvmpc (ltvmpc/solvers/riccati.py compiles it with the system C compiler and calls it through
 * ctypes). Problem, with z_k = [x_k; u_k] (NZ = NX + NU entries at every stage, k = 0..N; the terminal
 * stage's u_N holds its extra variables, padded by the caller):
 *
 *     minimise    sum_k  1/2 z_k' H_k z_k + g_k' z_k
 *     subject to  x_0 = x0 (fixed),  x_{k+1} = A_k x_k + B_k u_k + b_k   (k < N),
 *                 D_k z_k <= d_k     (m_k rows per stage, k = 0..N)
 *
 * Rows may also be given with coefficients on x_{k+1}; the dynamics are substituted into them first.
 *
 * Mehrotra predictor-corrector on the KKT system; every Newton system is solved by one backward Riccati
 * recursion (factorisation shared by predictor and corrector) and one forward pass, so the cost of an
 * iteration is linear in N. The recursion keeps the cost-to-go in factored form, P_k = Lp_k Dp_k Lp_k' with
 * Dp_k > 0 (an LDL' factor: HPIPM's square-root form P_k = L_k L_k' scaled by sqrt(Dp_k), without the square
 * roots), so that it stays positive semidefinite under rounding. The input blocks are factored the same way:
 * a division per column instead of a square root and a division shortens the backward recursion, a chain of
 * dependent operations from the last stage to the first. All matrices are dense row-major; sizes
 * are those of one stage. An iteration whose complementarity falls below rounding (MU_STALL) ends the solve
 * with status 1.
 *
 * Once the complementarity has fallen by 100x from the start, the solver guesses the active rows and solves
 * the equality-constrained QP they give with the same recursion (polish_step); a polished point that passes
 * the interior point's own convergence test ends the solve there, else the interior point goes on. Near the
 * solution Mehrotra's method converges only linearly on weakly active rows (a small multiplier and a small
 * slack), which is where the transient QPs of the UAM spent their last 3-5 iterations.
 *
 * Returns 0 (converged), 1 (iteration limit, see info), -1 (a reduced Hessian block not positive
 * definite), -2 (workspace smaller than ltvmpc_riccati_memsize), -3 (non-finite iterate), -4 (sizes differ
 * from the compiled NX, NU), -5 (a substituted row on a stage without dynamics), -6 (invalid opts), -7
 * (diverged: the multipliers grew without bound while the rows stayed violated, the sign of an infeasible
 * QP; the solve stops there instead of running to the iteration limit).
 *
 * The same library holds the products of the condensed step (ltvmpc/condensed_step.py) around its DAQP solve,
 * at the end of this file; they do not depend on the stage sizes.
 *
 * Memory: the caller passes a workspace of ltvmpc_riccati_memsize(N, m) bytes, allocated once per problem
 * structure (HPIPM's memsize/create pattern); a solve allocates nothing.
 * info[0..6] = iterations (factorisations: the interior point's plus the polish's), mu, primal residual
 * (inf-norm), dual residual (inf-norm), status, the largest violation of the returned point (rows and
 * dynamics, in row units), and the gradient scale max(1, |g|).
 * opts[0..6] = tol (primal residual; dual residual relative to max(1, |g|)), tol_mu (average
 * complementarity), max_iter, reg (added to each reduced input Hessian), mu0 and t_min (start:
 * t = max(d - D z, t_min), lam = mu0 / t; mu0 = 0 gives lam = 1), refine (iterative-refinement steps
 * allowed per Newton direction); opts[7] = polish (1: try polish_step, 0: the interior point alone).
 */
#define _POSIX_C_SOURCE 200809L /* clock_gettime under -std=c11 */
#include <math.h>
#include <stdlib.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

/* Stage sizes. Compiled with -DNX=.. -DNU=.. they are compile-time constants, so that the small loops over
 * them unroll (riccati.py builds one such library per size when a C compiler is at hand). Without them this
 * is the generic library that `pip install` builds next to the package: the sizes are set from the
 * arguments of every entry point, per thread. The terminal stage has NU variables after x_N too. */
#ifdef NX
#define LTV_FIXED_SIZES 1
#define SET_SIZES(nx_, nu_) ((nx_) == NX && (nu_) == NU)
#else
static _Thread_local int ltv_nx, ltv_nu;
#define NX ltv_nx
#define NU ltv_nu
#define SET_SIZES(nx_, nu_) ((nx_) >= 1 && (nu_) >= 1 ? (ltv_nx = (nx_), ltv_nu = (nu_), 1) : 0)
#endif
#define NZ (NX + NU)
/* the larger of a new value and an accumulator that is never NaN: as fmax there (a NaN value is ignored), but
 * one maxsd instead of a library call at -O3, which also keeps the loops around it vectorisable */
#define MAX_(v, acc) ((v) > (acc) ? (v) : (acc))

/* sum of x[0..n-1] in four interleaved partial sums (one accumulator makes it a chain of n dependent adds,
 * the cost of the loops over all rows of the horizon) */
static double sum4(int n, const double *restrict x) {
    double s[4] = {0.0, 0.0, 0.0, 0.0};
    int i = 0;
    for (; i + 4 <= n; i += 4) for (int j = 0; j < 4; ++j) s[j] += x[i + j];
    for (; i < n; ++i) s[0] += x[i];
    return (s[0] + s[1]) + (s[2] + s[3]);
}

/* max(0, x[0..n-1]) in four partial maxima (as sum4; NaN entries are ignored, as MAX_ does) */
static double max4(int n, const double *restrict x) {
    double s[4] = {0.0, 0.0, 0.0, 0.0};
    int i = 0;
    for (; i + 4 <= n; i += 4) for (int j = 0; j < 4; ++j) s[j] = MAX_(x[i + j], s[j]);
    for (; i < n; ++i) s[0] = MAX_(x[i], s[0]);
    return MAX_(MAX_(s[0], s[1]), MAX_(s[2], s[3]));
}

/* y = M x (M r x c), or y += when acc */
static void mv(int r, int c, const double *M, const double *x, double *y, int acc) {
    for (int i = 0; i < r; ++i) {
        double s = acc ? y[i] : 0.0;
        const double *row = M + (size_t)i * c;
        for (int j = 0; j < c; ++j) s += row[j] * x[j];
        y[i] = s;
    }
}

/* y (+)= M' x (M r x c, y of size c) */
static void mtv(int r, int c, const double *M, const double *x, double *y, int acc) {
    if (!acc) memset(y, 0, sizeof(double) * (size_t)c);
    for (int i = 0; i < r; ++i) {
        const double xi = x[i];
        if (xi == 0.0) continue;
        const double *row = M + (size_t)i * c;
        for (int j = 0; j < c; ++j) y[j] += row[j] * xi;
    }
}

/* in-place LDL' factorisation of the leading n x n block (leading dimension ld, lower triangle read): the
 * strict lower triangle gets the unit factor L, the diagonal 1/D (the solves multiply instead of dividing).
 * No square roots: each column costs one division on the recursion's critical path instead of a square root
 * and a division. */
static int ldl(int n, double *L, int ld) {
    double dd[NZ];  /* D (n <= NZ); the diagonal of L holds 1/D */
    for (int j = 0; j < n; ++j) {
        double w[NZ];  /* w_k = L_jk D_k */
        double s = L[j * ld + j];
        for (int k = 0; k < j; ++k) { w[k] = L[j * ld + k] * dd[k]; s -= L[j * ld + k] * w[k]; }
        if (!(s > 0.0)) return -1;
        const double inv = 1.0 / s;
        dd[j] = s;
        L[j * ld + j] = inv;
        for (int i = j + 1; i < n; ++i) {
            double v = L[i * ld + j];
            for (int k = 0; k < j; ++k) v -= L[i * ld + k] * w[k];
            L[i * ld + j] = v * inv;
        }
    }
    return 0;
}

/* in-place LDL' factorisation of the n x n matrix in L (lower triangle read) for products: the strict lower
 * triangle gets the unit factor, the diagonal D itself (ldl keeps 1/D for its solves), the upper triangle is
 * zeroed; -1 unless every D_j > 0 */
static int ldl_lower(int n, double *L) {
    for (int j = 0; j < n; ++j) {
        double w[NZ];  /* w_k = L_jk D_k (n <= NZ) */
        double s = L[j * n + j];
        for (int k = 0; k < j; ++k) { w[k] = L[j * n + k] * L[k * n + k]; s -= L[j * n + k] * w[k]; }
        if (!(s > 0.0)) return -1;
        const double inv = 1.0 / s;
        L[j * n + j] = s;
        for (int i = j + 1; i < n; ++i) {
            double v = L[i * n + j];
            for (int k = 0; k < j; ++k) v -= L[i * n + k] * w[k];
            L[i * n + j] = v * inv;
            L[j * n + i] = 0.0;
        }
    }
    return 0;
}

/* solve L D L' y = v in place (L, 1/D from ldl) */
static void ldl_solve(int n, const double *L, int ld, double *v) {
    for (int i = 0; i < n; ++i) {
        double s = v[i];
        for (int k = 0; k < i; ++k) s -= L[i * ld + k] * v[k];
        v[i] = s;
    }
    for (int i = n - 1; i >= 0; --i) {
        double s = v[i] * L[i * ld + i];
        for (int k = i + 1; k < n; ++k) s -= L[k * ld + i] * v[k];
        v[i] = s;
    }
}

typedef struct {
    int N, M;
    const int *m;
    int *roff;    /* row offset of stage k in the row arrays (N + 2 entries) */
    const double *x0, *A, *B, *b, *H, *g, *HN, *gN, *D, *d;
    /* the rows of D, reordered within each stage: its nden[k] dense rows first (NZ values in rval[r NZ ..]),
     * then its bounds (column rcol[r], value rval[r NZ]); d in the same order */
    int *nden, *rcol;
    double *rval;
    double reg;
    /* Riccati storage: P_k and its Cholesky factor Lp_k (lower, P_k = Lp_k Lp_k') */
    double *P, *Lp, *p, *K, *kf, *Lu;
    /* scratch */
    double *Mw, *F, *w1;
} Prob;

static const double *Hk(const Prob *pr, int k) { return k < pr->N ? pr->H + (size_t)k * NZ * NZ : pr->HN; }
static const double *gk(const Prob *pr, int k) { return k < pr->N ? pr->g + (size_t)k * NZ : pr->gN; }

/* Rows are kept in one of two forms (chosen per row from D): a row with one nonzero is a bound (column rcol,
 * value rval), any other row is dense (NZ values in rval). Each stage's dense rows come first, then its
 * bounds (the solver's own order: the caller's order only matters through d, permuted with them), so that
 * the loops over them have no branch, and the dense rows' sums into the same NZ entries accumulate in
 * locals (registers) instead of through memory, where every row waited for the previous row's store. The
 * dense loops have the compile-time length NZ, so they unroll and vectorise. */

/* y[r] = D_r z_k for the rows of stage k (y indexed from the stage's first row) */
static void rows_mv(const Prob *pr, int k, const double *restrict zk, double *restrict y) {
    const int r0 = pr->roff[k], r1 = pr->roff[k + 1], rb = r0 + pr->nden[k];
    for (int r = r0; r < rb; ++r) {
        const double *restrict val = pr->rval + (size_t)r * NZ;
        double s = 0.0;
        for (int j = 0; j < NZ; ++j) s += val[j] * zk[j];
        y[r - r0] = s;
    }
    for (int r = rb; r < r1; ++r) y[r - r0] = pr->rval[(size_t)r * NZ] * zk[pr->rcol[r]];
}

/* y += D_k' w for the rows of stage k (w indexed from the stage's first row) */
static void rows_mtv(const Prob *pr, int k, const double *restrict w, double *restrict y) {
    const int r0 = pr->roff[k], r1 = pr->roff[k + 1], rb = r0 + pr->nden[k];
    double acc[NZ];
    for (int j = 0; j < NZ; ++j) acc[j] = 0.0;
    for (int r = r0; r < rb; ++r) {
        const double *restrict val = pr->rval + (size_t)r * NZ;
        const double wr = w[r - r0];
        for (int j = 0; j < NZ; ++j) acc[j] += val[j] * wr;
    }
    for (int j = 0; j < NZ; ++j) y[j] += acc[j];
    for (int r = rb; r < r1; ++r) y[pr->rcol[r]] += pr->rval[(size_t)r * NZ] * w[r - r0];
}

/* upper triangle of Ht += D_k' diag(w) D_k (Ht NZ x NZ) */
static void rows_dwd(const Prob *pr, int k, const double *restrict w, double *restrict Ht) {
    const int r0 = pr->roff[k], r1 = pr->roff[k + 1], rb = r0 + pr->nden[k];
    double acc[NZ * NZ];
    for (int i = 0; i < NZ * NZ; ++i) acc[i] = 0.0;
    for (int r = r0; r < rb; ++r) {
        const double *restrict val = pr->rval + (size_t)r * NZ;
        const double wr = w[r - r0];
        for (int i = 0; i < NZ; ++i) {  /* upper triangle; the caller mirrors it */
            const double a = wr * val[i];
            for (int j = i; j < NZ; ++j) acc[i * NZ + j] += a * val[j];
        }
    }
    for (int i = 0; i < NZ; ++i) for (int j = i; j < NZ; ++j) Ht[i * NZ + j] += acc[i * NZ + j];
    for (int r = rb; r < r1; ++r) {
        const int c = pr->rcol[r];
        const double v = pr->rval[(size_t)r * NZ];
        Ht[c * NZ + c] += w[r - r0] * v * v;
    }
}

/* r = H_k z_k + c_k + D_k' lam_k + [A_k' pi_{k+1} - pi_k; B_k' pi_{k+1}] for stage k (the stationarity
 * rows; pi_k is the multiplier of the dynamics into x_k), zero on x_0 (fixed); returns its inf-norm. With
 * c = g and the iterate it is the dual residual; with c = rd and a direction, what the direction leaves of
 * the Newton system's stationarity rows. */
static double stationarity(const Prob *pr, int k, const double *z, const double *pi, const double *lam,
                           const double *c, double *r) {
    const double *zk = z + (size_t)k * NZ;
    mv(NZ, NZ, Hk(pr, k), zk, r, 0);
    for (int i = 0; i < NZ; ++i) r[i] += c[i];
    rows_mtv(pr, k, lam + pr->roff[k], r);
    if (k < pr->N) {
        const double *pk1 = pi + (size_t)k * NX;
        mtv(NX, NX, pr->A + (size_t)k * NX * NX, pk1, r, 1);
        mtv(NX, NU, pr->B + (size_t)k * NX * NU, pk1, r + NX, 1);
    }
    if (k >= 1) for (int i = 0; i < NX; ++i) r[i] -= pi[(size_t)(k - 1) * NX + i];
    if (k == 0) for (int i = 0; i < NX; ++i) r[i] = 0.0; /* x_0 is fixed */
    double nrm = 0.0;
    for (int i = 0; i < NZ; ++i) nrm = MAX_(fabs(r[i]), nrm);
    return nrm;
}

/* residuals: rd (stationarity, per stage vector), re (dynamics), ri (rows); returns inf norms */
static void residuals(const Prob *pr, const double *z, const double *pi, const double *lam, const double *t,
                      double *rd, double *re, double *ri, double *nrm_p, double *nrm_d) {
    const int N = pr->N;
    double np_ = 0.0, nd = 0.0;
    for (int k = 0; k <= N; ++k) {
        const int mk = pr->m[k];
        const double *zk = z + (size_t)k * NZ;
        nd = MAX_(stationarity(pr, k, z, pi, lam, gk(pr, k), rd + (size_t)k * NZ), nd);
        /* rows */
        double *rr = ri + pr->roff[k];
        rows_mv(pr, k, zk, rr);
        const double *dd = pr->d + pr->roff[k];
        const double *tt = t + pr->roff[k];
        for (int i = 0; i < mk; ++i) { rr[i] += tt[i] - dd[i]; np_ = MAX_(fabs(rr[i]), np_); }
        if (k < N) {
            double *e = re + (size_t)k * NX;
            mv(NX, NX, pr->A + (size_t)k * NX * NX, zk, e, 0);
            mv(NX, NU, pr->B + (size_t)k * NX * NU, zk + NX, e, 1);
            const double *zn = z + (size_t)(k + 1) * NZ;
            for (int i = 0; i < NX; ++i) { e[i] += pr->b[(size_t)k * NX + i] - zn[i]; np_ = MAX_(fabs(e[i]), np_); }
        }
    }
    *nrm_p = np_;
    *nrm_d = nd;
}

/* Ht = H_k + D_k' diag(W_k) D_k, full symmetric NZ x NZ */
static void reduced_hessian(const Prob *pr, int k, const double *W, double *restrict Ht) {
    memcpy(Ht, Hk(pr, k), sizeof(double) * NZ * NZ);
    rows_dwd(pr, k, W + pr->roff[k], Ht);
    for (int i = 0; i < NZ; ++i) for (int j = 0; j < i; ++j) Ht[i * NZ + j] = Ht[j * NZ + i];
}

/* eliminate the inputs of a stage with Hessian Mw (NZ x NZ): Lu Du Lu' = M_uu + reg I (ldl), K = -M_uu^{-1}
 * M_ux, and (when P is given) the cost-to-go in factored form: Y = Lu^{-1} M_ux, Lp Dp Lp' = M_xx - Y' Du^{-1} Y
 * (ldl_lower), P = Lp Dp Lp'. P is then positive semidefinite by construction (the explicit M_xx + M_xu K
 * loses definiteness to rounding when the terminal weight has eigenvalues far apart, and the next stage's M_uu
 * with it). */
static int eliminate_inputs(const Prob *pr, const double *restrict Mw, double *restrict Lu, double *restrict K,
                            double *restrict P, double *restrict Lp) {
    for (int i = 0; i < NU; ++i)
        for (int j = 0; j < NU; ++j) Lu[i * NU + j] = 0.5 * (Mw[(NX + i) * NZ + NX + j] + Mw[(NX + j) * NZ + NX + i]);
    for (int i = 0; i < NU; ++i) Lu[i * NU + i] += pr->reg;
    if (ldl(NU, Lu, NU)) return -1;
    /* row i of Y: Lu^{-1} M_ux[:, i] (unit forward substitution), Ys = Y D^{-1}; then column c of
     * K = -Lu^{-T} Ys[c, :] (unit back substitution): the two halves of ldl_solve on -M_ux[:, c], with the
     * forward half shared with the cost-to-go below (M_xu M_uu^{-1} M_ux = Y D^{-1} Y') */
    double Y[NX * NU], Ys[NX * NU];
    for (int i = 0; i < NX; ++i)
        for (int a = 0; a < NU; ++a) {
            double s = Mw[(NX + a) * NZ + i];
            for (int b = 0; b < a; ++b) s -= Lu[a * NU + b] * Y[i * NU + b];
            Y[i * NU + a] = s;
            Ys[i * NU + a] = s * Lu[a * NU + a];
        }
    for (int c = 0; c < NX; ++c) {
        double col[NU];
        for (int i = NU - 1; i >= 0; --i) {
            double s = -Ys[c * NU + i];
            for (int k = i + 1; k < NU; ++k) s -= Lu[k * NU + i] * col[k];
            col[i] = s;
        }
        for (int i = 0; i < NU; ++i) K[i * NX + c] = col[i];
    }
    if (P) {
        for (int i = 0; i < NX; ++i)
            for (int j = 0; j <= i; ++j) {
                double s = 0.5 * (Mw[i * NZ + j] + Mw[j * NZ + i]);
                for (int a = 0; a < NU; ++a) s -= Y[i * NU + a] * Ys[j * NU + a];
                Lp[i * NX + j] = s;
            }
        if (ldl_lower(NX, Lp) == 0) {
            for (int i = 0; i < NX; ++i)  /* P = Lp diag(Dp) Lp', Lp unit lower */
                for (int j = 0; j <= i; ++j) {
                    double s = Lp[j * NX + j] * (i == j ? 1.0 : Lp[i * NX + j]);
                    for (int l = 0; l < j; ++l) s += Lp[i * NX + l] * Lp[l * NX + l] * Lp[j * NX + l];
                    P[i * NX + j] = P[j * NX + i] = s;
                }
            return 0;
        }
        /* rounding left the Schur complement indefinite (near the end, with barrier weights of 1e20): the
         * explicit P = M_xx + M_xu K for this stage, with its factor when it has one, else Lp marked unusable
         * (Lp[0] < 0) so that the previous stage adds [A B]' P [A B] directly. (A diagonal shift of the Schur
         * complement instead spoilt the directions: 2 of 250 cart-pole steps failed.) */
        for (int i = 0; i < NX; ++i)
            for (int j = 0; j <= i; ++j) {
                double s = Mw[i * NZ + j];
                for (int l = 0; l < NU; ++l) s += Mw[i * NZ + NX + l] * K[l * NX + j];
                P[i * NX + j] = P[j * NX + i] = Lp[i * NX + j] = s;
            }
        if (ldl_lower(NX, Lp) != 0)
            Lp[0] = -1.0;
    }
    return 0;
}

/* matrix pass, one backward sweep: each stage's reduced Hessian plus the cost-to-go of the next stage,
 * then its inputs eliminated (Riccati factors P, K, Lu; the terminal stage's u_N too) */
static int factor(Prob *pr, const double *W) {
    const int N = pr->N;
    double *Mw = pr->Mw, *F = pr->F;
    reduced_hessian(pr, N, W, Mw);
    if (eliminate_inputs(pr, Mw, pr->Lu + (size_t)N * NU * NU, pr->K + (size_t)N * NU * NX,
                         pr->P + (size_t)N * NX * NX, pr->Lp + (size_t)N * NX * NX)) return -1;
    for (int k = N - 1; k >= 0; --k) {
        const double *A = pr->A + (size_t)k * NX * NX, *B = pr->B + (size_t)k * NX * NU;
        const double *L1 = pr->Lp + (size_t)(k + 1) * NX * NX, *P1 = pr->P + (size_t)(k + 1) * NX * NX;
        reduced_hessian(pr, k, W, Mw);
        if (L1[0] > 0.0) {
            /* F = Lp1' [A B] (NX x NZ, Lp1 unit lower); Mw += F' Dp1 F = [A B]' P1 [A B], positive
             * semidefinite as computed (Dp1 > 0, on Lp1's diagonal) */
            for (int i = 0; i < NX; ++i)
                for (int j = 0; j < NZ; ++j) {
                    double s = j < NX ? A[i * NX + j] : B[i * NU + (j - NX)];
                    if (j < NX) for (int l = i + 1; l < NX; ++l) s += L1[l * NX + i] * A[l * NX + j];
                    else for (int l = i + 1; l < NX; ++l) s += L1[l * NX + i] * B[l * NU + (j - NX)];
                    F[i * NZ + j] = s;
                }
            for (int i = 0; i < NZ; ++i)
                for (int j = 0; j <= i; ++j) {
                    double s = 0.0;
                    for (int l = 0; l < NX; ++l) s += F[l * NZ + i] * L1[l * NX + l] * F[l * NZ + j];
                    Mw[i * NZ + j] += s;
                    if (j < i) Mw[j * NZ + i] += s;
                }
        } else {  /* (no usable factor of P1: F = P1 [A B], Mw += [A B]' F) */
            for (int i = 0; i < NX; ++i)
                for (int j = 0; j < NZ; ++j) {
                    double s = 0.0;
                    if (j < NX) for (int l = 0; l < NX; ++l) s += P1[i * NX + l] * A[l * NX + j];
                    else for (int l = 0; l < NX; ++l) s += P1[i * NX + l] * B[l * NU + (j - NX)];
                    F[i * NZ + j] = s;
                }
            for (int i = 0; i < NZ; ++i)
                for (int j = 0; j < NZ; ++j) {
                    double s = 0.0;
                    for (int l = 0; l < NX; ++l) s += (i < NX ? A[l * NX + i] : B[l * NU + (i - NX)]) * F[l * NZ + j];
                    Mw[i * NZ + j] += s;
                }
        }
        if (eliminate_inputs(pr, Mw, pr->Lu + (size_t)k * NU * NU, pr->K + (size_t)k * NU * NX,
                             k >= 1 ? pr->P + (size_t)k * NX * NX : NULL,
                             k >= 1 ? pr->Lp + (size_t)k * NX * NX : NULL)) return -1;
    }
    return 0;
}

/* vector pass: the Newton direction for the complementarity right-hand side rc (T dlam + Lam dt = -rc),
 * one backward sweep (reduced gradient of each stage, cost-to-go p_k, feed-forward kf_k) and one forward
 * sweep (dz, dpi, then each stage's dt, dlam and the largest steps keeping t and lam positive) */
static void direction(Prob *pr, const double *lam, const double *t, const double *tinv, const double *rd,
                      const double *re, const double *ri, const double *rc, double *dz, double *dpi, double *dlam,
                      double *dt, double *amax_t, double *amax_l) {
    const int N = pr->N;
    for (int k = N; k >= 0; --k) {
        const int mk = pr->m[k], o = pr->roff[k], ob = o + pr->nden[k];
        double mm[NZ];
        for (int j = 0; j < NZ; ++j) mm[j] = 0.0;
        for (int r = o; r < ob; ++r) {  /* mm = rd + D_k' w, w = (lam ri - rc) / t (rows_mtv, fused) */
            const double wr = (lam[r] * ri[r] - rc[r]) * tinv[r];
            const double *restrict val = pr->rval + (size_t)r * NZ;
            for (int j = 0; j < NZ; ++j) mm[j] += val[j] * wr;
        }
        for (int j = 0; j < NZ; ++j) mm[j] += rd[(size_t)k * NZ + j];
        for (int r = ob; r < o + mk; ++r)
            mm[pr->rcol[r]] += pr->rval[(size_t)r * NZ] * ((lam[r] * ri[r] - rc[r]) * tinv[r]);
        if (k < N) {
            const double *A = pr->A + (size_t)k * NX * NX, *B = pr->B + (size_t)k * NX * NU;
            const double *P1 = pr->P + (size_t)(k + 1) * NX * NX, *p1 = pr->p + (size_t)(k + 1) * NX;
            double Pb[NX];
            mv(NX, NX, P1, re + (size_t)k * NX, Pb, 0);
            for (int i = 0; i < NX; ++i) Pb[i] += p1[i];
            mtv(NX, NX, A, Pb, mm, 1);
            mtv(NX, NU, B, Pb, mm + NX, 1);
        }
        double *kf = pr->kf + (size_t)k * NU;
        for (int i = 0; i < NU; ++i) kf[i] = -mm[NX + i];
        ldl_solve(NU, pr->Lu + (size_t)k * NU * NU, NU, kf);
        if (k >= 1) {
            double *pk = pr->p + (size_t)k * NX;
            memcpy(pk, mm, sizeof(double) * NX);
            mtv(NU, NX, pr->K + (size_t)k * NU * NX, mm + NX, pk, 1);
        }
    }
    double at = 1.0, al = 1.0;
    memset(dz, 0, sizeof(double) * NX);
    for (int k = 0; k <= N; ++k) {
        double *zk = dz + (size_t)k * NZ;
        mv(NU, NX, pr->K + (size_t)k * NU * NX, zk, zk + NX, 0);
        for (int i = 0; i < NU; ++i) zk[NX + i] += pr->kf[(size_t)k * NU + i];
        if (k < N) {
            double *zn = dz + (size_t)(k + 1) * NZ;
            mv(NX, NX, pr->A + (size_t)k * NX * NX, zk, zn, 0);
            mv(NX, NU, pr->B + (size_t)k * NX * NU, zk + NX, zn, 1);
            for (int i = 0; i < NX; ++i) zn[i] += re[(size_t)k * NX + i];
            double *dp = dpi + (size_t)k * NX;
            mv(NX, NX, pr->P + (size_t)(k + 1) * NX * NX, zn, dp, 0);
            for (int i = 0; i < NX; ++i) dp[i] += pr->p[(size_t)(k + 1) * NX + i];
        }
        /* rows: dt = -ri - D dz; dlam = -(lam dt + rc) / t */
        const int mk = pr->m[k], o = pr->roff[k], ob = o + pr->nden[k];
        for (int r = o; r < o + mk; ++r) {  /* dt = -ri - D dz (rows_mv, fused) */
            const double *restrict val = pr->rval + (size_t)r * NZ;
            double dd;
            if (r >= ob) dd = val[0] * zk[pr->rcol[r]];  /* (the bounds after the dense rows) */
            else { dd = 0.0; for (int j = 0; j < NZ; ++j) dd += val[j] * zk[j]; }
            const double d_t = -ri[r] - dd;
            const double d_l = -(lam[r] * d_t + rc[r]) * tinv[r];
            dt[r] = d_t;
            dlam[r] = d_l;
            if (d_t < 0.0 && -t[r] > at * d_t) at = -t[r] / d_t;  /* -t / d_t < at */
            if (d_l < 0.0 && -lam[r] > al * d_l) al = -lam[r] / d_l;
        }
    }
    *amax_t = at;
    *amax_l = al;
}

/* what the direction (dz, dpi, dlam) leaves of the Newton system's stationarity rows (nonzero only through
 * rounding in the factorisation), per stage into out; returns its inf-norm */
static double stationarity_defect(const Prob *pr, const double *dz, const double *dpi, const double *dlam,
                                  const double *rd, double *out) {
    double nrm = 0.0;
    for (int k = 0; k <= pr->N; ++k)
        nrm = MAX_(stationarity(pr, k, dz, dpi, dlam, rd + (size_t)k * NZ, out + (size_t)k * NZ), nrm);
    return nrm;
}

/* For the Newton system at (t, lam): the complementarity rc = t lam, 1/t and the barrier weights lam/t. */
static void barrier_terms(int M, const double *t, const double *lam, double *rc, double *tinv, double *W) {
    for (int i = 0; i < M; ++i) {  /* (no reduction in this loop: it vectorises) */
        const double ti = 1.0 / t[i];
        rc[i] = t[i] * lam[i];
        tinv[i] = ti;
        W[i] = lam[i] * ti;
    }
}

/* Scratch of polish_step (arrays of the solver's workspace that are free at the top of an iteration):
 * W, tinv (M, overwritten: the caller restores them), base (M), rc, lam_hat (M; on entry the last step's
 * dlam and dt), the candidate z, pi, lam, t (written), the residuals' scratch rz (nv), rpi (npi), rrow (M),
 * and for the refinement zeros (npi, M: read only) and a direction dz (nv), dpi (npi), dlam (M, the caller's
 * rc: restored by the caller). */
typedef struct {
    double *W, *tinv, *base, *rc, *lam_hat, *z, *pi, *lam, *t, *rz, *rpi, *rrow;
    const double *zero_npi, *zero_m;
    double *rdz, *rdpi, *rdlam;
} PolishWork;

/* an active row's target slack in polish_step: a complementarity of half of tol_mu (with the multiplier
 * taken as at least 1) */
static double polish_delta(double tol_mu, double lam_hat) { return 0.5 * tol_mu / fmax(lam_hat, 1.0); }

/* an active row of polish_step stays inside: its slack s above half its target slack (NaN fails) */
static int polish_inside(double s, double tol_mu, double lam_hat) { return s > 0.5 * polish_delta(tol_mu, lam_hat); }

/* Active-set polish: guess the rows active at the solution (Tapia's indicators from the last step, of length
 * a_last > 0: a row is active when its slack t shrank by a larger factor than its multiplier), then solve the equality-constrained QP those rows give with the same Riccati recursion: each
 * active row's barrier weight replaced by rho (an augmented Lagrangian on the row, lam+ = lam_hat + rho (D z+
 * - d + delta)), every other row's by 0 (lam+ = 0). One factorisation gives a Newton step that lands on that
 * QP's solution in one step (it is quadratic); further steps with the same factors update lam_hat (the method
 * of multipliers: the rows' error shrinks by about |H| / rho per step), and a guess that the step shows wrong
 * (an active row with lam+ < 0, an inactive one violated beyond tol) is flipped and refactored, while at
 * most POL_FLIPS rows flip (more: the guess was far off, the interior point goes on). Each active row's
 * target is a slack delta = polish_delta(tol_mu, lam_hat) inside it, a complementarity below the interior
 * point's tolerance: the rows hold at the returned point as they do at a converged interior point (the
 * controller's check of stage 0's hard rows wants them at most 0), and the objective stays within the gap.
 * A candidate is accepted under the interior point's own test (primal residual, complementarity t'lam with
 * t = max(d - D z+, 0), and the dual residual within POL_RD of its tolerance: a weaker one let the rounding of
 * rho into the badly conditioned random problems through), once every active row is inside (or at the last
 * step); then 1 is returned with the point in w->z, pi, lam, t and out = (rp, rd, mu). Each factorisation is
 * counted in *n_fact. */
static int polish_step(Prob *pr, const PolishWork *w, const double *z, const double *pi, const double *lam,
                       const double *t, double a_last, const double *rd, const double *re, double rho,
                       double tol, double tol_d, double tol_mu, double *out, int *n_fact) {
    enum { POL_STEPS = 6, POL_FLIPS = 5, POL_REFINE = 2 };
    const double POL_RD = 1e-2;
    const int N = pr->N, M = pr->M;
    const size_t nv = (size_t)(N + 1) * NZ, npi = (size_t)N * NX;
    const double *dlam = w->rc, *dt = w->lam_hat;  /* (the last step's direction, read before overwritten) */
    for (int i = 0; i < M; ++i) {
        const double tp = t[i] - a_last * dt[i], lp = lam[i] - a_last * dlam[i];  /* the previous iterate */
        w->W[i] = t[i] * lp < lam[i] * tp ? rho : 0.0;  /* t / t_prev < lam / lam_prev */
        w->tinv[i] = 1.0;
    }
    for (int k = 0; k <= N; ++k) {  /* base = D z - d */
        const int o = pr->roff[k];
        rows_mv(pr, k, z + (size_t)k * NZ, w->base + o);
        for (int i = 0; i < pr->m[k]; ++i) w->base[o + i] -= pr->d[o + i];
    }
    memcpy(w->lam_hat, lam, sizeof(double) * M);
    int refactor = 1;
    for (int step = 0; step < POL_STEPS; ++step) {
        if (refactor) {
            ++*n_fact;
            if (factor(pr, w->W) != 0) return 0;
        }
        /* direction's rows with lam' = W, 1/t' = 1: lam+ = lam + W (base + D dz) - rc */
        for (int i = 0; i < M; ++i)
            w->rc[i] = w->W[i] > 0.0 ? lam[i] - w->lam_hat[i] - w->W[i] * polish_delta(tol_mu, w->lam_hat[i]) : lam[i];
        double a1, a2;
        direction(pr, w->W, t, w->tinv, rd, re, w->base, w->rc, w->z, w->pi, w->lam, w->t, &a1, &a2);
        double gap = 0.0;
        int flips = 0, inside = 1;
        for (size_t i = 0; i < nv; ++i) w->z[i] += z[i];
        for (size_t i = 0; i < npi; ++i) w->pi[i] += pi[i];
        for (int i = 0; i < M; ++i) {
            const double l = lam[i] + w->lam[i], s = w->t[i];  /* direction's dt here is d - D z+ */
            const int act = w->W[i] > 0.0;
            if (act && !polish_inside(s, tol_mu, w->lam_hat[i])) inside = 0;
            w->lam_hat[i] = l;
            if (act && l < 0.0) { w->W[i] = 0.0; ++flips; }
            else if (!act && s < -tol) { w->W[i] = rho; ++flips; }
            w->lam[i] = l > 0.0 ? l : 0.0;
            w->t[i] = s > 0.0 ? s : 0.0;
            gap += w->lam[i] * w->t[i];
        }
        double rp, rdn;
        residuals(pr, w->z, w->pi, w->lam, w->t, w->rz, w->rpi, w->rrow, &rp, &rdn);
        /* iterative refinement of the stationarity rows with the same factors: the rounding of rho stays in
         * the dual residual, which the multiplier steps above do not touch (up to POL_REFINE steps, once the
         * rows and the gap are within their tolerances) */
        for (int r = 0; r < POL_REFINE && !flips && inside && rp <= tol && gap <= tol_mu * M
                        && !(rdn <= POL_RD * tol_d); ++r) {
            double b1, b2;
            direction(pr, w->W, t, w->tinv, w->rz, w->zero_npi, w->zero_m, w->zero_m, w->rdz, w->rdpi, w->rdlam,
                      w->rrow, &b1, &b2);
            for (size_t i = 0; i < nv; ++i) w->z[i] += w->rdz[i];
            for (size_t i = 0; i < npi; ++i) w->pi[i] += w->rdpi[i];
            gap = 0.0;
            for (int i = 0; i < M; ++i) {  /* (rrow: the direction's dt = -D dz) */
                const double l = w->lam[i] + w->rdlam[i], s = w->t[i] + w->rrow[i];
                w->lam[i] = l > 0.0 ? l : 0.0;
                w->t[i] = s > 0.0 ? s : 0.0;
                if (w->W[i] > 0.0 && !polish_inside(s, tol_mu, w->lam_hat[i])) inside = 0;
                gap += w->lam[i] * w->t[i];
            }
            residuals(pr, w->z, w->pi, w->lam, w->t, w->rz, w->rpi, w->rrow, &rp, &rdn);
        }
        if (rp <= tol && rdn <= POL_RD * tol_d && gap <= tol_mu * M && (inside || step == POL_STEPS - 1)) {
            out[0] = rp; out[1] = rdn; out[2] = gap / M;
            return 1;
        }
        if (flips > POL_FLIPS) return 0;
        refactor = flips > 0;
    }
    return 0;
}

/* Doubles and ints of the workspace for N stages with m[k] rows each (one definition, used by both the
 * memsize query and the solver). */
static size_t workspace_counts(int N, const int *m, size_t *n_int) {
    const int nx = NX, nu = NU, nz = NZ;
    int M = 0, mmax = 1;
    for (int k = 0; k <= N; ++k) { M += m[k]; if (m[k] > mmax) mmax = m[k]; }
    const size_t nv = (size_t)(N + 1) * NZ, npi = (size_t)N * nx, Ms = (size_t)(M > 0 ? M : 1);
    size_t total = 0;
    total += 4 * nv + 2 * npi + 8 * Ms;                       /* z rd dz dz_aff | pi dpi | lam t ri rc dlam dt W tmp */
    total += 2 * npi;                                         /* re, dpi_aff */
    total += 2 * Ms;                                          /* dlam_aff dt_aff */
    total += 2 * npi + 3 * Ms + nv;                           /* refinement: zeros and the correction */
    total += 2 * (size_t)(N + 1) * nx * nx + (size_t)(N + 1) * nx; /* P Lp p */
    total += (size_t)(N + 1) * nu * nx + (size_t)(N + 1) * nu; /* K kf */
    total += (size_t)(N + 1) * nu * nu;                       /* Lu */
    total += (size_t)nz * nz + (size_t)nx * nz + (size_t)(nz + mmax + nx); /* Mw F w1 */
    total += Ms * NZ + Ms;                                    /* rval, d (reordered) */
    *n_int = (size_t)(N + 2) + (size_t)(N + 1) + Ms;          /* roff | nden | rcol */
    return total;
}

/* Bytes of workspace ltvmpc_riccati_ipm needs for N stages with m[k] rows (k = 0..N) of sizes nx, nu; -1
 * for sizes this library was not built for. */
long long ltvmpc_riccati_memsize(int N, const int *m, int nx, int nu) {
    if (!SET_SIZES(nx, nu) || N < 1) return -1;
    size_t n_int;
    const size_t n_dbl = workspace_counts(N, m, &n_int);
    return (long long)(n_dbl * sizeof(double) + n_int * sizeof(int));
}

int ltvmpc_riccati_ipm(int N, int nx, int nu, int nt, const int *m,
                       const double *x0, const double *A, const double *B, const double *b,
                       const double *H, const double *g, const double *HN, const double *gN,
                       double *D, double *d, const double *opts, int n_sub, const int *sub_row,
                       const int *sub_stage, const double *sub_coef, double *z_out, double *info,
                       void *work, long long work_bytes) {
    const double tol = opts[0], tol_mu = opts[1], reg = opts[3], mu0 = opts[4], t_min = opts[5];
    const int max_iter = (int)opts[2], refine = (int)opts[6], polish = (int)opts[7];
    Prob pr;
    if (!SET_SIZES(nx, nu) || nt != nu) return -4;
    /* (riccati.py validates the options; these checks keep a direct caller from infinities and NaN) */
    if (!(tol > 0.0) || !(tol_mu >= 0.0) || !(max_iter >= 1) || !(reg >= 0.0) || !(mu0 >= 0.0) || !(t_min > 0.0)
        || !(refine >= 0) || !(polish >= 0) || !isfinite(tol + tol_mu + reg + mu0 + t_min)) return -6;
    if (!work || work_bytes < ltvmpc_riccati_memsize(N, m, nx, nu)) return -2;
    /* rows given on stage k's variables and x_{k+1} (coefficients sub_coef, NX per row): substitute the
     * dynamics x_{k+1} = A_k x_k + B_k u_k + b_k into them (D and d are modified in place) */
    for (int i = 0; i < n_sub; ++i) {
        const int r = sub_row[i], k = sub_stage[i];
        if (k < 0 || k >= N) return -5;
        const double *cf = sub_coef + (size_t)i * NX;
        double *row = D + (size_t)r * NZ;
        mtv(NX, NX, A + (size_t)k * NX * NX, cf, row, 1);
        mtv(NX, NU, B + (size_t)k * NX * NU, cf, row + NX, 1);
        for (int a = 0; a < NX; ++a) d[r] -= cf[a] * b[(size_t)k * NX + a];
    }
    memset(&pr, 0, sizeof pr);
    pr.N = N; pr.m = m;
    pr.x0 = x0; pr.A = A; pr.B = B; pr.b = b; pr.H = H; pr.g = g; pr.HN = HN; pr.gN = gN; pr.D = D; pr.d = d;
    pr.reg = reg;
    const int nz = NZ;
    size_t n_int;
    const size_t n_dbl = workspace_counts(N, m, &n_int);
    double *mem = (double *)work;  /* doubles first (aligned), then the ints */
    pr.roff = (int *)(mem + n_dbl);
    int M = 0;
    for (int k = 0; k <= N; ++k) { pr.roff[k] = M; M += m[k]; }
    pr.roff[N + 1] = M;
    pr.M = M;
    int mmax = 1;
    for (int k = 0; k <= N; ++k) if (m[k] > mmax) mmax = m[k];
    const size_t nv = (size_t)(N + 1) * NZ, npi = (size_t)N * nx, Ms = (size_t)(M > 0 ? M : 1);
    double *q = mem;  /* every array is written before it is read */
#define TAKE(ptr, cnt) do { ptr = q; q += (cnt); } while (0)
    double *z, *rd, *dz, *dza, *pi, *dpi, *lam, *t, *ri, *rc, *dlam, *dt, *W, *tmp, *re, *dpia, *dlama, *dta;
    TAKE(z, nv); TAKE(rd, nv); TAKE(dz, nv); TAKE(dza, nv);
    TAKE(pi, npi); TAKE(dpi, npi);
    TAKE(lam, Ms); TAKE(t, Ms); TAKE(ri, Ms); TAKE(rc, Ms); TAKE(dlam, Ms); TAKE(dt, Ms); TAKE(W, Ms); TAKE(tmp, Ms);
    TAKE(re, npi); TAKE(dpia, npi); TAKE(dlama, Ms); TAKE(dta, Ms);
    double *re_zero, *ri_zero, *rcorr_z, *rcorr_pi, *rcorr_l, *rcorr_t;
    TAKE(re_zero, npi); TAKE(ri_zero, Ms); TAKE(rcorr_z, nv); TAKE(rcorr_pi, npi); TAKE(rcorr_l, Ms); TAKE(rcorr_t, Ms);
    memset(re_zero, 0, sizeof(double) * npi);
    memset(ri_zero, 0, sizeof(double) * Ms);
    TAKE(pr.P, (size_t)(N + 1) * nx * nx); TAKE(pr.Lp, (size_t)(N + 1) * nx * nx); TAKE(pr.p, (size_t)(N + 1) * nx);
    TAKE(pr.K, (size_t)(N + 1) * nu * nx); TAKE(pr.kf, (size_t)(N + 1) * nu);
    TAKE(pr.Lu, (size_t)(N + 1) * nu * nu);
    TAKE(pr.Mw, (size_t)nz * nz); TAKE(pr.F, (size_t)nx * nz);
    TAKE(pr.w1, (size_t)(nz + mmax + nx));
    TAKE(pr.rval, Ms * NZ);
    double *d_rows;  /* d in the solver's row order */
    TAKE(d_rows, Ms);
#undef TAKE
    pr.nden = pr.roff + (N + 2);
    pr.rcol = pr.nden + (N + 1);
    for (int k = 0; k <= N; ++k) {  /* a row with one nonzero is a bound, any other row is kept dense: */
        int r = pr.roff[k];         /* the stage's dense rows first, then its bounds */
        for (int pass = 0; pass < 2; ++pass)
            for (int i = pr.roff[k]; i < pr.roff[k + 1]; ++i) {
                const double *row = D + (size_t)i * NZ;
                int c = 0, col = 0;
                for (int j = 0; j < NZ; ++j) if (row[j] != 0.0) { ++c; col = j; }
                if ((c == 1) != (pass == 1)) continue;
                double *val = pr.rval + (size_t)r * NZ;
                if (c == 1) { pr.rcol[r] = col; val[0] = row[col]; }
                else { pr.rcol[r] = 0; memcpy(val, row, sizeof(double) * NZ); }
                d_rows[r++] = d[i];
            }
        pr.nden[k] = 0;
        for (int i = pr.roff[k]; i < pr.roff[k + 1]; ++i) {
            int c = 0;
            for (int j = 0; j < NZ; ++j) c += D[(size_t)i * NZ + j] != 0.0;
            pr.nden[k] += c != 1;
        }
    }
    pr.d = d_rows;
    /* start: the given z_out (a primal guess, x_0 replaced by x0), t = max(d - D z, t_min), lam = mu0 / t */
    memcpy(z, z_out, sizeof(double) * nv);
    memcpy(z, x0, sizeof(double) * nx);
    memset(pi, 0, sizeof(double) * npi);
    for (int k = 0; k <= N; ++k) {
        const int mk = m[k], o = pr.roff[k];
        rows_mv(&pr, k, z + (size_t)k * nz, tmp + o);
        for (int i = 0; i < mk; ++i) {
            const double s = pr.d[o + i] - tmp[o + i];
            t[o + i] = s > t_min ? s : t_min;
            lam[o + i] = mu0 > 0.0 ? mu0 / t[o + i] : 1.0;
        }
    }
    /* the dual residual is measured against the size of the cost gradient (absolute tol for |g| <= 1) */
    double gmax = 1.0;
    for (size_t i = 0; i < (size_t)N * NZ; ++i) gmax = MAX_(fabs(g[i]), gmax);
    for (int i = 0; i < NZ; ++i) gmax = MAX_(fabs(gN[i]), gmax);
    const double tol_d = tol * gmax;
    int status = 1, it = 0;
    double mu = 0.0, rp = 0.0, rdn = 0.0;
    /* The residuals of the linear KKT rows (stationarity, dynamics, rows) shrink by exactly (1 - a) along a
     * Newton step of length a, so they are computed afresh only at the start, every RECOMPUTE iterations
     * against rounding drift, and to confirm convergence; in between they are scaled. */
    enum { RECOMPUTE = 4 };
    const double REFINE_W = 1e8, DIVERGE = 1e10, MU_STALL = 1e-16, TAU_MIN = 0.995;
    int fresh_at = -1;
    double a_last = 0.0;
    int n_pol = 0, n_fail = 0;  /* factorisations spent on polishing, polishes that failed */
    /* polish (polish_step) once mu <= POL_MU mu_start after a step of at least POL_A, again after another
     * POL_AGAIN decrease of mu when it fails, at most POL_FAILS failures per solve; its rho is POL_RHO times the
     * largest diagonal entry of the cost Hessian. Chosen on the recorded QPs of examples/riccati_checks.py and the
     * seeded random problems (solvers_bench.random_problems); a larger rho left a dual residual of rounding
     * size (relative 1e-10) on the badly conditioned ones, a smaller one took more multiplier steps. */
    enum { POL_FAILS = 3 };
    const double POL_MU = 1e-2, POL_A = 0.8, POL_AGAIN = 1e-2, POL_RHO = 1e2;
    double mu_start = 1.0;  /* the start's complementarity (set at it = 0; stays 1 when that is 0) */
    double pol_mu = -1.0;   /* polish once mu <= pol_mu (set at it = 0) */
    double hmax = 1.0;      /* the largest diagonal entry of the cost Hessian (at least 1): polish_step's rho */
    for (int k = 0; polish && k <= N; ++k) {
        const double *Hk_ = k < N ? H + (size_t)k * NZ * NZ : HN;
        for (int i = 0; i < NZ; ++i) hmax = MAX_(fabs(Hk_[i * NZ + i]), hmax);
    }
    for (it = 0; it <= max_iter; ++it) {
        if (fresh_at < 0 || it - fresh_at >= RECOMPUTE) {
            residuals(&pr, z, pi, lam, t, rd, re, ri, &rp, &rdn);
            fresh_at = it;
        }
        /* mu, and for the Newton system (unused once converged) 1/t, the barrier weights lam/t and the
         * predictor's complementarity t lam */
        barrier_terms(M, t, lam, rc, tmp, W);
        mu = M > 0 ? sum4(M, rc) / M : 0.0;
        if (it == 0 && mu > 0.0) mu_start = mu;
        if (it == 0) pol_mu = POL_MU * mu_start;
        const double wmax = max4(M, W);
        if (!isfinite(mu) || !isfinite(rp) || !isfinite(rdn)) { status = -3; break; }
        if (rp <= tol && rdn <= tol_d && mu <= tol_mu) {
            if (fresh_at != it) {  /* confirm on the true residuals */
                residuals(&pr, z, pi, lam, t, rd, re, ri, &rp, &rdn);
                fresh_at = it;
            }
            if (rp <= tol && rdn <= tol_d) { status = 0; break; }
        }
        /* stalled: a complementarity below MU_STALL x the gradient scale leaves barrier weights so large that
         * the Newton systems are rounding; further iterations only damage the point (with tol = 1e-16 the dual
         * residual went from 1e-6 to 3e3 after 30 iterations). Stop with the iteration-limit status: the
         * caller accepts the point under its reduced tolerances or tries another start. */
        if (M > 0 && mu < MU_STALL * fmax(gmax, 1.0)) break;
        /* divergence: multipliers beyond DIVERGE x the gradient scale while the rows are still violated. On a
         * feasible QP the multipliers converge to finite values of the order of the cost gradient; on an
         * infeasible one they grow geometrically and the primal residual stalls. */
        if (it >= 5 && rp > 1e3 * tol) {
            double lmax = 0.0;
            for (int i = 0; i < M; ++i) lmax = MAX_(lam[i], lmax);
            if (lmax > DIVERGE * gmax) { status = -7; break; }
        }
        if (it == max_iter) break;
        if (polish && M > 0 && mu <= pol_mu && a_last >= POL_A && n_fail < POL_FAILS) {
            pol_mu = mu * POL_AGAIN;
            const PolishWork pw = {W, tmp, rcorr_l, dlam, dt, dza, dpia, dlama, dta, rcorr_z, rcorr_pi, rcorr_t,
                                   re_zero, ri_zero, dz, dpi, rc};
            double pm[3];  /* rp, rd, mu of the polished point */
            const int ok = polish_step(&pr, &pw, z, pi, lam, t, a_last, rd, re,
                                       POL_RHO * hmax, tol, tol_d, tol_mu, pm, &n_pol);
            if (ok) {
                memcpy(z, dza, sizeof(double) * nv);
                memcpy(pi, dpia, sizeof(double) * npi);
                memcpy(lam, dlama, sizeof(double) * M);
                memcpy(t, dta, sizeof(double) * M);
                rp = pm[0]; rdn = pm[1]; mu = pm[2]; status = 0; fresh_at = it;
                break;
            }
            ++n_fail;
            barrier_terms(M, t, lam, rc, tmp, W);  /* (polish_step used them as scratch) */
        }
        if (factor(&pr, W)) { status = -1; break; }
        /* predictor (affine scaling) */
        double a_t, a_l;
        direction(&pr, lam, t, tmp, rd, re, ri, rc, dza, dpia, dlama, dta, &a_t, &a_l);
        double a_aff = fmin(a_t, a_l);
        for (int i = 0; i < M; ++i) dlam[i] = (t[i] + a_aff * dta[i]) * (lam[i] + a_aff * dlama[i]);
        const double mu_aff = M > 0 ? sum4(M, dlam) / M : 0.0;  /* (dlam: scratch until the corrector) */
        /* Mehrotra's centering (mu_aff / mu)^3, clamped to [0, 1]: rounding can give mu_aff slightly above mu */
        const double ratio = fmin(1.0, fmax(0.0, mu > 0.0 ? mu_aff / mu : 0.0));
        const double sigma = ratio * ratio * ratio;
        /* corrector */
        for (int i = 0; i < M; ++i) rc[i] = t[i] * lam[i] + dta[i] * dlama[i] - sigma * mu;
        direction(&pr, lam, t, tmp, rd, re, ri, rc, dz, dpi, dlam, dt, &a_t, &a_l);
        /* iterative refinement (up to `refine` corrections with the same factors) when rounding in the
         * factorisation left a visible defect in the stationarity rows; only checked once barrier weights
         * have grown large (REFINE_W), where that rounding happens: without it, steps of the cart-pole example
         * fail (1 of 250 with the LDL' factors; python examples/riccati_checks.py prints the count) */
        for (int ref = 0; ref < refine && wmax > REFINE_W && stationarity_defect(&pr, dz, dpi, dlam, rd, dza) > 0.1 * tol_d; ++ref) {
            double *zero_e = re_zero, *zero_m = ri_zero;
            direction(&pr, lam, t, tmp, dza, zero_e, zero_m, zero_m, rcorr_z, rcorr_pi, rcorr_l, rcorr_t, &a_t, &a_l);
            for (size_t i = 0; i < nv; ++i) dz[i] += rcorr_z[i];
            for (size_t i = 0; i < npi; ++i) dpi[i] += rcorr_pi[i];
            for (int i = 0; i < M; ++i) { dlam[i] += rcorr_l[i]; dt[i] += rcorr_t[i]; }
            a_t = a_l = 1.0;
            for (int i = 0; i < M; ++i) {
                if (dt[i] < 0.0 && -t[i] > a_t * dt[i]) a_t = -t[i] / dt[i];
                if (dlam[i] < 0.0 && -lam[i] > a_l * dlam[i]) a_l = -lam[i] / dlam[i];
            }
        }
        double a = fmin(a_t, a_l);
        /* fraction to the boundary tau = max(tau_min, 1 - mu / mu_start), tau_min = 0.995, mu_start the
         * complementarity of the start (mu0 from the default start): IPOPT's max(tau_min, 1 - mu) measured
         * against the start, so that it does not depend on the units of mu. A fixed 0.995 shrinks the linear
         * residuals and the complementarity of the rows that block the step by at most 200x per iteration, also
         * near the solution where the Newton step is nearly exact. On the 250 recorded QPs of
         * python examples/riccati_checks.py the default start takes 4.8 iterations on average with this rule,
         * 5.5 with 1 - mu (which keeps 0.995 until mu < 0.005, two iterations more from mu0 = 100) and 7.2 with
         * a fixed 0.995 (at most 12, 13 and 13). */
        a = fmin(1.0, fmax(TAU_MIN, 1.0 - mu / mu_start) * a);
        const double shrink = 1.0 - a;
        a_last = a;
        for (size_t i = 0; i < nv; ++i) { z[i] += a * dz[i]; rd[i] *= shrink; }
        for (size_t i = 0; i < npi; ++i) { pi[i] += a * dpi[i]; re[i] *= shrink; }
        for (int i = 0; i < M; ++i) { t[i] += a * dt[i]; lam[i] += a * dlam[i]; ri[i] *= shrink; }
        rp *= shrink;
        rdn *= shrink;
    }
    if (status != 0 && status != -3 && fresh_at != it)  /* report the true residuals of the returned point */
        residuals(&pr, z, pi, lam, t, rd, re, ri, &rp, &rdn);
    /* largest violation of the returned z: rows D z <= d and the dynamics */
    double viol = 0.0;
    for (int k = 0; k <= N; ++k) {
        const int o = pr.roff[k];
        rows_mv(&pr, k, z + (size_t)k * nz, tmp + o);
        for (int i = 0; i < m[k]; ++i) viol = MAX_(tmp[o + i] - pr.d[o + i], viol);
        if (k < N) {
            mv(NX, NX, A + (size_t)k * NX * NX, z + (size_t)k * nz, pr.w1, 0);
            mv(NX, NU, B + (size_t)k * NX * NU, z + (size_t)k * nz + NX, pr.w1, 1);
            for (int i = 0; i < NX; ++i) viol = MAX_(fabs(pr.w1[i] + b[(size_t)k * NX + i] - z[(size_t)(k + 1) * nz + i]), viol);
        }
    }
    memcpy(z_out, z, sizeof(double) * nv);
    info[0] = it + n_pol; info[1] = mu; info[2] = rp; info[3] = rdn; info[4] = status; info[5] = viol; info[6] = gmax;
    return status;
}

/* Gathers one step's stage problem from the horizon QP's arrays, with the index maps StageMap (riccati.py)
 * builds once per structure; the NumPy StageMap.stage_problem is the reference the tests compare it with.
 * dims = N, nw (size of w, 0 without terminal set), nu0 (model inputs), M, mG (rows of G), mP (polygon
 * rows), nGd (entries of G on their home stage), nGs (entries on x_{k+1}), [8], [9] (see ltvmpc_riccati_qp),
 * dims[12], dims[13]: the stage sizes NX, NU (checked against, or setting, the library's),
 * and dims[10]: 1 when Adata is the QP's equality data (A_k, B_k enter negated), 0 when the maps point into
 * the horizon QP's stage-value vector (HorizonQP.assemble's ext, where they enter as they are; Gdata is then
 * that vector too). p = addresses of, in order:
 *   A_take (N NX NX), B_take (N NX nu0), gather ((N+1) NZ; -1: a dummy, 0), iw (nw),
 *   Gd_src, Gd_dst (nGd), rowG (mG), poly_rows (mP), Gs_src, Gs_dst (nGs)   [int64]
 *   D_const (M NZ), d_const (M), h_poly (mP), poly_w (mP nw), Lt (nw NX), Pww (nw nw)   [double]
 *   x0 (NX), A, B (N NX NU; columns past nu0 are left as they are), c (N NX), g, D, d, C (sub coefficients)
 * The inputs are the QP's equality CSC data Adata, its rhs bq, the linear cost q, G's CSC data and h. */
void ltvmpc_stage_fill(const long long *dims, const unsigned long long *p, const double *Adata,
                       const double *bq, const double *q, const double *Gdata, const double *h) {
    if (!SET_SIZES((int)dims[12], (int)dims[13]) || dims[1] > dims[12]) return;  /* (checked by the callers) */
    const int N = (int)dims[0], nw = (int)dims[1], nu0 = (int)dims[2], M = (int)dims[3], mG = (int)dims[4];
    const int mP = (int)dims[5], nGd = (int)dims[6], nGs = (int)dims[7];
    const double sA = dims[10] ? -1.0 : 1.0;  /* A_k, B_k = sA * Adata[...]: -1 from the QP's rows, +1 from stage values */
#define IP(i) ((const long long *)(uintptr_t)p[i])
#define DP(i) ((double *)(uintptr_t)p[i])
    const long long *A_take = IP(0), *B_take = IP(1), *gather = IP(2), *iw = IP(3), *Gd_src = IP(4);
    const long long *Gd_dst = IP(5), *rowG = IP(6), *poly_rows = IP(7), *Gs_src = IP(8), *Gs_dst = IP(9);
    const double *D_const = DP(10), *d_const = DP(11), *h_poly = DP(12), *poly_w = DP(13), *Lt = DP(14);
    const double *Pww = DP(15);
    double *x0 = DP(16), *A = DP(17), *B = DP(18), *c = DP(19), *g = DP(20), *D = DP(21), *d = DP(22);
    double *C = DP(23);
#undef IP
#undef DP
    for (int i = 0; i < N * NX * NX; ++i) A[i] = sA * Adata[A_take[i]];
    for (int k = 0; k < N; ++k)
        for (int a = 0; a < NX; ++a)
            for (int j = 0; j < nu0; ++j) B[(k * NX + a) * NU + j] = sA * Adata[B_take[(k * NX + a) * nu0 + j]];
    for (int i = 0; i < NX; ++i) x0[i] = bq[i];
    for (int i = 0; i < N * NX; ++i) c[i] = bq[NX + i];
    const double *b_w = bq + (size_t)(N + 1) * NX;
    for (int i = 0; i < (N + 1) * NZ; ++i) g[i] = gather[i] >= 0 ? q[gather[i]] : 0.0;
    if (nw) {  /* w = Lt x_N + b_w: its cost 1/2 w' Pww w + q_w' w adds Lt' (Pww b_w + q_w) to x_N's gradient */
        double v[NX];  /* nw <= NX, checked on entry */
        for (int i = 0; i < nw; ++i) {
            double s = q[iw[i]];
            for (int j = 0; j < nw; ++j) s += Pww[i * nw + j] * b_w[j];
            v[i] = s;
        }
        for (int a = 0; a < NX; ++a) {
            double s = 0.0;
            for (int i = 0; i < nw; ++i) s += Lt[i * NX + a] * v[i];
            g[N * NZ + a] += s;
        }
    }
    memcpy(D, D_const, sizeof(double) * (size_t)M * NZ);
    for (int j = 0; j < nGd; ++j) D[Gd_dst[j]] = Gdata[Gd_src[j]];
    memcpy(d, d_const, sizeof(double) * (size_t)M);
    for (int i = 0; i < mG; ++i) d[rowG[i]] = h[i];
    for (int i = 0; i < mP; ++i) {
        double s = h_poly[i];
        for (int j = 0; j < nw; ++j) s -= poly_w[i * nw + j] * b_w[j];
        d[poly_rows[i]] = s;
    }
    for (int j = 0; j < nGs; ++j) C[Gs_dst[j]] = Gdata[Gs_src[j]];
}

/* One solve of a horizon QP as StageMap (riccati.py) sets it up, in a single call from Python: the gather
 * (ltvmpc_stage_fill with dims[0..7], p[0..23]), the solve (ltvmpc_riccati_ipm on the buffers at p[16..23]
 * and p[24..28] = m (int32, N+1), H ((N+1) NZ NZ), sub_row, sub_stage (int32, dims[8] = number of rows with
 * coefficients on x_{k+1}), Z ((N+1) NZ)) with the workspace p[29] of dims[11] bytes (allocated once per
 * structure, see ltvmpc_riccati_memsize), then the solution scattered back into the QP's variables,
 * z (dims[9] entries: z[gather] = Z, w = Lt x_N + b_w), and the QP's objective 1/2 z'Pz + q'z into info[7]
 * (the stage objective over the real variables plus the constant w terms 1/2 b_w'Pww b_w + q_w'b_w).
 * The solve starts cold, from z = 0. Returns the solver's status (z and info[7] are written whatever it is). */
int ltvmpc_riccati_qp(const long long *dims, const unsigned long long *p, const double *Adata,
                      const double *bq, const double *q, const double *Gdata, const double *h,
                      const double *opts, double *z, double *info) {
    const int N = (int)dims[0], nw = (int)dims[1], n_sub = (int)dims[8], n = (int)dims[9];
#define IP(i) ((const long long *)(uintptr_t)p[i])
#define DP(i) ((double *)(uintptr_t)p[i])
#define NP(i) ((const int *)(uintptr_t)p[i])
    if (!SET_SIZES((int)dims[12], (int)dims[13])) return -4;
    if (nw > NX) return -5;
    ltvmpc_stage_fill(dims, p, Adata, bq, q, Gdata, h);
    const long long *gather = IP(2), *iw = IP(3);
    const double *Lt = DP(14), *Pww = DP(15), *H = DP(25);
    double *g = DP(20), *Z = DP(28);
    const int nv = (N + 1) * NZ;
    for (int i = 0; i < nv; ++i) Z[i] = 0.0;  /* a cold start: z = 0 (x_0 is set by the solver) */
    const int st = ltvmpc_riccati_ipm(N, NX, NU, NU, NP(24), DP(16), DP(17), DP(18), DP(19), H, g,
                                      H + (size_t)N * NZ * NZ, g + (size_t)N * NZ, DP(21), DP(22), opts, n_sub,
                                      NP(26), NP(27), DP(23), Z, info, (void *)(uintptr_t)p[29],
                                      dims[11]);
    for (int i = 0; i < n; ++i) z[i] = 0.0;
    double obj = 0.0;
    for (int k = 0; k <= N; ++k) {
        const double *Hk_ = H + (size_t)k * NZ * NZ, *zk = Z + (size_t)k * NZ, *gk_ = g + (size_t)k * NZ;
        const long long *gk_idx = gather + (size_t)k * NZ;
        for (int i = 0; i < NZ; ++i) {
            if (gk_idx[i] < 0) continue;  /* a padding dummy of the terminal stage */
            double s = 0.0;
            for (int j = 0; j < NZ; ++j) if (gk_idx[j] >= 0) s += Hk_[i * NZ + j] * zk[j];
            obj += zk[i] * (0.5 * s + gk_[i]);
        }
    }
    for (int i = 0; i < nv; ++i) if (gather[i] >= 0) z[gather[i]] = Z[i];
    if (nw) {
        const double *b_w = bq + (size_t)(N + 1) * NX, *xN = Z + (size_t)N * NZ;
        for (int i = 0; i < nw; ++i) {
            double s = b_w[i], c = q[iw[i]];
            for (int a = 0; a < NX; ++a) s += Lt[i * NX + a] * xN[a];
            z[iw[i]] = s;
            for (int j = 0; j < nw; ++j) c += 0.5 * Pww[i * nw + j] * b_w[j];
            obj += c * b_w[i];
        }
    }
    info[7] = obj;
#undef IP
#undef DP
#undef NP
    return st;
}

/* seconds on a monotonic clock */
static double now_s(void) {
    struct timespec ts;
#ifdef CLOCK_MONOTONIC
    clock_gettime(CLOCK_MONOTONIC, &ts);
#else
    timespec_get(&ts, TIME_UTC);
#endif
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* A CasADi-generated function (CodeGenerator, casadi_int = long long): arguments, results, integer and real
 * work vectors of the sizes its _work function reports, and a memory index (0: the generated stage function
 * has no memory objects). Returns nonzero on failure. */
typedef int (*casadi_fn)(const double **arg, double **res, long long *iw, double *w, int mem);

/* One controller step in one call (ltvmpc/native_step.py sets it up and is checked against the Python step,
 * which stays the reference): the trajectory to linearise along and the stage function on it, this step's
 * stage values, the QP's vectors, the solve (ltvmpc_riccati_qp, reading the stage values as
 * solve_from_stages does), the acceptance of the first input and the plan it gives.
 *
 * T holds [ext | b | q | h]: ext the horizon QP's stage-value vector [flat stage data (F) | x0 (nx) | consts]
 * (HorizonQP.assemble), b, q, h its vectors. v is the step data [x (nx), D, x_ref, u_ref, u_prev]
 * (NativeStep.layout). In order:
 *   0. with the stage function's C entry point (sdims[20] = 1, `evaluation="jit"`): its argument vector
 *      arg = [x (nx) | Xbar ((N+1) nx) | Ubar (N nu) | D (N nd_arg)] from v and the previous plan (PX, PU), as
 *      LTVMPC._trajectory shifts it: Xbar = [x, x_2, ..., x_N, x_N], Ubar = [u_1, ..., u_{N-1}, u_{N-1}]
 *      (sdims[24] = 0: no previous plan, x held and Ubar = u_ref), then the function into `res`. Without it
 *      the caller has evaluated the function into `res` just before (or the data are constant);
 *   1. the flat stage data: copied from the stage function's result `res` (for a model linearised every
 *      step), or for a LinearModel left as built, its disturbance terms applied by the first affine phase
 *      (T[rd] = rv, then T[dst] += coef v[src], rd, dst in ext);
 *   2. x0 into ext; b and h gathered from ext (b_src, h_src: HorizonQP._bh_src);
 *   3. the second affine phase (q reset to its constant part, then the references' terms on b, q and h);
 *   4. stage 0's hard rows at x0 from the flat data: Gu0 = D_0[hard], h0 = d_0[hard] - C_0[hard] x0;
 *   5. the solve from the default start; 6. the acceptance of u_0; 7. when accepted, the plan: PX = z[ix],
 *      PU = z[iu] (HorizonQP.unpack), stats[0] the largest slack in row units (0 without slacks) and
 *      sdims[24] = 1 (PX, PU hold the plan the next call shifts: NativeStep.accepted has nothing to write).
 * sdims = n_v, F, nx, nu, n (QP variables), ng, o_b, o_q, o_h (offsets in T), n_reset1, n_terms1, n_reset2,
 *   n_terms2, m_b, m_h (sizes of b, h), nh (hard rows), oC, oD, od (stage 0's C, D, d in the flat data),
 *   has_res (1: step 1 copies res), [20] calls the stage function (step 0), N, nd (the model's disturbances,
 *   in v), nd_arg (their columns in arg: max(nd, 1)), [24] has_plan (PX, PU hold the previous plan), the
 *   offsets of D and u_ref in v, n_slack.
 * sp = addresses of reset_dst, dst, src, b_src, h_src, hard, iu0 [int64], reset_val, coef, T, res, lo, hi
 *   (the input box), z (n), u (nu, out) [double]; reset and term arrays hold phase 1 then phase 2; then
 *   [15] the stage function (casadi_fn, or 0), its argument and result pointer arrays, iw [int64], w, arg
 *   [double], PX ((N+1) nx), PU (N nu) [double], ix, iu, i_slack [int64], slack_scales, stats [double].
 * a = addresses of sdims, sp, v, dims, p (StageMap's ext call), opts, info (8), times (2: seconds outside
 *   and inside the interior point); one argument, since each ctypes argument costs.
 * Returns 0: solved and accepted (u = u_0 clipped onto the box, within accept_tol of it, and the hard rows
 * hold at u_0); 1: solved, but the input needs the caller's check (beyond the box's tolerance, or a hard row
 * above 0: the caller projects or rejects); 2: not solved by the default start (info[4] the status: the
 * caller's general path retries); 3: the stage function failed (nothing solved). */
/* sdims entry: 1 when PX, PU hold the previous plan (native_step.py's _HAS_PLAN) */
#define SD_HAS_PLAN 24

int ltvmpc_native_step(const unsigned long long *a, double accept_tol) {
    const double t0 = now_s();
    long long *sd = (long long *)(uintptr_t)a[0];  /* (written: sd[SD_HAS_PLAN] once a plan is accepted) */
    const long long *dims = (const long long *)(uintptr_t)a[3];
    const unsigned long long *sp = (const unsigned long long *)(uintptr_t)a[1];
    const unsigned long long *p = (const unsigned long long *)(uintptr_t)a[4];
    const double *v = (const double *)(uintptr_t)a[2], *opts = (const double *)(uintptr_t)a[5];
    double *info = (double *)(uintptr_t)a[6], *times = (double *)(uintptr_t)a[7];
#define IP(i) ((const long long *)(uintptr_t)sp[i])
#define DP(i) ((double *)(uintptr_t)sp[i])
    const long long *reset_dst = IP(0), *dst = IP(1), *src = IP(2), *b_src = IP(3), *h_src = IP(4), *hard = IP(5);
    const long long *iu0 = IP(6);
    const double *reset_val = DP(7), *coef = DP(8), *res = DP(10), *lo = DP(11), *hi = DP(12);
    double *T = DP(9), *z = DP(13), *u = DP(14);
#undef IP
#undef DP
    const long long F = sd[1], nx = sd[2], nu = sd[3], o_b = sd[6], o_q = sd[7], o_h = sd[8];
    const long long r1 = sd[9], n1 = sd[10], r2 = sd[11], n2 = sd[12], m_b = sd[13], m_h = sd[14], nh = sd[15];
    const long long oC = sd[16], oD = sd[17], od = sd[18];
    const long long N = sd[21], nd = sd[22], nd_arg = sd[23], o_D = sd[25], o_uref = sd[26], n_slack = sd[27];
    double *ext = T, *b = T + o_b, *q = T + o_q, *h = T + o_h;
    if (sd[20]) {  /* 0. the trajectory (LTVMPC._trajectory) and the stage function along it */
        const double *PX = (const double *)(uintptr_t)sp[21], *PU = (const double *)(uintptr_t)sp[22];
        double *arg = (double *)(uintptr_t)sp[20];
        double *X = arg + nx, *U = X + (N + 1) * nx, *Dd = U + N * nu;
        memcpy(arg, v, sizeof(double) * (size_t)nx);
        memcpy(X, v, sizeof(double) * (size_t)nx);
        if (sd[SD_HAS_PLAN]) {
            memcpy(X + nx, PX + 2 * nx, sizeof(double) * (size_t)((N - 1) * nx));
            memcpy(X + N * nx, PX + N * nx, sizeof(double) * (size_t)nx);
            memcpy(U, PU + nu, sizeof(double) * (size_t)((N - 1) * nu));
            memcpy(U + (N - 1) * nu, PU + (N - 1) * nu, sizeof(double) * (size_t)nu);
        } else {
            for (long long k = 1; k <= N; ++k) memcpy(X + k * nx, v, sizeof(double) * (size_t)nx);
            memcpy(U, v + o_uref, sizeof(double) * (size_t)(N * nu));
        }
        if (nd) memcpy(Dd, v + o_D, sizeof(double) * (size_t)(N * nd));  /* (nd_arg = nd: one row per stage) */
        else memset(Dd, 0, sizeof(double) * (size_t)(N * nd_arg));
        const casadi_fn fn = (casadi_fn)(uintptr_t)sp[15];
        if (fn((const double **)(uintptr_t)sp[16], (double **)(uintptr_t)sp[17], (long long *)(uintptr_t)sp[18],
               (double *)(uintptr_t)sp[19], 0)) {
            times[0] = now_s() - t0;
            times[1] = 0.0;
            return 3;
        }
    }
    if (sd[19]) memcpy(ext, res, sizeof(double) * (size_t)F);
    for (long long i = 0; i < r1; ++i) T[reset_dst[i]] = reset_val[i];
    for (long long i = 0; i < n1; ++i) T[dst[i]] += coef[i] * v[src[i]];
    memcpy(ext + F, v, sizeof(double) * (size_t)nx);  /* v starts with x */
    for (long long i = 0; i < m_b; ++i) b[i] = ext[b_src[i]];
    for (long long i = 0; i < m_h; ++i) h[i] = ext[h_src[i]];
    for (long long i = r1; i < r1 + r2; ++i) T[reset_dst[i]] = reset_val[i];
    for (long long i = n1; i < n1 + n2; ++i) T[dst[i]] += coef[i] * v[src[i]];
    const double t1 = now_s();
    const int st = ltvmpc_riccati_qp(dims, p, ext, b, q, ext, h, opts, z, info);
    const double t2 = now_s();
    int out = 2;
    if (st == 0 && info[5] <= accept_tol) {  /* converged, and its rows and dynamics within the tolerance */
        out = 0;
        for (long long j = 0; j < nu; ++j) {  /* the box within accept_tol scaled to the bound (NaN fails) */
            const double u0 = z[iu0[j]], c = u0 < lo[j] ? lo[j] : (u0 > hi[j] ? hi[j] : u0);
            if (!(fabs(c - u0) <= accept_tol * (1.0 + fabs(c)))) out = 1;
            u[j] = c;
        }
        for (long long r = 0; r < nh && out == 0; ++r) {  /* stage 0's hard rows at (x0, u_0) */
            const long long g = hard[r];
            double s = -ext[od + g];
            for (long long i = 0; i < nx; ++i) s += ext[oC + g * nx + i] * v[i];
            for (long long j = 0; j < nu; ++j) s += ext[oD + g * nu + j] * z[iu0[j]];
            if (!(s <= 0.0)) out = 1;
        }
    }
    if (out == 0) {  /* 7. the plan (HorizonQP.unpack): the next step's trajectory, and its largest slack */
        const long long *ix = (const long long *)(uintptr_t)sp[23], *iu = (const long long *)(uintptr_t)sp[24];
        const long long *is = (const long long *)(uintptr_t)sp[25];
        const double *sc = (const double *)(uintptr_t)sp[26];
        double *px = (double *)(uintptr_t)sp[21], *pu = (double *)(uintptr_t)sp[22];
        double *stats = (double *)(uintptr_t)sp[27];
        for (long long i = 0; i < (N + 1) * nx; ++i) px[i] = z[ix[i]];
        for (long long i = 0; i < N * nu; ++i) pu[i] = z[iu[i]];
        double smax = n_slack ? -INFINITY : 0.0;
        for (long long i = 0; i < n_slack; ++i) { const double s = sc[i] * z[is[i]]; smax = s > smax ? s : smax; }
        stats[0] = smax;
        sd[SD_HAS_PLAN] = 1;
    }
    times[0] = (t1 - t0) + (now_s() - t2);
    times[1] = t2 - t1;
    return out;
}

/* ---- the condensed step's products (ltvmpc/condensed_step.py), around its DAQP solve; no stage sizes ---- */

/* A sparse matrix in CSR form, its column indices ascending in every row. */
typedef struct { const long long *ptr, *idx; const double *val; } Csr;

static Csr csr_at(const unsigned long long *p, int i) {
    Csr M = {(const long long *)(uintptr_t)p[i], (const long long *)(uintptr_t)p[i + 1],
             (const double *)(uintptr_t)p[i + 2]};
    return M;
}

/* M[i, :k] x: row i's entries in its first k columns (the leading block of x that is in use) */
static double csr_row_lead(const Csr *M, long long i, long long k, const double *restrict x) {
    double s = 0.0;
    for (long long q = M->ptr[i]; q < M->ptr[i + 1] && M->idx[q] < k; ++q) s += M->val[q] * x[M->idx[q]];
    return s;
}

/* Before the solve: the QP's vectors vec = Mv[:, :k] v[:k] and DAQP's lower bounds bl[:ny] = -vec[o3:o3 + ny].
 * d = ny, m, nh, nu, n, k, rows of Mv, o3 (= 2 ny + m), rows of Z, rows of IGI; p = addresses of
 * Mv (CSR: ptr, idx, val), v, vec, bl, IGI = [I; G; -I] (CSR), Z (CSR), P (CSR, the sparse QP's Hessian),
 * Mq (CSR, its linear cost from v), w, acc, box lo, box hi, u, info (8), za. */
void ltvmpc_condensed_pre(const long long *d, const unsigned long long *p) {
    const long long ny = d[0], k = d[5], r_v = d[6], o3 = d[7];
    const Csr Mv = csr_at(p, 0);
    const double *v = (const double *)(uintptr_t)p[3];
    double *vec = (double *)(uintptr_t)p[4], *bl = (double *)(uintptr_t)p[5];
    for (long long i = 0; i < r_v; ++i) vec[i] = csr_row_lead(&Mv, i, k, v);
    for (long long i = 0; i < ny; ++i) bl[i] = -vec[o3 + i];
}

/* After the solve, with its solution y in w[:ny] (w = [y | v]): the feasibility check of Backend.solve
 * ([I; G; -I] y <= [ub; h; -lb] = vec[ny:o3 + ny] within tol), the sparse QP's z and the rows of the acceptance
 * za = Z[:, :K] w[:K] (K = ny + k; z = za[:n], then u_0, -u_0, the hard rows Gu0 u_0), the objective
 * 1/2 z'Pz + q'z (q = Mq[:, :k] v[:k]) into info[7], and the acceptance of u_0 as the controller's check makes
 * it: the box within accept_tol (acc = [hi; -lo; h0], h0 = vec[o3 + ny:o3 + ny + nh]), the hard rows at most
 * zero; u = u_0 clipped onto the box. Returns 0 accepted, 1 the input needs the controller's check, 2
 * infeasible (or NaN). */
int ltvmpc_condensed_post(const long long *d, const unsigned long long *p, double tol, double accept_tol) {
    const long long ny = d[0], nh = d[2], nu = d[3], n = d[4], k = d[5], o3 = d[7], r_z = d[8], r_g = d[9];
    const long long K = ny + k;
    const Csr IGI = csr_at(p, 6), Z = csr_at(p, 9), P = csr_at(p, 12), Mq = csr_at(p, 15);
    const double *vec = (const double *)(uintptr_t)p[4], *w = (const double *)(uintptr_t)p[18];
    const double *lo = (const double *)(uintptr_t)p[20], *hi = (const double *)(uintptr_t)p[21];
    double *acc = (double *)(uintptr_t)p[19], *u = (double *)(uintptr_t)p[22], *info = (double *)(uintptr_t)p[23];
    double *za = (double *)(uintptr_t)p[24];
    double viol = -1.0;  /* (rows [I; G; -I]: at least one, so viol is set; NaN makes it NaN) */
    for (long long i = 0; i < r_g; ++i) {
        const double s = csr_row_lead(&IGI, i, ny, w) - vec[ny + i];
        viol = (s > viol || s != s) ? s : viol;
    }
    if (!(viol <= tol)) return 2;
    for (long long i = 0; i < r_z; ++i) za[i] = csr_row_lead(&Z, i, K, w);
    double obj = 0.0;
    for (long long i = 0; i < n; ++i)
        obj += za[i] * (0.5 * csr_row_lead(&P, i, n, za) + csr_row_lead(&Mq, i, k, w + ny));
    info[7] = obj;
    for (long long i = 0; i < nh; ++i) acc[2 * nu + i] = vec[o3 + ny + i];
    const double *ra = za + n;
    double e = 0.0;
    int bad = 0;
    for (long long i = 0; i < 2 * nu; ++i) {
        const double g = ra[i] - acc[i];
        if (g != g) bad = 1;
        e = g > e ? g : e;
    }
    if (bad || !(e <= accept_tol)) return 1;
    for (long long i = 0; i < nh; ++i)
        if (!(ra[2 * nu + i] - acc[2 * nu + i] <= 0.0)) return 1;
    for (long long j = 0; j < nu; ++j) {
        const double u0 = ra[j];
        u[j] = u0 < lo[j] ? lo[j] : (u0 > hi[j] ? hi[j] : u0);
    }
    return 0;
}

#ifdef LTVMPC_EXTENSION
/* Built by setuptools as an extension-module file so that `pip install` compiles it next to the package;
 * riccati.py loads it with ctypes and never imports it. */
void *PyInit__riccati_generic(void) { return 0; }
#endif
