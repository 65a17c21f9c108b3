// Boundary conforming (core/mesh/conform.h): locate the samples on the loop, take or split loop
// edges at them, then remove every loop vertex that is not a sample by re-triangulating its fan.
#include "angiomesh/mesh/conform.h"

#include "angiomesh/util/error.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <numbers>
#include <set>
#include <sstream>
#include <string>

namespace angiomesh::mesh {
namespace {

constexpr const char* kStage = "conform";
using VertexHandle = OpenMesh::VertexHandle;
using HalfedgeHandle = OpenMesh::HalfedgeHandle;
using FaceHandle = OpenMesh::FaceHandle;

Eigen::Vector3d to_eigen(const TriMesh::Point& p) {
  return {p[0], p[1], p[2]};
}

std::string where(const Eigen::Vector3d& p) {
  std::ostringstream s;
  s.precision(6);
  s << "(" << p.x() << ", " << p.y() << ", " << p.z() << ")";
  return s.str();
}

// Where a sample lies on the loop polyline: edge k runs from loop vertex k to loop vertex k + 1.
struct Location {
  size_t edge = 0;
  double t = 0;    // fraction along the edge, [0, 1)
  double arc = 0;  // arc length from loop vertex 0, mm
};

class Conformer {
 public:
  Conformer(const TriMesh& mesh, const ConformOptions& options) : mesh_(mesh), options_(options) {
    if (!(options.snap >= 0 && options.snap < 0.5))
      throw InvalidInput(kStage, "snap must be in [0, 0.5), got " + std::to_string(options.snap));
    if (!(options.max_normal_change_deg > 0 && options.max_normal_change_deg <= 180))
      throw InvalidInput(kStage, "max_normal_change_deg must be in (0, 180]");
    if (!(options.on_loop_tolerance >= 0))
      throw InvalidInput(kStage, "on_loop_tolerance must be >= 0");
    min_cos_ = std::cos(options.max_normal_change_deg * std::numbers::pi / 180);
    mesh_.add_property(reference_normal_);
    mesh_.add_property(input_index_);
    mesh_.add_property(sample_index_);
    for (auto f : mesh_.faces()) set_reference(f, normal(f));
    for (auto v : mesh_.vertices()) {
      mesh_.property(input_index_, v) = v.idx();
      mesh_.property(sample_index_, v) = -1;
    }
  }

  // Checks that every loop is a boundary loop of the input and that no vertex is on two loops.
  void validate(const std::vector<std::vector<int32_t>>& loops) const {
    std::set<int32_t> seen;
    for (size_t l = 0; l < loops.size(); ++l) {
      const auto& loop = loops[l];
      const std::string name = "loop " + std::to_string(l);
      if (loop.size() < 3)
        throw InvalidInput(kStage, name + " has " + std::to_string(loop.size()) + " vertices");
      for (size_t k = 0; k < loop.size(); ++k) {
        const int32_t a = loop[k], b = loop[(k + 1) % loop.size()];
        for (const int32_t v : {a}) {
          if (v < 0 || size_t(v) >= mesh_.n_vertices())
            throw InvalidInput(kStage, name + ": vertex " + std::to_string(v) + " out of range");
          if (!seen.insert(v).second)
            throw InvalidInput(kStage, name + ": vertex " + std::to_string(v) +
                                           " appears twice (in this loop or another)");
        }
        if (b < 0 || size_t(b) >= mesh_.n_vertices())
          throw InvalidInput(kStage, name + ": vertex " + std::to_string(b) + " out of range");
        const HalfedgeHandle h = mesh_.find_halfedge(VertexHandle(a), VertexHandle(b));
        if (!h.is_valid() || !mesh_.is_boundary(h))
          throw InvalidInput(kStage, name + ": " + std::to_string(a) + " -> " + std::to_string(b) +
                                         " is not a boundary halfedge (the loop must follow "
                                         "the halfedges without a face)");
      }
    }
  }

