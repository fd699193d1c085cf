/* The MPC's Gauss-Newton QP solved by HPIPM's own OCP QP interface (d_ocp_qp_ipm), as a
 * CasADi external Function (mpc/hpipm_ocp.py generates the @...@ values and compiles it).
 *
 * Only the real rows: a box on the two inputs at every stage (the fixed initial state is not a
 * variable: nx_0 = 0, its step folded into stage 0's data), the steering-rate row (two-sided)
 * and the soft rows as general constraints; no bound on any state of nodes 1..N. The
 * formulation's seven soft rows are NSH HPIPM rows: a pair of rows that bound the two sides of
 * one quantity (the corridor, the lateral acceleration) is one two-sided row with a lower and
 * an upper slack, the others are one-sided (upper; the lower side masked off). The slacks are
 * HPIPM's native ones (Z, z), so the Riccati recursion runs over the 2 controls only. The
 * horizon is partially condensed into N2 blocks (HPIPM's d_part_cond_qp) before the interior
 * point, unless N2 = N. HPIPM's memory is allocated once per CasADi memory
 * object (checkout) and reused.
 *
 * in  0 "qp"   : the stage data packed as in mpc/hpipm_ocp.py (_pack_stage_data)
 * out 0 "x"    : the solution in the MPC's decision-vector layout (state/input steps; the
 *                slacks absolute: sigma = the largest of the rows it softens)
 * out 1 "lam_x": multipliers of the decision-vector bounds (CasADi signs: > 0 upper active)
 * out 2 "lam_g": multipliers of the constraint rows, the MPC's g layout (gap, rate, soft)
 * out 3 "stats": status (0 success, 1 max iterations, 2 min step, 3 NaN), iterations,
 *                max residuals stationarity, equality, inequality, complementarity
 */
#include <stdlib.h>
#include <string.h>
#include <math.h>

#include "hpipm_d_ocp_qp_dim.h"
#include "hpipm_d_ocp_qp.h"
#include "hpipm_d_ocp_qp_sol.h"
#include "hpipm_d_ocp_qp_ipm.h"
#include "hpipm_d_part_cond.h"

#ifndef casadi_int
#define casadi_int long long int
#endif
#ifndef casadi_real
#define casadi_real double
#endif

#define FN @FNAME@
#define N @N@
#define NX @NX@
#define NU @NU@
#define NSOFT @NSOFT@
#define NSL @NSL@
#define NQP @NQP@
#define NW @NW@
#define NGC @NGC@
#define ITER_MAX @ITER_MAX@
/* HPIPM's partial condensing: the N stages are condensed into N2 blocks before the interior
 * point and the solution is expanded back (N2 = N: no condensing; mpc/hpipm_ocp.py chooses N2) */
#define N2 @N2@
#define CONDENSE (N2 < N)
#define NSTATS 6
#define NSH @NSH@        /* HPIPM's soft rows a node 1..N-1 (the formulation's NSOFT, pairs merged) */
#define NG_MID (1 + NSH)    /* HPIPM's general rows a node 1..N-1: the steering rate, the soft rows */
#define NGF_MID (1 + NSOFT) /* the formulation's rows a node 1..N-1 beside the gaps */
#define MAX_MEM 1024   /* CasADi memory objects alive at once (each allocated on first checkout) */

#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)
#define F(suffix) CAT(FN, suffix)

/* which of the NSL slacks of the MPC formulation softens soft row j */
static const int SLACK_OF_ROW[NSOFT] = {@SLACK_OF_ROW@};
/* formulation soft row j is HPIPM soft row HROW_OF_ROW[j], its lower side if IS_LOWER_ROW[j] */
static const int HROW_OF_ROW[NSOFT] = {@HROW_OF_ROW@};
static const int IS_LOWER_ROW[NSOFT] = {@IS_LOWER_ROW@};
/* HPIPM soft row m is two-sided (a pair) */
static const int HAS_LOWER[NSH] = {@HAS_LOWER@};

