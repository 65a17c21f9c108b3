#include "angiomesh/junctions/cross_field.h"

#include "angiomesh/junctions/patch_internal.h"
#include "angiomesh/util/error.h"

#include <Eigen/SparseCholesky>
#include <Eigen/SparseCore>
#include <spdlog/spdlog.h>

#include <chrono>
#include <cmath>
#include <complex>
#include <numbers>

namespace angiomesh::junctions {
namespace {

using Complex = std::complex<double>;
using Eigen::Vector3d;
constexpr double kQuarter = std::numbers::pi / 2;

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// Angle of the 3D tangent vector t in face f's frame.
double angle_in(const CrossField& field, int32_t f, const Vector3d& t) {
  return std::atan2(t.dot(field.frame_y[size_t(f)]), t.dot(field.frame_x[size_t(f)]));
}

// x wrapped to [−π/4, π/4]: the offset of an angle from the nearest cross branch.
double wrap_quarter(double x) { return x - kQuarter * std::round(x / kQuarter); }

class FieldSolver {
 public:
  FieldSolver(const TriMesh& mesh, const CrossFieldOptions& options)
      : mesh_(mesh), options_(options) {}

  CrossField run() {
    check_input();
    frames();
    transports();
    boundary_constraints();
    const auto t0 = std::chrono::steady_clock::now();
    if (free_.size() == u_.size()) smallest_eigenvector();
    else constrained_solve();
    field_.solve_seconds = seconds_since(t0);
    const auto t1 = std::chrono::steady_clock::now();
    unit_length_smoothing();
    field_.smoothing_seconds = seconds_since(t1);
    field_.theta.resize(u_.size());
    for (size_t f = 0; f < u_.size(); ++f) field_.theta[f] = std::arg(u_[f]) / 4;
    update_jumps_and_singularities(mesh_, field_);
    return std::move(field_);
  }

 private:
  void check_input() {
    if (mesh_.n_faces() == 0) throw InvalidInput("junctions", "cross field: the patch has no faces");
    if (options_.smoothing_sweeps < 0 || options_.smoothing_sweeps > 100000)
      throw InvalidInput("junctions", "cross field: smoothing_sweeps " +
                                          std::to_string(options_.smoothing_sweeps) +
                                          " is outside [0, 100000]");
    for (auto f : mesh_.faces())
      if (mesh_.valence(f) != 3)
        throw InvalidInput("junctions", "cross field: face " + std::to_string(f.idx()) +
                                            " is not a triangle");
  }

  void frames() {
    const size_t nf = mesh_.n_faces();
    field_.frame_x.resize(nf);
    field_.frame_y.resize(nf);
    area_.resize(nf);
    double h2 = 0;
    for (auto e : mesh_.edges()) h2 += mesh_.calc_edge_sqr_length(e);
    h2 /= double(std::max<size_t>(1, mesh_.n_edges()));
    for (auto f : mesh_.faces()) {
      const auto tri = face_points(mesh_, f);
      const Vector3d a = tri[1] - tri[0], b = tri[2] - tri[0];
      const Vector3d n = a.cross(b);
      area_[size_t(f.idx())] = n.norm() / 2;
      if (!(n.norm() / 2 > 1e-14 * h2))
        throw InvalidInput("junctions", "cross field: face " + std::to_string(f.idx()) +
                                            " is degenerate (zero area)");
      field_.frame_x[size_t(f.idx())] = a.normalized();
      field_.frame_y[size_t(f.idx())] = n.normalized().cross(a.normalized());
    }
  }

  void transports() {
    field_.transport.assign(mesh_.n_edges(), 0.0);
    weight_.assign(mesh_.n_edges(), 0.0);
    for (auto e : mesh_.edges()) {
      if (mesh_.is_boundary(e)) continue;
      const auto h0 = mesh_.halfedge_handle(e, 0), h1 = mesh_.halfedge_handle(e, 1);
      const int32_t f0 = mesh_.face_handle(h0).idx(), f1 = mesh_.face_handle(h1).idx();
      const Vector3d t = to_eigen(mesh_.calc_edge_vector(h0));
      field_.transport[size_t(e.idx())] = angle_in(field_, f0, t) - angle_in(field_, f1, t);
      weight_[size_t(e.idx())] = t.squaredNorm() / (area_[size_t(f0)] + area_[size_t(f1)]);
    }
  }

