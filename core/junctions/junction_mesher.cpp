#include "angiomesh/junctions/junction_mesher.h"

#include "angiomesh/junctions/cross_field.h"
#include "angiomesh/junctions/cut_graph.h"
#include "angiomesh/junctions/parametrisation.h"
#include "angiomesh/junctions/patch_internal.h"
#include "angiomesh/junctions/quad_extraction.h"
#include "angiomesh/mesh/geometry.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/util/error.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <deque>
#include <limits>
#include <map>

namespace angiomesh::junctions {
namespace {

using Eigen::Vector3d;

void check_input(const TriMesh& patch, const std::vector<std::vector<int32_t>>& loops,
                 const JunctionOptions& options) {
  const double h = options.target_edge_length;
  if (!(h > 0) || !std::isfinite(h))
    throw InvalidInput("junctions", "target_edge_length " + std::to_string(h) +
                                        " mm is not a positive finite length");
  if (options.stiffening_iterations < 0 || options.stiffening_iterations > 100)
    throw InvalidInput("junctions", "stiffening_iterations " +
                                        std::to_string(options.stiffening_iterations) +
                                        " is outside [0, 100]");
  if (!(options.retry_edge_length_scale > 0 && options.retry_edge_length_scale <= 1))
    throw InvalidInput("junctions", "retry_edge_length_scale " +
                                        std::to_string(options.retry_edge_length_scale) +
                                        " is outside (0, 1]");
  if (options.retry_max_faces < 0)
    throw InvalidInput("junctions", "retry_max_faces " + std::to_string(options.retry_max_faces) +
                                        " is negative");
  if (!(options.second_retry_edge_length_scale >= 0 &&
        options.second_retry_edge_length_scale <= 1))
    throw InvalidInput("junctions", "second_retry_edge_length_scale " +
                                        std::to_string(options.second_retry_edge_length_scale) +
                                        " is outside [0, 1]");
  if (options.second_retry_max_faces < 0)
    throw InvalidInput("junctions", "second_retry_max_faces " +
                                        std::to_string(options.second_retry_max_faces) +
                                        " is negative");
  check_patch(patch, loops);
}

}  // namespace

// patch_internal.h.
void check_patch(const TriMesh& patch, const std::vector<std::vector<int32_t>>& loops) {
  if (patch.n_faces() == 0) throw InvalidInput("junctions", "the junction patch has no faces");
  for (auto v : patch.vertices())
    if (!patch.is_manifold(v))
      throw InvalidInput("junctions", "the junction patch is not manifold at vertex " +
                                          std::to_string(v.idx()));
  if (const int64_t c = components(patch); c != 1)
    throw InvalidInput("junctions", "the junction patch has " + std::to_string(c) +
                                        " components, not 1");
  const auto actual = loops_of(patch);
  const int64_t k = int64_t(actual.size());
  if (k < 1) throw InvalidInput("junctions", "the junction patch has no boundary loop");
  if (euler(patch) != 2 - k)
    throw InvalidInput("junctions", "the junction patch is not a sphere with " +
                                        std::to_string(k) + " holes (Euler characteristic " +
                                        std::to_string(euler(patch)) + ", expected " +
                                        std::to_string(2 - k) + ")");
  if (int64_t(loops.size()) != k)
    throw InvalidInput("junctions", std::to_string(loops.size()) + " loops given, the patch has " +
                                        std::to_string(k) + " boundary loops");
  std::vector<char> used(patch.n_halfedges(), 0);
  for (size_t i = 0; i < loops.size(); ++i) {
    const auto& loop = loops[i];
    if (loop.size() < 3)
      throw InvalidInput("junctions", "loop " + std::to_string(i) + " has " +
                                          std::to_string(loop.size()) + " vertices, fewer than 3");
    for (size_t j = 0; j < loop.size(); ++j) {
      const int32_t a = loop[j], b = loop[(j + 1) % loop.size()];
      if (a < 0 || b < 0 || size_t(a) >= patch.n_vertices() || size_t(b) >= patch.n_vertices())
        throw InvalidInput("junctions", "loop " + std::to_string(i) + " has vertex index " +
                                            std::to_string(a < 0 || size_t(a) >= patch.n_vertices()
                                                               ? a
                                                               : b) +
                                            " outside the patch");
      const auto he = patch.find_halfedge(OpenMesh::VertexHandle(a), OpenMesh::VertexHandle(b));
      if (!he.is_valid() || !patch.is_boundary(he))
        throw InvalidInput("junctions", "loop " + std::to_string(i) + ": " + std::to_string(a) +
                                            " → " + std::to_string(b) +
                                            " is not a boundary halfedge of the patch");
      if (used[size_t(he.idx())]++)
        throw InvalidInput("junctions", "loop " + std::to_string(i) + " uses the boundary edge " +
                                            std::to_string(a) + " → " + std::to_string(b) +
                                            " a second time");
    }
  }
  // k loops of distinct boundary halfedges, each closed: they cover the boundary iff the counts
  // match.
  size_t boundary = 0, given = 0;
  for (auto hh : patch.halfedges()) boundary += patch.is_boundary(hh);
  for (const auto& loop : loops) given += loop.size();
  if (boundary != given)
    throw InvalidInput("junctions", "the loops have " + std::to_string(given) +
                                        " edges, the patch boundary " + std::to_string(boundary));
}

// patch_internal.h.
std::string quad_patch_failure(const PolyMesh& m, const std::vector<std::vector<int32_t>>& boundary,
                               int64_t k, int64_t other_faces, int64_t inverted_faces,
                               bool concave_counted) {
  if (m.n_faces() == 0) return "the quad mesh is empty (h too large for the patch?)";
  for (auto v : m.vertices())
    if (!m.is_manifold(v)) return "the quad mesh is not manifold at vertex " + std::to_string(v.idx());
  if (const int64_t c = components(m); c != 1)
    return "the quad mesh has " + std::to_string(c) + " components, not 1";
  if (const auto loops = loops_of(m); int64_t(loops.size()) != k)
    return "the quad mesh has " + std::to_string(loops.size()) + " boundary loops, the patch " +
           std::to_string(k);
  if (euler(m) != 2 - k)
    return "the quad mesh has Euler characteristic " + std::to_string(euler(m)) +
           ", expected 2 − k = " + std::to_string(2 - k);
  if (other_faces > 0) return std::to_string(other_faces) + " faces are not quads";
  if (inverted_faces > 0)
    return std::to_string(inverted_faces) +
           " faces are inverted (scaled Jacobian ≤ 0 against the patch normal)";
  // A concave quad passes the test against the patch normal; the final mesh's report (a corner
  // with scaled Jacobian ≤ 0 against the quad's own Newell normal) would reject it.
  if (const auto concave =
          concave_counted ? 0 : mesh::report(mesh::to_soup(m), nullptr, {false}).inverted_faces;
      concave > 0)
    return std::to_string(concave) + " quads are concave or inverted (a corner's scaled "
           "Jacobian ≤ 0 against the quad's normal)";
  size_t mesh_boundary = 0, listed = 0;
  for (auto h : m.halfedges()) mesh_boundary += m.is_boundary(h);
  for (const auto& b : boundary) listed += b.size();
  if (mesh_boundary != listed)
    return "the quad mesh has " + std::to_string(mesh_boundary) + " boundary edges but " +
           std::to_string(listed) + " vertices on the interfaces";
  for (size_t i = 0; i < boundary.size(); ++i) {
    const auto& b = boundary[i];
    if (b.size() < 3)
      return "interface " + std::to_string(i) + " has " + std::to_string(b.size()) +
             " quad vertices, fewer than 3";
    for (size_t j = 0; j < b.size(); ++j) {
      const auto he = m.find_halfedge(PolyMesh::VertexHandle(b[j]),
                                      PolyMesh::VertexHandle(b[(j + 1) % b.size()]));
      if (!he.is_valid() || !m.is_boundary(he))
        return "interface " + std::to_string(i) + ": quad vertices " + std::to_string(b[j]) +
               " and " + std::to_string(b[(j + 1) % b.size()]) +
               " are consecutive on the loop but not a boundary edge of the quad mesh";
    }
  }
  return {};
}

namespace {

double point_segment_distance(const Vector3d& p, const Vector3d& a, const Vector3d& b) {
  const Vector3d e = b - a;
  const double t = std::clamp(e.squaredNorm() > 0 ? (p - a).dot(e) / e.squaredNorm() : 0.0, 0.0,
                              1.0);
  return (p - (a + t * e)).norm();
}

class Mesher {
 public:
  Mesher(const TriMesh& patch, const std::vector<std::vector<int32_t>>& loops,
         const JunctionOptions& options)
      : input_(patch), loops_(loops), options_(options) {}

