// tankctl peer: the same control step as the generated controller, hand-written in C++ on
// Pinocchio's numeric (double) algorithms and Eigen. It is the comparison point of the
// performance benchmark, so it is written to be fast: fixed-size Eigen objects for the
// usual robot sizes (n = 2, 6, 7; any other n uses preallocated dynamic ones), everything
// allocated once at setup, one Cholesky factor of M, and a closed form of the
// decoupling term tau_mu that needs no explicit projector, J_bar or dJ_bar/dt.
// Like the generated step it takes the runtime parameter vector (control-step.md,
// "Runtime parameters": gains, bounds, betas, shaping, tank bounds, options), checks it
// and reads it every call, shapes the set-points and pays stiffness changes through the
// tank by the tangent step, per task (releases first, raises in priority order); the layout
// is rebuilt here from the config, not shared. With limits, the clipping's work is paid by
// the sample's dissipation, the tank, then by softening the springs (lowest priority first),
// and a command whose work nothing can pay is fitted into the box; with settled samples the
// settlement is covered by the sample's dissipation first and its excess paid the same way.
//
//   peer check MODEL CONFIG SAMPLES OUT     one step per sample: tau, state_next, diag
//   peer bench MODEL CONFIG SAMPLES CALLS   median / p99 of single-step wall times
//
// MODEL: pinocchio::Model text serialization (Python: model.saveToString()).
// CONFIG: the task config written by tools/bench/peer/build.py (peer_config).
// SAMPLES: the sample count and P (0, or the size of the parameter vector), then per
//   sample q[n] dq[n] xd[nxd] dt params[P] state[nstate] (P = 0: the step gets NULL, the
//   spec's values from CONFIG). OUT: one line per sample, status tau[n] state_next[nstate]
//   diag[ndiag] (status as the generated C's: 0, 6 near-singular, or an error with the
//   fallback torque, the state unchanged and diag zero), then a line "allocations K"
//   (heap allocations seen inside the step calls; must be 0).
// Bench timing follows tools/bench/bench_step.c: the state is reset from the sample before
// each call, each call is timed alone with CLOCK_MONOTONIC, warm-up = calls/10 + 1.
//
// ---------------------------------------------------------------------------------------
// The maths (tools/docs/control-step.md fixes the law; this is an exact rewriting of it).
// Stack the task Jacobians into the square J (n x n, sum m_i = n) and their time variations
// into dJ. With Phi = J M^-1 J^T and its Cholesky factor R (Phi = R R^T), write the block
// LDL^T of Phi over the task blocks as Phi = L D L^T: L = R Delta^-1, D = Delta Delta^T,
// Delta = the block diagonal of R. The basis J_bar_i = J_i N_i^T (the null-space
// projected Jacobian) is exactly J_bar = L^-1 J, with Lambda = D^-1 (Gram-Schmidt of the
// task rows in the M^-1 metric). Then, exactly:
//   kappa = Delta R^-1 xdot                       (xdot = J dq; w = xdot - kappa)
//   sum_i N_i J_i^T F_i = J_bar^T F = J^T R^-T Delta^T F
//   dJ_bar/dt = L^-1 (dJ - dL J_bar), and with dPhi = H + H^T,
//     H = (dJ - J M^-1 C) M^-1 J^T (from dM/dt = C + C^T),
//   L^-1 dL follows from the strictly block-lower part of L^-1 dPhi L^-T. Substituting
//   into mu = Lambda (J_bar M^-1 C - dJ_bar/dt) J_bar^-1 gives, with Ht = R^-1 H R^-T
//   and E = the strictly block-upper part of Ht,
//     mu - blkdiag(mu) = Delta^-T (E^T - E) Delta^-1    (skew, as it must be)
//     tau_mu = J_bar^T (mu - blkdiag mu) v = J^T R^-T (E^T - E) R^-1 xdot.
// So one step is: Pinocchio (crba in the WORLD convention for M and, from its Ag, g;
// computeCoriolisMatrix for C and, on the way, the world joint Jacobians and their time
// variation; getFrameJacobian / getFrameJacobianTimeVariation in LOCAL_WORLD_ALIGNED per
// distinct task frame), the Cholesky factors of M and Phi with their triangular inverses,
// five n x n products and vectors. dJ_bar/dt is never formed: its contribution is all in
// E. The Cholesky pivots of Phi are the scalar LDL^T pivots that define the conditioning
// rho of the singularity valve (control-step.md, "Near singularities"). Checked against
// the generated controller (tests/test_peer.py) and so against the numpy reference,
// which propagates dJ_bar/dt explicitly: ~1e-14 relative.
// ---------------------------------------------------------------------------------------

#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/serialization.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <fstream>
#include <iostream>
#include <memory>
#include <new>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

// The sampled limit of the decoupling torque tau_mu (control-step.md, "Near singularities").
static constexpr double C_MU = 0.2;

// ------------------------------------------------------------------ allocation counter
// Linked with -Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc (Eigen's heap path from this
// translation unit) and a replaced operator new (every C++ allocation in the process).
// Counting is on only inside step calls; it costs nothing unless something allocates.
static bool g_count_allocs = false;
static long g_allocs = 0;
extern "C" {
void * __real_malloc(size_t);
void * __real_calloc(size_t, size_t);
void * __real_realloc(void *, size_t);
void * __wrap_malloc(size_t n)
{
  if (g_count_allocs)
    ++g_allocs;
  return __real_malloc(n);
}
void * __wrap_calloc(size_t a, size_t b)
{
  if (g_count_allocs)
    ++g_allocs;
  return __real_calloc(a, b);
}
void * __wrap_realloc(void * p, size_t n)
{
  if (g_count_allocs)
    ++g_allocs;
  return __real_realloc(p, n);
}
}
void * operator new(std::size_t n)
{
  if (g_count_allocs)
    ++g_allocs;
  void * p = std::malloc(n ? n : 1);
  if (!p)
    throw std::bad_alloc();
  return p;
}
void * operator new[](std::size_t n)
{
  return ::operator new(n);
}
void * operator new(std::size_t n, std::align_val_t al)
{
  if (g_count_allocs)
    ++g_allocs;
  const std::size_t a = static_cast<std::size_t>(al);
  void * p = std::aligned_alloc(a, (n + a - 1) / a * a);
  if (!p)
    throw std::bad_alloc();
  return p;
}
void * operator new[](std::size_t n, std::align_val_t al)
{
  return ::operator new(n, al);
}
void operator delete(void * p, std::align_val_t) noexcept
{
  std::free(p);
}
void operator delete[](void * p, std::align_val_t) noexcept
{
  std::free(p);
}
void operator delete(void * p, std::size_t, std::align_val_t) noexcept
{
  std::free(p);
}
void operator delete[](void * p, std::size_t, std::align_val_t) noexcept
{
  std::free(p);
}
void operator delete(void * p) noexcept
{
  std::free(p);
}
void operator delete[](void * p) noexcept
{
  std::free(p);
}
void operator delete(void * p, std::size_t) noexcept
{
  std::free(p);
}
void operator delete[](void * p, std::size_t) noexcept
{
  std::free(p);
}

namespace
{
  using pinocchio::Data;
  using pinocchio::Model;

  enum Method
  {
    CLASSICAL,
    PREVIOUS,
    PROPOSED
  };
  enum TaskType
  {
    POSITION,
    ORIENTATION,
    JOINT
  };

  const double kNoBound = 1e300;  // the command box's "no bound" (above every multiplier that occurs)
  const int kMaxJoints = 64;  // stack scratch of the command fit (checked at setup)

  typedef Eigen::Matrix3d Mat3;
  typedef Eigen::Vector3d Vec3;
  typedef Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor, 3, 3> SmallMat;

  // ---------------------------------------------------------------- configuration

  struct TaskConfig
  {
    TaskType type = POSITION;
    int frame = -1;  // Pinocchio frame id (position, orientation)
    int joint_v = -1;  // index in q / v (joint)
    int m = 0;  // task dimension
    SmallMat A;  // position: (m, 3) axes rows in the world frame
    SmallMat K, D;  // (m, m)
    bool saturated = false;
    double Fbar = 0.0;
    double beta = 0.0;
    double kp = 0.0;  // previous method drift gain [1/s]
    bool has_kp = false;
    double rate_limit = 0.0, time_constant = 0.0;  // set-point shaping (0: off)
    // derived layout offsets
    int row = 0;  // first row in the stacked J
    int xd_off = 0, xd_size = 0;
    int state_off = -1, state_size = 0;  // previous: x_hat slot
    int slot = -1;  // index of the frame slot (unique frames)
    // offsets in the parameter vector (-1: not in the layout) and its K entries
    int p_K = -1, p_D = -1, p_sat = -1, p_kp = -1, p_beta = -1, p_rate = -1, p_tc = -1, nK = 0;
    int s_K = -1, s_sat = -1;  // state offsets of K_used and saturation_used (tank laws)
  };

  // A task spring's runtime values: K in the parameter layout (orientation k; saturated:
  // the diagonal; else row-major m x m) and the saturation bound (unsaturated: unused).
  struct Spring
  {
    double K[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
    double Fbar = 0.0;
  };

  struct Config
  {
    Method method = PROPOSED;
    int nv = 0;
    double E0 = 0, E_min = 0, E_max = 0, delta_alpha = 0;
    bool has_tank = false;
    bool settle = false;  // settled samples (control-step.md): state/diag tails below
    double reserve = 0.5;  // settled: the settlements may draw the tank down to (1 - reserve) E_min
    bool rate_yields = true;  // rate_policy yield: braking past the rate bound where nothing in it fits
    int settle_off = -1;  // state offset of settle_ready, settle_base, settle_dissipation, tau_prev, xd_prev
    double eps = 1e-3;  // singular_threshold of the singularity valve
    double sample_time = 0.0;  // [s] the spec's: the fit's braking damper is capped for max(dt, it)
    bool has_damping_limit = false;
    double damping_limit = 0.0;  // bound on dt |X_ii D_i|_F (the sampled-damping limit)
    // limits (control-step.md, "Limits"): empty vectors = that limit off
    std::vector<double> torque_max, torque_rate;  // [Nm], [Nm/s] per joint
    std::vector<double> bar_lo, bar_hi, bar_margin, bar_k, bar_d;  // barrier per joint
    bool limits = false;
    int tau_command_off = -1;  // state offset of tau_command (rate limit)
    int settle_diag = -1, limits_diag = -1;  // diag offsets of the settle and limits entries
    std::vector<TaskConfig> tasks;
    std::vector<int> frames;  // unique frame ids of the tasks (TaskConfig::slot indexes it)
    int nxd = 0, nstate = 0, ndiag = 0;
    // Runtime parameters (control-step.md, "Runtime parameters"): the step reads every gain
    // and option from a vector in the generated C's params layout (built here from the
    // config, independently; build.py checks its size); NULL = `defaults`, the spec's values
    // from the config. The state keeps the springs in use (tank-paid laws) and the shaped
    // set-points; diag reports them. The limits' values stay the config's (spec constants).
    int p_E_min = -1, p_E_max = -1, p_delta_alpha = -1, p_eps = -1, p_dlim = -1, nparams = 0;
    std::vector<double> defaults;
    int setpoint_off = -1, nerr = 0;
  };

  class Tokens
  {
  public:
    explicit Tokens(const std::string & text)
    {
      std::istringstream in(text);
      std::string line;
      while (std::getline(in, line))
      {
        const std::size_t hash = line.find('#');
        if (hash != std::string::npos)
          line.resize(hash);
        std::istringstream ls(line);
        std::string tok;
        while (ls >> tok)
          toks_.push_back(tok);
      }
    }
    bool done() const
    {
      return pos_ >= toks_.size();
    }
    std::string next(const char * what)
    {
      if (done())
        throw std::runtime_error(std::string("config: unexpected end, expected ") + what);
      return toks_[pos_++];
    }
    double number(const char * what)
    {
      const std::string t = next(what);
      char * end = nullptr;
      const double v = std::strtod(t.c_str(), &end);
      if (end == t.c_str() || *end != '\0')
        throw std::runtime_error(std::string("config: expected a number for ") + what + ", got '" + t + "'");
      return v;
    }
    int integer(const char * what)
    {
      const double v = number(what);
      if (v != std::floor(v))
        throw std::runtime_error(std::string("config: expected an integer for ") + what);
      return static_cast<int>(v);
    }

  private:
    std::vector<std::string> toks_;
    std::size_t pos_ = 0;
  };

  std::string read_file(const std::string & path)
  {
    std::ifstream in(path.c_str(), std::ios::binary);
    if (!in)
      throw std::runtime_error("cannot read " + path);
    std::ostringstream ss;
    ss << in.rdbuf();
    return ss.str();
  }

  void read_matrix(Tokens & tk, SmallMat & out, int rows, int cols, const char * what)
  {
    out.resize(rows, cols);
    for (int i = 0; i < rows; ++i)
      for (int j = 0; j < cols; ++j)
        out(i, j) = tk.number(what);
  }

