/* A 1 kHz-style control loop on a generated tankctl controller, in plain C.
 *
 * Build against any generated controller NAME (see tests/test_codegen.py):
 *   cc -O2 -DCTRL_NAME=NAME -DCTRL_PREFIX=NAME_UPPER '-DCTRL_HEADER="NAME.h"' \
 *      -I generated/NAME control_loop.c generated/NAME/NAME.c -lm
 * Usage: control_loop Q0_1 ... Q0_n STEPS
 *
 * The joint trajectory is prescribed (q = q0 + 0.1 sin(2 pi 0.5 t) per joint), so the
 * output is a deterministic function of the controller alone: the test replays the same
 * sequence through the Python runtime and compares. Prints the final tau, state, and
 * the number of non-OK statuses.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include CTRL_HEADER

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define FN(x) CAT(CTRL_NAME, x)
#define MAC(x) CAT(CTRL_PREFIX, x)

int main(int argc, char **argv) {
  double q0[MAC(_NQ)], q[MAC(_NQ)], dq[MAC(_NQ)], tau[MAC(_NQ)];
  double xd[MAC(_NXD)], state[MAC(_NSTATE)], diag[MAC(_NDIAG)];
  const double dt = 1e-3, pi = 3.14159265358979323846;
  int i, k, steps, failures = 0, warnings = 0, status;
  if (argc != MAC(_NQ) + 2) {
    fprintf(stderr, "usage: %s Q0[%d] STEPS\n", argv[0], MAC(_NQ));
    return 2;
  }
  for (i = 0; i < MAC(_NQ); ++i) q0[i] = atof(argv[1 + i]);
  steps = atoi(argv[1 + MAC(_NQ)]);

  status = FN(_init)(q0, state);
  if (status != MAC(_OK)) {
    fprintf(stderr, "init: %s\n", FN(_status_string)(status));
    return 1;
  }
  status = FN(_task_values)(q0, xd); /* hold the start pose ... */
  if (status != MAC(_OK)) return 1;
  xd[0] += 0.02;                     /* ... then ask for a small step of the first task */

  for (k = 0; k < steps; ++k) {
    const double t = k * dt, s = sin(2 * pi * 0.5 * t), c = cos(2 * pi * 0.5 * t);
    for (i = 0; i < MAC(_NQ); ++i) {
      q[i] = q0[i] + 0.1 * s;
      dq[i] = 0.1 * 2 * pi * 0.5 * c;
    }
    status = FN(_step)(q, dq, xd, dt, 0, state, tau, diag); /* params NULL: the spec's values */
    if (status == MAC(_WARN_SINGULAR)) ++warnings; /* outputs valid: the hierarchy is ceded */
    else if (status != MAC(_OK)) ++failures;      /* tau is the fallback g(q), state untouched */
  }
  printf("tau");
  for (i = 0; i < MAC(_NQ); ++i) printf(" %.17g", tau[i]);
  printf("\nstate");
  for (i = 0; i < MAC(_NSTATE); ++i) printf(" %.17g", state[i]);
  printf("\nstorage %.17g\nfailures %d\nwarnings %d\n", diag[MAC(_DIAG_STORAGE)], failures, warnings);
  return failures ? 1 : 0;
}