  JunctionMesh run() {
    const auto t0 = std::chrono::steady_clock::now();
    check_input(input_, loops_, options_);
    patch_ = split_chords(input_);
    const CrossField field = cross_field(patch_);  // §2.3: aligned to the interfaces
    const CutGraph cut = cut_graph(patch_, field);  // to a disk through the singularities
    ParametrisationOptions po;
    po.target_edge_length = options_.target_edge_length;
    po.stiffening_iterations = options_.stiffening_iterations;
    const Parametrisation param = parametrise(patch_, field, cut, po);  // greedy rounding
    QuadExtraction quads = extract_quads(patch_, cut, param);           // QEx
    out_.mesh = std::move(quads.mesh);
    auto& s = out_.stats;
    s.singularities = int64_t(field.singularities.size());
    s.flipped_uv_faces = param.flipped_faces;
    s.parametrisation_seconds = param.seconds;
    s.faces = int64_t(out_.mesh.n_faces());
    s.vertices = int64_t(out_.mesh.n_vertices());
    s.quads = quads.quads;
    s.other_faces = quads.other_faces;
    out_.failure = quads.failure;
    if (out_.failure.empty()) {
      relax(quads);  // straight 3D edges make darts at distorted singularities: smooth them out
      order_boundary(quads);
      measure(quads);
      validate(quads);
    }
    out_.stats.seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (!out_.failure.empty())
      spdlog::debug("junctions: {}-face patch, h {:.3g} mm: {}", patch_.n_faces(),
                    options_.target_edge_length, out_.failure);
    return std::move(out_);
  }