  // Config format (whitespace separated, '#' comments):
  //   tankctl-peer-config 1
  //   method proposed|classical|previous
  //   nv N
  //   tank E0 E_min E_max delta_alpha          (proposed, previous)
  //   singular_threshold EPS                   (default 1e-3)
  //   damping_limit C|none                     (default none)
  //   sample_time DT                           [s] (default 0: the call's dt alone)
  //   settle 0|1                               (default 0; proposed, previous)
  //   torque_limit (nv values)                 (optional: |tau| bound [Nm])
  //   torque_rate (nv values)                  (optional: |dtau|/dt bound [Nm/s])
  //   barrier lower(nv) upper(nv) margin(nv) stiffness(nv) damping(nv)  (optional; inf: none)
  //   tasks R
  //   task position|orientation|joint          then keys, in any order after dim:
  //     dim m | frame ID | joint_v IDX | axes (m*3) | K (m*m) | D (m*m)
  //     saturation F|none | beta B | kp KP|none | rate_limit R | time_constant T
  //   end
  //   nparams P                                (optional: checked against the layout built here)
  Config parse_config(const std::string & text, const Model & model)
  {
    Tokens tk(text);
    Config cfg;
    int nparams_given = -1;
    if (tk.next("header") != "tankctl-peer-config" || tk.integer("version") != 1)
      throw std::runtime_error("config: expected header 'tankctl-peer-config 1'");
    int ntasks = -1;
    while (!tk.done())
    {
      const std::string key = tk.next("key");
      if (key == "method")
      {
        const std::string m = tk.next("method");
        if (m == "classical")
          cfg.method = CLASSICAL;
        else if (m == "previous")
          cfg.method = PREVIOUS;
        else if (m == "proposed")
          cfg.method = PROPOSED;
        else
          throw std::runtime_error("config: unknown method " + m);
      }
      else if (key == "nv")
        cfg.nv = tk.integer("nv");
      else if (key == "tank")
      {
        cfg.E0 = tk.number("E0");
        cfg.E_min = tk.number("E_min");
        cfg.E_max = tk.number("E_max");
        cfg.delta_alpha = tk.number("delta_alpha");
        cfg.has_tank = true;
      }
      else if (key == "tasks")
        ntasks = tk.integer("tasks");
      else if (key == "nparams")
        nparams_given = tk.integer("nparams");
      else if (key == "sample_time")
        cfg.sample_time = tk.number("sample_time");
      else if (key == "damping_limit")
      {
        const std::string v = tk.next("damping_limit");
        cfg.has_damping_limit = v != "none";
        if (cfg.has_damping_limit)
        {
          cfg.damping_limit = std::stod(v);
          if (!(cfg.damping_limit > 0.0 && cfg.damping_limit < 2.0))
            throw std::runtime_error("config: damping_limit must be in (0, 2) or none");
        }
      }
      else if (key == "settle")
        cfg.settle = tk.integer("settle") != 0;
      else if (key == "reserve")
        cfg.reserve = tk.number("reserve");
      else if (key == "rate_policy")
      {
        const std::string v = tk.next("rate_policy");
        if (v != "yield" && v != "absolute")
          throw std::runtime_error("config: rate_policy must be yield or absolute");
        cfg.rate_yields = v == "yield";
      }
      else if (key == "torque_limit" || key == "torque_rate" || key == "barrier")
      {
        if (cfg.nv <= 0)
          throw std::runtime_error("config: 'nv' must come before " + key);
        std::vector<std::vector<double> *> dst;
        if (key == "torque_limit")
          dst = {&cfg.torque_max};
        else if (key == "torque_rate")
          dst = {&cfg.torque_rate};
        else
          dst = {&cfg.bar_lo, &cfg.bar_hi, &cfg.bar_margin, &cfg.bar_k, &cfg.bar_d};
        for (std::vector<double> * v : dst)
        {
          v->resize(cfg.nv);
          for (int j = 0; j < cfg.nv; ++j)
            (*v)[j] = tk.number(key.c_str());
        }
        cfg.limits = true;
      }
      else if (key == "singular_threshold")
      {
        cfg.eps = tk.number("singular_threshold");
        if (!(cfg.eps > 0.0 && cfg.eps < 0.5))
          throw std::runtime_error("config: singular_threshold must be in (0, 0.5)");
      }
      else if (key == "task")
      {
        TaskConfig t;
        const std::string type = tk.next("task type");
        if (type == "position")
          t.type = POSITION;
        else if (type == "orientation")
          t.type = ORIENTATION;
        else if (type == "joint")
          t.type = JOINT;
        else
          throw std::runtime_error("config: unknown task type " + type);
        bool hasK = false, hasD = false;
        for (;;)
        {
          const std::string k = tk.next("task key or 'end'");
          if (k == "end")
            break;
          if (k == "dim")
            t.m = tk.integer("dim");
          else if (k == "frame")
            t.frame = tk.integer("frame");
          else if (k == "joint_v")
            t.joint_v = tk.integer("joint_v");
          else if (k == "saturation")
          {
            const std::string s = tk.next("saturation");
            if (s == "none")
              t.saturated = false;
            else
            {
              t.saturated = true;
              t.Fbar = std::strtod(s.c_str(), nullptr);
              if (!(t.Fbar > 0))
                throw std::runtime_error("config: saturation must be > 0 or none");
            }
          }
          else if (k == "beta")
            t.beta = tk.number("beta");
          else if (k == "rate_limit")
            t.rate_limit = tk.number("rate_limit");
          else if (k == "time_constant")
            t.time_constant = tk.number("time_constant");
          else if (k == "kp")
          {
            const std::string s = tk.next("kp");
            t.has_kp = s != "none";
            t.kp = t.has_kp ? std::strtod(s.c_str(), nullptr) : 0.0;
          }
          else if (t.m <= 0)
            throw std::runtime_error("config: 'dim' must come before " + k);
          else if (k == "axes")
            read_matrix(tk, t.A, t.m, 3, "axes");
          else if (k == "K")
          {
            read_matrix(tk, t.K, t.m, t.m, "K");
            hasK = true;
          }
          else if (k == "D")
          {
            read_matrix(tk, t.D, t.m, t.m, "D");
            hasD = true;
          }
          else
            throw std::runtime_error("config: unknown task key " + k);
        }
        if (!hasK || !hasD)
          throw std::runtime_error("config: a task needs K and D");
        if (t.type == POSITION && (t.A.rows() != t.m || t.m < 1 || t.m > 3))
          throw std::runtime_error("config: a position task needs dim 1..3 and axes");
        if (t.type == ORIENTATION && t.m != 3)
          throw std::runtime_error("config: an orientation task has dim 3");
        if (t.type == JOINT && t.m != 1)
          throw std::runtime_error("config: a joint task has dim 1");
        if (t.type != JOINT && (t.frame < 0 || t.frame >= static_cast<int>(model.nframes)))
          throw std::runtime_error("config: frame id out of range");
        if (t.type == JOINT && (t.joint_v < 0 || t.joint_v >= model.nv))
          throw std::runtime_error("config: joint_v out of range");
        cfg.tasks.push_back(t);
      }
      else
        throw std::runtime_error("config: unknown key " + key);
    }
    if (ntasks != static_cast<int>(cfg.tasks.size()))
      throw std::runtime_error("config: 'tasks' count does not match the task blocks");
    if (cfg.nv != model.nv)
      throw std::runtime_error("config: nv does not match the model");
    if (cfg.method != CLASSICAL && !cfg.has_tank)
      throw std::runtime_error("config: this method needs a tank line");

    // layouts (gen/spec/model.py)
    int row = 0, xd = 0, st = 1;
    for (std::size_t i = 0; i < cfg.tasks.size(); ++i)
    {
      TaskConfig & t = cfg.tasks[i];
      t.row = row;
      row += t.m;
      t.xd_off = xd;
      t.xd_size = t.type == ORIENTATION ? 9 : t.m;
      xd += t.xd_size;
      if (cfg.method == PREVIOUS && i > 0)
      {
        if (!t.has_kp)
          throw std::runtime_error("config: the previous method needs kp for tasks 2..r");
        t.state_off = st;
        t.state_size = t.type == ORIENTATION ? 9 : t.m;
        st += t.state_size;
      }
      if (t.type != JOINT)
      {
        auto it = std::find(cfg.frames.begin(), cfg.frames.end(), t.frame);
        t.slot = static_cast<int>(it - cfg.frames.begin());
        if (it == cfg.frames.end())
          cfg.frames.push_back(t.frame);
      }
    }
    if (row != model.nv)
      throw std::runtime_error("config: task dimensions must sum to nv");
    if (cfg.settle && cfg.method == CLASSICAL)
      throw std::runtime_error("config: settle needs a tank (proposed, previous)");
    // the parameter vector (gen/spec/model.py, params_layout) and its defaults
    std::vector<double> & dp = cfg.defaults;
    for (std::size_t i = 0; i < cfg.tasks.size(); ++i)
    {
      TaskConfig & t = cfg.tasks[i];
      t.nK = t.type == ORIENTATION ? 1 : (t.saturated ? t.m : t.m * t.m);
      t.p_K = static_cast<int>(dp.size());
      for (int j = 0; j < t.nK; ++j)
        dp.push_back(t.type == ORIENTATION ? t.K(0, 0) : (t.saturated ? t.K(j, j) : t.K(j / t.m, j % t.m)));
      t.p_D = static_cast<int>(dp.size());
      for (int j = 0; j < t.m * t.m; ++j)
        dp.push_back(t.D(j / t.m, j % t.m));
      if (t.saturated)
      {
        t.p_sat = static_cast<int>(dp.size());
        dp.push_back(t.Fbar);
      }
      if (cfg.method == PREVIOUS && i > 0)
      {
        t.p_kp = static_cast<int>(dp.size());
        dp.push_back(t.kp);
      }
      if (cfg.method != CLASSICAL)
      {
        t.p_beta = static_cast<int>(dp.size());
        dp.push_back(t.beta);
      }
      t.p_rate = static_cast<int>(dp.size());
      dp.push_back(t.rate_limit);
      t.p_tc = static_cast<int>(dp.size());
      dp.push_back(t.time_constant);
    }
    if (cfg.method != CLASSICAL)
    {
      cfg.p_E_min = static_cast<int>(dp.size());
      dp.push_back(cfg.E_min);
      cfg.p_E_max = cfg.p_E_min + 1;
      dp.push_back(cfg.E_max);
      cfg.p_delta_alpha = cfg.p_E_min + 2;
      dp.push_back(cfg.delta_alpha);
    }
    cfg.p_eps = static_cast<int>(dp.size());
    dp.push_back(cfg.eps);
    cfg.p_dlim = cfg.p_eps + 1;
    dp.push_back(cfg.has_damping_limit ? cfg.damping_limit : 0.0);
    cfg.nparams = static_cast<int>(dp.size());
    if (nparams_given >= 0 && nparams_given != cfg.nparams)
      throw std::runtime_error("config: nparams " + std::to_string(nparams_given) + " does not match the layout ("
                               + std::to_string(cfg.nparams) + ")");
    if (cfg.method != CLASSICAL)  // K_used (parameter layout) and saturation_used per task
      for (TaskConfig & t : cfg.tasks)
      {
        t.s_K = st;
        st += t.nK;
        if (t.saturated)
          t.s_sat = st++;
      }
    cfg.setpoint_off = st;
    st += xd;
    cfg.nxd = xd;
    cfg.nstate = st;
    cfg.ndiag = 9 + 2 * static_cast<int>(cfg.tasks.size());  // head, V_i, damping scales
    for (const TaskConfig & t : cfg.tasks)
      cfg.nerr += t.type == ORIENTATION ? 1 : t.m;
    // errors, stiffness, blend, set-points, command_power and its dampers' share (0: the peer
    // regulates, xd_dot = 0)
    cfg.ndiag += cfg.nerr + static_cast<int>(cfg.tasks.size()) + 1 + xd + 2;
    if (cfg.settle)
    {
      cfg.settle_off = st;
      cfg.nstate += 3 + model.nv + xd;  // settle_ready, settle_base, settle_dissipation, tau_prev, xd_prev
      cfg.settle_diag = cfg.ndiag;
      cfg.ndiag += 3;
    }
    if (!cfg.torque_rate.empty())
    {
      cfg.tau_command_off = cfg.nstate;
      cfg.nstate += model.nv;
    }
    if (cfg.limits)
    {
      cfg.limits_diag = cfg.ndiag;
      cfg.ndiag += 7;
    }
    return cfg;
  }

  // ---------------------------------------------------------------- small helpers

  inline Vec3 vex_of(const Mat3 & S)
  {
    return Vec3(
      0.5 * (S(2, 1) - S(1, 2)), 0.5 * (S(0, 2) - S(2, 0)), 0.5 * (S(1, 0) - S(0, 1)));
  }

  inline Mat3 row_major3(const double * p)
  {
    Mat3 R;
    R << p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8];
    return R;
  }

  inline void store_row_major3(const Mat3 & R, double * p)
  {
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        p[3 * i + j] = R(i, j);
  }

  inline Mat3 skew3(const Vec3 & w)
  {
    Mat3 S;
    S << 0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0;
    return S;
  }

  inline Mat3 so3_exp(const Vec3 & phi)
  {
    const double theta = phi.norm();
    double a = 1.0, b = 0.5;
    if (theta != 0.0)
    {
      const double s = std::sin(0.5 * theta);
      a = std::sin(theta) / theta;
      b = 2.0 * s * s / (theta * theta);
    }
    const Mat3 P = skew3(phi);
    return Mat3::Identity() + a * P + b * (P * P);
  }

  // The geometry of a spring point against its set-point, computed once per step and
  // shared by every spring evaluated there (the stiffness change's candidates, the law).
  struct Geom
  {
    double e[3] = {0, 0, 0};  // position / joint: y - y_d
    Vec3 u = Vec3::Zero();  // orientation: vex of R_y R_d^T (= sin(theta) axis)
    double nu = 0.0, c = 1.0, theta = 0.0;  // |u|, cos(theta), theta
    double vers = 0.0;  // 1 - cos(theta), without cancellation for small theta
  };

