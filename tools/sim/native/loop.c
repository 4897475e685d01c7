/* The closed loop of tankctl.tools.sim.loop in C: one generated controller call and
 * `substeps` mj_step per control sample, the torque held (qfrc_applied), every sample
 * logged into arrays the caller owns. The same calls on the same values as the Python loop,
 * so the same run bit for bit; only the interpreter between them is gone.
 *
 * The controller is any generated NAME_track, passed as a function pointer: this file does
 * not depend on a spec and is compiled once per MuJoCo version.
 */
#include <math.h>
#include <string.h>

#include <mujoco/mujoco.h>

typedef int (*tankctl_track_fn)(const double *q, const double *dq, const double *xd, const double *xd_dot,
                                double dt, const double *params, double *state, double *tau, double *diag);

static int diverged(const mjModel *m, const mjData *d) {
  int i;
  for (i = 0; i < mjNWARNING; ++i)
    if (d->warning[i].number > 0) return 1; /* MuJoCo reset the state, or is about to */
  for (i = 0; i < m->nq; ++i)
    if (!isfinite(d->qpos[i])) return 1;
  return 0;
}

/* Samples k0 .. k1-1 of a run of N samples (arrays are N rows, row-major).
 * In: xd (N x nxd), xd_dot (N x nxd_dot, or NULL: set-points at rest), params (N x nparams,
 * or NULL: the spec's values), state (nstate, the
 * state given to sample k0; updated). Out, row k: q, dq (what the controller saw), states
 * (the state given to step k), tau, diag (NaN on an error status), status, failed.
 * Returns k1, or the sample k after whose plant step the simulation diverged (row k written). */
int tankctl_closed_loop(const mjModel *m, mjData *d, tankctl_track_fn step, int warn_singular,
                        int n, int nxd, int nxd_dot, int nparams, int nstate, int ndiag, int k0, int k1, int substeps,
                        double dt, const double *xd, const double *xd_dot, const double *params, double *state,
                        double *q, double *dq,
                        double *states, double *tau, double *diag, int *status, unsigned char *failed) {
  int k, i, s;
  for (k = k0; k < k1; ++k) {
    double *qk = q + (size_t)k * n, *dqk = dq + (size_t)k * n, *tk = tau + (size_t)k * n;
    double *dg = diag + (size_t)k * ndiag;
    memcpy(qk, d->qpos, sizeof(double) * n);
    memcpy(dqk, d->qvel, sizeof(double) * n);
    memcpy(states + (size_t)k * nstate, state, sizeof(double) * nstate);
    status[k] = step(qk, dqk, xd + (size_t)k * nxd, xd_dot ? xd_dot + (size_t)k * nxd_dot : 0, dt,
                     params ? params + (size_t)k * nparams : 0, state, tk, dg);
    failed[k] = status[k] != 0 && status[k] != warn_singular;
    if (failed[k]) /* the step wrote its fallback torque and left the state as it was */
      for (i = 0; i < ndiag; ++i) dg[i] = NAN;
    for (i = 0; i < m->nv; ++i) d->qfrc_applied[i] = i < n ? tk[i] : 0.0;
    for (s = 0; s < substeps; ++s) mj_step(m, d);
    if (diverged(m, d)) return k;
  }
  return k1;
}


/* ------------------------------------------------------------------ a plant that is not the model
 * tankctl.tools.sim.plant.loop in C: per sample the sensor (noise terms drawn by the caller
 * in the Python loop's order, quantisation, delay), the controller, the actuator (rate then
 * torque limit) and MuJoCo's RK4 done by hand so that the work of every force is seen at
 * every stage (the Python PlantStepper's arithmetic, in its order). nq = nv is required.
 */

#define NWORKS 6 /* applied, external, coulomb, damping, limit, other */

typedef struct {
  const int *dof, *qadr;                           /* (n,) MuJoCo dof / qpos index of each joint */
  const double *noise_q, *noise_dq;                /* (N, n) noise terms or NULL */
  const double *quant_q, *quant_dq;                /* (n,) steps or NULL */
  const double *torque_limit;                      /* (n,) or NULL */
  double rate_step;                                /* max |tau_k - tau_k-1| per sample; < 0: off */
  int delay;                                       /* samples */
} tankctl_plant;

/* J^T of the constraint rows of one kind: the generalised force they apply. A simulator's
 * helper, not the controller: it may allocate (the rows' count changes from stage to stage). */