 private:
  void fail(const std::string& what) {
    if (out_.failure.empty()) out_.failure = what;
  }

  // The extracted vertices are exact integer points, but where the map is strongly distorted
  // (around a singularity rounded far from where the field put it) the straight 3D quad edges
  // form darts (a concave corner at the singular vertex). A few damped Laplacian steps of the
  // interior vertices, each projected back onto the patch (nearest point), remove them; the
  // interface vertices stay where they are. Skipped when the mesh has no inverted face.
  void relax(QuadExtraction& q) {
    auto& m = out_.mesh;
    if (count_inverted(q) == 0) return;
    std::vector<std::array<Vector3d, 3>> tri;
    for (auto f : patch_.faces()) tri.push_back(face_points(patch_, f));
    for (int iteration = 0; iteration < kRelaxIterations; ++iteration) {
      std::vector<Vector3d> next(m.n_vertices());
      for (auto v : m.vertices()) {
        next[size_t(v.idx())] = to_eigen(m.point(v));
        if (q.boundary_halfedge[size_t(v.idx())] >= 0 || m.is_boundary(v)) continue;
        Vector3d mean = Vector3d::Zero();
        int n = 0;
        for (auto w : m.vv_range(v)) {
          mean += to_eigen(m.point(w));
          ++n;
        }
        next[size_t(v.idx())] = 0.5 * next[size_t(v.idx())] + 0.5 * mean / std::max(n, 1);
      }
      for (auto v : m.vertices()) {
        if (q.boundary_halfedge[size_t(v.idx())] >= 0 || m.is_boundary(v)) continue;
        const Vector3d p = next[size_t(v.idx())];
        // Nearest point over the faces within kProjectionRings vertex rings of the face the
        // vertex was on: a damped step moves it by less than that (a global search made this
        // O(vertices × patch faces) per step, seconds on a 6k-face patch).
        double best = 1e300;
        for (int32_t f : nearby_faces(q.vertex_face[size_t(v.idx())])) {
          const auto& t = tri[size_t(f)];
          const Vector3d b = mesh::closest_barycentric(p, t[0], t[1], t[2]);
          const Vector3d x = b[0] * t[0] + b[1] * t[1] + b[2] * t[2];
          if ((x - p).squaredNorm() < best) {
            best = (x - p).squaredNorm();
            next[size_t(v.idx())] = x;
            q.vertex_face[size_t(v.idx())] = f;
            q.vertex_barycentric[size_t(v.idx())] = b;
          }
        }
        m.set_point(v, {next[size_t(v.idx())].x(), next[size_t(v.idx())].y(),
                        next[size_t(v.idx())].z()});
      }
      ++out_.stats.relax_iterations;
      if (count_inverted(q) == 0) break;
    }
  }