  // Steps 1-3 for one loop; returns the sample vertices in order.
  std::vector<VertexHandle> conform(const std::vector<int32_t>& loop_ids,
                                    const std::vector<Eigen::Vector3d>& samples,
                                    int32_t first_sample, const std::string& name) {
    if (samples.size() < 3)
      throw InvalidInput(
          kStage, name + ": needs at least 3 samples, got " + std::to_string(samples.size()));
    std::vector<VertexHandle> loop;
    for (const int32_t v : loop_ids) loop.emplace_back(v);
    const std::vector<Location> at = locate(loop, samples, name);
    std::vector<VertexHandle> vertex_of = take_or_split(loop, samples, at);
    for (size_t i = 0; i < samples.size(); ++i)
      mesh_.property(sample_index_, vertex_of[i]) = first_sample + int32_t(i);
    remove_non_samples(loop, vertex_of, name);
    return vertex_of;
  }

  ConformResult finish(size_t n_samples, size_t n_input) {
    ConformResult r;
    mesh_.garbage_collection();
    r.sample_vertex.assign(n_samples, -1);
    r.new_vertex.assign(n_input, -1);
    for (auto v : mesh_.vertices()) {
      const int32_t input = mesh_.property(input_index_, v);
      const int32_t sample = mesh_.property(sample_index_, v);
      if (input >= 0) r.new_vertex[size_t(input)] = v.idx();
      if (sample >= 0) r.sample_vertex[size_t(sample)] = v.idx();
    }
    mesh_.remove_property(reference_normal_);
    mesh_.remove_property(input_index_);
    mesh_.remove_property(sample_index_);
    r.split = split_;
    r.collapsed = collapsed_;
    r.snapped = snapped_;
    r.mesh = std::move(mesh_);
    return r;
  }

 private:
  Eigen::Vector3d point(VertexHandle v) const { return to_eigen(mesh_.point(v)); }
  Eigen::Vector3d reference(FaceHandle f) const {
    const auto& n = mesh_.property(reference_normal_, f);
    return {n[0], n[1], n[2]};
  }
  void set_reference(FaceHandle f, const Eigen::Vector3d& n) {
    mesh_.property(reference_normal_, f) = {n.x(), n.y(), n.z()};
  }

  // Unit normal of a face from its corners (zero when degenerate).
  Eigen::Vector3d normal(FaceHandle f) const {
    auto it = mesh_.cfv_begin(f);
    const Eigen::Vector3d a = point(*it++), b = point(*it++), c = point(*it);
    const Eigen::Vector3d n = (b - a).cross(c - a);
    return n.norm() > 0 ? Eigen::Vector3d(n.normalized()) : Eigen::Vector3d::Zero();
  }

  // A triangle is acceptable when it is not degenerate (area >= 1e-12 mm², as the mesh report
  // counts them) and its normal is within max_normal_change_deg of `reference`.
  bool acceptable(const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c,
                  const Eigen::Vector3d& reference) const {
    const Eigen::Vector3d n = (b - a).cross(c - a);
    const double twice_area = n.norm();
    if (!(0.5 * twice_area >= 1e-12)) return false;
    return n.dot(reference) >= min_cos_ * twice_area * reference.norm();
  }

  // 1. Each sample's nearest point on the loop polyline, then the order check.
  std::vector<Location> locate(const std::vector<VertexHandle>& loop,
                               const std::vector<Eigen::Vector3d>& samples,
                               const std::string& name) const {
    const size_t n = loop.size();
    std::vector<double> start(n + 1, 0.0);
    for (size_t k = 0; k < n; ++k)
      start[k + 1] = start[k] + (point(loop[(k + 1) % n]) - point(loop[k])).norm();
    const double length = start[n];
    const double tolerance = std::max(1e-9, options_.on_loop_tolerance * length / double(n));
    std::vector<Location> at(samples.size());
    for (size_t i = 0; i < samples.size(); ++i) {
      const Eigen::Vector3d& s = samples[i];
      if (!s.allFinite())
        throw InvalidInput(kStage, name + ": sample " + std::to_string(i) + " is not finite");
      double best = std::numeric_limits<double>::infinity();
      for (size_t k = 0; k < n; ++k) {
        const Eigen::Vector3d p = point(loop[k]), e = point(loop[(k + 1) % n]) - p;
        const double ee = e.squaredNorm();
        const double t = ee > 0 ? std::clamp((s - p).dot(e) / ee, 0.0, 1.0) : 0.0;
        const double d = (p + t * e - s).norm();
        if (d < best) {
          best = d;
          at[i] = {k, t, 0};
        }
      }
      if (best > tolerance)
        throw InvalidInput(kStage, name + ": sample " + std::to_string(i) + " at " + where(s) +
                                       " is " + std::to_string(best) +
                                       " mm from the loop polyline (tolerance " +
                                       std::to_string(tolerance) + " mm)");
      if (at[i].t >= 1) at[i] = {(at[i].edge + 1) % n, 0.0, 0};
      at[i].arc = start[at[i].edge] + at[i].t * (start[at[i].edge + 1] - start[at[i].edge]);
    }
    // In loop order the arcs increase except for exactly one wrap-around.
    int wraps = 0;
    for (size_t i = 0; i < samples.size(); ++i) {
      const size_t j = (i + 1) % samples.size();
      if ((samples[j] - samples[i]).norm() <= tolerance)
        throw InvalidInput(kStage, name + ": samples " + std::to_string(i) + " and " +
                                       std::to_string(j) + " coincide at " + where(samples[i]));
      if (at[j].arc <= at[i].arc) ++wraps;
    }
    if (wraps != 1)
      throw InvalidInput(kStage, name + ": the samples are out of order (they go " +
                                     std::to_string(wraps) +
                                     " times backwards along the loop; must be once, at the "
                                     "wrap-around)");
    return at;
  }