  // Faces with a boundary edge take the representation vector of that edge's direction.
  void boundary_constraints() {
    const size_t nf = mesh_.n_faces();
    u_.assign(nf, Complex(1, 0));
    field_.constrained.assign(nf, 0);
    free_index_.assign(nf, -1);
    for (auto f : mesh_.faces()) {
      Complex sum(0, 0);
      int boundary_edges = 0;
      for (auto h : mesh_.fh_range(f)) {
        if (!mesh_.is_boundary(mesh_.opposite_halfedge_handle(h))) continue;
        ++boundary_edges;
        const double a = angle_in(field_, f.idx(), to_eigen(mesh_.calc_edge_vector(h)));
        sum += std::polar(1.0, 4 * a);
      }
      if (boundary_edges == 3)
        throw InvalidInput("junctions", "cross field: face " + std::to_string(f.idx()) +
                                            " has three boundary edges (an isolated triangle)");
      if (boundary_edges == 0) {
        free_index_[size_t(f.idx())] = int32_t(free_.size());
        free_.push_back(f.idx());
        continue;
      }
      // Two boundary edges at a right angle cancel in the sum; the first edge decides then.
      if (std::abs(sum) < 1e-9) {
        for (auto h : mesh_.fh_range(f))
          if (mesh_.is_boundary(mesh_.opposite_halfedge_handle(h))) {
            sum = std::polar(1.0, 4 * angle_in(field_, f.idx(),
                                               to_eigen(mesh_.calc_edge_vector(h))));
            break;
          }
      }
      u_[size_t(f.idx())] = sum / std::abs(sum);
      field_.constrained[size_t(f.idx())] = 1;
    }
  }

  // For each interior edge (f0, f1): E += w |u_f0 − r u_f1|², r = e^{4iρ}. Calls
  // add(i, j, c) for the Hermitian entries H_ij += c with i, j face indices.
  template <class Add>
  void hermitian_entries(Add&& add) const {
    for (auto e : mesh_.edges()) {
      if (mesh_.is_boundary(e)) continue;
      const int32_t f0 = mesh_.face_handle(mesh_.halfedge_handle(e, 0)).idx();
      const int32_t f1 = mesh_.face_handle(mesh_.halfedge_handle(e, 1)).idx();
      const double w = weight_[size_t(e.idx())];
      const Complex r = std::polar(1.0, 4 * field_.transport[size_t(e.idx())]);
      add(f0, f0, Complex(w, 0));
      add(f1, f1, Complex(w, 0));
      add(f0, f1, -w * r);
      add(f1, f0, -w * std::conj(r));
    }
  }

  // Real 2n×2n form of a Hermitian matrix on the free faces: z = x + iy per face.
  static void push_block(std::vector<Eigen::Triplet<double>>& t, int32_t i, int32_t j, Complex c) {
    t.emplace_back(2 * i, 2 * j, c.real());
    t.emplace_back(2 * i, 2 * j + 1, -c.imag());
    t.emplace_back(2 * i + 1, 2 * j, c.imag());
    t.emplace_back(2 * i + 1, 2 * j + 1, c.real());
  }

  void constrained_solve() {
    const int32_t n = int32_t(free_.size());
    if (n == 0) return;
    std::vector<Eigen::Triplet<double>> triplets;
    Eigen::VectorXd b = Eigen::VectorXd::Zero(2 * n);
    hermitian_entries([&](int32_t fi, int32_t fj, Complex c) {
      const int32_t i = free_index_[size_t(fi)], j = free_index_[size_t(fj)];
      if (i < 0) return;
      if (j >= 0) {
        push_block(triplets, i, j, c);
      } else {
        const Complex v = -c * u_[size_t(fj)];
        b[2 * i] += v.real();
        b[2 * i + 1] += v.imag();
      }
    });
    Eigen::SparseMatrix<double> A(2 * n, 2 * n);
    A.setFromTriplets(triplets.begin(), triplets.end());
    Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt(A);
    if (ldlt.info() != Eigen::Success)
      throw InternalError("junctions", "cross field: the factorisation of the smoothness "
                                       "energy failed (a face without a path to the boundary?)");
    const Eigen::VectorXd z = ldlt.solve(b);
    for (int32_t i = 0; i < n; ++i) u_[size_t(free_[size_t(i)])] = Complex(z[2 * i], z[2 * i + 1]);
  }

  // Closed patch: Knöppel et al.'s smallest eigenvector of H u = λ M u (M = face areas), by
  // inverse iteration on H + εM from a deterministic start.
  void smallest_eigenvector() {
    const int32_t n = int32_t(u_.size());
    std::vector<Eigen::Triplet<double>> triplets;
    hermitian_entries([&](int32_t i, int32_t j, Complex c) { push_block(triplets, i, j, c); });
    double total_area = 0;
    for (double a : area_) total_area += a;
    Eigen::SparseMatrix<double> A(2 * n, 2 * n);
    A.setFromTriplets(triplets.begin(), triplets.end());
    double trace = 0;
    for (int k = 0; k < A.outerSize(); ++k) trace += A.coeff(k, k);
    const double eps = 1e-8 * trace / (2 * total_area);
    for (int32_t i = 0; i < n; ++i) {
      A.coeffRef(2 * i, 2 * i) += eps * area_[size_t(i)];
      A.coeffRef(2 * i + 1, 2 * i + 1) += eps * area_[size_t(i)];
    }
    Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt(A);
    if (ldlt.info() != Eigen::Success)
      throw InternalError("junctions", "cross field: the factorisation failed on a closed patch");
    Eigen::VectorXd z = Eigen::VectorXd::Ones(2 * n);
    for (int it = 0; it < 30; ++it) {
      Eigen::VectorXd mz = z;
      for (int32_t i = 0; i < n; ++i) mz.segment<2>(2 * i) *= area_[size_t(i)];
      z = ldlt.solve(mz);
      z /= z.norm();
    }
    for (int32_t i = 0; i < n; ++i) u_[size_t(i)] = Complex(z[2 * i], z[2 * i + 1]);
  }

