/* ilc-pin: the MuJoCo trial loop in C (ilc_pin/sim/mujoco_compiled.py).

   Not compiled on its own: it is appended to the CasADi-generated C of the
   environment's force (casadi_real, casadi_int and ilc_mj_force), after the
   ILC_* sizes of the arm are defined, and linked against the mujoco wheel's
   libmujoco. The controller's two updates (lean, and with the regression
   filters) are called through the pointers it is handed, in the libraries
   the controller loads itself. */
#include <math.h>
#include <setjmp.h>
#include <string.h>
#include <mujoco/mujoco.h>

typedef int (*ilc_update)(const casadi_real** arg, casadi_real** res, casadi_int* iw,
                          casadi_real* w, int mem);

static jmp_buf ilc_escape;
static char ilc_message[512];

static void ilc_on_error(const char* message) {
    strncpy(ilc_message, message, sizeof(ilc_message) - 1);
    ilc_message[sizeof(ilc_message) - 1] = 0;
    longjmp(ilc_escape, 1);
}

static void ilc_on_warning(const char* message) { (void) message; }  /* counted in d->warning */

const char* ilc_mujoco_message(void) { return ilc_message; }

/* x - x0, xdot = J qvel and J (rows x nv, row-major) of the tool's site */
static void ilc_tool(const mjModel* m, const mjData* d, int site, int rows, const double* origin,
                     double* jacp, double* jacr, double* x, double* xdot, double* J) {
    int nv = m->nv, i, j;
    mj_jacSite(m, d, jacp, jacr, site);
    for (i = 0; i < rows; ++i) {
        double v = 0.0;
        x[i] = d->site_xpos[3 * site + i] - origin[i];
        for (j = 0; j < nv; ++j) {
            v += jacp[i * nv + j] * d->qvel[j];
            J[i * nv + j] = jacp[i * nv + j];
        }
        xdot[i] = v;
    }
}

static int ilc_force(const double* x, const double* xdot, const double* E, double* f,
                     casadi_int* iw, casadi_real* w) {
    const casadi_real* arg[3];
    casadi_real* res[1];
    arg[0] = x; arg[1] = xdot; arg[2] = E; res[0] = f;
    return ilc_mj_force(arg, res, iw, w, 0);
}

static void ilc_apply(const mjModel* m, mjData* d, int site, int body, int rows, const double* f) {
    mjtNum force[3] = {0.0, 0.0, 0.0}, torque[3] = {0.0, 0.0, 0.0}, point[3];
    int i;
    for (i = 0; i < rows && i < 3; ++i) force[i] = f[i];
    for (i = 0; i < 3; ++i) point[i] = d->site_xpos[3 * site + i];
    mj_applyFT(m, d, force, torque, point, body, d->qfrc_applied);
}

/* Ticks of one stretch; returns 0, or 1 (a state not finite), 2 (a warning), 3 (an error),
   4 (the update refused its inputs), with *done the ticks recorded. */