  // 2. A loop vertex takes its nearest sample when that one is within `snap` of it (and moving
  // the vertex there keeps its triangles acceptable); the other samples split the edge they lie
  // on. Nearest first, so the samples stay in loop order.
  std::vector<VertexHandle> take_or_split(const std::vector<VertexHandle>& loop,
                                          const std::vector<Eigen::Vector3d>& samples,
                                          const std::vector<Location>& at) {
    const size_t n = loop.size();
    std::vector<VertexHandle> vertex_of(samples.size());
    auto length = [&](size_t k) { return (point(loop[(k + 1) % n]) - point(loop[k])).norm(); };
    struct Candidate {
      double distance;
      size_t sample, vertex;
    };
    std::vector<Candidate> candidates;
    for (size_t i = 0; i < samples.size(); ++i) {
      const size_t k0 = at[i].edge, k1 = (k0 + 1) % n;
      const double d0 = at[i].t * length(k0), d1 = (1 - at[i].t) * length(k0);
      const size_t k = d0 <= d1 ? k0 : k1;
      const double d = std::min(d0, d1);
      if (d == 0 || d <= options_.snap * std::min(length(k), length((k + n - 1) % n)))
        candidates.push_back({d, i, k});
    }
    std::sort(candidates.begin(), candidates.end(), [](const Candidate& x, const Candidate& y) {
      return x.distance < y.distance || (x.distance == y.distance && x.sample < y.sample);
    });
    std::vector<char> taken(n, 0);
    for (const Candidate& c : candidates) {
      if (taken[c.vertex]) continue;
      const VertexHandle v = loop[c.vertex];
      if (c.distance > 0 && !can_move(v, samples[c.sample])) continue;
      taken[c.vertex] = 1;
      vertex_of[c.sample] = v;
      const Eigen::Vector3d& p = samples[c.sample];
      mesh_.set_point(v, TriMesh::Point(p.x(), p.y(), p.z()));
      ++snapped_;
    }
    // Split each edge at its remaining samples, in order along it.
    std::vector<std::vector<std::pair<double, size_t>>> on_edge(n);
    for (size_t i = 0; i < samples.size(); ++i) {
      if (!vertex_of[i].is_valid()) on_edge[at[i].edge].emplace_back(at[i].t, i);
    }
    for (size_t k = 0; k < n; ++k) {
      std::sort(on_edge[k].begin(), on_edge[k].end());
      VertexHandle from = loop[k];
      const VertexHandle to = loop[(k + 1) % n];
      for (const auto& [t, i] : on_edge[k]) {
        const HalfedgeHandle h = mesh_.find_halfedge(from, to);
        if (!h.is_valid() || !mesh_.is_boundary(h))
          throw InternalError(
              kStage, "sample " + std::to_string(i) + ": lost the boundary edge it lies on");
        const Eigen::Vector3d& p = samples[i];
        const VertexHandle x = mesh_.add_vertex(TriMesh::Point(p.x(), p.y(), p.z()));
        mesh_.split_copy(mesh_.edge_handle(h), x);  // copies the face's reference normal
        mesh_.property(input_index_, x) = -1;
        mesh_.property(sample_index_, x) = -1;
        vertex_of[i] = x;
        from = x;
        ++split_;
      }
    }
    return vertex_of;
  }