typedef struct {
    void *m_dim, *m_block, *m_ws;     /* the three allocations, made once */
    struct d_ocp_qp_dim dim;
    struct d_ocp_qp qp;
    struct d_ocp_qp_sol sol;
#if CONDENSE
    int bs[N + 1];                    /* stages per block */
    struct d_ocp_qp_dim pdim;         /* the condensed QP the interior point solves */
    struct d_ocp_qp pqp;
    struct d_ocp_qp_sol psol;
    struct d_part_cond_qp_arg carg;
    struct d_part_cond_qp_ws cws;
    void *m_cond0, *m_cond;           /* its two allocations, made once */
#endif
    struct d_ocp_qp_ipm_arg arg;      /* of the QP the interior point solves */
    struct d_ocp_qp_ipm_ws ws;
} Work;

static Work *pool[MAX_MEM];
static int pool_taken[MAX_MEM];

/* the initial state is fixed: it is eliminated from stage 0 (nx = 0) instead of an equality
 * box, its contribution folded into b_0, r_0 and the rate row's bounds */
static int dims_nx(int k) { return k == 0 ? 0 : NX; }
static int dims_nu(int k) { return k < N ? NU : 0; }
static int dims_nbx(int k) { (void)k; return 0; }
static int dims_nbu(int k) { return k < N ? NU : 0; }
static int dims_ng(int k) { return k == 0 ? 1 : (k < N ? NG_MID : 0); }
static int dims_ns(int k) { return (k >= 1 && k < N) ? NSH : 0; }
static int dims_ngf(int k) { return k == 0 ? 1 : (k < N ? NGF_MID : 0); }

#if CONDENSE
#define FREE_COND(w) do { free((w)->m_cond); free((w)->m_cond0); } while (0)
#else
#define FREE_COND(w) do { } while (0)
#endif

