/* Time NAME_step in a C loop (with a runtime parameter vector): median and p99 over CALLS calls after warm-up.
 *
 *   cc -O2 -DCTRL_NAME=NAME -DCTRL_PREFIX=NAME_UPPER '-DCTRL_HEADER="NAME.h"' \
 *      -I DIR bench_step.c DIR/NAME.c -lm
 *   bench_step SAMPLES_FILE CALLS [track]
 *
 * With `track`: NAME_track with every set-point velocity at 0.05 (m/s, rad/s) instead.
 *
 * SAMPLES_FILE: whitespace-separated doubles, per sample q[NQ] dq[NQ] xd[NXD] dt state[NSTATE],
 * preceded by the sample count. Calls cycle through the samples (the state is reset from
 * the sample before each call, so every call does the same work as in a real loop).
 * Each call is timed alone with CLOCK_MONOTONIC; the timer's own cost (~20-30 ns) is
 * measured and reported, not subtracted.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include CTRL_HEADER

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define FN(x) CAT(CTRL_NAME, x)
#define MAC(x) CAT(CTRL_PREFIX, x)
#define NQ MAC(_NQ)
#define NXD MAC(_NXD)
#define NS MAC(_NSTATE)
#define NSAMPLE (2 * NQ + NXD + 1 + NS)

static double now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec * 1e9 + ts.tv_nsec;
}

static int cmp(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

int main(int argc, char **argv) {
  FILE *f;
  long n, k, calls, warm;
  double *samples, *times, tau[NQ], state[NS], diag[MAC(_NDIAG)], params[MAC(_NPARAMS)], sink = 0, t0, t1, timer = 0;
  double xd_dot[MAC(_NXDDOT)];
  int bad = 0, track = argc == 4 && strcmp(argv[3], "track") == 0;
  if (argc != 3 && !track) {
    fprintf(stderr, "usage: %s SAMPLES_FILE CALLS [track]\n", argv[0]);
    return 2;
  }
  for (k = 0; k < MAC(_NXDDOT); ++k) xd_dot[k] = 0.05;
  f = fopen(argv[1], "r");
  if (!f || fscanf(f, "%ld", &n) != 1 || n <= 0) return 2;
  samples = malloc(sizeof(double) * n * NSAMPLE);
  for (k = 0; k < n * NSAMPLE; ++k)
    if (fscanf(f, "%lf", &samples[k]) != 1) return 2;
  fclose(f);
  FN(_default_params)(params); /* a runtime parameter vector: checked and read every call */
  calls = atol(argv[2]);
  warm = calls / 10 + 1;
  times = malloc(sizeof(double) * calls);
  for (k = 0; k < 1000; ++k) { t0 = now_ns(); t1 = now_ns(); timer += t1 - t0; }
  for (k = -warm; k < calls; ++k) {
    const double *s = samples + (((k % n) + n) % n) * NSAMPLE;
    memcpy(state, s + 2 * NQ + NXD + 1, sizeof(double) * NS);
    t0 = now_ns();
    if (track)
      bad |= FN(_track)(s, s + NQ, s + 2 * NQ, xd_dot, s[2 * NQ + NXD], params, state, tau, diag);
    else
      bad |= FN(_step)(s, s + NQ, s + 2 * NQ, s[2 * NQ + NXD], params, state, tau, diag);
    t1 = now_ns();
    sink += tau[0];
    if (k >= 0) times[k] = (t1 - t0) * 1e-3;
  }
  qsort(times, calls, sizeof(double), cmp);
  printf("calls %ld\nmedian_us %.4f\np99_us %.4f\nmin_us %.4f\ntimer_overhead_us %.4f\nstatus_or %d\nsink %g\n",
         calls, times[calls / 2], times[(long)(calls * 0.99)], times[0], timer / 1000 * 1e-3, bad, sink);
  free(samples);
  free(times);
  return 0;
}