static void constraint_force(const mjModel *m, const mjData *d, int kind, double *out) {
  int i, any = 0;
  double *vec;
  for (i = 0; i < d->nefc; ++i) any |= d->efc_type[i] == kind;
  if (!any) {
    for (i = 0; i < m->nv; ++i) out[i] = 0.0;
    return;
  }
  vec = (double *)mju_malloc(sizeof(double) * d->nefc);
  for (i = 0; i < d->nefc; ++i) vec[i] = d->efc_type[i] == kind ? d->efc_force[i] : 0.0;
  mj_mulJacTVec(m, d, out, vec);
  mju_free(vec);
}

static double dot(const double *a, const double *b, int n) {
  double s = 0.0;
  int i;
  for (i = 0; i < n; ++i) s += a[i] * b[i];
  return s;
}

/* The six powers [W] at the current stage (no external torque here: its power is 0). */
static void powers(const mjModel *m, const mjData *d, double *fric, double *lim, double *other, double *P) {
  int i, nv = m->nv;
  const double *v = d->qvel;
  constraint_force(m, d, mjCNSTR_FRICTION_DOF, fric);
  constraint_force(m, d, mjCNSTR_LIMIT_JOINT, lim);
  for (i = 0; i < nv; ++i)
    other[i] = d->qfrc_passive[i] - d->qfrc_damper[i] + d->qfrc_constraint[i] - fric[i] - lim[i];
  P[0] = dot(d->qfrc_applied, v, nv) - 0.0;
  P[1] = 0.0;
  P[2] = dot(fric, v, nv);
  P[3] = dot(d->qfrc_damper, v, nv);
  P[4] = dot(lim, v, nv);
  P[5] = dot(other, v, nv);
}

static int limit_active(const mjData *d) {
  int i;
  for (i = 0; i < d->nefc; ++i)
    if (d->efc_type[i] == mjCNSTR_LIMIT_JOINT) return 1;
  return 0;
}

static double plant_energy(const mjModel *m, mjData *d) {
  mj_energyPos(m, d);
  mj_energyVel(m, d);
  return d->energy[0] + d->energy[1];
}

/* Samples k0..k1-1. scratch: 13 nv doubles. history: (delay + 1) x 2n doubles, the ring of
 * measurements, kept across the caller's chunks. Arrays with a row per sample as in
 * tankctl_closed_loop; works (N, 6), energy (N + 1) with energy[0] set by the caller. Returns k1, or the sample after whose step the plant
 * diverged (|dq| > unstable_dq, non-finite, or a MuJoCo warning). */