  inline Geom geometry(const TaskConfig & t, const double * y, const Mat3 * yR, const double * yd)
  {
    Geom g;
    if (t.type == ORIENTATION)
    {
      const Mat3 Re = *yR * row_major3(yd).transpose();
      g.u = vex_of(Re);
      // sums in the generated C's order (the stiffness change takes differences of potentials)
      g.c = 0.5 * (Re(0, 0) + Re(1, 1) + Re(2, 2) - 1.0);
      g.nu = std::sqrt(g.u[0] * g.u[0] + g.u[1] * g.u[1] + g.u[2] * g.u[2]);
      g.theta = std::atan2(g.nu, g.c);
      // 1 - c = sin^2 / (1 + c): exactly 0 at R_y = R_d (1 - c would leave rounding, a
      // potential the tank would have to pay for before any stiffness raise)
      g.vers = g.c >= 0.0 ? g.nu * g.nu / (1.0 + g.c) : 1.0 - g.c;
    }
    else
      for (int j = 0; j < t.m; ++j)
        g.e[j] = y[j] - yd[j];
    return g;
  }

  // Saturated orientation: sin(theta*) = min(F/k, 1), theta*, cos(theta*) (no cos: theta* <= pi/2).
  inline void orientation_knee(double k, double F, double * th_s, double * c_s)
  {
    const double ratio = std::min(F / k, 1.0);
    *th_s = std::asin(ratio);
    *c_s = std::sqrt(std::max(1.0 - ratio * ratio, 0.0));
  }

  // V of the task's spring s at geometry g [J] (control-step.md, "Tasks"). The products
  // are in the generated C's order: the stiffness change budgets lower tasks with what is
  // left of the higher ones' costs, differences of potentials, so the same rounding keeps
  // the peer's blends on the generated ones where that leftover is small.
  inline double potential(const TaskConfig & t, const Spring & s, const Geom & g)
  {
    if (t.type == ORIENTATION)
    {
      const double k = s.K[0];
      if (!t.saturated || k <= s.Fbar)
        return k * g.vers;
      double th_s, c_s;
      orientation_knee(k, s.Fbar, &th_s, &c_s);
      if (g.theta <= th_s)
        return k * g.vers;
      const double base = k * (1.0 - c_s);
      if (g.theta <= M_PI - th_s)
        return base + s.Fbar * (g.theta - th_s);
      return base + s.Fbar * (M_PI - 2.0 * th_s) + k * (-c_s - g.c);
    }
    const int m = t.m;
    double V = 0.0;
    if (!t.saturated)  // 1/2 e^T (K e)
    {
      for (int i = 0; i < m; ++i)
      {
        double f = 0.0;
        for (int j = 0; j < m; ++j)
          f += s.K[i * m + j] * g.e[j];
        V += g.e[i] * f;
      }
      return 0.5 * V;
    }
    const double F = s.Fbar;
    for (int j = 0; j < m; ++j)
    {
      const double k = s.K[j], e = g.e[j];
      V += std::abs(k * e) <= F ? 0.5 * k * (e * e) : F * std::abs(e) - F * F / (2.0 * k);
    }
    return V;
  }

  // F_K of the task's spring s at geometry g (orientation: world torque).
  inline void force(const TaskConfig & t, const Spring & s, const Geom & g, double * FK)
  {
    if (t.type == ORIENTATION)
    {
      const double k = s.K[0];
      double scale = 1.0;
      if (t.saturated && k * g.nu > s.Fbar)
        scale = s.Fbar / (k * g.nu);
      for (int j = 0; j < 3; ++j)
        FK[j] = -k * g.u[j] * scale;
      return;
    }
    const int m = t.m;
    for (int i = 0; i < m; ++i)
    {
      if (t.saturated)
      {
        const double ke = s.K[i] * g.e[i];
        FK[i] = -std::min(std::max(ke, -s.Fbar), s.Fbar);
        continue;
      }
      double f = 0.0;
      for (int j = 0; j < m; ++j)
        f += s.K[i * m + j] * g.e[j];
      FK[i] = -f;
    }
  }

  // d/dl of V(y; u + l (r - u)) at l = 0, in the regime of the spring u in use
  // (control-step.md, "Stiffness in use"): the tangent of the stiffness change's cost.
  inline double potential_slope(const TaskConfig & t, const Spring & u, const Spring & r, const Geom & g)
  {
    if (!t.saturated)  // V is linear in K: V at K_r - K_u
    {
      Spring d;
      for (int j = 0; j < t.nK; ++j)
        d.K[j] = r.K[j] - u.K[j];
      return potential(t, d, g);
    }
    const double b = u.Fbar, db = r.Fbar - u.Fbar;
    if (t.type == ORIENTATION)
    {
      const double k = u.K[0], dk = r.K[0] - u.K[0];
      double th_s, c_s;
      orientation_knee(k, b, &th_s, &c_s);
      if (k <= b || g.theta <= th_s)
        return g.vers * dk;
      if (g.theta <= M_PI - th_s)
        return (1.0 - c_s) * dk + (g.theta - th_s) * db;
      return (1.0 - 2.0 * c_s - g.c) * dk + (M_PI - 2.0 * th_s) * db;
    }
    double d = 0.0;
    for (int j = 0; j < t.m; ++j)
    {
      const double k = u.K[j], dk = r.K[j] - u.K[j], e = g.e[j];
      if (std::abs(k * e) <= b)
        d += 0.5 * (e * e) * dk;
      else
        d += 0.5 * (b / k) * (b / k) * dk + (std::abs(e) - b / k) * db;
    }
    return d;
  }

  // u + l (r - u), K entries and bound.
  inline void blend_springs(const TaskConfig & t, const Spring & u, const Spring & r, double l, Spring & out)
  {
    for (int j = 0; j < t.nK; ++j)
      out.K[j] = u.K[j] + l * (r.K[j] - u.K[j]);
    out.Fbar = t.saturated ? u.Fbar + l * (r.Fbar - u.Fbar) : 0.0;
  }

  // x^T (D y), m x m.
  inline double bilinear(const SmallMat & D, const double * x, const double * y, int m)
  {
    double s = 0.0;
    for (int i = 0; i < m; ++i)
    {
      double d = 0.0;
      for (int j = 0; j < m; ++j)
        d += D(i, j) * y[j];
      s += x[i] * d;
    }
    return s;
  }

  inline double quad_form(const SmallMat & D, const double * x, int m)
  {
    double s = 0.0;
    for (int i = 0; i < m; ++i)
      for (int j = 0; j < m; ++j)
        s += x[i] * D(i, j) * x[j];
    return s;
  }

  // ---------------------------------------------------------------- the controller

  struct StepIO
  {
    bool fast_path = true;  // skip the stiffness change when it is the identity
    virtual ~StepIO()
    {
    }
    // Returns the generated C's status: 0 ok, 6 near-singular (valid outputs), or an error
    // (2 non-finite input, 3 bad dt, 4 tank below E_min, 7 bad params) with the fallback
    // torque g(q), state_next = state and diag zero. params NULL: the spec's values.
    virtual int step(
      const double * q,
      const double * dq,
      const double * xd,
      double dt,
      const double * params,
      const double * state,
      double * tau,
      double * state_next,
      double * diag) = 0;
    // the Pinocchio part of a step alone (M, C, g, frame Jacobians), for the breakdown
    virtual void robot_only(const double * q, const double * dq) = 0;
  };

  template<int N>
  struct Peer : StepIO
  {
    typedef Eigen::Matrix<double, N, N> MatN;
    typedef Eigen::Matrix<double, N, 1> VecN;

    const Model & model;
    Data data;
    const Config & cfg;
    const int n;
    // per unique frame, LOCAL_WORLD_ALIGNED, preallocated; Pinocchio writes the columns of
    // the frame's support and leaves the others at zero
    std::vector<Data::Matrix6x> J6, dJ6;
    Eigen::VectorXd qv, vv;  // Pinocchio inputs
    MatN M, C, J, dJ, LM, Li, B, G, Phi, R, Ri, T1, H, Ht;
    VecN g, dqv, xdot, a, b, kappa, F, z, tmp, xhat_rate, Mdq;
    VecN cdq, dqm, xm, km, dJdq, drifts, rstart;  // previous law: the mid-sample rates (midpoint)
    std::vector<double> damp;  // previous law: per task its damping power d_i this sample [W] (< 0: the damper does work on x_hat)
    double rho = 1.0, sigma = 1.0;  // conditioning of the hierarchy and singularity valve
    std::vector<int> blk_end;  // per row: one past the last row of its task block
    // per task scratch (x values, rates)
    std::vector<Vec3> xval;  // position / joint value (first m entries)
    std::vector<Mat3> Rval;  // orientation value
    std::vector<double> V;
    std::vector<SmallMat> Dused;  // per task: the damping in use this step (D_i or scaled)
    std::vector<double> dscale;  // per task: its factor on D_i
    std::vector<double> state_in;  // the state with the settled tank energy
    double law_P = 0.0, law_gamma = 1.0;  // this call's tank power before gamma, and gamma
    VecN tau_law;  // law + barrier, before the torque and rate limits
    double Vb = 0.0;  // barrier potential at this q [J]
    // this call's runtime parameters (the vector given, or cfg.defaults)
    const double * par = nullptr;
    double E_min = 0.0, E_max = 0.0, delta_alpha = 0.0, eps = 1e-3, dlim = 0.0;
    std::vector<Spring> sp_used, sp_req, sp_in;  // springs in use before, requested, in use now
    std::vector<Geom> geo;  // per task: the law's spring point against the shaped set-point
    std::vector<double> V_in;  // per task: V of the spring in use there (change_stiffness)
    std::vector<double> V0_in, cost1;  // per task: V of the spring in use before, cost of the full change
    std::vector<char> is_release;  // per task: the full change releases energy (or costs only rounding)
    std::vector<double> xs;  // shaped set-points (xd layout)
    // Softening (control-step.md, "Who pays the clipping"): sp_pre the springs after the
    // stiffness change, sp_in those the law uses (softened by fac where the springs paid the
    // settled sample's shortfall: soft_law), sp_out those the state keeps (softened again
    // where they paid the clipping).
    std::vector<Spring> sp_pre, sp_out;
    std::vector<double> fac, fac_out;
    bool soft_law = false, have_geo = false;
    double law_kept = 0.0;  // the law's intended dissipation [W] (damping not refilled, discarded overflow)
    double blend = 1.0;  // fraction of the requested stiffness change made this call
    double lim_kept = 0.0, lim_short = 0.0;  // the limits' change of the dissipation [W], the clip's shortfall [J]

    Peer(const Model & model_, const Config & cfg_)
    : model(model_)
    , data(model_)
    , cfg(cfg_)
    , n(model_.nv)
    {
      J6.assign(cfg.frames.size(), Data::Matrix6x::Zero(6, n));
      dJ6.assign(cfg.frames.size(), Data::Matrix6x::Zero(6, n));
      qv = Eigen::VectorXd::Zero(n);
      vv = Eigen::VectorXd::Zero(n);
      MatN * mats[] = {&M, &C, &J, &dJ, &LM, &Li, &B, &G, &Phi, &R, &Ri, &T1, &H, &Ht};
      for (MatN * p : mats)
        p->setZero(n, n);
      VecN * vecs[] = {&g, &dqv, &xdot, &a, &b, &kappa, &F, &z, &tmp, &xhat_rate, &Mdq, &tau_law, &cdq, &dqm, &xm,
                       &km, &dJdq, &drifts, &rstart};
      for (VecN * p : vecs)
        p->setZero(n);
      blk_end.assign(n, 0);
      for (const TaskConfig & t : cfg.tasks)
        for (int k = t.row; k < t.row + t.m; ++k)
          blk_end[k] = t.row + t.m;
      // joint task rows are constant: e_j^T, with zero time variation
      for (const TaskConfig & t : cfg.tasks)
        if (t.type == JOINT)
          J(t.row, t.joint_v) = 1.0;
      xval.assign(cfg.tasks.size(), Vec3::Zero());
      Rval.assign(cfg.tasks.size(), Mat3::Identity());
      V.assign(cfg.tasks.size(), 0.0);
      dscale.assign(cfg.tasks.size(), 1.0);
      for (const TaskConfig & t : cfg.tasks)
        Dused.push_back(t.D);
      state_in.assign(cfg.nstate, 0.0);  // sized here: the step must not allocate
      sp_used.assign(cfg.tasks.size(), Spring());
      sp_req.assign(cfg.tasks.size(), Spring());
      sp_in.assign(cfg.tasks.size(), Spring());
      sp_pre.assign(cfg.tasks.size(), Spring());
      sp_out.assign(cfg.tasks.size(), Spring());
      fac.assign(cfg.tasks.size(), 1.0);
      fac_out.assign(cfg.tasks.size(), 1.0);
      geo.assign(cfg.tasks.size(), Geom());
      V_in.assign(cfg.tasks.size(), 0.0);
      V0_in.assign(cfg.tasks.size(), 0.0);
      damp.assign(cfg.tasks.size(), 0.0);
      cost1.assign(cfg.tasks.size(), 0.0);
      is_release.assign(cfg.tasks.size(), 0);
      xs.assign(cfg.nxd, 0.0);
    }