  void unit_length_smoothing() {
    for (auto& u : u_)
      if (std::abs(u) > 1e-300) u /= std::abs(u);
    for (int sweep = 0; sweep < options_.smoothing_sweeps; ++sweep) {
      for (int32_t f : free_) {
        Complex s(0, 0);
        for (auto h : mesh_.fh_range(OpenMesh::FaceHandle(f))) {
          const auto e = mesh_.edge_handle(h);
          if (mesh_.is_boundary(e)) continue;
          const auto hf = mesh_.halfedge_handle(e, 0);
          const bool f_is_f0 = mesh_.face_handle(hf).idx() == f;
          const int32_t g = mesh_.face_handle(mesh_.opposite_halfedge_handle(h)).idx();
          const double rho = f_is_f0 ? field_.transport[size_t(e.idx())]
                                     : -field_.transport[size_t(e.idx())];
          s += weight_[size_t(e.idx())] * std::polar(1.0, 4 * rho) * u_[size_t(g)];
        }
        if (std::abs(s) > 1e-300) u_[size_t(f)] = s / std::abs(s);
      }
    }
  }

  const TriMesh& mesh_;
  const CrossFieldOptions& options_;
  CrossField field_;
  std::vector<double> area_, weight_;
  std::vector<Complex> u_;
  std::vector<int32_t> free_, free_index_;
};

}  // namespace

Vector3d direction(const CrossField& field, int32_t face) {
  const double t = field.theta[size_t(face)];
  return std::cos(t) * field.frame_x[size_t(face)] + std::sin(t) * field.frame_y[size_t(face)];
}

void update_jumps_and_singularities(const TriMesh& mesh, CrossField& field) {
  field.period_jump.assign(mesh.n_edges(), 0);
  for (auto e : mesh.edges()) {
    if (mesh.is_boundary(e)) continue;
    const int32_t f0 = mesh.face_handle(mesh.halfedge_handle(e, 0)).idx();
    const int32_t f1 = mesh.face_handle(mesh.halfedge_handle(e, 1)).idx();
    const double jump =
        field.theta[size_t(f1)] + field.transport[size_t(e.idx())] - field.theta[size_t(f0)];
    field.period_jump[size_t(e.idx())] = int32_t(std::lround(jump / kQuarter));
  }
  // The field's turn from face a to its neighbour across the edge of halfedge h (h in a).
  auto turn = [&](OpenMesh::SmartHalfedgeHandle h) {
    const auto e = h.edge();
    const int32_t f0 = mesh.face_handle(mesh.halfedge_handle(e, 0)).idx();
    const int32_t f1 = mesh.face_handle(mesh.halfedge_handle(e, 1)).idx();
    const double d = field.theta[size_t(f1)] + field.transport[size_t(e.idx())] -
                     field.theta[size_t(f0)] - kQuarter * field.period_jump[size_t(e.idx())];
    return h.face().idx() == f0 ? d : -d;
  };
  auto residual = [&](OpenMesh::SmartHalfedgeHandle h) {  // h interior, on a boundary edge
    const int32_t f = h.face().idx();
    return wrap_quarter(field.theta[size_t(f)] -
                        angle_in(field, f, to_eigen(mesh.calc_edge_vector(h))));
  };
  field.singularities.clear();
  for (auto v : mesh.vertices()) {
    if (mesh.is_isolated(v)) continue;
    const bool boundary = v.is_boundary();
    OpenMesh::SmartHalfedgeHandle start = v.halfedge();
    double total = 0;
    if (boundary) {
      for (auto h : v.outgoing_halfedges())
        if (h.is_boundary()) start = h.prev().opp();  // interior, along the incoming boundary edge
      total += std::numbers::pi + residual(start);
    } else {
      total += 2 * std::numbers::pi;
    }
    auto h = start;
    for (int guard = 0; guard < 1 << 20; ++guard) {
      const Vector3d a = to_eigen(mesh.calc_edge_vector(h));
      const Vector3d b = -to_eigen(mesh.calc_edge_vector(h.prev()));
      total -= std::atan2(a.cross(b).norm(), a.dot(b));  // the corner angle β
      const auto next = h.prev().opp();
      if (next.is_boundary()) {
        total -= residual(h.prev());
        break;
      }
      total += turn(h.prev());
      h = next;
      if (h == start) break;
    }
    const long quarters = std::lround(total / kQuarter);
    if (std::abs(total - kQuarter * double(quarters)) > 1e-6)
      spdlog::warn("junctions: cross field index at vertex {} is off a quarter by {:.3g}",
                   v.idx(), total - kQuarter * double(quarters));
    if (quarters != 0) field.singularities.push_back({v.idx(), int32_t(quarters), boundary});
  }
}

CrossField cross_field(const TriMesh& patch, const CrossFieldOptions& options) {
  return FieldSolver(patch, options).run();
}

}  // namespace angiomesh::junctions
