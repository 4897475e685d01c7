// tankctl bridge: Pinocchio's algorithms on casadi::SX, written out as CasADi Functions.
//
// The pip `pin` wheel ships no pinocchio.casadi Python module, but its C++ headers
// instantiate ModelTpl<casadi::SX> against the casadi wheel. This program is compiled
// once per environment (see bridge/build.py) and run once per robot:
//
//   tankctl_bridge MODEL_FILE OUT_DIR [--payload FRAME_ID] [FRAME_ID ...]
//
// MODEL_FILE holds a pinocchio::Model in Pinocchio's own text serialization
// (Python: model.saveToString()), so any model built in Python (URDF, MJCF, reduced,
// built in code) crosses intact. OUT_DIR receives:
//   M.casadi      M(q)            joint-space inertia, symmetrised          [n x n]
//   C.casadi      C(q, v)         Pinocchio's Coriolis matrix, Mdot = C + C^T [n x n]
//   g.casadi      g(q)            generalised gravity                        [n]
// With --payload FRAME_ID, M, C and g take one more input, payload [10]: a rigid body fixed
// in that frame, (mass [kg], com [3] in the frame [m], inertia about the com in the frame's
// axes [kg m^2] as xx, xy, xz, yy, yz, zz). It is added as symbols to the inertia of the
// frame's parent joint, so Pinocchio's own CRBA, Coriolis and RNEA carry it:
//   M(q, payload), C(q, v, payload), g(q, payload). The frame kinematics do not depend on it.
//   frame_K.casadi  (q, v) -> (p, R, J, dJ) for the K-th requested frame id:
//       p  [3]     position of the frame origin in the world frame, m
//       R  [3x3]   rotation world <- frame
//       J  [6 x n] LOCAL_WORLD_ALIGNED frame Jacobian (linear rows first)
//       dJ [6 x n] its time variation along v
#include <pinocchio/autodiff/casadi.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/serialization.hpp>

#include <casadi/casadi.hpp>

#include <cstdlib>
#include <fstream>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

namespace
{
  typedef casadi::SX SX;
  typedef pinocchio::ModelTpl<SX> ADModel;
  typedef pinocchio::DataTpl<SX> ADData;
  typedef ADModel::ConfigVectorType ADVector;
  typedef ADData::MatrixXs ADMatrix;

  SX to_sx(const ADMatrix & m)
  {
    SX out(m.rows(), m.cols());
    pinocchio::casadi::copy(m, out);
    return out;
  }

  ADVector to_eigen(const SX & x)
  {
    ADVector out(x.size1());
    for (casadi_int i = 0; i < x.size1(); ++i)
      out[i] = x(i);
    return out;
  }

  // The payload's inertia, a body at `placement` in its parent joint's frame, from the
  // 10 symbols (mass, com in the frame, inertia about the com: xx, xy, xz, yy, yz, zz).
  pinocchio::InertiaTpl<SX> payload_inertia(const SX & p, const pinocchio::SE3 & placement)
  {
    typedef pinocchio::InertiaTpl<SX> Inertia;
    Inertia::Vector3 com;
    com << p(1), p(2), p(3);
    Inertia::Matrix3 I;
    I << p(4), p(5), p(6), p(5), p(7), p(8), p(6), p(8), p(9);
    const Inertia in_frame(p(0), com, I);
    return placement.cast<SX>().act(in_frame);
  }

  long parse_frame_id(const char * arg, const pinocchio::Model & model)
  {
    const long id = std::strtol(arg, nullptr, 10);
    if (id < 0 || id >= static_cast<long>(model.nframes))
      throw std::runtime_error(std::string("frame id out of range: ") + arg);
    return id;
  }

  std::string read_file(const std::string & path)
  {
    std::ifstream in(path.c_str(), std::ios::binary);
    if (!in)
      throw std::runtime_error("cannot read model file " + path);
    std::ostringstream ss;
    ss << in.rdbuf();
    return ss.str();
  }
} // namespace