    // The sampled-damping limit: r_i = dt sqrt(tr((X_ii D_i)^2)), X_ii the diagonal block
    // of Phi = J M^-1 J^T; above the limit D_i is scaled by limit / r_i.
    void limit_damping(double dt)
    {
      for (std::size_t i = 0; i < cfg.tasks.size(); ++i)
      {
        const TaskConfig & t = cfg.tasks[i];
        double f = 1.0;
        const double * D = par + t.p_D;  // row-major m x m
        if (dlim > 0.0)
        {
          double A[3][3], tr = 0.0;
          for (int j = 0; j < t.m; ++j)
            for (int l = 0; l < t.m; ++l)
            {
              double s = 0.0;
              for (int k = 0; k < t.m; ++k)
                s += Phi(t.row + j, t.row + k) * D[k * t.m + l];
              A[j][l] = s;
            }
          for (int j = 0; j < t.m; ++j)
            for (int l = 0; l < t.m; ++l)
              tr += A[j][l] * A[l][j];
          const double ratio = dt * std::sqrt(tr);
          if (ratio > dlim)
            f = dlim / ratio;
        }
        dscale[i] = f;
        for (int j = 0; j < t.m; ++j)
          for (int l = 0; l < t.m; ++l)
            Dused[i](j, l) = f * D[j * t.m + l];
      }
    }

    // M (symmetric), C, g, frame placements, J and dJ (stacked task rows), task values.
    void robot_terms(const double * q, const double * dq)
    {
      for (int i = 0; i < n; ++i)
      {
        qv[i] = q[i];
        vv[i] = dq[i];
        dqv[i] = dq[i];
      }
      // CRBA in the WORLD convention: M (upper triangle) and, as a direct outcome, the
      // centroidal momentum matrix Ag, whose linear rows give g = -Ag_lin^T a_gravity
      // (what computeAllTerms does for data.g) without a separate gravity pass.
      pinocchio::crba(model, data, qv, pinocchio::Convention::WORLD);
      M = data.M;
      M.template triangularView<Eigen::StrictlyLower>() = M.transpose();
      g.noalias() = -data.Ag.template topRows<3>().transpose() * model.gravity.linear();
      // computeCoriolisMatrix: C, and on the way oMi, ov and the world joint Jacobians
      // with their time variation (the same as computeJointJacobiansTimeVariation); it
      // overwrites data.Ag, hence after reading g.
      pinocchio::computeCoriolisMatrix(model, data, qv, vv);
      C = data.C;
      for (std::size_t s = 0; s < cfg.frames.size(); ++s)
      {
        // both also update data.oMf[frame]
        pinocchio::getFrameJacobian(
          model, data, cfg.frames[s], pinocchio::LOCAL_WORLD_ALIGNED, J6[s]);
        pinocchio::getFrameJacobianTimeVariation(
          model, data, cfg.frames[s], pinocchio::LOCAL_WORLD_ALIGNED, dJ6[s]);
      }
      for (std::size_t i = 0; i < cfg.tasks.size(); ++i)
      {
        const TaskConfig & t = cfg.tasks[i];
        if (t.type == POSITION)
        {
          const auto & oMf = data.oMf[t.frame];
          xval[i].head(t.m).noalias() = t.A * oMf.translation();
          J.middleRows(t.row, t.m).noalias() = t.A * J6[t.slot].template topRows<3>();
          dJ.middleRows(t.row, t.m).noalias() = t.A * dJ6[t.slot].template topRows<3>();
        }
        else if (t.type == ORIENTATION)
        {
          Rval[i] = data.oMf[t.frame].rotation();
          J.middleRows(t.row, 3) = J6[t.slot].template bottomRows<3>();
          dJ.middleRows(t.row, 3) = dJ6[t.slot].template bottomRows<3>();
        }
        else
          xval[i][0] = q[t.joint_v];
      }
    }

    // Conditioning and hierarchy. Phi = J M^-1 J^T = R R^T; rho = min_j R_jj^2 / Phi_jj
    // (the scalar LDL^T pivots relative to the diagonal; a failed Cholesky means a pivot
    // <= 0: rho = 0). If sigma > 0: a = R^-1 xdot, kappa = Delta a and b = (E^T - E) a,
    // so that tau_mu = J^T R^-T b.
    int dim() const
    {
      return N == Eigen::Dynamic ? n : N;
    }

    // Cholesky A = L L^T (lower, in place of L's lower triangle). Returns the smallest
    // pivot ratio d_j / A_jj (the scalar LDL^T pivots d_j = L_jj^2), or 0 if a pivot is
    // <= 0 or NaN (then L is unusable).
    double cholesky(const MatN & A, MatN & L) const
    {
      const int nn = dim();
      double ratio = 1.0;
      for (int j = 0; j < nn; ++j)
      {
        double d = A(j, j);
        for (int k = 0; k < j; ++k)
          d -= L(j, k) * L(j, k);
        if (!(d > 0.0))
          return 0.0;
        ratio = std::min(ratio, d / std::max(A(j, j), 1e-300));
        const double s = std::sqrt(d), inv = 1.0 / s;
        L(j, j) = s;
        for (int i = j + 1; i < nn; ++i)
        {
          double v = A(i, j);
          for (int k = 0; k < j; ++k)
            v -= L(i, k) * L(j, k);
          L(i, j) = v * inv;
        }
      }
      return ratio;
    }

    // X = L^-1 for lower-triangular L (X lower, zero above the diagonal).
    void lower_inverse(const MatN & L, MatN & X) const
    {
      const int nn = dim();
      X.setZero();
      for (int j = 0; j < nn; ++j)
      {
        X(j, j) = 1.0 / L(j, j);
        for (int i = j + 1; i < nn; ++i)
        {
          double s = 0.0;
          for (int k = j; k < i; ++k)
            s += L(i, k) * X(k, j);
          X(i, j) = -s / L(i, i);
        }
      }
    }

    // Triangular factors are inverted explicitly (n^3/6 each): for n <= 7 fixed-size
    // products beat Eigen's triangular solves with matrix right-hand sides (measured
    // 0.87 vs 1.09 us for this function on the Panda).
    void hierarchy(double dt)
    {
      xdot.noalias() = J * dqv;
      cholesky(M, LM);  // M is SPD
      lower_inverse(LM, Li);
      B.noalias() = Li * J.transpose();  // L_M^-1 J^T
      Phi.noalias() = B.transpose() * B;  // J M^-1 J^T
      rho = cholesky(Phi, R);
      sigma = rho >= 2 * eps ? 1.0 : rho > eps ? 0.5 * (1.0 - std::cos(M_PI * (rho - eps) / eps)) : 0.0;
      if (sigma == 0.0)
        return;
      lower_inverse(R, Ri);
      G.noalias() = Li.transpose() * B;  // M^-1 J^T
      T1.noalias() = G.transpose() * C;  // J M^-1 C
      T1 = dJ - T1;
      H.noalias() = T1 * G;  // (dJ - J M^-1 C) M^-1 J^T
      T1.noalias() = Ri * H;
      Ht.noalias() = T1 * Ri.transpose();  // R^-1 H R^-T
      a.noalias() = Ri * xdot;
      for (const TaskConfig & t : cfg.tasks)  // kappa = Delta a (block diagonal of R)
        for (int k = t.row; k < t.row + t.m; ++k)
        {
          double s = 0.0;
          for (int l = t.row; l <= k; ++l)
            s += R(k, l) * a[l];
          kappa[k] = s;
        }
      b.setZero();
      for (int k = 0; k < n; ++k)  // strictly block-upper entries (k, l)
        for (int l = blk_end[k]; l < n; ++l)
        {
          const double h = Ht(k, l);
          b[k] -= h * a[l];
          b[l] += h * a[k];
        }
      // tau_mu as every law applies it (control-step.md, "Near singularities"): dt ||tau_mu||_{M^-1}
      // <= C_MU ||dq||_M, where ||tau_mu||_{M^-1} = |b| (tau_mu = J^T R^-T b, J M^-1 J^T = R R^T)
      const double need = dt * dt * b.squaredNorm(), allowed = C_MU * C_MU * 2.0 * kinetic();
      if (need > allowed)
        b *= std::sqrt(allowed / need);
    }

    // z = R^-T (sb b + s Delta^T F) + (1 - s) F, so that tau = g + J^T z is
    //   g + sb tau_mu + sum_i [J_i^T F_i + s (N_i - I) J_i^T F_i].
    void set_z(double sb, double s)
    {
      for (const TaskConfig & t : cfg.tasks)
        for (int l = t.row; l < t.row + t.m; ++l)
        {
          double acc = 0.0;
          for (int k = l; k < t.row + t.m; ++k)
            acc += R(k, l) * F[k];
          tmp[l] = sb * b[l] + s * acc;
        }
      z.noalias() = Ri.transpose() * tmp;
      if (s != 1.0)
        z += (1.0 - s) * F;
    }

    // The branch's predicted mid-sample velocity dq_m = dq + dt/2 M^-1 (tau - g - C dq), with
    // tau - g = J^T z (z of the branch: tau_mu and the projected task forces): xm = J dq_m and
    // km = kappa at dq_m (Delta R^-1 J dq_m, as in hierarchy()).
    void midpoint(double dt)
    {
      tmp.noalias() = J.transpose() * z;
      cdq.noalias() = C * dqv;
      tmp -= cdq;
      cdq.noalias() = Li * tmp;  // M^-1 = L_M^-T L_M^-1
      dqm.noalias() = Li.transpose() * cdq;
      dqm *= 0.5 * dt;
      dqm += dqv;
      xm.noalias() = J * dqm;
      cdq.noalias() = Ri * xm;
      for (const TaskConfig & t : cfg.tasks)
        for (int k = t.row; k < t.row + t.m; ++k)
        {
          double s = 0.0;
          for (int l = t.row; l <= k; ++l)
            s += R(k, l) * cdq[l];
          km[k] = s;
        }
    }

    double kinetic()
    {
      Mdq.noalias() = M * dqv;  // into preallocated storage (a temporary allocates for dynamic n)
      return 0.5 * dqv.dot(Mdq);
    }

    // Elastic force and potential of task i's spring sp at point y (x values or x_hat),
    // into FK[0..m) and V[i]; *err_out (if given) receives the error entries of y.
    void spring(std::size_t i, const Spring & sp, const double * yvec, const Mat3 * yR, const double * xd,
                double * FK, double ** err_out)
    {
      const TaskConfig & t = cfg.tasks[i];
      const Geom g = geometry(t, yvec, yR, xd + t.xd_off);
      V[i] = potential(t, sp, g);
      force(t, sp, g, FK);
      if (err_out)
      {
        if (t.type == ORIENTATION)
          *(*err_out)++ = g.theta;
        else
          for (int j = 0; j < t.m; ++j)
            *(*err_out)++ = g.e[j];
      }
    }

    // F_K and V at the true x; F = F_K - D xdot; errors to diag. Returns sum V. With
    // `changed` (proposed law: the stiffness change's points are the true x), the geometry
    // and V of the springs in use come from change_stiffness. Springs softened before the
    // law (soft_law): F_K and V of the spring before, scaled by its factor (V(l k, l F) = l V).
    double springs_at_x(const double * xd, double * err_out, bool changed = false)
    {
      double Vsum = 0.0;
      for (std::size_t i = 0; i < cfg.tasks.size(); ++i)
      {
        const TaskConfig & t = cfg.tasks[i];
        const Spring & sp = soft_law ? sp_pre[i] : sp_in[i];
        double FK[3];
        if (changed)
        {
          const Geom & g = geo[i];
          V[i] = V_in[i];
          force(t, sp, g, FK);
          if (t.type == ORIENTATION)
            *err_out++ = g.theta;
          else
            for (int j = 0; j < t.m; ++j)
              *err_out++ = g.e[j];
        }
        else
          spring(i, sp, xval[i].data(), &Rval[i], xd, FK, &err_out);
        if (soft_law)
          scale_spring(i, FK);
        for (int j = 0; j < t.m; ++j)
        {
          double d = 0.0;
          for (int l = 0; l < t.m; ++l)
            d += Dused[i](j, l) * xdot[t.row + l];
          F[t.row + j] = FK[j] - d;
        }
        Vsum += V[i];
      }
      return Vsum;
    }

    // F_K and V[i] of task i's spring before softening, scaled to the softened one.
    void scale_spring(std::size_t i, double * FK)
    {
      for (int j = 0; j < cfg.tasks[i].m; ++j)
        FK[j] *= fac[i];
      V[i] *= fac[i];
    }

    double valve(double E) const
    {
      if (E <= E_min)
        return 0.0;
      if (E < E_min + delta_alpha)
        return 0.5 * (1.0 - std::cos(M_PI * (E - E_min) / delta_alpha));
      return 1.0;
    }

    // The tank laws' factor on tau_mu: 1 for E >= E_min, 0 for E <= E_min - delta_alpha, a
    // cosine blend between (only settled samples reach the reserve below E_min).
    double reserve_fade(double E) const
    {
      if (E >= E_min)
        return 1.0;
      if (E <= E_min - delta_alpha)
        return 0.0;
      return 0.5 * (1.0 - std::cos(M_PI * (E - E_min + delta_alpha) / delta_alpha));
    }

    void finish_tau(double * tau)
    {
      tmp.noalias() = J.transpose() * z;
      for (int i = 0; i < n; ++i)
        tau[i] = g[i] + tmp[i];
    }

    void head(double * diag, double T, double Vsum, double E, double alpha, double gamma,
              double power) const
    {
      diag[0] = T + Vsum + E;
      diag[1] = T;
      diag[2] = Vsum;
      diag[3] = E;
      diag[4] = alpha;
      diag[5] = gamma;
      diag[6] = power;
      diag[7] = rho;
      diag[8] = sigma;
    }