  // Whether moving v to p keeps every triangle around it acceptable.
  bool can_move(VertexHandle v, const Eigen::Vector3d& p) const {
    for (auto f : mesh_.vf_range(v)) {
      std::array<Eigen::Vector3d, 3> c;
      int i = 0;
      for (auto u : mesh_.fv_range(f)) c[size_t(i++)] = u == v ? p : point(u);
      if (!acceptable(c[0], c[1], c[2], reference(f))) return false;
    }
    return true;
  }

  // 3. Removes every loop vertex that is not a sample. A vertex whose fan has no acceptable
  // re-triangulation now is retried after its neighbours went.
  void remove_non_samples(const std::vector<VertexHandle>& loop,
                          const std::vector<VertexHandle>& vertex_of, const std::string& name) {
    std::vector<VertexHandle> pending;
    std::set<int> samples;
    for (const VertexHandle v : vertex_of) samples.insert(v.idx());
    for (const VertexHandle v : loop) {
      if (samples.count(v.idx()) == 0) pending.push_back(v);
    }
    while (!pending.empty()) {
      std::vector<VertexHandle> failed;
      for (const VertexHandle v : pending) {
        if (!remove(v)) failed.push_back(v);
      }
      if (failed.size() == pending.size()) {
        throw InternalError(kStage, name + ": cannot remove loop vertex " +
                                        std::to_string(mesh_.property(input_index_, failed[0])) +
                                        " at " + where(point(failed[0])) +
                                        " without inverting or degenerating a triangle or "
                                        "breaking manifoldness (" +
                                        std::to_string(failed.size()) + " such vertices)");
      }
      pending = std::move(failed);
    }
  }

  // Removes boundary vertex v and re-triangulates its fan's rim a = p_0, ..., p_r-1 = c (a and c
  // its neighbours on the loop) with the new boundary edge a -> c. Dynamic programming over all
  // triangulations of the rim polygon: the best smallest triangle quality (4√3·area / Σ edge²)
  // among triangulations whose triangles are all acceptable against the fan's mean normal and add
  // no edge the mesh already has. Returns false (mesh untouched) when there is none.
  bool remove(VertexHandle v) {
    HalfedgeHandle out;  // the boundary halfedge v -> c
    for (auto h : mesh_.voh_range(v)) {
      if (mesh_.is_boundary(h)) {
        if (out.is_valid()) return false;  // v is on two holes
        out = h;
      }
    }
    if (!out.is_valid()) return false;
    const VertexHandle c = mesh_.to_vertex_handle(out);
    const VertexHandle a = mesh_.from_vertex_handle(mesh_.prev_halfedge_handle(out));
    // The fan from the spoke v -> a round to v -> c: faces (v, p_i, p_i+1).
    std::vector<VertexHandle> rim{a};
    std::vector<FaceHandle> fan;
    HalfedgeHandle h = mesh_.find_halfedge(v, a);
    if (!h.is_valid() || mesh_.is_boundary(h)) return false;
    while (true) {
      fan.push_back(mesh_.face_handle(h));
      const VertexHandle u = mesh_.to_vertex_handle(mesh_.next_halfedge_handle(h));
      rim.push_back(u);
      if (u == c) break;
      h = mesh_.opposite_halfedge_handle(mesh_.prev_halfedge_handle(h));
      if (mesh_.is_boundary(h) || fan.size() > mesh_.n_faces()) return false;
    }
    const size_t r = rim.size();
    for (size_t i = 0; i < r; ++i) {
      for (size_t j = i + 1; j < r; ++j) {
        if (rim[i] == rim[j]) return false;  // the fan touches itself
      }
    }
    if (r == 2) return remove_ear(v, fan[0], a, c);
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (const FaceHandle f : fan) {
      mean += reference(f) * mesh_.calc_face_area(f);
    }
    if (!(mean.norm() > 0)) return false;
    mean.normalize();
    // allowed(i, j): the rim edge, or a new edge (diagonal or the new boundary a - c).
    auto allowed = [&](size_t i, size_t j) {
      return j == i + 1 || !mesh_.find_halfedge(rim[i], rim[j]).is_valid();
    };
    if (!allowed(0, r - 1)) return false;
    constexpr double kNone = -1;
    std::vector<double> best(r * r, kNone);
    std::vector<size_t> apex(r * r, 0);
    for (size_t i = 0; i + 1 < r; ++i) best[i * r + i + 1] = std::numeric_limits<double>::max();
    for (size_t span = 2; span < r; ++span) {
      for (size_t i = 0; i + span < r; ++i) {
        const size_t j = i + span;
        if (!allowed(i, j)) continue;
        for (size_t m = i + 1; m < j; ++m) {
          const double q = std::min(best[i * r + m], best[m * r + j]);
          if (q <= kNone) continue;
          const Eigen::Vector3d pi = point(rim[i]), pm = point(rim[m]), pj = point(rim[j]);
          if (!acceptable(pi, pm, pj, mean)) continue;
          const double area2 = (pm - pi).cross(pj - pi).norm();
          const double quality =
              2 * std::sqrt(3.0) * area2 /
              ((pm - pi).squaredNorm() + (pj - pm).squaredNorm() + (pi - pj).squaredNorm());
          const double value = std::min(q, quality);
          if (value > best[i * r + j]) {
            best[i * r + j] = value;
            apex[i * r + j] = m;
          }
        }
      }
    }
    if (best[r - 1] <= kNone) return false;
    std::vector<std::array<VertexHandle, 3>> triangles;
    std::vector<std::pair<size_t, size_t>> todo{{0, r - 1}};
    while (!todo.empty()) {
      const auto [i, j] = todo.back();
      todo.pop_back();
      if (j == i + 1) continue;
      const size_t m = apex[i * r + j];
      triangles.push_back({rim[i], rim[m], rim[j]});
      todo.emplace_back(i, m);
      todo.emplace_back(m, j);
    }
    for (const FaceHandle f : fan) mesh_.delete_face(f, false);
    mesh_.delete_vertex(v, false);
    for (const auto& t : triangles) {
      const FaceHandle f = mesh_.add_face(t[0], t[1], t[2]);
      if (!f.is_valid())
        throw InternalError(kStage, "re-triangulating the fan of the loop vertex at " +
                                        where(point(rim[0])) + " made a non-manifold face");
      set_reference(f, mean);
    }
    ++collapsed_;
    return true;
  }

