// Pinocchio's side of the dynamics comparison: the same URDFs, the same pool of random
// states as benches/dynamics.rs (64 states, q in [-3, 3], qd in [-2, 2], qdd in [-5, 5],
// cycled), one call per iteration. Built and run by scripts/pinocchio_bench.sh, which
// runs the criterion bench beside it and prints both.
//
// Prints one line per algorithm: `<robot> <name> <median ns> <min ns>` over batches.
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/parsers/urdf.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <random>
#include <string>
#include <vector>

namespace pin = pinocchio;

struct States {
  std::vector<Eigen::VectorXd> q, qd, qdd;
  size_t k = 0;
  explicit States(int n) {
    std::mt19937_64 rng(42);
    auto gen = [&](double lo, double hi) {
      std::uniform_real_distribution<double> d(lo, hi);
      std::vector<Eigen::VectorXd> v;
      for (int s = 0; s < 64; ++s) {
        Eigen::VectorXd x(n);
        for (int i = 0; i < n; ++i) x[i] = d(rng);
        v.push_back(x);
      }
      return v;
    };
    q = gen(-3, 3);
    qd = gen(-2, 2);
    qdd = gen(-5, 5);
  }
  size_t next() { return k = (k + 1) % q.size(); }
};

// Batches of `iters` calls; the median and the best batch, ns per call.
template <class F>
void time_it(const char* robot, const char* name, F&& f) {
  const int iters = 20000, batches = 41;
  for (int i = 0; i < iters; ++i) f();  // warm-up
  std::vector<double> per_call;
  for (int b = 0; b < batches; ++b) {
    auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < iters; ++i) f();
    auto t1 = std::chrono::steady_clock::now();
    per_call.push_back(std::chrono::duration<double, std::nano>(t1 - t0).count() / iters);
  }
  std::sort(per_call.begin(), per_call.end());
  std::printf("%s %s %.1f %.1f\n", robot, name, per_call[per_call.size() / 2], per_call.front());
}

int main(int argc, char** argv) {
  if (argc != 4) {
    std::fprintf(stderr, "usage: %s ROBOT_NAME URDF TOOL_FRAME\n", argv[0]);
    return 2;
  }
  const char* robot = argv[1];
  pin::Model model;
  pin::urdf::buildModel(argv[2], model);
  if (!model.existFrame(argv[3])) {
    std::fprintf(stderr, "%s: no frame %s\n", argv[2], argv[3]);
    return 1;
  }
  const auto tool = model.getFrameId(argv[3]);
  pin::Data data(model);
  States s(model.nv);
  Eigen::MatrixXd jac = Eigen::MatrixXd::Zero(6, model.nv);
  double sink = 0;

  time_it(robot, "rnea", [&] {
    auto k = s.next();
    sink += pin::rnea(model, data, s.q[k], s.qd[k], s.qdd[k])[0];
  });
  // Pinocchio's CRBA fills the upper triangle; ours returns the full matrix.
  time_it(robot, "crba", [&] {
    auto k = s.next();
    sink += pin::crba(model, data, s.q[k])(0, 0);
  });
  time_it(robot, "crba_world", [&] {
    auto k = s.next();
    sink += pin::crba(model, data, s.q[k], pin::Convention::WORLD)(0, 0);
  });
  time_it(robot, "crba_full", [&] {
    auto k = s.next();
    pin::crba(model, data, s.q[k]);
    data.M.triangularView<Eigen::StrictlyLower>() = data.M.transpose().triangularView<Eigen::StrictlyLower>();
    sink += data.M(1, 0);
  });
  time_it(robot, "coriolis_matrix", [&] {
    auto k = s.next();
    sink += pin::computeCoriolisMatrix(model, data, s.q[k], s.qd[k])(0, 0);
  });
  // ABA takes τ; the states' qdd stand in for a torque vector (the cost does not depend on it).
  time_it(robot, "aba", [&] {
    auto k = s.next();
    sink += pin::aba(model, data, s.q[k], s.qd[k], s.qdd[k])[0];
  });
  time_it(robot, "frame_jacobian", [&] {
    auto k = s.next();
    pin::computeFrameJacobian(model, data, s.q[k], tool, pin::LOCAL_WORLD_ALIGNED, jac);
    sink += jac(0, 0);
  });
  std::fprintf(stderr, "%s: nv = %d, checksum %g\n", robot, model.nv, sink);
  return 0;
}