int ilc_mujoco_run(const mjModel* m, mjData* d, void* lean, void* full, int regression,
                   double* z, const double* U,
                   const double* P, const double* E, const double* bias, const double* origin,
                   long long N, int step_last, int substeps, int site, int body, int force_adr,
                   int mode, const int* warnings, int n_warnings, double* record,
                   double* samples, long long* done) {
    enum { n = ILC_N, mt = ILC_M, nu = 2 + 2 * ILC_M, nz_full = ILC_NZ_FULL };
    enum { nrec = ILC_NREC, ncrec = ILC_NCREC, nsample = ILC_NSAMPLE, tau_at = ILC_TAU_AT };
    static casadi_int iw[ILC_IW];
    static casadi_real w[ILC_W];
    double next[nz_full], jacp[3 * n], jacr[3 * n], fk[mt], xk[mt], vk[mt], Jk[mt * n];
    double scratch[nsample + 1];
    void (*saved_error)(const char*) = mju_user_error;
    void (*saved_warning)(const char*) = mju_user_warning;
    int nz = regression ? ILC_NZ_FULL : ILC_NZ_LEAN, code = 0, i, j;
    ilc_update update = (ilc_update) (regression ? full : lean);
    long long k = 0;
    *done = 0;
    mju_user_error = ilc_on_error;
    mju_user_warning = ilc_on_warning;
    if (setjmp(ilc_escape)) {  /* *done: the ticks recorded before MuJoCo's error */
        mju_user_error = saved_error;
        mju_user_warning = saved_warning;
        return 3;
    }
    for (k = 0; k < N; ++k) {
        const double* u = U + k * nu;
        double* row = record + k * nrec;
        double *q = row, *dq = row + n, *x = row + 2 * n, *xdot = x + mt, *f = xdot + mt;
        double *fm = f + mt, *tau = fm + mt, *command = tau + n, *J = command + n;
        double *crec = J + mt * n, *depth = crec + ncrec;
        const casadi_real* arg[8];
        casadi_real* res[5];
        double ok = 0.0;
        int finite = 1;
        mj_forward(m, d);
        for (j = 0; j < n; ++j) {
            q[j] = d->qpos[j];
            dq[j] = d->qvel[j];
            finite = finite && isfinite(q[j]) && isfinite(dq[j]);
        }
        ilc_tool(m, d, site, mt, origin, jacp, jacr, x, xdot, J);
        if (mode == 1) {
            if (ilc_force(x, xdot, E, f, iw, w)) { code = 4; break; }
        } else if (mode == 2) {
            const double* R = d->site_xmat + 9 * site;
            const double* s = d->sensordata + force_adr;
            for (i = 0; i < mt; ++i) f[i] = -(R[3 * i] * s[0] + R[3 * i + 1] * s[1] + R[3 * i + 2] * s[2]);
        } else {
            for (i = 0; i < mt; ++i) f[i] = 0.0;
        }
        for (i = 0; i < mt; ++i) fm[i] = f[i] + bias[i] + u[2 + mt + i];
        *depth = 0.0;
        for (i = 0; i < d->ncon; ++i) if (-d->contact[i].dist > *depth) *depth = -d->contact[i].dist;
        if (!finite) {
            for (j = 0; j < n; ++j) tau[j] = command[j] = NAN;
            *done = k + 1;
            code = 1;
            break;
        }
        arg[0] = u; arg[1] = u + 1; arg[2] = q; arg[3] = dq; arg[4] = fm; arg[5] = u + 2;
        arg[6] = z; arg[7] = P;
        res[0] = next; res[1] = command; res[2] = crec; res[3] = &ok;
        res[4] = regression ? samples + k * nsample : scratch;
        if (update(arg, res, iw, w, 0) || ok != 1.0) { code = 4; break; }
        memcpy(z, next, sizeof(double) * nz);
        for (j = 0; j < n; ++j) tau[j] = z[tau_at + j];
        *done = k + 1;
        for (i = 0; i < n_warnings; ++i) if (d->warning[warnings[i]].number) code = 2;
        if (code) break;
        if (k == N - 1 && !step_last) break;
        for (i = 0; i < substeps; ++i) {  /* the torque held over the control period */
            for (j = 0; j < n; ++j) d->qfrc_applied[j] = tau[j];
            if (mode == 1) {
                if (i > 0) {  /* the field at this physics step's state */
                    mj_kinematics(m, d);
                    mj_comPos(m, d);
                    ilc_tool(m, d, site, mt, origin, jacp, jacr, xk, vk, Jk);
                    if (ilc_force(xk, vk, E, fk, iw, w)) { code = 4; break; }
                    ilc_apply(m, d, site, body, mt, fk);
                } else {
                    ilc_apply(m, d, site, body, mt, f);
                }
            }
            if (i == 0 && m->opt.integrator == mjINT_RK4) {  /* mj_step, less the stages done */
                mj_checkPos(m, d);
                mj_checkVel(m, d);
                mj_forwardSkip(m, d, mjSTAGE_VEL, 0);
                mj_checkAcc(m, d);
                if (mjENABLED(mjENBL_FWDINV)) mj_compareFwdInv(m, d);
                mj_RungeKutta(m, d, 4);
            } else {
                mj_step(m, d);
            }
        }
        if (code) break;
    }
    mju_user_error = saved_error;
    mju_user_warning = saved_warning;
    return code;
}