  // A vertex with a single triangle (a, v, c): the triangle goes and a -> c becomes boundary,
  // unless that edge has no other face (the piece would fall apart).
  bool remove_ear(VertexHandle v, FaceHandle f, VertexHandle a, VertexHandle c) {
    const HalfedgeHandle ca = mesh_.find_halfedge(c, a);
    if (!ca.is_valid() || mesh_.is_boundary(ca)) return false;
    mesh_.delete_face(f, false);
    mesh_.delete_vertex(v, false);
    ++collapsed_;
    return true;
  }

  TriMesh mesh_;
  ConformOptions options_;
  double min_cos_ = 0.5;
  OpenMesh::FPropHandleT<std::array<double, 3>> reference_normal_;  // the normal before any change
  OpenMesh::VPropHandleT<int32_t> input_index_;
  OpenMesh::VPropHandleT<int32_t> sample_index_;
  int64_t split_ = 0, collapsed_ = 0, snapped_ = 0;
};

}  // namespace

ConformResult conform_boundaries(const TriMesh& mesh,
                                 const std::vector<std::vector<int32_t>>& loops,
                                 const std::vector<std::vector<Eigen::Vector3d>>& samples,
                                 const ConformOptions& options) {
  if (loops.size() != samples.size())
    throw InvalidInput(kStage, std::to_string(loops.size()) + " loops but " +
                                   std::to_string(samples.size()) + " sample lists");
  Conformer conformer(mesh, options);
  conformer.validate(loops);
  int32_t first = 0;
  for (size_t l = 0; l < loops.size(); ++l) {
    conformer.conform(loops[l], samples[l], first, "loop " + std::to_string(l));
    first += int32_t(samples[l].size());
  }
  ConformResult r = conformer.finish(size_t(first), mesh.n_vertices());
  spdlog::debug("conform: {} loops, {} samples; {} edges split, {} loop vertices taken, {} removed",
                loops.size(), first, r.split, r.snapped, r.collapsed);
  return r;
}

ConformResult conform_boundary(const TriMesh& mesh, const std::vector<int32_t>& loop,
                               const std::vector<Eigen::Vector3d>& samples,
                               const ConformOptions& options) {
  return conform_boundaries(mesh, {loop}, {samples}, options);
}

}  // namespace angiomesh::mesh