    void robot_only(const double * q, const double * dq) override
    {
      robot_terms(q, dq);
    }

    static bool finite_all(const double * v, int k)
    {
      for (int i = 0; i < k; ++i)
        if (!std::isfinite(v[i]))
          return false;
      return true;
    }

    // Row-major m x m (m <= 3): finite, symmetric to rounding, positive LDL^T pivots.
    static bool spd(const double * a, int m)
    {
      double L[9], d[3];
      for (int i = 0; i < m * m; ++i)
        if (!std::isfinite(a[i]))
          return false;
      for (int i = 0; i < m; ++i)
        for (int j = 0; j < i; ++j)
          if (std::abs(a[i * m + j] - a[j * m + i]) > 1e-12 * (std::abs(a[i * m + j]) + std::abs(a[j * m + i])))
            return false;
      for (int j = 0; j < m; ++j)
      {
        double s = a[j * m + j];
        for (int k = 0; k < j; ++k)
          s -= L[j * m + k] * L[j * m + k] * d[k];
        if (!(s > 0.0))
          return false;
        d[j] = s;
        for (int i = j + 1; i < m; ++i)
        {
          double v = a[i * m + j];
          for (int k = 0; k < j; ++k)
            v -= L[i * m + k] * L[j * m + k] * d[k];
          L[i * m + j] = v / s;
        }
      }
      return true;
    }

    // The check of the parameter vector (rules of NAME_check_params, c-api.md).
    bool params_ok(const double * p) const
    {
      auto positive = [](double v) { return v > 0.0 && std::isfinite(v); };
      auto nonneg = [](double v) { return v >= 0.0 && std::isfinite(v); };
      for (const TaskConfig & t : cfg.tasks)
      {
        if (t.nK == t.m * t.m && t.m > 1)
        {
          if (!spd(p + t.p_K, t.m))
            return false;
        }
        else
          for (int j = 0; j < t.nK; ++j)
            if (!positive(p[t.p_K + j]))
              return false;
        if (!spd(p + t.p_D, t.m))
          return false;
        if (t.p_sat >= 0 && !positive(p[t.p_sat]))
          return false;
        if (t.p_kp >= 0 && !nonneg(p[t.p_kp]))
          return false;
        if (t.p_beta >= 0 && !(p[t.p_beta] >= 0.0 && p[t.p_beta] <= 1.0))
          return false;
        if (!nonneg(p[t.p_rate]) || !nonneg(p[t.p_tc]))
          return false;
      }
      if (cfg.p_E_min >= 0 && (!positive(p[cfg.p_E_min]) || !(p[cfg.p_E_max] > p[cfg.p_E_min] && std::isfinite(p[cfg.p_E_max]))
                               || !nonneg(p[cfg.p_delta_alpha])))
        return false;
      const double e = p[cfg.p_eps], c = p[cfg.p_dlim];
      return e > 0.0 && e < 0.5 && (c == 0.0 || (c > 0.0 && c < 2.0));
    }

    // Set-point shaping (control-step.md, "Set-point shaping"): xs from the state's
    // setpoint slots toward xd, first-order filter then rate limit (orientation: geodesic).
    void shape_setpoints(const double * xd, double dt, const double * state)
    {
      for (const TaskConfig & t : cfg.tasks)
      {
        const double * prev = state + cfg.setpoint_off + t.xd_off;
        const double * want = xd + t.xd_off;
        double * out = xs.data() + t.xd_off;
        const double rate = par[t.p_rate], tc = par[t.p_tc];
        if (rate <= 0.0 && tc <= 0.0)
        {
          for (int k = 0; k < t.xd_size; ++k)
            out[k] = want[k];
          continue;
        }
        const double a = tc > 0.0 ? dt / (tc + dt) : 1.0;
        double step[3];
        Mat3 Rs;
        if (t.type == ORIENTATION)
        {
          Rs = row_major3(prev);
          const Mat3 Re = row_major3(want) * Rs.transpose();
          const Vec3 u = vex_of(Re);
          const double sn = u.norm(), th = std::atan2(sn, 0.5 * (Re.trace() - 1.0));
          const double f = sn > 0.0 ? th / sn : 1.0;  // log(R_d R_s^T) = theta axis
          for (int j = 0; j < 3; ++j)
            step[j] = a * (f * u[j]);
        }
        else
          for (int j = 0; j < t.m; ++j)
            step[j] = a * (want[j] - prev[j]);
        double size = 0.0;
        for (int j = 0; j < t.m; ++j)
          size += step[j] * step[j];
        size = std::sqrt(size);
        const double lim = rate * dt;
        if (rate > 0.0 && size > lim)
        {
          const double f = lim / size;
          for (int j = 0; j < t.m; ++j)
            step[j] *= f;
        }
        if (t.type == ORIENTATION)
          store_row_major3(so3_exp(Vec3(step[0], step[1], step[2])) * Rs, out);
        else
          for (int j = 0; j < t.m; ++j)
            out[j] = prev[j] + step[j];
      }
    }

    // The requested springs (params) and those in use at the previous call (state K_used_*,
    // saturation_used_*; classical: the requested ones, applied directly).
    void load_springs(const double * state)
    {
      for (std::size_t i = 0; i < cfg.tasks.size(); ++i)
      {
        const TaskConfig & t = cfg.tasks[i];
        Spring & r = sp_req[i];
        Spring & u = sp_used[i];
        for (int j = 0; j < t.nK; ++j)
        {
          r.K[j] = par[t.p_K + j];
          u.K[j] = t.s_K >= 0 ? state[t.s_K + j] : r.K[j];
        }
        r.Fbar = t.saturated ? par[t.p_sat] : 0.0;
        u.Fbar = t.saturated ? (t.s_sat >= 0 ? state[t.s_sat] : r.Fbar) : 0.0;
        sp_in[i] = r;
      }
    }

    // The law's spring points against the shaped set-points (x_i; previous: x_hat_i for
    // i >= 2), into geo: shared by the stiffness change, the softening and the law.
    void law_geometry(const double * state)
    {
      for (std::size_t i = 0; i < cfg.tasks.size(); ++i)
      {
        const TaskConfig & t = cfg.tasks[i];
        if (cfg.method == PREVIOUS && i > 0)
        {
          const double * xh = state + t.state_off;
          const Mat3 Rh = t.type == ORIENTATION ? row_major3(xh) : Mat3::Identity();
          geo[i] = geometry(t, xh, &Rh, xs.data() + t.xd_off);
        }
        else
          geo[i] = geometry(t, xval[i].data(), &Rval[i], xs.data() + t.xd_off);
      }
    }

    // Stiffness change paid through the tank (control-step.md, "Stiffness in use"), per
    // task along its own blend l_i toward the requested spring, at the law's spring points
    // (geo). Releases first: a task with cost_i(1) <= 0 changes fully, whatever the tank
    // holds, and its release joins the budget; then the raises in priority order, each from
    // what is left: l_i = 1 if cost_i(1) fits, else one tangent step avail / cost_i'(0) (the
    // potential is concave in the blend, so the tangent never underestimates the cost).
    // Sets sp_in, V_in and blend = min_i l_i; returns the tank energy after paying or
    // storing the sum of the costs.
    double change_stiffness(double E)
    {
      const std::size_t r = cfg.tasks.size();
      double released = 0.0;
      for (std::size_t i = 0; i < r; ++i)  // cost_i(1), and the releases' budget
      {
        const TaskConfig & t = cfg.tasks[i];
        V0_in[i] = potential(t, sp_used[i], geo[i]);
        const double Vr = potential(t, sp_req[i], geo[i]);
        cost1[i] = Vr - V0_in[i];
        // a cost at rounding level (1e-12 of the potentials) counts as a release
        is_release[i] = cost1[i] <= 1e-12 * (std::fabs(Vr) + std::fabs(V0_in[i]));
        if (is_release[i])
          released += cost1[i];
      }
      double avail = std::max(E - E_min, 0.0) - released;
      double paid = 0.0;
      blend = 1.0;
      for (std::size_t i = 0; i < r; ++i)
      {
        const TaskConfig & t = cfg.tasks[i];
        const bool release = is_release[i];
        double l = 1.0;
        if (!release && cost1[i] > avail)
        {
          const double slope = potential_slope(t, sp_used[i], sp_req[i], geo[i]);
          if (slope > avail)  // else cost(1) <= cost'(0) <= avail: only rounding gets here
            l = std::max(avail, 0.0) / slope;
        }
        blend_springs(t, sp_used[i], sp_req[i], l, sp_in[i]);
        V_in[i] = potential(t, sp_in[i], geo[i]);
        const double cost = V_in[i] - V0_in[i];
        if (!release)  // a partial raise spends the budget: the raises below it wait
          avail = l < 1.0 ? 0.0 : avail - cost;
        paid += cost;
        blend = std::min(blend, l);
      }
      double E_new = E - paid;
      if (paid < 0.0)  // a net release is stored up to E_max, the rest discarded
        E_new = std::min(E_new, std::max(E, E_max));
      if (E >= E_min)
        E_new = std::max(E_new, E_min);  // rounding only
      return E_new;
    }

    // Whether every spring in use equals the requested one exactly (K entries and bound).
    bool springs_unchanged() const
    {
      for (std::size_t i = 0; i < cfg.tasks.size(); ++i)
      {
        const Spring & u = sp_used[i];
        const Spring & r = sp_req[i];
        for (int j = 0; j < cfg.tasks[i].nK; ++j)
          if (u.K[j] != r.K[j])
            return false;
        if (u.Fbar != r.Fbar)
          return false;
      }
      return true;
    }

    // Error statuses: the generated C's fallback (g(q), or 0 if q or g is not finite),
    // state untouched, diag zero.
    int fail(int status, const double * q, const double * state, double * tau, double * state_next, double * diag)
    {
      bool ok = finite_all(q, n);
      if (ok)
      {
        for (int i = 0; i < n; ++i)
          qv[i] = q[i];
        pinocchio::computeGeneralizedGravity(model, data, qv);
        for (int i = 0; i < n; ++i)
          tau[i] = data.g[i];
        ok = finite_all(tau, n);
      }
      if (!ok)
        for (int i = 0; i < n; ++i)
          tau[i] = 0.0;
      for (int k = 0; k < cfg.nstate; ++k)
        state_next[k] = state[k];
      for (int k = 0; k < cfg.ndiag; ++k)
        diag[k] = 0.0;
      return status;
    }