int main(int argc, char ** argv)
{
  if (argc < 3)
  {
    std::cerr << "usage: " << argv[0] << " MODEL_FILE OUT_DIR [--payload FRAME_ID] [FRAME_ID ...]\n";
    return 2;
  }
  try
  {
    pinocchio::Model model;
    model.loadFromString(read_file(argv[1]));
    const std::string out_dir = argv[2];
    if (model.nq != model.nv)
      throw std::runtime_error("model has nq != nv (continuous or free joints): unsupported");

    int first = 3;
    long payload_frame = -1;
    if (argc > 4 && std::string(argv[3]) == "--payload")
    {
      payload_frame = parse_frame_id(argv[4], model);
      first = 5;
    }
    std::vector<pinocchio::FrameIndex> frame_ids;
    for (int k = first; k < argc; ++k)
      frame_ids.push_back(static_cast<pinocchio::FrameIndex>(parse_frame_id(argv[k], model)));

    ADModel ad_model = model.cast<SX>();
    const int n = model.nv;
    SX q = SX::sym("q", n);
    SX v = SX::sym("v", n);
    const ADVector q_ad = to_eigen(q), v_ad = to_eigen(v);
    // the dynamics' inputs: (q), (q, v) and, with a payload, its 10 parameters after them
    std::vector<SX> in_q{q}, in_qv{q, v};
    std::vector<std::string> names_q{"q"}, names_qv{"q", "v"};
    if (payload_frame >= 0)
    {
      const SX payload = SX::sym("payload", 10);
      const pinocchio::Frame & frame = model.frames[static_cast<std::size_t>(payload_frame)];
      ad_model.inertias[frame.parentJoint] += payload_inertia(payload, frame.placement);
      in_q.push_back(payload);
      in_qv.push_back(payload);
      names_q.push_back("payload");
      names_qv.push_back("payload");
    }
    ADData ad_data(ad_model);

    // M(q): CRBA fills the upper triangle only.
    pinocchio::crba(ad_model, ad_data, q_ad);
    ad_data.M.triangularView<Eigen::StrictlyLower>() =
      ad_data.M.transpose().triangularView<Eigen::StrictlyLower>();
    casadi::Function("M", in_q, {to_sx(ad_data.M)}, names_q, {"M"}).save(out_dir + "/M.casadi");

    pinocchio::computeCoriolisMatrix(ad_model, ad_data, q_ad, v_ad);
    casadi::Function("C", in_qv, {to_sx(ad_data.C)}, names_qv, {"C"})
      .save(out_dir + "/C.casadi");

    pinocchio::computeGeneralizedGravity(ad_model, ad_data, q_ad);
    casadi::Function("g", in_q, {to_sx(ad_data.g)}, names_q, {"g"}).save(out_dir + "/g.casadi");

    // Kinematics, joint Jacobians and their time variation, once for all frames.
    pinocchio::forwardKinematics(ad_model, ad_data, q_ad, v_ad);
    pinocchio::updateFramePlacements(ad_model, ad_data);
    pinocchio::computeJointJacobiansTimeVariation(ad_model, ad_data, q_ad, v_ad);
    for (std::size_t k = 0; k < frame_ids.size(); ++k)
    {
      const pinocchio::FrameIndex id = frame_ids[k];
      ADMatrix J = ADMatrix::Zero(6, n), dJ = ADMatrix::Zero(6, n);
      pinocchio::getFrameJacobian(ad_model, ad_data, id, pinocchio::LOCAL_WORLD_ALIGNED, J);
      pinocchio::getFrameJacobianTimeVariation(
        ad_model, ad_data, id, pinocchio::LOCAL_WORLD_ALIGNED, dJ);
      const ADMatrix p = ad_data.oMf[id].translation();
      const ADMatrix R = ad_data.oMf[id].rotation();
      casadi::Function(
        "frame_" + std::to_string(k), {q, v}, {to_sx(p), to_sx(R), to_sx(J), to_sx(dJ)},
        {"q", "v"}, {"p", "R", "J", "dJ"})
        .save(out_dir + "/frame_" + std::to_string(k) + ".casadi");
    }
  }
  catch (const std::exception & e)
  {
    std::cerr << "tankctl_bridge: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