int tankctl_plant_loop(const mjModel *m, mjData *d, tankctl_track_fn step, int warn_singular, const tankctl_plant *p,
                       int n, int nxd, int nxd_dot, int nstate, int ndiag, int k0, int k1, double dt,
                       double unstable_dq, const double *xd, const double *xd_dot, double *state, double *q, double *dq, double *states, double *tau,
                       double *diag, int *status, unsigned char *failed, double *q_plant, double *dq_plant,
                       double *tau_applied, unsigned char *rate_hit, unsigned char *limit_hit, double *works,
                       double *work_clip, double *energy, unsigned char *lim_active, double *history,
                       double *scratch, int scratch_size) {
  static const double C[3] = {0.5, 0.5, 1.0};
  static const double B[4] = {1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0};
  int nv = m->nv, k, i, j, s, ring = p->delay + 1;
  double h = m->opt.timestep;
  double *q0 = scratch, *v0 = q0 + nv, *V = v0 + nv, *A = V + 4 * nv, *fric = A + 4 * nv, *lim = fric + nv,
         *other = lim + nv;
  double P[4][NWORKS];
  if (scratch_size < 13 * nv || m->nq != nv) return -1;
  for (k = k0; k < k1; ++k) {
    double *qk = q + (size_t)k * n, *dqk = dq + (size_t)k * n, *tk = tau + (size_t)k * n;
    double *qp = q_plant + (size_t)k * n, *dqp = dq_plant + (size_t)k * n, *ta = tau_applied + (size_t)k * n;
    double *dg = diag + (size_t)k * ndiag, *meas = history + (size_t)(k % ring) * 2 * n, *seen;
    double dmax = 0.0, *dx, *dv;
    for (i = 0; i < n; ++i) qp[i] = d->qpos[p->qadr[i]], dqp[i] = d->qvel[p->dof[i]];
    /* the sensor */
    for (i = 0; i < n; ++i) {
      double qi = qp[i], dqi = dqp[i];
      if (p->noise_q) qi = qi + p->noise_q[(size_t)k * n + i];
      if (p->noise_dq) dqi = dqi + p->noise_dq[(size_t)k * n + i];
      if (p->quant_q && p->quant_q[i] > 0) qi = nearbyint(qi / p->quant_q[i]) * p->quant_q[i];
      if (p->quant_dq && p->quant_dq[i] > 0) dqi = nearbyint(dqi / p->quant_dq[i]) * p->quant_dq[i];
      meas[i] = qi, meas[n + i] = dqi;
    }
    seen = history + (size_t)((k >= p->delay ? k - p->delay : 0) % ring) * 2 * n;
    memcpy(qk, seen, sizeof(double) * n);
    memcpy(dqk, seen + n, sizeof(double) * n);
    /* the controller */
    memcpy(states + (size_t)k * nstate, state, sizeof(double) * nstate);
    status[k] = step(qk, dqk, xd + (size_t)k * nxd, xd_dot ? xd_dot + (size_t)k * nxd_dot : 0, dt, 0, state, tk, dg);
    failed[k] = status[k] != 0 && status[k] != warn_singular;
    if (failed[k])
      for (i = 0; i < ndiag; ++i) dg[i] = NAN;
    /* the actuator */
    rate_hit[k] = limit_hit[k] = 0;
    for (i = 0; i < n; ++i) {
      double t = tk[i];
      if (p->rate_step >= 0.0 && k > 0) {
        double prev = tau_applied[(size_t)(k - 1) * n + i];
        double lo = prev - p->rate_step, hi = prev + p->rate_step;
        t = t < lo ? lo : (t > hi ? hi : t);
        rate_hit[k] |= t != tk[i];
      }
      if (p->torque_limit) {
        double c = t < -p->torque_limit[i] ? -p->torque_limit[i] : (t > p->torque_limit[i] ? p->torque_limit[i] : t);
        limit_hit[k] |= c != t;
        t = c;
      }
      ta[i] = t;
    }
    /* the plant: MuJoCo's RK4 by hand, the powers at each stage */
    for (i = 0; i < nv; ++i) d->qfrc_applied[i] = 0.0;
    for (i = 0; i < n; ++i) d->qfrc_applied[p->dof[i]] += ta[i];
    mj_forward(m, d);
    memcpy(q0, d->qpos, sizeof(double) * nv);
    memcpy(v0, d->qvel, sizeof(double) * nv);
    memcpy(V, v0, sizeof(double) * nv);
    memcpy(A, d->qacc, sizeof(double) * nv);
    powers(m, d, fric, lim, other, P[0]);
    lim_active[k] = (unsigned char)limit_active(d);
    for (s = 0; s < 3; ++s) {
      double hc = h * C[s];
      for (i = 0; i < nv; ++i) {
        d->qvel[i] = v0[i] + hc * A[s * nv + i];
        d->qpos[i] = q0[i] + hc * V[s * nv + i];
      }
      mj_forward(m, d);
      memcpy(V + (s + 1) * nv, d->qvel, sizeof(double) * nv);
      memcpy(A + (s + 1) * nv, d->qacc, sizeof(double) * nv);
      powers(m, d, fric, lim, other, P[s + 1]);
      lim_active[k] |= (unsigned char)limit_active(d);
    }
    dx = fric, dv = lim; /* reuse: fric and lim are free after the last stage */
    for (i = 0; i < nv; ++i) {
      double x = 0.0, v = 0.0;
      for (s = 0; s < 4; ++s) v = v + B[s] * A[s * nv + i], x = x + B[s] * V[s * nv + i];
      dx[i] = x, dv[i] = v;
    }
    for (i = 0; i < nv; ++i) {
      d->qpos[i] = q0[i] + h * dx[i];
      d->qvel[i] = v0[i] + h * dv[i];
    }
    d->time += h;
    mj_forward(m, d);
    for (j = 0; j < NWORKS; ++j) {
      double w = 0.0;
      for (s = 0; s < 4; ++s) w = w + B[s] * P[s][j];
      works[(size_t)k * NWORKS + j] = h * w;
    }
    {
      double w = 0.0;
      for (i = 0; i < n; ++i) w += (ta[i] - tk[i]) * (d->qpos[p->qadr[i]] - qp[i]);
      work_clip[k] = w;
    }
    energy[k + 1] = plant_energy(m, d);
    for (i = 0; i < n; ++i) {
      double a = fabs(d->qvel[p->dof[i]]);
      if (!isfinite(d->qvel[p->dof[i]])) a = INFINITY;
      dmax = a > dmax ? a : dmax;
    }
    for (i = 0; i < mjNWARNING; ++i)
      if (d->warning[i].number > 0) dmax = INFINITY;
    if (!(dmax <= unstable_dq)) return k;
  }
  return k1;
}