    int step(
      const double * q,
      const double * dq,
      const double * xd,
      double dt,
      const double * params,
      const double * state,
      double * tau,
      double * state_next,
      double * diag) override
    {
      const bool tank = cfg.method != CLASSICAL;
      par = params ? params : cfg.defaults.data();
      if (params && !params_ok(params))
        return fail(7, q, state, tau, state_next, diag);
      if (!finite_all(q, n) || !finite_all(dq, n) || !finite_all(xd, cfg.nxd) || !finite_all(state, cfg.nstate))
        return fail(2, q, state, tau, state_next, diag);
      if (!(dt > 0.0) || !std::isfinite(dt))
        return fail(3, q, state, tau, state_next, diag);
      if (tank && !(state[0] >= (cfg.settle ? 1.0 - cfg.reserve : 1.0) * par[cfg.p_E_min]))
        return fail(4, q, state, tau, state_next, diag);
      if (tank)
      {
        E_min = par[cfg.p_E_min];
        E_max = par[cfg.p_E_max];
        delta_alpha = par[cfg.p_delta_alpha];
      }
      eps = par[cfg.p_eps];
      dlim = par[cfg.p_dlim];
      robot_terms(q, dq);
      hierarchy(dt);
      limit_damping(dt);
      Vb = cfg.bar_k.empty() ? 0.0 : barrier_potential(q);
      for (int k = 0; k < cfg.nstate; ++k)
        state_in[k] = state[k];
      load_springs(state);
      shape_setpoints(xd, dt, state);
      double settled = 0.0, unsettled = 0.0, U = 0.0;
      if (cfg.settle)
      {
        U = potential_energy();
        settle_previous(q, state, U, &settled, &unsettled);
      }
      state = state_in.data();
      blend = 1.0;
      // The springs move toward the requested ones as far as the tank pays. Fast path
      // (control-step.md, "Fast path"): with the requested springs in use already the change
      // is the identity bit for bit (cost 0, K_u + 1 (K_r - K_u) = K_r, E >= E_min), so it is
      // skipped; TANKCTL_PEER_NO_FAST_PATH=1 always runs it.
      bool changed = false;
      have_geo = false;
      if (tank && (!fast_path || !springs_unchanged()))
      {
        law_geometry(state);
        have_geo = true;
        state_in[0] = change_stiffness(state_in[0]);
        changed = true;
      }
      // The settled sample's shortfall beyond the dissipation it meant is paid now by
      // softening the springs the law is about to use (control-step.md, "When the tank
      // cannot pay"); what they cannot pay stays `unsettled`.
      soft_law = false;
      double unsettled_rest = 0.0;
      if (cfg.settle)
      {
        const int o = cfg.settle_off;
        const double covered = state[o] == 1.0 ? state[o + 2] : 0.0;
        const double short_u = std::max(unsettled - covered, 0.0);
        if (short_u > 0.0)
        {
          if (!have_geo)
          {
            law_geometry(state);
            have_geo = true;
            for (std::size_t i = 0; i < cfg.tasks.size(); ++i)
              V_in[i] = potential(cfg.tasks[i], sp_in[i], geo[i]);
            changed = true;  // springs_at_x takes geo and V_in
          }
          for (std::size_t i = 0; i < cfg.tasks.size(); ++i)
            sp_pre[i] = sp_in[i];
          // the law's spring points: V_in (proposed: the true x; previous: x_hat for i >= 2)
          const double rest = soften(V_in.data(), short_u, sp_in, fac);
          soft_law = true;
          // diag unsettled: the tank's shortfall less what the springs released, so that
          // S_k+1 - S_k - W_ext,k = -Delta_k + unsettled exactly
          unsettled_rest = unsettled - (short_u - rest);
        }
        else
          unsettled_rest = unsettled;
      }
      for (int k = 0; k < cfg.nstate; ++k)
        state_next[k] = state[k];
      const int r = static_cast<int>(cfg.tasks.size());
      double * err = diag + 9 + 2 * r;
      const double T = kinetic();
      const double * x_s = xs.data();
      if (cfg.method == CLASSICAL)
      {
        const double Vsum = springs_at_x(x_s, err);
        if (sigma == 0.0)
          z = F;
        else
          set_z(sigma, sigma);
        finish_tau(tau);
        head(diag, T, Vsum, 0.0, 1.0, 0.0, 0.0);
      }
      else if (cfg.method == PROPOSED)
      {
        const double E = state[0];
        const double Vsum = springs_at_x(x_s, err, changed);
        double P_D = 0.0;
        for (std::size_t i = 0; i < cfg.tasks.size(); ++i)
        {
          const TaskConfig & t = cfg.tasks[i];
          const double beta = par[t.p_beta];
          if (beta != 0.0)
            P_D += beta * quad_form(Dused[i], xdot.data() + t.row, t.m);
        }
        double alpha = 0.0, P = P_D;
        if (sigma == 0.0)
          z = F;  // hierarchy fully ceded: g + sum J_i^T F_i
        else
        {
          const double alpha0 = sigma * valve(E);
          double P_w = 0.0;  // w_1 = 0
          for (int k = cfg.tasks[0].m; k < n; ++k)
            P_w += (xdot[k] - kappa[k]) * F[k];
          alpha = alpha0;
          if (P_w < 0.0 && E + dt * (P_D + alpha0 * P_w) < E_min)
            alpha = std::min(std::max((E - E_min + dt * P_D) / (-dt * P_w), 0.0), alpha0);
          P = P_D + alpha * P_w;
          set_z(sigma * reserve_fade(E), alpha);
        }
        finish_tau(tau);
        const double gamma = (E >= E_max && P > 0.0) ? 0.0 : 1.0;
        double E_next = E + dt * gamma * P;
        if (E >= E_min)
          E_next = std::max(E_next, E_min);
        state_next[0] = E_next;
        law_P = P;
        law_gamma = gamma;
        head(diag, T, Vsum, E, alpha, gamma, gamma * P);
      }
      else
        step_previous(x_s, dt, state, tau, state_next, diag, T, err);
      law_kept = law_dissipation();
      for (int i = 0; i < r; ++i)
      {
        diag[9 + i] = V[i];
        diag[9 + r + i] = dscale[i];
      }
      double * tune = diag + 9 + 2 * r + cfg.nerr;  // stiffness in use, blend, shaped set-points
      for (int i = 0; i < r; ++i)
      {
        tune[i] = mean_stiffness(cfg.tasks[i], sp_in[i]);
        sp_out[i] = sp_in[i];
      }
      tune[r] = blend;
      for (int k = 0; k < cfg.nxd; ++k)
      {
        tune[r + 1 + k] = x_s[k];
        state_next[cfg.setpoint_off + k] = x_s[k];
      }
      tune[r + 1 + cfg.nxd] = 0.0;  // command_power: set-points at rest
      tune[r + 2 + cfg.nxd] = 0.0;  // command_damper_power
      lim_kept = lim_short = 0.0;
      double unaccounted = 0.0;
      if (cfg.limits)
      {
        double springs_V = 0.0;  // what softening could pay at most: (1 - floor_i) V_i
        for (int i = 0; i < r; ++i)
          springs_V += V[i] > 1e-9 ? (1.0 - soften_floor(i, sp_out[i])) * V[i] : 0.0;
        apply_limits(q, dq, dt, state, tau, state_next, diag, dt * law_kept, springs_V);
        // what the dissipation and the tank could not pay, the springs pay (lowest priority first)
        unaccounted = tank && lim_short > 0.0 ? soften(V.data(), lim_short, sp_out, fac_out) : lim_short;
        diag[cfg.limits_diag + 6] = unaccounted;
      }
      if (tank)  // the springs the state keeps
        for (int i = 0; i < r; ++i)
        {
          const TaskConfig & t = cfg.tasks[i];
          for (int j = 0; j < t.nK; ++j)
            state_next[t.s_K + j] = sp_out[i].K[j];
          if (t.saturated)
            state_next[t.s_sat] = sp_out[i].Fbar;
        }
      if (cfg.settle)
        record(q, x_s, dt, state, tau, state_next, diag, U, settled, unsettled_rest, unaccounted);
      return sigma < 1.0 ? 6 : 0;
    }

    // diag stiffness_NAME: the mean diagonal of K (orientation: k; saturated: of its diagonal).
    static double mean_stiffness(const TaskConfig & t, const Spring & s)
    {
      if (t.type == ORIENTATION)
        return s.K[0];
      double k = 0.0;
      for (int j = 0; j < t.m; ++j)
        k += t.nK == t.m * t.m ? s.K[j * t.m + j] : s.K[j];
      return k / t.m;
    }

    // The least factor task i's spring `in_use` may be softened by: 1e-9 of the requested one.
    double soften_floor(int i, const Spring & in_use) const
    {
      const TaskConfig & t = cfg.tasks[i];
      return std::min(1.0, 1e-9 * mean_stiffness(t, sp_req[i]) / mean_stiffness(t, in_use));
    }

    // Pay `shortfall` [J] by softening the springs `sp` (in place) from the lowest priority
    // up (control-step.md, "Who pays the clipping"): with V_i the potential of task i's spring
    // at the law's spring point, take_i = min(rest, V_i) and K, F_bar scaled together by
    // l_i = max(1 - take_i / V_i, floor_i) (1 where V_i <= 0), which scales the potential by
    // l_i exactly; floor_i = min(1, 1e-9 k_requested / k_in_use) in mean stiffness, so no
    // spring drops below 1e-9 of the requested one. Factors into f; returns what the springs
    // could not pay [J].
    double soften(const double * Vs, double shortfall, std::vector<Spring> & sp, std::vector<double> & f) const
    {
      double rest = std::max(shortfall, 0.0);
      for (int i = static_cast<int>(cfg.tasks.size()) - 1; i >= 0; --i)
      {
        const TaskConfig & t = cfg.tasks[i];
        const double Vi = Vs[i];
        f[i] = 1.0;
        if (!(Vi > 1e-9) || !(rest > 0.0))  // a spring holding < 1 nJ pays nothing
          continue;
        const double take = std::min(rest, Vi);
        const double floor = soften_floor(i, sp[i]);
        const double l = std::max(1.0 - take / Vi, floor);
        for (int j = 0; j < t.nK; ++j)
          sp[i].K[j] *= l;
        sp[i].Fbar *= l;
        f[i] = l;
        rest = std::max(rest - (1.0 - l) * Vi, 0.0);
      }
      return rest;
    }

    // The dissipation the law means over this sample [W] (control-step.md, "Settled
    // samples"): the damping not refilled through beta and what the overflow valve discards
    // (previous law fully ceded: nothing, the state is held).
    double law_dissipation() const
    {
      const int r = static_cast<int>(cfg.tasks.size());
      if (cfg.method == CLASSICAL)
        return 0.0;
      double kept = (1.0 - law_gamma) * law_P;
      if (cfg.method == PROPOSED)
        for (int i = 0; i < r; ++i)
        {
          const TaskConfig & t = cfg.tasks[i];
          kept += (1.0 - par[t.p_beta]) * quad_form(Dused[i], xdot.data() + t.row, t.m);
        }
      else if (sigma != 0.0)
      {
        kept += quad_form(Dused[0], xdot.data(), cfg.tasks[0].m);
        for (int i = 1; i < r; ++i)  // the branch's damping powers d_i (step_previous)
          kept += (1.0 - par[cfg.tasks[i].p_beta]) * std::max(damp[i], 0.0);
      }
      return kept;
    }

    // A joint with a barrier: a finite limit and a stiffness or damping.
    bool has_barrier(int j) const
    {
      return (std::isfinite(cfg.bar_lo[j]) || std::isfinite(cfg.bar_hi[j])) && (cfg.bar_k[j] > 0.0 || cfg.bar_d[j] > 0.0);
    }

    // Penetrations of the layers inside the lower and upper limit of joint j [rad].
    void penetrations(int j, double qj, double * p_lo, double * p_hi) const
    {
      *p_lo = std::isfinite(cfg.bar_lo[j]) ? std::max(0.0, cfg.bar_margin[j] - (qj - cfg.bar_lo[j])) : 0.0;
      *p_hi = std::isfinite(cfg.bar_hi[j]) ? std::max(0.0, cfg.bar_margin[j] - (cfg.bar_hi[j] - qj)) : 0.0;
    }

    // One side's potential v(p) = integral of k min(s, m) ds: 1/2 k p^2 in the layer (p <= m),
    // k m p - 1/2 k m^2 past the limit (the force stays k m there).
    static double side_potential(double k, double m, double p)
    {
      return p <= m ? 0.5 * k * p * p : k * m * p - 0.5 * k * m * m;
    }

    double barrier_potential(const double * q) const
    {
      double V_b = 0.0, p_lo, p_hi;
      for (int j = 0; j < n; ++j)
        if (has_barrier(j))
        {
          penetrations(j, q[j], &p_lo, &p_hi);
          V_b += side_potential(cfg.bar_k[j], cfg.bar_margin[j], p_lo)
                 + side_potential(cfg.bar_k[j], cfg.bar_margin[j], p_hi);
        }
      return V_b;
    }

    // Barrier on top of the law's tau, then |tau| and rate clips; the clipping's booked work
    // w = dt dq^T (tau - tau_law) (control-step.md, "Who pays the clipping"): w > 0 paid by
    // the sample's dissipation (the law's `dissipation` [J] and the barrier's damping), then
    // the tank above E_min (state_next[0]); the rest is lim_short, for the springs. w < 0 is
    // stored up to E_max, the rest discarded. Sets lim_kept [W], the change of the sample's
    // dissipation (barrier damping, discarded, less what the clip used); the six diag
    // entries (the last, unaccounted, is the caller's).
    void apply_limits(const double * q, const double * dq, double dt, const double * state, double * tau,
                      double * state_next, double * diag, double dissipation, double springs_V)
    {
      double P_b = 0.0, active = 0.0, sat = 0.0, rated = 0.0, yielded = 0.0;
      for (int j = 0; j < n; ++j)
        tau_law[j] = tau[j];
      if (!cfg.bar_k.empty())
        for (int j = 0; j < n; ++j)
        {
          if (!has_barrier(j))
            continue;
          double p_lo, p_hi;
          penetrations(j, q[j], &p_lo, &p_hi);
          const bool inside = p_lo > 0.0 || p_hi > 0.0;
          double d = cfg.bar_d[j];
          if (cfg.has_damping_limit && d > 0.0)  // the spec's limit: the limits are spec constants
          {
            double minv = 0.0;  // (M^-1)_jj = sum_i (L_M^-1)_ij^2
            for (int i = j; i < n; ++i)
              minv += Li(i, j) * Li(i, j);
            const double ratio = dt * d * minv;
            if (ratio > cfg.damping_limit)
              d = cfg.damping_limit / ratio * d;
          }
          const double damp = inside ? d : 0.0;
          const double m = cfg.bar_margin[j];  // the force is bounded past the limit: k min(p, m)
          tau_law[j] += cfg.bar_k[j] * (std::min(p_lo, m) - std::min(p_hi, m)) - damp * dq[j];
          P_b += damp * dq[j] * dq[j];
          active += inside ? 1.0 : 0.0;
        }
      double w = 0.0;
      for (int j = 0; j < n; ++j)
      {
        double t = tau_law[j];
        if (!cfg.torque_max.empty())
        {
          const double c = std::min(std::max(t, -cfg.torque_max[j]), cfg.torque_max[j]);
          sat += c != t ? 1.0 : 0.0;
          t = c;
        }
        if (!cfg.torque_rate.empty())
        {
          const double step = dt * cfg.torque_rate[j], last = state[cfg.tau_command_off + j];
          const double l = std::min(std::max(t, last - step), last + step);
          rated += l != t ? 1.0 : 0.0;
          t = l;
          if (!cfg.torque_max.empty())
            t = std::min(std::max(t, -cfg.torque_max[j]), cfg.torque_max[j]);
          state_next[cfg.tau_command_off + j] = t;
        }
        tau[j] = t;
      }
      for (int j = 0; j < n; ++j)
        w += dq[j] * (tau[j] - tau_law[j]);
      w *= dt;
      if (cfg.method != CLASSICAL)
      {
        // When nothing is left: the command may do beyond the law only what the tank above
        // E_min and the springs' potentials hold (the dissipation still pays first, below,
        // but is not budgeted here); a clipping whose work exceeds that is replaced by the
        // torque in the box nearest tau_law whose work fits
        // settled: a tank in its reserve below E_min gives a negative budget (the command
        // brakes to refill it, inside the box)
        const double above = state_next[0] - E_min;
        const double budget = (cfg.settle ? above : std::max(above, 0.0)) + springs_V;
        if (!(w <= budget))
        {
          double lo[kMaxJoints], hi[kMaxJoints], reach[kMaxJoints];
          damper_reach(dq, dt, reach);
          for (int j = 0; j < n; ++j)
          {
            command_box(j, dt, state, lo + j, hi + j);
            narrow(lo + j, hi + j, tau_law[j], reach[j]);
          }
          fit_command(tau_law.data(), lo, hi, dq, dt, budget, tau);
          if (cfg.rate_yields && !cfg.torque_rate.empty())
          {
            // rate_policy yield: where even the box's corner does more than the stores and the
            // sample's dissipation pay, brake past the rate bound (within |tau| <= tau_max)
            double w_box = 0.0;
            for (int j = 0; j < n; ++j)
              w_box += dq[j] * (tau[j] - tau_law[j]);
            w_box *= dt;
            const double damping = std::max(dissipation + dt * P_b, 0.0);
            const double room = std::max(budget, 0.0) + damping;
            // where it yields, the braking past the box also refills a settled tank's reserve
            const double target = budget + damping;  // <= room
            if (w_box - room > 1e-12)
            {
              double from[kMaxJoints];
              for (int j = 0; j < n; ++j)
              {
                from[j] = tau[j];
                const double t = cfg.torque_max.empty() ? kNoBound : std::min(cfg.torque_max[j], kNoBound);
                lo[j] = -t;
                hi[j] = t;
                narrow(lo + j, hi + j, tau_law[j], reach[j]);  // the damper's reach around tau_law,
                lo[j] = std::min(lo[j], from[j]);  // never undoing the braking the rate box already does
                hi[j] = std::max(hi[j], from[j]);
              }
              fit_command(from, lo, hi, dq, dt, target - w_box, tau);
              for (int j = 0; j < n; ++j)
                yielded += tau[j] != from[j] ? 1.0 : 0.0;
            }
          }
          if (!cfg.torque_rate.empty())
            for (int j = 0; j < n; ++j)
              state_next[cfg.tau_command_off + j] = tau[j];
          w = 0.0;
          for (int j = 0; j < n; ++j)
            w += dq[j] * (tau[j] - tau_law[j]);
          w *= dt;
        }
      }
      double shortfall = 0.0, discarded = 0.0, used = 0.0;
      if (cfg.method == CLASSICAL)  // no tank, nothing to pay with
      {
        shortfall = std::max(w, 0.0);
        discarded = std::max(-w, 0.0);
      }
      else if (w > 0.0)
      {
        used = std::min(w, std::max(dissipation + dt * P_b, 0.0));
        const double paid = std::min(w - used, std::max(state_next[0] - E_min, 0.0));
        state_next[0] -= paid;
        shortfall = w - used - paid;
      }
      else
      {
        const double stored = std::min(-w, std::max(E_max - state_next[0], 0.0));
        state_next[0] += stored;
        discarded = -w - stored;
      }
      lim_kept = P_b + (discarded - used) / dt;
      lim_short = shortfall;
      diag[0] += Vb;
      double * o = diag + cfg.limits_diag;
      o[0] = Vb;
      o[1] = active;
      o[2] = sat;
      o[3] = rated;
      o[4] = yielded;
      o[5] = w;
      o[6] = shortfall;
    }

