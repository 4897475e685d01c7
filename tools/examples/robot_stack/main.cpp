// A 1 kHz torque loop around a generated tankctl controller, the way a robot stack runs it.
//
// StandInRobot takes the place of the real interface (libfranka's RobotState and torque
// command, or ros2_control's state/command interfaces): it reports a small prescribed
// motion and records the torques it is sent. Everything the loop needs is allocated
// before it starts; inside the loop there is no allocation, no locking and no I/O.
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <thread>

#include "panda_paper.h"  // has its own extern "C" guard

namespace {

constexpr int kNq = PANDA_PAPER_NQ;
using Joints = std::array<double, kNq>;

class StandInRobot {
 public:
  explicit StandInRobot(const Joints& q0) : q0_(q0) {}

  // Joint positions [rad] and velocities [rad/s] at time t [s].
  void read(double t, Joints& q, Joints& dq) const {
    const double w = 2.0 * M_PI * 0.5;
    for (int i = 0; i < kNq; ++i) {
      q[i] = q0_[i] + 0.02 * std::sin(w * t);
      dq[i] = 0.02 * w * std::cos(w * t);
    }
  }

  // Commanded joint torques [Nm].
  void write(const Joints& tau) {
    for (int i = 0; i < kNq; ++i) max_abs_tau_ = std::fmax(max_abs_tau_, std::fabs(tau[i]));
  }

  double max_abs_tau() const { return max_abs_tau_; }

 private:
  Joints q0_;
  double max_abs_tau_ = 0.0;
};

}  // namespace

int main(int argc, char** argv) {
  const long ticks = argc > 1 ? std::atol(argv[1]) : 2000;
  const double dt = 1e-3;  // [s]
  const auto period = std::chrono::microseconds(1000);

  // ---- set-up (may allocate; not real-time) ------------------------------------
  const Joints q0 = {0.0, 0.0, 0.0, -M_PI / 2, 0.0, M_PI / 2, M_PI / 4};
  StandInRobot robot(q0);
  std::array<double, PANDA_PAPER_NSTATE> state{};
  std::array<double, PANDA_PAPER_NXD> xd{};
  std::array<double, PANDA_PAPER_NDIAG> diag{};
  std::array<double, PANDA_PAPER_NPARAMS> params{};
  panda_paper_default_params(params.data());  // the spec's gains; edit between steps to tune
  Joints q{}, dq{}, tau{};
  if (panda_paper_init(q0.data(), state.data()) != PANDA_PAPER_OK ||
      panda_paper_task_values(q0.data(), xd.data()) != PANDA_PAPER_OK) {
    std::fprintf(stderr, "controller initialisation failed\n");
    return 1;
  }
  xd[PANDA_PAPER_XD_X2] += 0.01;  // ask for 1 cm up on task x2
  params[PANDA_PAPER_PARAM_RATE_LIMIT_X2] = 0.05;  // ... reached at <= 5 cm/s (set-point shaping)
  if (panda_paper_check_params(params.data()) != 0) return 1;

  // ---- the real-time loop ----------------------------------------------------------
  long warnings = 0, errors = 0, overruns = 0;
  std::chrono::nanoseconds worst_step{0};
  auto next = std::chrono::steady_clock::now();
  for (long k = 0; k < ticks; ++k) {
    robot.read(k * dt, q, dq);
    const auto t0 = std::chrono::steady_clock::now();
    const int status = panda_paper_step(q.data(), dq.data(), xd.data(), dt, params.data(), state.data(),
                                        tau.data(), diag.data());
    const auto t1 = std::chrono::steady_clock::now();
    if (status == PANDA_PAPER_WARN_SINGULAR) {
      ++warnings;  // hierarchy ceded near a singularity; tau is valid
    } else if (status != PANDA_PAPER_OK) {
      ++errors;  // tau holds the fallback (gravity compensation); state untouched
    }
    robot.write(tau);
    if (t1 - t0 > worst_step) worst_step = t1 - t0;
    next += period;
    if (std::chrono::steady_clock::now() > next) ++overruns;
    std::this_thread::sleep_until(next);
  }

  // ---- after the loop: report -----------------------------------------------------
  std::printf("ticks %ld\nerrors %ld\nwarnings %ld\noverruns %ld\n", ticks, errors, warnings, overruns);
  std::printf("worst_step_us %.2f\nmax_abs_tau %.3f\ntank_energy %.6f\nstorage %.6f\n",
              worst_step.count() * 1e-3, robot.max_abs_tau(), state[PANDA_PAPER_STATE_TANK_ENERGY],
              diag[PANDA_PAPER_DIAG_STORAGE]);
  return errors ? 1 : 0;
}