static Work *work_new(void) {
    Work *w = (Work *)calloc(1, sizeof(Work));
    if (!w) return NULL;
    hpipm_size_t s_dim = d_ocp_qp_dim_memsize(N);
    void *m_dim = malloc(s_dim);
    if (!m_dim) { free(w); return NULL; }
    d_ocp_qp_dim_create(N, &w->dim, m_dim);
    for (int k = 0; k <= N; k++) {
        d_ocp_qp_dim_set_nx(k, dims_nx(k), &w->dim);
        d_ocp_qp_dim_set_nu(k, dims_nu(k), &w->dim);
        d_ocp_qp_dim_set_nbx(k, dims_nbx(k), &w->dim);
        d_ocp_qp_dim_set_nbu(k, dims_nbu(k), &w->dim);
        d_ocp_qp_dim_set_ng(k, dims_ng(k), &w->dim);
        d_ocp_qp_dim_set_ns(k, dims_ns(k), &w->dim);
    }
    struct d_ocp_qp_dim *idim = &w->dim;     /* the dimensions the interior point sees */
#if CONDENSE
    /* the condensed QP's dimensions, the condensing's own memory: one block, made once */
    d_part_cond_qp_compute_block_size(N, N2, w->bs);
    hpipm_size_t c_dim = d_ocp_qp_dim_memsize(N2), c_arg = d_part_cond_qp_arg_memsize(N2);
    char *mc0 = (char *)malloc(c_dim + c_arg + 2 * 64);
    if (!mc0) { free(m_dim); free(w); return NULL; }
    d_ocp_qp_dim_create(N2, &w->pdim, mc0);
    d_part_cond_qp_compute_dim(&w->dim, w->bs, &w->pdim);
    d_part_cond_qp_arg_create(N2, &w->carg, mc0 + c_dim + 64 - (c_dim % 64));
    d_part_cond_qp_arg_set_default(&w->carg);
    /* the multipliers of the expanded solution are the certificates' and the slacks' input */
    d_part_cond_qp_arg_set_comp_dual_sol_eq(1, &w->carg);
    d_part_cond_qp_arg_set_comp_dual_sol_ineq(1, &w->carg);
    hpipm_size_t c_ws = d_part_cond_qp_ws_memsize(&w->dim, w->bs, &w->pdim, &w->carg);
    hpipm_size_t c_qp = d_ocp_qp_memsize(&w->pdim), c_sol = d_ocp_qp_sol_memsize(&w->pdim);
    char *mc = (char *)malloc(c_ws + c_qp + c_sol + 3 * 64);
    if (!mc) { free(mc0); free(m_dim); free(w); return NULL; }
    d_part_cond_qp_ws_create(&w->dim, w->bs, &w->pdim, &w->carg, &w->cws, mc);
    char *pc = mc + c_ws + 64 - (c_ws % 64);
    d_ocp_qp_create(&w->pdim, &w->pqp, pc); pc += c_qp + 64 - (c_qp % 64);
    d_ocp_qp_sol_create(&w->pdim, &w->psol, pc);
    w->m_cond0 = mc0; w->m_cond = mc;
    idim = &w->pdim;
#endif
    hpipm_size_t s_qp = d_ocp_qp_memsize(&w->dim);
    hpipm_size_t s_sol = d_ocp_qp_sol_memsize(&w->dim);
    hpipm_size_t s_arg = d_ocp_qp_ipm_arg_memsize(idim);
    /* one block for qp, sol, arg; the workspace needs arg set first (its size depends on it) */
    char *m = (char *)malloc(s_qp + s_sol + s_arg + 3 * 64);
    if (!m) { FREE_COND(w); free(m_dim); free(w); return NULL; }
    char *p = m;
    d_ocp_qp_create(&w->dim, &w->qp, p); p += s_qp + 64 - (s_qp % 64);
    d_ocp_qp_sol_create(&w->dim, &w->sol, p); p += s_sol + 64 - (s_sol % 64);
    d_ocp_qp_ipm_arg_create(idim, &w->arg, p);
    d_ocp_qp_ipm_arg_set_default(ROBUST, &w->arg);
    /* ROBUST's square-root Riccati recursion factorised by Cholesky (syrk + potrf) instead of
     * LQ: the same iterations at about 11 % fewer instructions in the solver; the mode's
     * iterative refinement (4 corrector steps) is kept: without it the extreme starts of the
     * tests fail (docs/mpc.md, "HPIPM's factorisation"). No setter in this HPIPM: the field is
     * set before d_ocp_qp_ipm_ws_memsize, which depends on it. */
    w->arg.lq_fact = @LQ_FACT@;
    int iter_max = ITER_MAX, warm = 0;
    double tol_stat = @TOL_STAT@, tol_eq = @TOL_EQ@, tol_ineq = @TOL_INEQ@, tol_comp = @TOL_COMP@;
    d_ocp_qp_ipm_arg_set_iter_max(&iter_max, &w->arg);
    d_ocp_qp_ipm_arg_set_tol_stat(&tol_stat, &w->arg);
    d_ocp_qp_ipm_arg_set_tol_eq(&tol_eq, &w->arg);
    d_ocp_qp_ipm_arg_set_tol_ineq(&tol_ineq, &w->arg);
    d_ocp_qp_ipm_arg_set_tol_comp(&tol_comp, &w->arg);
    /* the real warm start is the linearisation point (the shifted plan): the QP is in steps
     * from it, and the interior point starts its own iterates */
    d_ocp_qp_ipm_arg_set_warm_start(&warm, &w->arg);
    /* HPIPM's alternative initial point: 6.3 iterations on average on recorded windows
     * against 9.5 with the default one (mu0 1e1..1e4, split_step, t0_init: 7-12; docs/mpc.md) */
    int init_scheme = 1;
    d_ocp_qp_ipm_arg_set_var_init_scheme(&init_scheme, &w->arg);
    hpipm_size_t s_ws = d_ocp_qp_ipm_ws_memsize(idim, &w->arg);
    void *m_ws = malloc(s_ws);
    if (!m_ws) { free(m); FREE_COND(w); free(m_dim); free(w); return NULL; }
    d_ocp_qp_ipm_ws_create(idim, &w->arg, &w->ws, m_ws);
    /* the structure: indices set once */
    int idxbu[NU], idxs[NSH];
    for (int i = 0; i < NU; i++) idxbu[i] = i;
    for (int k = 0; k < N; k++) d_ocp_qp_set_idxbu(k, idxbu, &w->qp);
    for (int k = 1; k < N; k++) {
        /* constraint numbering [bu, bx, g]: soft row j is g row 1 + j */
        for (int j = 0; j < NSH; j++) idxs[j] = NU + 1 + j;
        d_ocp_qp_set_idxs(k, idxs, &w->qp);
    }
    w->m_dim = m_dim; w->m_block = m; w->m_ws = m_ws;
    return w;
}