    // The box the command clips into: |tau| <= tau_max intersected with the rate box around
    // the last command (the bound wins where they do not meet); 1e300: no bound.
    void command_box(int j, double dt, const double * state, double * lo, double * hi) const
    {
      *lo = -kNoBound;
      *hi = kNoBound;
      if (!cfg.torque_rate.empty())
      {
        const double step = dt * cfg.torque_rate[j], last = state[cfg.tau_command_off + j];
        *lo = last - step;
        *hi = last + step;
      }
      if (!cfg.torque_max.empty())
      {
        const double t = cfg.torque_max[j];
        *lo = std::min(std::max(std::max(*lo, -t), -t), t);
        *hi = std::min(std::max(std::min(*hi, t), -t), t);
      }
    }

    // The braking damper -mu dq of the fit stays a stable sampled damper on the joints without
    // a torque bound: per joint at most mu_j = c / (n max(dt, dt_s) (M^-1)_jj), c the damping
    // limit (1.8 when off), dt_s the spec's sample time (a bounded torque for any dt), so that
    // dt lambda_max(M^-1 diag(mu)) <= dt sum_j mu_j (M^-1)_jj <= c < 2;
    // reach_j = mu_j |dq_j| [Nm]. A bounded joint brakes at most to its bound.
    void damper_reach(const double * dq, double dt, double * reach) const
    {
      const double c = cfg.has_damping_limit ? cfg.damping_limit : 1.8;
      for (int j = 0; j < n; ++j)
      {
        double minv = 0.0;  // (M^-1)_jj = sum_i (L_M^-1)_ij^2
        for (int i = j; i < n; ++i)
          minv += Li(i, j) * Li(i, j);
        const bool bounded = !cfg.torque_max.empty() && cfg.torque_max[j] < kNoBound;
        // the gain for the longer of dt and the spec's sample time: a bounded torque for any dt
        reach[j] = bounded ? kNoBound : std::fabs(dq[j]) * c / (n * std::max(dt, cfg.sample_time) * minv);
      }
    }

    // [lo, hi] narrowed to centre +- reach, each end clipped into [lo, hi] (the box wins).
    static void narrow(double * lo, double * hi, double centre, double reach)
    {
      const double a = std::min(std::max(centre - reach, *lo), *hi);
      const double b = std::min(std::max(centre + reach, *lo), *hi);
      *lo = a;
      *hi = b;
    }

    // w(mu) = dt dq^T (clip(from - mu dq, lo, hi) - from), into tau.
    double fit_work(const double * from, const double * dq, double dt, double mu, const double * lo,
                    const double * hi, double * tau) const
    {
      double w = 0.0;
      for (int j = 0; j < n; ++j)
      {
        tau[j] = std::min(std::max(from[j] - mu * dq[j], lo[j]), hi[j]);
        w += dq[j] * (tau[j] - from[j]);
      }
      return dt * w;
    }

    // control-step.md, "When nothing is left": tau = clip(tau_law - mu dq, lo, hi) with the
    // least mu >= 0 whose work fits the budget. w is piecewise linear and nonincreasing in mu,
    // with breakpoints where a joint enters or leaves the box: the root lies between the
    // largest breakpoint still above the budget and the smallest one at or below it, where w
    // is linear; none at or below it: the largest breakpoint (the corner).
    void fit_command(const double * from, const double * lo, const double * hi, const double * dq, double dt,
                     double budget, double * tau) const
    {
      double mu_lo = 0.0, mu_hi = kNoBound, mu_max = 0.0;  // every side finite (narrowed)
      for (int j = 0; j < n; ++j)
        for (int side = 0; side < 2; ++side)
        {
          const double b = side ? hi[j] : lo[j];
          const double c = dq[j] != 0.0 ? std::max((from[j] - b) / dq[j], 0.0) : 0.0;
          if (fit_work(from, dq, dt, c, lo, hi, tau) > budget)
            mu_lo = std::max(mu_lo, c);
          else
            mu_hi = std::min(mu_hi, c);
          mu_max = std::max(mu_max, c);
        }
      double mu = mu_max;
      if (mu_hi < kNoBound)
      {
        const double w_lo = fit_work(from, dq, dt, mu_lo, lo, hi, tau), w_hi = fit_work(from, dq, dt, mu_hi, lo, hi, tau);
        const double gap = w_lo - w_hi;
        const double frac = gap > 0.0 ? (w_lo - budget) / gap : 0.0;
        mu = mu_lo + std::min(std::max(frac, 0.0), 1.0) * (mu_hi - mu_lo);
      }
      fit_work(from, dq, dt, mu, lo, hi, tau);
    }

    // U(q) = -sum_j m_j g0^T c_j (world COM of body j) from data.oMi (computeCoriolisMatrix).
    double potential_energy() const
    {
      double U = 0.0;
      for (std::size_t j = 1; j < static_cast<std::size_t>(model.njoints); ++j)
        U -= model.inertias[j].mass() * model.gravity.linear().dot(data.oMi[j].act(model.inertias[j].lever()));
      return U;
    }

    // Sum of V_i(x_i; xd_i) over the tasks with springs at the true x_i (previous: task 1),
    // with the springs in use at the previous call. Uses spring(), which writes V[i]:
    // called before the law's springs overwrite it.
    double springs_true(const double * xd)
    {
      const std::size_t r = cfg.method == PREVIOUS ? 1 : cfg.tasks.size();
      double Vs = 0.0, FK[3];
      for (std::size_t i = 0; i < r; ++i)
      {
        spring(i, sp_used[i], xval[i].data(), &Rval[i], xd, FK, nullptr);
        Vs += V[i];
      }
      return Vs;
    }

    // r = tau_k^T q - U(q) + V(x; xd_k) - settle_base (control-step.md, "Who pays the
    // settlement"): beyond the sample's intended dissipation paid by the tank down to its
    // reserve floor (1 - reserve) E_min (r less the tank's part: *unsettled), refunded up to
    // max(E, E_max).
    void settle_previous(const double * q, const double * state, double U, double * settled,
                         double * unsettled)
    {
      const int o = cfg.settle_off;  // state_in holds a copy of state
      if (state[o] != 1.0)
        return;
      double r = -U + springs_true(state + o + 3 + n) + Vb - state[o + 1];
      for (int i = 0; i < n; ++i)
        r += state[o + 3 + i] * q[i];
      const double E = state[0];
      // r > 0 is covered first by the sample's own intended dissipation (settle_dissipation):
      // the tank pays only beyond it; a refund lifts E at most to max(E, E_max), the rest is
      // discarded
      const double covered = std::min(std::max(r, 0.0), state[o + 2]);
      const double paid = r <= 0.0 ? -std::max(std::min(-r, std::max(E, E_max) - E), 0.0)
                                   : std::min(r - covered, std::max(E - (1.0 - cfg.reserve) * E_min, 0.0));
      // E - (E - floor) can round below the floor, which the next call's state check refuses
      state_in[0] = paid > 0.0 ? std::max(E - paid, std::min(E, (1.0 - cfg.reserve) * E_min)) : E - paid;
      *settled = paid;
      *unsettled = std::max(r - paid, 0.0);
    }

    // settle_* slots for the next call and the three diag entries: the settled potential is
    // that of the springs the law used (sp_in), the change of V(x_hat) ends on the springs
    // the state keeps (sp_out), the dissipation is the law's and the limits' (less what the
    // clipping used), and what this call reported as unaccounted is not settled again.
    void record(const double * q, const double * xd, double dt, const double * state, const double * tau,
                double * state_next, double * diag, double U, double settled, double unsettled, double unaccounted)
    {
      const int o = cfg.settle_off, r = static_cast<int>(cfg.tasks.size());
      const bool ready = !(cfg.method == PREVIOUS && sigma == 0.0);
      const double delta = dt * (cfg.limits ? law_kept + lim_kept : law_kept);
      double hats = 0.0, Vx = 0.0;
      for (int i = 0; i < (cfg.method == PREVIOUS ? 1 : r); ++i)
        Vx += V[i];
      if (cfg.method == PREVIOUS && ready)
      {
        double FK[3];
        for (int i = 1; i < r; ++i)
        {
          const TaskConfig & t = cfg.tasks[i];
          const double V_now = V[i];
          const Mat3 Rn = t.type == ORIENTATION ? row_major3(state_next + t.state_off) : Mat3::Identity();
          spring(i, sp_out[i], state_next + t.state_off, &Rn, xd, FK, nullptr);
          hats += V[i] - V_now;
          V[i] = V_now;
        }
      }
      double base = -U + Vx + Vb - hats - (state_next[0] - state[0]) - delta + unaccounted;
      for (int i = 0; i < n; ++i)
        base += tau[i] * q[i];
      state_next[o] = ready ? 1.0 : 0.0;
      state_next[o + 1] = base;
      state_next[o + 2] = delta;
      for (int i = 0; i < n; ++i)
        state_next[o + 3 + i] = tau[i];
      for (int k = 0; k < cfg.nxd; ++k)
        state_next[o + 3 + n + k] = xd[k];
      diag[cfg.settle_diag] = settled;
      diag[cfg.settle_diag + 1] = unsettled;
      diag[cfg.settle_diag + 2] = delta;
    }