  // Patch faces sharing a vertex with face f, f included, up to kProjectionRings rings, in
  // ascending order (deterministic).
  std::vector<int32_t> nearby_faces(int32_t f0) const {
    std::vector<int32_t> faces{f0}, frontier{f0};
    std::vector<char>& seen = seen_;
    seen.assign(patch_.n_faces(), 0);
    seen[size_t(f0)] = 1;
    for (int ring = 0; ring < kProjectionRings; ++ring) {
      std::vector<int32_t> next;
      for (int32_t f : frontier)
        for (auto v : patch_.fv_range(OpenMesh::FaceHandle(f)))
          for (auto g : patch_.vf_range(v))
            if (!seen[size_t(g.idx())]) {
              seen[size_t(g.idx())] = 1;
              next.push_back(g.idx());
            }
      faces.insert(faces.end(), next.begin(), next.end());
      frontier = std::move(next);
    }
    std::sort(faces.begin(), faces.end());
    return faces;
  }

  int64_t count_inverted(const QuadExtraction& q) {
    const auto before = out_.stats;
    out_.stats.inverted_faces = 0;
    out_.stats.min_scaled_jacobian = 1;
    scaled_jacobians(q);
    const int64_t n = out_.stats.inverted_faces;
    out_.stats.inverted_faces = before.inverted_faces;
    out_.stats.min_scaled_jacobian = before.min_scaled_jacobian;
    return n;
  }

  // Output boundary vertices per given loop, by (edge position along the loop, parameter).
  void order_boundary(const QuadExtraction& q) {
    std::map<int32_t, std::pair<size_t, size_t>> position;  // boundary halfedge → (loop, index)
    for (size_t i = 0; i < loops_.size(); ++i)
      for (size_t j = 0; j < loops_[i].size(); ++j) {
        const auto h = patch_.find_halfedge(OpenMesh::VertexHandle(loops_[i][j]),
                                            OpenMesh::VertexHandle(loops_[i][(j + 1) %
                                                                             loops_[i].size()]));
        position[h.idx()] = {i, j};
      }
    std::vector<std::vector<std::pair<double, int32_t>>> keyed(loops_.size());
    for (size_t v = 0; v < q.boundary_halfedge.size(); ++v) {
      if (q.boundary_halfedge[v] < 0) continue;
      const auto [i, j] = position.at(q.boundary_halfedge[v]);
      keyed[i].emplace_back(double(j) + q.boundary_parameter[v], int32_t(v));
    }
    out_.boundary.resize(loops_.size());
    for (size_t i = 0; i < loops_.size(); ++i) {
      std::sort(keyed[i].begin(), keyed[i].end());
      for (const auto& [key, v] : keyed[i]) out_.boundary[i].push_back(v);
      out_.stats.boundary_vertices += int64_t(keyed[i].size());
    }
  }