/* ---------------------------------------------------------------- CasADi external API */
static casadi_int sp_in0[3 + 1 + NQP], sp_out[4][3 + 1 + NW + NGC + NSTATS];
static int sp_ready = 0;

static void dense_sp(casadi_int *sp, casadi_int n) {
    sp[0] = n; sp[1] = 1; sp[2] = 0; sp[3] = n;
    for (casadi_int i = 0; i < n; i++) sp[4 + i] = i;
}

static void make_sp(void) {
    if (sp_ready) return;
    dense_sp(sp_in0, NQP);
    dense_sp(sp_out[0], NW);
    dense_sp(sp_out[1], NW);
    dense_sp(sp_out[2], NGC);
    dense_sp(sp_out[3], NSTATS);
    sp_ready = 1;
}

casadi_int F(_n_in)(void) { return 1; }
casadi_int F(_n_out)(void) { return 4; }
const char *F(_name_in)(casadi_int i) { return i == 0 ? "qp" : 0; }
const char *F(_name_out)(casadi_int i) {
    static const char *names[4] = {"x", "lam_x", "lam_g", "stats"};
    return (i >= 0 && i < 4) ? names[i] : 0;
}
const casadi_int *F(_sparsity_in)(casadi_int i) { make_sp(); return i == 0 ? sp_in0 : 0; }
const casadi_int *F(_sparsity_out)(casadi_int i) { make_sp(); return (i >= 0 && i < 4) ? sp_out[i] : 0; }
int F(_work)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, casadi_int *sz_w) {
    if (sz_arg) *sz_arg = 1;
    if (sz_res) *sz_res = 4;
    if (sz_iw) *sz_iw = 0;
    if (sz_w) *sz_w = 0;
    return 0;
}
void F(_incref)(void) {}
void F(_decref)(void) {}

/* CasADi's generated code checks out a memory around every call (the generated step of
 * mpc/codegen.py: checkout, solve, release): slot 0 in a single thread, allocated once on the
 * first call and reused. The slot is taken atomically, so threads calling at once get
 * different slots (each allocated on its first use). */
int F(_checkout)(void) {
    for (int i = 0; i < MAX_MEM; i++) {
        if (!__sync_lock_test_and_set(&pool_taken[i], 1)) {
            if (!pool[i]) pool[i] = work_new();
            if (!pool[i]) { __sync_lock_release(&pool_taken[i]); return -1; }
            return i;
        }
    }
    return -1;
}

void F(_release)(int mem) {
    /* the memory is kept for the next checkout */
    if (mem >= 0 && mem < MAX_MEM) __sync_lock_release(&pool_taken[mem]);
}