    void step_previous(
      const double * xd,
      double dt,
      const double * state,
      double * tau,
      double * state_next,
      double * diag,
      double T,
      double * err)
    {
      const double E = state[0];
      const int r = static_cast<int>(cfg.tasks.size());
      VecN & rate = xhat_rate;
      double FKall[3 * 16];  // F_K per task (r <= 16 checked at setup)
      Mat3 Rh[16];
      if (sigma == 0.0)
      {
        // fully ceded: g + sum J_i^T F_i(x_i) with the true x_i, state held; the V slots
        // hold V_1(x_1) and V_i(x_hat_i)
        springs_at_x(xd, err);
        for (int i = 1; i < r; ++i)
        {
          const TaskConfig & t = cfg.tasks[i];
          const double * xh = state + t.state_off;
          if (t.type == ORIENTATION)
            Rh[i] = row_major3(xh);
          spring(i, sp_in[i], xh, &Rh[i], xd, FKall, nullptr);
        }
        double Vsum = 0.0;
        for (int i = 0; i < r; ++i)
          Vsum += V[i];
        z = F;
        finish_tau(tau);
        law_P = 0.0;
        law_gamma = 1.0;
        head(diag, T, Vsum, E, 0.0, 1.0, 0.0);
        return;
      }
      // The forces use the rates at the start of the sample: task 1 its x_dot, tasks i >= 2
      // x_dot + K_P drift (active) or kappa (inactive). x_hat's increment and the tank's
      // power use the predicted mid-sample velocity of the branch's own torque (control-step.md,
      // "Previous"): dq_m = dq + dt/2 M^-1 (tau - g - C dq), the rates at dq_m (active:
      // J dq_m + dt/2 dJ dq + K_P drift; inactive: kappa at dq_m).
      for (int i = 0; i < r; ++i)
      {
        const TaskConfig & t = cfg.tasks[i];
        double * FK = FKall + 3 * i;
        if (i == 0)
        {
          spring(0, soft_law ? sp_pre[0] : sp_in[0], xval[0].data(), &Rval[0], xd, FK, &err);
          if (soft_law)
            scale_spring(0, FK);
          for (int j = 0; j < t.m; ++j)
            rate[t.row + j] = xdot[t.row + j];
        }
        else
        {
          // diag error of the true x_i
          if (t.type == ORIENTATION)
          {
            const Mat3 Re = Rval[i] * row_major3(xd + t.xd_off).transpose();
            *err++ = std::atan2(vex_of(Re).norm(), 0.5 * (Re.trace() - 1.0));
          }
          else
            for (int j = 0; j < t.m; ++j)
              *err++ = xval[i][j] - xd[t.xd_off + j];
          const double * xh = state + t.state_off;
          if (t.type == ORIENTATION)
          {
            Rh[i] = row_major3(xh);
            spring(i, sp_in[i], xh, &Rh[i], xd, FK, nullptr);
            const Vec3 drift = vex_of(Rval[i] * Rh[i].transpose());
            for (int j = 0; j < 3; ++j)
              drifts[t.row + j] = par[t.p_kp] * drift[j];
          }
          else
          {
            spring(i, sp_in[i], xh, nullptr, xd, FK, nullptr);
            for (int j = 0; j < t.m; ++j)
              drifts[t.row + j] = par[t.p_kp] * (xval[i][j] - xh[j]);
          }
          for (int j = 0; j < t.m; ++j)
            rate[t.row + j] = xdot[t.row + j] + drifts[t.row + j];
        }
        for (int j = 0; j < t.m; ++j)
        {
          double d = 0.0;
          for (int l = 0; l < t.m; ++l)
            d += Dused[i](j, l) * rate[t.row + l];
          F[t.row + j] = FK[j] - d;
        }
      }
      rstart = rate;  // the start-of-sample rates the held damper forces use
      dJdq.noalias() = dJ * dqv;
      const double fade = reserve_fade(E);  // tau_mu's factor (1 unless in the settled reserve)
      set_z(fade, 1.0);  // the active branch: g + fade tau_mu + J_1^T F_1 + sum_{i>=2} N_i J_i^T F_i
      midpoint(dt);
      // the damping power d_i = r_m,i^T D_i r_i: the held damper force along the mid-sample
      // rate; the tank books beta_i of its positive part and all of its negative part
      double P_act = 0.0;
      for (int i = 1; i < r; ++i)
      {
        const TaskConfig & t = cfg.tasks[i];
        for (int k = t.row; k < t.row + t.m; ++k)
          rate[k] = xm[k] + 0.5 * dt * dJdq[k] + drifts[k];
        damp[i] = bilinear(Dused[i], rate.data() + t.row, rstart.data() + t.row, t.m);
        double w = 0.0;
        for (int k = t.row; k < t.row + t.m; ++k)
          w += (rate[k] - km[k]) * F[k];
        P_act += w + par[t.p_beta] * std::max(damp[i], 0.0) + std::min(damp[i], 0.0);
      }
      const bool active = E >= E_min && E + dt * P_act >= E_min;
      double P = P_act;
      if (!active)
      {
        for (int i = 1; i < r; ++i)  // the forces with the start-of-sample kappa
        {
          const TaskConfig & t = cfg.tasks[i];
          const double * FK = FKall + 3 * i;
          for (int j = 0; j < t.m; ++j)
          {
            double d = 0.0;
            for (int l = 0; l < t.m; ++l)
              d += Dused[i](j, l) * kappa[t.row + l];
            F[t.row + j] = FK[j] - d;
          }
        }
        set_z(fade, 1.0);
        midpoint(dt);
        P = 0.0;
        for (int i = 1; i < r; ++i)
        {
          const TaskConfig & t = cfg.tasks[i];
          for (int k = t.row; k < t.row + t.m; ++k)
            rate[k] = km[k];
          damp[i] = bilinear(Dused[i], rate.data() + t.row, kappa.data() + t.row, t.m);
          P += par[t.p_beta] * std::max(damp[i], 0.0) + std::min(damp[i], 0.0);
        }
      }
      const double gamma = (E >= E_max && P > 0.0) ? 0.0 : 1.0;
      for (int i = 1; i < r; ++i)  // x_hat integration
      {
        const TaskConfig & t = cfg.tasks[i];
        const double * xh = state + t.state_off;
        double * out = state_next + t.state_off;
        if (t.type == ORIENTATION)
        {
          const Vec3 phi = dt * rate.segment(t.row, 3);
          store_row_major3(so3_exp(phi) * Rh[i], out);
        }
        else
          for (int j = 0; j < t.m; ++j)
            out[j] = xh[j] + dt * rate[t.row + j];
      }
      finish_tau(tau);  // z of the branch taken (no blend)
      // inactive: a negative P is paid as far as the tank holds above E_min, never from the
      // settled samples' reserve below it
      const double E_next = std::max(E + dt * gamma * P, std::min(E, E_min));
      state_next[0] = E_next;
      law_P = P;
      law_gamma = gamma;
      double Vsum = 0.0;
      for (int i = 0; i < r; ++i)
        Vsum += V[i];
      head(diag, T, Vsum, E, active ? 1.0 : 0.0, gamma, gamma * P);
    }
  };

  inline bool env_on(const char * name)
  {
    const char * v = std::getenv(name);
    return v && *v && std::strcmp(v, "0") != 0;
  }

  std::unique_ptr<StepIO> make_sized_peer(const Model & model, const Config & cfg)
  {
    if (cfg.tasks.size() > 16)
      throw std::runtime_error("at most 16 tasks");
    if (model.nv > kMaxJoints)
      throw std::runtime_error("at most 64 joints");
    if (env_on("TANKCTL_PEER_DYNAMIC"))  // tests: force the fallback
      return std::unique_ptr<StepIO>(new Peer<Eigen::Dynamic>(model, cfg));
    switch (model.nv)
    {
    case 2:
      return std::unique_ptr<StepIO>(new Peer<2>(model, cfg));
    case 6:
      return std::unique_ptr<StepIO>(new Peer<6>(model, cfg));
    case 7:
      return std::unique_ptr<StepIO>(new Peer<7>(model, cfg));
    default:
      return std::unique_ptr<StepIO>(new Peer<Eigen::Dynamic>(model, cfg));
    }
  }

  std::unique_ptr<StepIO> make_peer(const Model & model, const Config & cfg)
  {
    std::unique_ptr<StepIO> peer = make_sized_peer(model, cfg);
    peer->fast_path = !env_on("TANKCTL_PEER_NO_FAST_PATH");  // tests: the general path every call
    return peer;
  }

  // ---------------------------------------------------------------- samples, timing

  struct Samples
  {
    long count = 0;
    int stride = 0;
    bool has_params = false;  // rows carry a params vector after dt (else: NULL, the spec's values)
    std::vector<double> data;
  };

  Samples read_samples(const std::string & path, const Config & cfg)
  {
    std::ifstream in(path.c_str());
    if (!in)
      throw std::runtime_error("cannot read " + path);
    Samples s;
    int np = -1;
    if (!(in >> s.count >> np) || s.count <= 0)
      throw std::runtime_error("samples: expected a positive count and the params size first");
    if (np != 0 && np != cfg.nparams)
      throw std::runtime_error("samples: params size " + std::to_string(np) + ", the layout has "
                               + std::to_string(cfg.nparams));
    s.has_params = np != 0;
    s.stride = 2 * cfg.nv + cfg.nxd + 1 + np + cfg.nstate;
    s.data.resize(static_cast<std::size_t>(s.count) * s.stride);
    std::string tok;  // strtod, not operator>>: it reads nan and inf (bad inputs the step must refuse)
    for (double & v : s.data)
    {
      char * end = nullptr;
      if (!(in >> tok))
        throw std::runtime_error("samples: fewer numbers than count * (2 nv + nxd + 1 + nparams + nstate)");
      v = std::strtod(tok.c_str(), &end);
      if (end == tok.c_str() || *end != '\0')
        throw std::runtime_error("samples: not a number: '" + tok + "'");
    }
    return s;
  }

  inline double now_ns()
  {
    timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e9 + ts.tv_nsec;
  }
} // namespace

int main(int argc, char ** argv)
{
  if (argc != 6 || (std::strcmp(argv[1], "check") != 0 && std::strcmp(argv[1], "bench") != 0))
  {
    std::cerr << "usage: " << argv[0] << " check MODEL CONFIG SAMPLES OUT\n"
              << "       " << argv[0] << " bench MODEL CONFIG SAMPLES CALLS\n";
    return 2;
  }
  try
  {
    Model model;
    model.loadFromString(read_file(argv[2]));
    if (model.nq != model.nv)
      throw std::runtime_error("model has nq != nv: unsupported");
    const Config cfg = parse_config(read_file(argv[3]), model);
    const Samples smp = read_samples(argv[4], cfg);
    std::unique_ptr<StepIO> peer = make_peer(model, cfg);
    const int n = cfg.nv, nxd = cfg.nxd, ns = cfg.nstate, np = smp.has_params ? cfg.nparams : 0;
    std::vector<double> tau(n), state(ns), state_next(ns), diag(cfg.ndiag);

    if (std::strcmp(argv[1], "check") == 0)
    {
      std::FILE * out = std::fopen(argv[5], "w");
      if (!out)
        throw std::runtime_error(std::string("cannot write ") + argv[5]);
      long allocs = 0;
      for (long k = 0; k < smp.count; ++k)
      {
        const double * s = smp.data.data() + k * smp.stride;
        const double * params = np ? s + 2 * n + nxd + 1 : nullptr;
        g_allocs = 0;
        g_count_allocs = true;
        const int status = peer->step(s, s + n, s + 2 * n, s[2 * n + nxd], params, s + 2 * n + nxd + 1 + np,
                                      tau.data(), state_next.data(), diag.data());
        g_count_allocs = false;
        allocs += g_allocs;
        std::fprintf(out, "%d ", status);
        for (double v : tau)
          std::fprintf(out, "%.17g ", v);
        for (double v : state_next)
          std::fprintf(out, "%.17g ", v);
        for (double v : diag)
          std::fprintf(out, "%.17g ", v);
        std::fprintf(out, "\n");
      }
      std::fprintf(out, "allocations %ld\n", allocs);
      std::fclose(out);
      return 0;
    }

    const long calls = std::atol(argv[5]);
    if (calls <= 0)
      throw std::runtime_error("CALLS must be > 0");
    const long warm = calls / 10 + 1;
    std::vector<double> times(calls);
    double timer = 0.0, sink = 0.0, t0, t1;
    for (int k = 0; k < 1000; ++k)
    {
      t0 = now_ns();
      t1 = now_ns();
      timer += t1 - t0;
    }
    g_allocs = 0;
    g_count_allocs = true;
    for (long k = -warm; k < calls; ++k)
    {
      const double * s = smp.data.data() + (((k % smp.count) + smp.count) % smp.count) * smp.stride;
      std::memcpy(state.data(), s + 2 * n + nxd + 1 + np, sizeof(double) * ns);
      t0 = now_ns();
      const int status = peer->step(s, s + n, s + 2 * n, s[2 * n + nxd], np ? s + 2 * n + nxd + 1 : nullptr,
                                    state.data(), tau.data(), state_next.data(), diag.data());
      t1 = now_ns();
      sink += tau[0] + status;
      if (k >= 0)
        times[k] = (t1 - t0) * 1e-3;
    }
    g_count_allocs = false;
    std::sort(times.begin(), times.end());
    const double median = times[calls / 2], p99 = times[static_cast<long>(calls * 0.99)],
                 tmin = times[0];
    // breakdown: the Pinocchio calls alone, same samples, same timing
    for (long k = -warm; k < calls; ++k)
    {
      const double * s = smp.data.data() + (((k % smp.count) + smp.count) % smp.count) * smp.stride;
      t0 = now_ns();
      peer->robot_only(s, s + n);
      t1 = now_ns();
      if (k >= 0)
        times[k] = (t1 - t0) * 1e-3;
    }
    std::sort(times.begin(), times.end());
    std::printf(
      "calls %ld\nmedian_us %.4f\np99_us %.4f\nmin_us %.4f\ntimer_overhead_us %.4f\n"
      "pinocchio_median_us %.4f\nallocations %ld\nsink %g\n",
      calls, median, p99, tmin, timer / 1000 * 1e-3, times[calls / 2], g_allocs, sink);
    return 0;
  }
  catch (const std::exception & e)
  {
    std::cerr << "tankctl peer: " << e.what() << "\n";
    return 1;
  }
}
