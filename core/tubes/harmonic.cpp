// Harmonic field on a tube (core/tubes/harmonic.h; paper §2.3 "Ring generation").
#include "angiomesh/tubes/harmonic.h"

#include "angiomesh/util/error.h"

#include <Eigen/SparseCholesky>
#include <Eigen/SparseCore>

#include <algorithm>
#include <cmath>

namespace angiomesh::tubes {
namespace {

constexpr const char* kStage = "tubes";
// Smallest edge weight kept: keeps the system positive definite and every mesh edge coupling its
// two vertices (a strict convex combination, hence no local extremum on the mesh's edges).
constexpr double kMinWeight = 1e-6;

int32_t next(int32_t s) {
  return s - s % 3 + (s % 3 + 1) % 3;
}
int32_t prev(int32_t s) {
  return s - s % 3 + (s % 3 + 2) % 3;
}

// cot of the angle opposite side c in a triangle with sides a, b, c (law of cosines over twice
// Heron's area; the area is floored so slivers give large finite cotangents).
double cot_opposite(double a, double b, double c) {
  const double s = (a + b + c) / 2;
  const double area2 = std::max(s * (s - a) * (s - b) * (s - c), 0.0);
  const double area = std::max(std::sqrt(area2), 1e-12 * (a * a + b * b + c * c));
  return (a * a + b * b - c * c) / (4 * area);
}

// cot of the angle opposite halfedge s inside its face.
double cot_at(const Triangulation& t, int32_t s) {
  return cot_opposite(t.length[next(s)], t.length[prev(s)], t.length[s]);
}

// Flips the interior edge of halfedge s if it is not locally Delaunay (the two opposite angles sum
// to more than π). Returns whether it flipped. Faces (a,b,c) and (b,a,d) become (c,a,d), (d,b,c).
bool flip_if_not_delaunay(Triangulation& t, int32_t s) {
  const int32_t u = t.twin[s];
  if (u < 0) return false;
  if (cot_at(t, s) + cot_at(t, u) >= -1e-12) return false;
  const int32_t f0 = s / 3, f1 = u / 3;
  const int32_t a = t.faces[f0][s % 3], b = t.faces[f0][next(s) % 3], c = t.faces[f0][prev(s) % 3];
  const int32_t d = t.faces[f1][prev(u) % 3];
  const int32_t s_bc = next(s), s_ca = prev(s), s_ad = next(u), s_db = prev(u);
  const int32_t x_bc = t.twin[s_bc], x_ca = t.twin[s_ca], x_ad = t.twin[s_ad], x_db = t.twin[s_db];
  // Faces sharing a second edge (a vertex of degree 2 or a folded pair): no flip.
  for (int32_t x : {x_bc, x_ca, x_ad, x_db}) {
    if (x >= 0 && (x / 3 == f0 || x / 3 == f1)) return false;
  }
  if (c == d) return false;
  const double l_ab = t.length[s], l_bc = t.length[s_bc], l_ca = t.length[s_ca];
  const double l_ad = t.length[s_ad], l_db = t.length[s_db];
  // Lay the two triangles out in the plane, ab on the x axis, c above and d below.
  const double xc = (l_ab * l_ab + l_ca * l_ca - l_bc * l_bc) / (2 * l_ab);
  const double yc = std::sqrt(std::max(l_ca * l_ca - xc * xc, 0.0));
  const double xd = (l_ab * l_ab + l_ad * l_ad - l_db * l_db) / (2 * l_ab);
  const double yd = -std::sqrt(std::max(l_ad * l_ad - xd * xd, 0.0));
  const double l_cd = std::hypot(xc - xd, yc - yd);

  auto set = [&t](int32_t slot, int32_t twin, double length) {
    t.twin[slot] = twin;
    t.length[slot] = length;
    if (twin >= 0) t.twin[twin] = slot;
  };
  t.faces[f0] = {c, a, d};
  t.faces[f1] = {d, b, c};
  set(3 * f0 + 0, x_ca, l_ca);
  set(3 * f0 + 1, x_ad, l_ad);
  set(3 * f1 + 0, x_db, l_db);
  set(3 * f1 + 1, x_bc, l_bc);
  t.twin[3 * f0 + 2] = 3 * f1 + 2;
  t.twin[3 * f1 + 2] = 3 * f0 + 2;
  t.length[3 * f0 + 2] = t.length[3 * f1 + 2] = l_cd;
  return true;
}

int64_t make_intrinsic_delaunay(Triangulation& t) {
  int64_t flips = 0;
  // Sweeps in index order (deterministic); the flip algorithm terminates, the cap only guards
  // against round-off cycling on degenerate input.
  for (int pass = 0; pass < 200; ++pass) {
    int64_t pass_flips = 0;
    for (int32_t s = 0; s < static_cast<int32_t>(t.twin.size()); ++s) {
      if (t.twin[s] > s && flip_if_not_delaunay(t, s)) ++pass_flips;
    }
    flips += pass_flips;
    if (pass_flips == 0) break;
  }
  return flips;
}

struct Weights {
  std::vector<int32_t> i, j;
  std::vector<double> w;
  int64_t negative = 0;
};

Weights edge_weights(const Triangulation& t, bool clamp) {
  Weights out;
  for (int32_t s = 0; s < static_cast<int32_t>(t.twin.size()); ++s) {
    const int32_t u = t.twin[s];
    if (u >= 0 && u < s) continue;
    double w = 0.5 * cot_at(t, s) + (u >= 0 ? 0.5 * cot_at(t, u) : 0.0);
    if (u >= 0 && w < 0) ++out.negative;
    if (clamp) w = std::max(w, kMinWeight);
    out.i.push_back(t.faces[s / 3][s % 3]);
    out.j.push_back(t.faces[s / 3][next(s) % 3]);
    out.w.push_back(w);
  }
  return out;
}

std::vector<double> solve(const Triangulation& t, const Weights& weights,
                          const std::vector<double>& boundary, const std::vector<char>& fixed) {
  const int32_t n = t.vertices;
  std::vector<int32_t> unknown(n, -1);
  int32_t free_count = 0;
  for (int32_t v = 0; v < n; ++v) {
    if (!fixed[v]) unknown[v] = free_count++;
  }
  std::vector<double> f = boundary;
  if (free_count == 0) return f;
  std::vector<Eigen::Triplet<double>> triplets;
  triplets.reserve(4 * weights.w.size());
  Eigen::VectorXd rhs = Eigen::VectorXd::Zero(free_count);
  Eigen::VectorXd diagonal = Eigen::VectorXd::Zero(free_count);
  for (size_t e = 0; e < weights.w.size(); ++e) {
    const int32_t a = weights.i[e], b = weights.j[e];
    const double w = weights.w[e];
    const int32_t ua = unknown[a], ub = unknown[b];
    if (ua >= 0) diagonal[ua] += w;
    if (ub >= 0) diagonal[ub] += w;
    if (ua >= 0 && ub >= 0) {
      triplets.emplace_back(ua, ub, -w);
      triplets.emplace_back(ub, ua, -w);
    } else if (ua >= 0) {
      rhs[ua] += w * boundary[b];
    } else if (ub >= 0) {
      rhs[ub] += w * boundary[a];
    }
  }
  for (int32_t k = 0; k < free_count; ++k) triplets.emplace_back(k, k, diagonal[k]);
  Eigen::SparseMatrix<double> L(free_count, free_count);
  L.setFromTriplets(triplets.begin(), triplets.end());
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt(L);
  if (ldlt.info() != Eigen::Success) {
    throw InternalError(kStage, "harmonic field: the Laplacian's Cholesky factorisation failed");
  }
  const Eigen::VectorXd x = ldlt.solve(rhs);
  if (ldlt.info() != Eigen::Success || !x.allFinite()) {
    throw InternalError(kStage, "harmonic field: the Laplace solve failed");
  }
  for (int32_t v = 0; v < n; ++v) {
    if (unknown[v] >= 0) f[v] = x[unknown[v]];
  }
  return f;
}

}  // namespace

Triangulation triangulation(const TriMesh& mesh, std::vector<Eigen::Vector3d>* positions) {
  Triangulation t;
  t.vertices = static_cast<int32_t>(mesh.n_vertices());
  std::vector<int32_t> slot(mesh.n_halfedges(), -1);
  for (const auto fh : mesh.faces()) {
    const int32_t f = static_cast<int32_t>(t.faces.size());
    std::array<int32_t, 3> corners{};
    int k = 0;
    for (const auto h : mesh.fh_range(fh)) {
      if (k == 3) throw InvalidInput(kStage, "tube mesh has a face that is not a triangle");
      corners[k] = mesh.from_vertex_handle(h).idx();
      slot[h.idx()] = 3 * f + k;
      ++k;
    }
    if (k != 3) throw InvalidInput(kStage, "tube mesh has a face that is not a triangle");
    t.faces.push_back(corners);
  }
  t.twin.assign(3 * t.faces.size(), -1);
  t.length.assign(3 * t.faces.size(), 0.0);
  for (const auto fh : mesh.faces()) {
    for (const auto h : mesh.fh_range(fh)) {
      const int32_t s = slot[h.idx()];
      t.twin[s] = slot[mesh.opposite_halfedge_handle(h).idx()];
      t.length[s] =
          (mesh.point(mesh.to_vertex_handle(h)) - mesh.point(mesh.from_vertex_handle(h))).norm();
    }
  }
  if (positions != nullptr) {
    positions->resize(mesh.n_vertices());
    for (const auto vh : mesh.vertices()) {
      const auto& p = mesh.point(vh);
      (*positions)[vh.idx()] = Eigen::Vector3d(p[0], p[1], p[2]);
    }
  }
  return t;
}

HarmonicField harmonic_field(const Triangulation& mesh, const std::vector<int32_t>& zero,
                             const std::vector<int32_t>& one, const HarmonicOptions& options) {
  std::vector<double> boundary(mesh.vertices, 0.5);
  // Vertices no face uses are left out of the system (fixed at 0.5, never read).
  std::vector<char> fixed(mesh.vertices, 1);
  for (const auto& face : mesh.faces) {
    for (int32_t v : face) fixed[v] = 0;
  }
  for (int32_t v : zero) boundary[v] = 0, fixed[v] = 1;
  for (int32_t v : one) boundary[v] = 1, fixed[v] = 1;

  HarmonicField field;
  field.negative_weights = edge_weights(mesh, false).negative;
  switch (options.obtuse) {
    case ObtuseHandling::kNone:
      field.values = solve(mesh, edge_weights(mesh, false), boundary, fixed);
      break;
    case ObtuseHandling::kClamp:
      field.values = solve(mesh, edge_weights(mesh, true), boundary, fixed);
      break;
    case ObtuseHandling::kIntrinsicDelaunay: {
      Triangulation intrinsic = mesh;
      field.flips = make_intrinsic_delaunay(intrinsic);
      field.values = solve(intrinsic, edge_weights(intrinsic, true), boundary, fixed);
      if (local_extrema(mesh, field.values, fixed) > 0) {
        field.values = solve(mesh, edge_weights(mesh, true), boundary, fixed);
        field.clamped_fallback = true;
      }
      break;
    }
  }
  return field;
}

int64_t local_extrema(const Triangulation& mesh, const std::vector<double>& f,
                      const std::vector<char>& fixed) {
  std::vector<char> lower(mesh.vertices, 0), higher(mesh.vertices, 0), used(mesh.vertices, 0);
  for (size_t s = 0; s < mesh.twin.size(); ++s) {
    const int32_t a = mesh.faces[s / 3][s % 3], b = mesh.faces[s / 3][(s % 3 + 1) % 3];
    used[a] = 1;
    if (f[b] < f[a]) lower[a] = 1, higher[b] = 1;
    if (f[b] > f[a]) higher[a] = 1, lower[b] = 1;
  }
  int64_t count = 0;
  for (int32_t v = 0; v < mesh.vertices; ++v) {
    if (used[v] && !fixed[v] && !(lower[v] && higher[v])) ++count;
  }
  return count;
}

}  // namespace angiomesh::tubes