  void measure(const QuadExtraction& q) {
    scaled_jacobians(q);
    if (out_.mesh.n_faces() > 0)
      out_.stats.hausdorff =
          mesh::distance(mesh::to_soup(out_.mesh), mesh::to_soup(patch_)).hausdorff;
  }

  void scaled_jacobians(const QuadExtraction& q) {
    const auto& m = out_.mesh;
    // Patch vertex normals (area-weighted), interpolated at each output vertex.
    std::vector<Vector3d> vertex_normal(patch_.n_vertices(), Vector3d::Zero());
    for (auto f : patch_.faces()) {
      const auto p = face_points(patch_, f);
      const Vector3d n2 = (p[1] - p[0]).cross(p[2] - p[0]);
      for (auto v : patch_.fv_range(f)) vertex_normal[size_t(v.idx())] += n2;
    }
    std::vector<Vector3d> normal(m.n_vertices());
    for (size_t v = 0; v < m.n_vertices(); ++v) {
      Vector3d n = Vector3d::Zero();
      int k = 0;
      for (auto w : patch_.fv_range(OpenMesh::FaceHandle(q.vertex_face[v])))
        n += q.vertex_barycentric[v][k++] * vertex_normal[size_t(w.idx())].normalized();
      normal[v] = n.normalized();
    }
    for (auto f : m.faces()) {
      std::vector<Vector3d> p;
      std::vector<int32_t> ids;
      for (auto v : m.fv_range(f)) {
        p.push_back(to_eigen(m.point(v)));
        ids.push_back(v.idx());
      }
      bool inverted = false;
      for (size_t i = 0; i < p.size(); ++i) {
        const Vector3d next = p[(i + 1) % p.size()] - p[i];
        const Vector3d prev = p[(i + p.size() - 1) % p.size()] - p[i];
        const double len = next.norm() * prev.norm();
        const double j = len > 0 ? next.cross(prev).dot(normal[size_t(ids[i])]) / len : 0;
        out_.stats.min_scaled_jacobian = std::min(out_.stats.min_scaled_jacobian, j);
        inverted |= !(j > 0);
      }
      out_.stats.inverted_faces += inverted;
    }
  }

  static constexpr int kRelaxIterations = 10;
  static constexpr int kProjectionRings = 4;

  void validate(const QuadExtraction& q) {
    const auto& m = out_.mesh;
    const auto& s = out_.stats;
    if (const auto why = quad_patch_failure(m, out_.boundary, int64_t(loops_.size()),
                                            s.other_faces, s.inverted_faces);
        !why.empty())
      return fail(s.other_faces > 0 && why.find("not quads") != std::string::npos
                      ? why + " (a fold of the uv map)"
                      : why);
    const double h = options_.target_edge_length;
    for (size_t i = 0; i < out_.boundary.size(); ++i) {
      const auto& b = out_.boundary[i];
      for (size_t j = 0; j < b.size(); ++j) {
        const auto a = PolyMesh::VertexHandle(b[j]);
        const auto hb = TriMesh::HalfedgeHandle(q.boundary_halfedge[size_t(b[j])]);
        const double d = point_segment_distance(
            to_eigen(m.point(a)), to_eigen(patch_.point(patch_.from_vertex_handle(hb))),
            to_eigen(patch_.point(patch_.to_vertex_handle(hb))));
        if (d > 1e-9 * h)
          return fail("interface " + std::to_string(i) + ": quad vertex " +
                      std::to_string(b[j]) + " is " + std::to_string(d) +
                      " mm off the interface polyline");
      }
    }
  }

