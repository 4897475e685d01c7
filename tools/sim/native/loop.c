/* The closed loop of tankctl.tools.sim.loop in C: one generated controller call and
 * `substeps` mj_step per control sample, the torque held (qfrc_applied), every sample
 * logged into arrays the caller owns. The same calls on the same values as the Python loop,
 * so the same run bit for bit; only the interpreter between them is gone.
 *
 * The controller is any generated NAME_step, passed as a function pointer: this file does
 * not depend on a spec and is compiled once per MuJoCo version.
 */
#include <math.h>
#include <string.h>

#include <mujoco/mujoco.h>

typedef int (*tankctl_step_fn)(const double *q, const double *dq, const double *xd, double dt,
                               const double *params, double *state, double *tau, double *diag);

static int diverged(const mjModel *m, const mjData *d) {
  int i;
  for (i = 0; i < mjNWARNING; ++i)
    if (d->warning[i].number > 0) return 1; /* MuJoCo reset the state, or is about to */
  for (i = 0; i < m->nq; ++i)
    if (!isfinite(d->qpos[i])) return 1;
  return 0;
}

/* Samples k0 .. k1-1 of a run of N samples (arrays are N rows, row-major).
 * In: xd (N x nxd), params (N x nparams, or NULL: the spec's values), state (nstate, the
 * state given to sample k0; updated). Out, row k: q, dq (what the controller saw), states
 * (the state given to step k), tau, diag (NaN on an error status), status, failed.
 * Returns k1, or the sample k after whose plant step the simulation diverged (row k written). */
int tankctl_closed_loop(const mjModel *m, mjData *d, tankctl_step_fn step, int warn_singular,
                        int n, int nxd, int nparams, int nstate, int ndiag, int k0, int k1, int substeps,
                        double dt, const double *xd, const double *params, double *state, double *q, double *dq,
                        double *states, double *tau, double *diag, int *status, unsigned char *failed) {
  int k, i, s;
  for (k = k0; k < k1; ++k) {
    double *qk = q + (size_t)k * n, *dqk = dq + (size_t)k * n, *tk = tau + (size_t)k * n;
    double *dg = diag + (size_t)k * ndiag;
    memcpy(qk, d->qpos, sizeof(double) * n);
    memcpy(dqk, d->qvel, sizeof(double) * n);
    memcpy(states + (size_t)k * nstate, state, sizeof(double) * nstate);
    status[k] = step(qk, dqk, xd + (size_t)k * nxd, dt, params ? params + (size_t)k * nparams : 0, state, tk, dg);
    failed[k] = status[k] != 0 && status[k] != warn_singular;
    if (failed[k]) /* the step wrote its fallback torque and left the state as it was */
      for (i = 0; i < ndiag; ++i) dg[i] = NAN;
    for (i = 0; i < m->nv; ++i) d->qfrc_applied[i] = i < n ? tk[i] : 0.0;
    for (s = 0; s < substeps; ++s) mj_step(m, d);
    if (diverged(m, d)) return k;
  }
  return k1;
}