/* ---------------------------------------------------------------- the solve */
int FN(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *wk, int mem) {
    (void)iw; (void)wk;
    if (mem < 0 || mem >= MAX_MEM) return 1;
    if (!pool[mem]) { pool[mem] = work_new(); if (!pool[mem]) return 1; }
    Work *W = pool[mem];
    struct d_ocp_qp *qp = &W->qp;
    const double *d = arg[0];
    /* a non-finite input is refused before HPIPM sees it: the condensing's workspace keeps a
     * NaN once it had one, and every later solve would fail (docs/mpc.md); status 3, out NaN */
    for (int i = 0; i < NQP; i++) {
        if (!isfinite(d[i])) {
            for (int o = 0; o < 3; o++) {
                int n = o == 2 ? NGC : NW;
                if (res[o]) for (int j = 0; j < n; j++) res[o][j] = NAN;
            }
            if (res[3]) { res[3][0] = 3.0; for (int j = 1; j < NSTATS; j++) res[3][j] = 0.0; }
            return 0;
        }
    }
    double ones_u[NU], mask_g[NG_MID], zeros_s[NSH], mask_ls[NSH], Zl[NSH], zl[NSH];
    for (int i = 0; i < NU; i++) ones_u[i] = 1.0;
    mask_g[0] = 1.0;
    for (int j = 0; j < NSH; j++) {
        mask_g[1 + j] = mask_ls[j] = (double)HAS_LOWER[j];
        zeros_s[j] = 0.0;
    }
    const double *Zu_of[N], *zu_of[N];   /* each stage's slack costs, for the multipliers */
    /* stage 0's data, kept for the initial state's multiplier: A_0, Q_0, S_0, q_0, C_0, x_0 */
    const double *A0 = d, *Q0 = d + NX * NX + NX * NU + NX, *S0 = Q0 + NX * NX;
    const double *q0 = S0 + NU * NX + NU * NU, *C0 = q0 + NX + 3 * NU, *x0 = C0 + NX + NU + 2;
    /* unpack the stages (column-major blocks, order of _pack_stage_data) */
    {
        /* stage 0 with x_0 fixed: b_0 + A_0 x_0, r_0 + S_0 x_0, the rate row's bounds - C_0 x_0 */
        const double *B0 = A0 + NX * NX, *b0 = B0 + NX * NU, *R0 = S0 + NU * NX, *r0 = q0 + NX;
        const double *lbu0 = r0 + NU, *ubu0 = lbu0 + NU, *D0 = C0 + NX, *lg0 = D0 + NU, *ug0 = lg0 + 1;
        double b[NX], r[NU], lo, hi, cx = 0.0;
        for (int i = 0; i < NX; i++) {
            b[i] = b0[i];
            for (int j = 0; j < NX; j++) b[i] += A0[i + NX * j] * x0[j];
        }
        for (int i = 0; i < NU; i++) {
            r[i] = r0[i];
            for (int j = 0; j < NX; j++) r[i] += S0[i + NU * j] * x0[j];
        }
        for (int j = 0; j < NX; j++) cx += C0[j] * x0[j];
        lo = lg0[0] - cx; hi = ug0[0] - cx;
        d_ocp_qp_set_B(0, (double *)B0, qp);
        d_ocp_qp_set_b(0, b, qp);
        d_ocp_qp_set_R(0, (double *)R0, qp);
        d_ocp_qp_set_r(0, r, qp);
        d_ocp_qp_set_lbu(0, (double *)lbu0, qp);
        d_ocp_qp_set_ubu(0, (double *)ubu0, qp);
        d_ocp_qp_set_D(0, (double *)D0, qp);
        d_ocp_qp_set_lg(0, &lo, qp);
        d_ocp_qp_set_ug(0, &hi, qp);
        d_ocp_qp_set_lbu_mask(0, ones_u, qp);
        d_ocp_qp_set_ubu_mask(0, ones_u, qp);
        Zu_of[0] = zu_of[0] = 0;
        d = x0 + NX;
    }
    for (int k = 1; k < N; k++) {
        Zu_of[k] = zu_of[k] = 0;
        int ng = dims_ng(k);
        d_ocp_qp_set_A(k, (double *)d, qp); d += NX * NX;
        d_ocp_qp_set_B(k, (double *)d, qp); d += NX * NU;
        d_ocp_qp_set_b(k, (double *)d, qp); d += NX;
        d_ocp_qp_set_Q(k, (double *)d, qp); d += NX * NX;
        d_ocp_qp_set_S(k, (double *)d, qp); d += NU * NX;
        d_ocp_qp_set_R(k, (double *)d, qp); d += NU * NU;
        d_ocp_qp_set_q(k, (double *)d, qp); d += NX;
        d_ocp_qp_set_r(k, (double *)d, qp); d += NU;
        d_ocp_qp_set_lbu(k, (double *)d, qp); d += NU;
        d_ocp_qp_set_ubu(k, (double *)d, qp); d += NU;
        d_ocp_qp_set_C(k, (double *)d, qp); d += ng * NX;
        d_ocp_qp_set_D(k, (double *)d, qp); d += ng * NU;
        d_ocp_qp_set_lg(k, (double *)d, qp); d += ng;
        d_ocp_qp_set_ug(k, (double *)d, qp); d += ng;
        /* one slack cost per HPIPM soft row, the same on both sides of a pair (they share the
         * formulation's slack); a one-sided row's lower side and its slack are masked off */
        const double *Z = d, *z = d + NSH;
        for (int j = 0; j < NSH; j++) {
            Zl[j] = HAS_LOWER[j] ? Z[j] : 1.0;
            zl[j] = HAS_LOWER[j] ? z[j] : 0.0;
        }
        Zu_of[k] = Z; zu_of[k] = z;
        d_ocp_qp_set_Zu(k, (double *)Z, qp);
        d_ocp_qp_set_Zl(k, Zl, qp);
        d_ocp_qp_set_zu(k, (double *)z, qp);
        d_ocp_qp_set_zl(k, zl, qp);
        d += 2 * NSH;
        d_ocp_qp_set_lls(k, zeros_s, qp);
        d_ocp_qp_set_lus(k, zeros_s, qp);
        d_ocp_qp_set_lg_mask(k, mask_g, qp);
        d_ocp_qp_set_lls_mask(k, mask_ls, qp);
        d_ocp_qp_set_lbu_mask(k, ones_u, qp);
        d_ocp_qp_set_ubu_mask(k, ones_u, qp);
    }
    d_ocp_qp_set_Q(N, (double *)d, qp); d += NX * NX;
    d_ocp_qp_set_q(N, (double *)d, qp); d += NX;

#if CONDENSE
    d_part_cond_qp_cond(qp, &W->pqp, &W->carg, &W->cws);
    d_ocp_qp_ipm_solve(&W->pqp, &W->psol, &W->arg, &W->ws);
    d_part_cond_qp_expand_sol(qp, &W->psol, &W->sol, &W->carg, &W->cws);
#else
    d_ocp_qp_ipm_solve(qp, &W->sol, &W->arg, &W->ws);
#endif

    int status = 0, iter = 0;
    double r_stat = 0, r_eq = 0, r_ineq = 0, r_comp = 0;
    d_ocp_qp_ipm_get_status(&W->ws, &status);
    d_ocp_qp_ipm_get_iter(&W->ws, &iter);
    d_ocp_qp_ipm_get_max_res_stat(&W->ws, &r_stat);
    d_ocp_qp_ipm_get_max_res_eq(&W->ws, &r_eq);
    d_ocp_qp_ipm_get_max_res_ineq(&W->ws, &r_ineq);
    d_ocp_qp_ipm_get_max_res_comp(&W->ws, &r_comp);

    double *x = res[0], *lx = res[1], *lg = res[2], *st = res[3];
    double u[NU], xs[NX], sl[NSH], su[NSH], lls[NSH], lus[NSH], pi[NX];
    double l_lb[NU + NX], l_ub[NU + NX], l_lg[NG_MID], l_ug[NG_MID];
    int iw_pos = 0, ig_pos = 0;
    for (int k = 0; k <= N; k++) {
        if (k == 0) memcpy(xs, x0, NX * sizeof(double));
        else d_ocp_qp_sol_get_x(k, &W->sol, xs);
        if (x) memcpy(x + iw_pos, xs, NX * sizeof(double));
        if (lx) memset(lx + iw_pos, 0, NX * sizeof(double));
        if (k == N) { iw_pos += NX; break; }
        d_ocp_qp_sol_get_u(k, &W->sol, u);
        if (x) memcpy(x + iw_pos + NX, u, NU * sizeof(double));
        /* box multipliers, HPIPM order [bu, bx] */
        d_ocp_qp_sol_get_lam_lb(k, &W->sol, l_lb);
        d_ocp_qp_sol_get_lam_ub(k, &W->sol, l_ub);
        if (lx) for (int i = 0; i < NU; i++) lx[iw_pos + NX + i] = l_ub[i] - l_lb[i];
        d_ocp_qp_sol_get_lam_lg(k, &W->sol, l_lg);
        d_ocp_qp_sol_get_lam_ug(k, &W->sol, l_ug);
        d_ocp_qp_sol_get_pi(k, &W->sol, pi);
        if (lx && k == 0) {
            /* the fixed initial state's multiplier, from stationarity with respect to x_0:
             * lam = -(Q_0 x_0 + S_0' u_0 + q_0 + A_0' pi_0 + C_0' (lam_ug - lam_lg)) */
            for (int i = 0; i < NX; i++) {
                double g = q0[i] + C0[i] * (l_ug[0] - l_lg[0]);
                for (int j = 0; j < NX; j++) g += Q0[j + NX * i] * x0[j] + A0[j + NX * i] * pi[j];
                for (int j = 0; j < NU; j++) g += S0[j + NU * i] * u[j];
                lx[iw_pos + i] = -g;
            }
        }
        if (lg) {
            for (int i = 0; i < NX; i++) lg[ig_pos + i] = pi[i];
            lg[ig_pos + NX] = l_ug[0] - l_lg[0];
            if (k >= 1)
                for (int j = 0; j < NSOFT; j++) {
                    int m = 1 + HROW_OF_ROW[j];
                    lg[ig_pos + NX + 1 + j] = IS_LOWER_ROW[j] ? l_lg[m] : l_ug[m];
                }
        }
        ig_pos += NX + dims_ngf(k);
        int pos_sl = iw_pos + NX + NU;
        iw_pos += NX + NU;
        if (k >= 1) {
            d_ocp_qp_sol_get_sl(k, &W->sol, sl);
            d_ocp_qp_sol_get_su(k, &W->sol, su);
            d_ocp_qp_sol_get_lam_ls(k, &W->sol, lls);
            d_ocp_qp_sol_get_lam_us(k, &W->sol, lus);
            for (int s = 0; s < NSL; s++) {
                /* sigma = the largest slack among the rows it softens (at most one of a pair
                 * is violated: they bound opposite sides). Its bound multiplier from HPIPM's
                 * per-side slack stationarity (Z s_j + z - lam_g_j - lam_s_j = 0, s_j the
                 * slack of row j's side) summed over the rows j of sigma, in the
                 * formulation's terms: lam_x = Z (sum s_j - sigma) + (n - 1) z - sum lam_s_j */
                double ssum = 0.0, lsum = 0.0, sig = 0.0, Zs = 0.0, zs = 0.0;
                int cnt = 0;
                for (int j = 0; j < NSOFT; j++) {
                    if (SLACK_OF_ROW[j] != s) continue;
                    int m = HROW_OF_ROW[j];
                    double sj = IS_LOWER_ROW[j] ? sl[m] : su[m];
                    if (cnt == 0 || sj > sig) sig = sj;
                    ssum += sj; lsum += IS_LOWER_ROW[j] ? lls[m] : lus[m];
                    Zs = Zu_of[k][m]; zs = zu_of[k][m];
                    cnt++;
                }
                if (x) x[pos_sl + s] = sig;
                if (lx) lx[pos_sl + s] = cnt ? Zs * (ssum - sig) + (cnt - 1) * zs - lsum : 0.0;
            }
            iw_pos += NSL;
        }
    }
    if (st) {
        st[0] = (double)status; st[1] = (double)iter;
        st[2] = r_stat; st[3] = r_eq; st[4] = r_ineq; st[5] = r_comp;
    }
    return 0;
}