  const TriMesh& input_;
  TriMesh patch_;  // input_ with its chords split (split_chords)
  const std::vector<std::vector<int32_t>>& loops_;
  const JunctionOptions& options_;
  JunctionMesh out_;
  mutable std::vector<char> seen_;  // scratch of nearby_faces
};

}  // namespace

JunctionMesh mesh_junction(const TriMesh& patch, const std::vector<std::vector<int32_t>>& loops,
                           const JunctionOptions& options) {
  const auto t0 = std::chrono::steady_clock::now();
  // Retries at a finer h, each only on patches up to its size. Measured on the phantoms and AVM:
  // 0.9·h meshes about a fifth of the patches whose first attempt fails (bumpy caps, clustered
  // singularities), where the greedy rounding at h took a folding path; 0.6·h meshes the small
  // caps that fail at both (a +1/4 singularity one ring from the interface, folds at a sharp
  // tip): their singularities are then several quads from the interface, and their quads finer
  // than their neighbours', which the tubes take as they come.
  const struct {
    double scale;
    int64_t max_faces;
  } attempts[] = {{1.0, std::numeric_limits<int64_t>::max()},
                  {options.retry_edge_length_scale, options.retry_max_faces},
                  {options.second_retry_edge_length_scale, options.second_retry_max_faces}};
  JunctionMesh result;
  std::string failures, first_failure;
  double parametrisation_seconds = 0;
  for (int k = 0; k < 3; ++k) {
    const auto& attempt = attempts[k];
    if (k > 0 && (!(attempt.scale > 0) || int64_t(patch.n_faces()) > attempt.max_faces)) break;
    JunctionOptions o = options;
    o.target_edge_length = options.target_edge_length * attempt.scale;
    result = Mesher(patch, loops, o).run();
    parametrisation_seconds += result.stats.parametrisation_seconds;
    result.stats.attempts = k + 1;
    result.stats.edge_length = o.target_edge_length;
    result.stats.parametrisation_seconds = parametrisation_seconds;
    result.stats.first_failure = first_failure;
    if (k > 0)
      result.stats.seconds =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (result.failure.empty()) return result;
    failures = k == 0 ? result.failure
                      : fmt::format("{}; at {:g}·h: {}", failures, attempt.scale, result.failure);
    if (k == 0) first_failure = result.failure;
    result.failure = failures;
  }
  return result;
}

std::vector<std::vector<int32_t>> boundary_loops(const TriMesh& patch) { return loops_of(patch); }

nlohmann::json to_json(const JunctionStats& s) {
  return {{"faces", s.faces},
          {"quads", s.quads},
          {"other_faces", s.other_faces},
          {"vertices", s.vertices},
          {"boundary_vertices", s.boundary_vertices},
          {"singularities", s.singularities},
          {"flipped_uv_faces", s.flipped_uv_faces},
          {"inverted_faces", s.inverted_faces},
          {"min_scaled_jacobian", s.min_scaled_jacobian},
          {"hausdorff", s.hausdorff},
          {"parametrisation_seconds", s.parametrisation_seconds},
          {"relax_iterations", s.relax_iterations},
          {"attempts", s.attempts},
          {"edge_length", s.edge_length},
          {"first_failure", s.first_failure},
          {"mesher", s.mesher},
          {"irregular_vertices", s.irregular_vertices},
          {"seconds", s.seconds}};
}

// patch_internal.h.
TriMesh split_chords(const TriMesh& patch) {
  TriMesh m = patch;
  std::vector<OpenMesh::EdgeHandle> chords;
  for (auto e : m.edges())
    if (!m.is_boundary(e) && m.is_boundary(m.from_vertex_handle(m.halfedge_handle(e, 0))) &&
        m.is_boundary(m.to_vertex_handle(m.halfedge_handle(e, 0))))
      chords.push_back(e);
  for (auto e : chords) {
    const auto h = m.halfedge_handle(e, 0);
    const auto mid = (m.point(m.from_vertex_handle(h)) + m.point(m.to_vertex_handle(h))) * 0.5;
    m.split(e, m.add_vertex(mid));
  }
  return m;
}

}  // namespace angiomesh::junctions
