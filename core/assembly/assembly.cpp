// Stage 9: merging the pieces (core/assembly/assembly.h).
#include "angiomesh/assembly/assembly.h"

#include "angiomesh/mesh/geometry.h"
#include "angiomesh/mesh/point_grid.h"
#include "angiomesh/mesh/triangle_tree.h"
#include "angiomesh/util/error.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <string>

namespace angiomesh::assembly {
namespace {
constexpr const char* kStage = "assembly";
constexpr double kMinJacobian = 0.2;  // a moved vertex's quads keep every corner at least this
constexpr int kFollowRounds = 2;

using Eigen::Vector3d;

// The points within `radius` of x, from a grid of their ids.
template <class Visit>
void points_near(const mesh::PointGrid& grid, const std::vector<Vector3d>& points,
                 const Vector3d& x, double radius, Visit&& visit) {
  grid.candidates(x, radius, [&](int32_t p) {
    if ((points[size_t(p)] - x).squaredNorm() <= radius * radius) visit(p);
  });
}

mesh::PointGrid grid_of(const std::vector<Vector3d>& points, double cell) {
  mesh::PointGrid grid(cell);
  for (size_t i = 0; i < points.size(); ++i) grid.add(int32_t(i), points[i]);
  return grid;
}

PolygonSoup fan_triangulated(const PolygonSoup& soup) {
  PolygonSoup t;
  t.points = soup.points;
  for (const auto& f : soup.faces)
    for (size_t k = 1; k + 1 < f.size(); ++k) t.faces.push_back({f[0], f[k], f[k + 1]});
  return t;
}

Vector3d area_normal(const PolygonSoup& soup, const std::vector<int32_t>& face) {
  Vector3d n = Vector3d::Zero();
  for (size_t k = 0; k < face.size(); ++k)
    n += soup.points[size_t(face[k])].cross(soup.points[size_t(face[(k + 1) % face.size()])]);
  return n;
}

// Whether every corner of `face` has a scaled Jacobian of at least kMinJacobian about its own
// normal, and that normal turned by less than 90° from `before`.
bool face_valid(const PolygonSoup& soup, const std::vector<int32_t>& face, const Vector3d& before) {
  const Vector3d n = area_normal(soup, face);
  if (!(n.dot(before) > 0)) return false;
  if (face.size() != 4) return true;
  const Vector3d unit = n.normalized();
  for (size_t k = 0; k < 4; ++k) {
    const Vector3d& p = soup.points[size_t(face[k])];
    const Vector3d a = soup.points[size_t(face[(k + 1) % 4])] - p;
    const Vector3d b = soup.points[size_t(face[(k + 3) % 4])] - p;
    if (!(a.cross(b).dot(unit) >= kMinJacobian * a.norm() * b.norm())) return false;
  }
  return true;
}

Vector3d face_centroid(const PolygonSoup& soup, const std::vector<int32_t>& face) {
  Vector3d c = Vector3d::Zero();
  for (const int32_t v : face) c += soup.points[size_t(v)];
  return c / double(face.size());
}

double distance_to_face(const PolygonSoup& soup, const std::vector<int32_t>& face,
                        const Vector3d& x) {
  double best = std::numeric_limits<double>::infinity();
  const auto& p = soup.points;
  for (size_t k = 1; k + 1 < face.size(); ++k)
    best = std::min(best, (mesh::closest_on_triangle(x, p[size_t(face[0])], p[size_t(face[k])],
                                                     p[size_t(face[k + 1])]) -
                           x)
                              .squaredNorm());
  return std::sqrt(best);
}

// Options::follow_distance. The pieces are meshed at the target edge length, so a tip, a fin or a
// groove of the reference narrower than that is cut off by a face's chord, and those few places
// set the mesh's Hausdorff distance. Each reference vertex further than `far` from the mesh
// (farthest first, in rounds) pulls the nearest mesh vertex whose faces face the same way onto
// itself, where:
//   - every face of that vertex keeps its corners' scaled Jacobians >= kMinJacobian (quads) and
//     its normal within 90° of where it was;
//   - the reference vertices around it come nearer: the largest distance among those within the
//     vertex's reach (twice its longest edge) drops, measured to the faces two rings around it
//     (conservatively) and the rest of the mesh (its tree);
//   - the moved faces stay as near to the reference as before or within `far`;
//   - no face crosses another (the exact test, on the moved faces; a move whose faces cross is
//     taken back).
// Moves within one round keep two reaches apart, so each is measured against a mesh the others
// did not change near it. Deterministic (reference order, ties by index).
int64_t follow_far_points(PolygonSoup& out, const PolygonSoup& reference, double far,
                          const StageContext& context) {
  const size_t nv = out.points.size();
  std::vector<std::vector<int32_t>> faces_of(nv);
  for (size_t f = 0; f < out.faces.size(); ++f)
    for (const int32_t v : out.faces[f]) faces_of[size_t(v)].push_back(int32_t(f));
  std::vector<Vector3d> ref_normal(reference.points.size(), Vector3d::Zero());
  for (const auto& f : reference.faces) {
    const Vector3d n = area_normal(reference, f);
    for (const int32_t v : f) ref_normal[size_t(v)] += n;
  }
  const mesh::TriangleTree ref_tree(fan_triangulated(reference));
  const mesh::PointGrid ref_grid = grid_of(reference.points, far);
  std::vector<Vector3d> moved_from;  // per move kept: (vertex, old position)
  std::vector<int32_t> moved_vertex;
  for (int round = 0; round < kFollowRounds; ++round) {
    context.cancel.throw_if_cancelled(kStage);
    const mesh::TriangleTree tree(fan_triangulated(out));
    std::vector<std::pair<double, int32_t>> far_points;
    for (size_t i = 0; i < reference.points.size(); ++i)
      if (const double d = tree.distance(reference.points[i]); d > far)
        far_points.emplace_back(d, int32_t(i));
    if (far_points.empty()) break;
    std::sort(far_points.begin(), far_points.end(), [](const auto& a, const auto& b) {
      return a.first > b.first || (a.first == b.first && a.second < b.second);
    });
    const mesh::PointGrid mesh_grid = grid_of(out.points, far);
    std::vector<Vector3d> taken;  // this round's moves: no second one within two reaches
    std::vector<double> taken_reach;
    const size_t kept_before = moved_vertex.size();
    for (const auto& [d, i] : far_points) {
      const Vector3d q = reference.points[size_t(i)];
      const Vector3d facing = ref_normal[size_t(i)];
      int32_t v = -1;
      double best = std::numeric_limits<double>::infinity();
      points_near(mesh_grid, out.points, q, 2 * d, [&](int32_t w) {
        Vector3d n = Vector3d::Zero();
        for (const int32_t f : faces_of[size_t(w)]) n += area_normal(out, out.faces[size_t(f)]);
        const double dist = (out.points[size_t(w)] - q).squaredNorm();
        if (n.dot(facing) > 0 && (dist < best || (dist == best && w < v))) {
          best = dist;
          v = w;
        }
      });
      if (v < 0) continue;
      const Vector3d old = out.points[size_t(v)];
      double reach = 0;
      for (const int32_t f : faces_of[size_t(v)])
        for (const int32_t w : out.faces[size_t(f)])
          reach = std::max(reach, (out.points[size_t(w)] - old).norm());
      reach *= 2;
      bool clear = true;
      for (size_t t = 0; t < taken.size() && clear; ++t)
        clear = (taken[t] - old).norm() > reach + taken_reach[t];
      if (!clear) continue;
      // The faces two rings around v.
      std::vector<int32_t> ring;
      for (const int32_t f : faces_of[size_t(v)])
        for (const int32_t w : out.faces[size_t(f)])
          for (const int32_t g : faces_of[size_t(w)]) ring.push_back(g);
      std::sort(ring.begin(), ring.end());
      ring.erase(std::unique(ring.begin(), ring.end()), ring.end());
      std::vector<int32_t> nearby;
      points_near(ref_grid, reference.points, old, reach,
                  [&](int32_t r) { nearby.push_back(r); });
      nearby.push_back(i);
      const auto local = [&](const Vector3d& x) {
        double m = std::numeric_limits<double>::infinity();
        for (const int32_t g : ring)
          m = std::min(m, distance_to_face(out, out.faces[size_t(g)], x));
        return m;
      };
      std::vector<double> before(nearby.size()), outside(nearby.size());
      double worst_before = 0;
      for (size_t k = 0; k < nearby.size(); ++k) {
        const Vector3d& x = reference.points[size_t(nearby[k])];
        before[k] = tree.distance(x);
        outside[k] =
            local(x) > before[k] + 1e-12 ? before[k] : std::numeric_limits<double>::infinity();
        worst_before = std::max(worst_before, before[k]);
      }
      std::vector<Vector3d> normal_before;
      double to_before = 0;
      for (const int32_t f : faces_of[size_t(v)]) {
        normal_before.push_back(area_normal(out, out.faces[size_t(f)]));
        to_before =
            std::max(to_before, ref_tree.distance(face_centroid(out, out.faces[size_t(f)])));
      }
      out.points[size_t(v)] = q;
      bool keep = true;
      double to_after = 0;
      for (size_t k = 0; k < faces_of[size_t(v)].size() && keep; ++k) {
        const auto& face = out.faces[size_t(faces_of[size_t(v)][k])];
        keep = face_valid(out, face, normal_before[k]);
        to_after = std::max(to_after, ref_tree.distance(face_centroid(out, face)));
      }
      keep = keep && to_after <= std::max(to_before, far);
      double worst_after = 0;
      for (size_t k = 0; k < nearby.size() && keep; ++k)
        worst_after =
            std::max(worst_after, std::min(local(reference.points[size_t(nearby[k])]), outside[k]));
      keep = keep && worst_after < worst_before - 1e-9;
      if (!keep) {
        out.points[size_t(v)] = old;
        continue;
      }
      taken.push_back(old);
      taken_reach.push_back(reach);
      moved_vertex.push_back(v);
      moved_from.push_back(old);
    }
    // Moves whose faces cross another face go back, until none crosses. Every pair found has a
    // face of a move of this round, so each pass takes one back at least: this ends.
    while (moved_vertex.size() > kept_before) {
      std::vector<char> focus(out.faces.size(), 0);
      for (size_t m = kept_before; m < moved_vertex.size(); ++m)
        for (const int32_t f : faces_of[size_t(moved_vertex[m])]) focus[size_t(f)] = 1;
      const auto pairs = mesh::self_intersecting_pairs(out, focus);
      if (pairs.empty()) break;
      std::vector<char> crossing(out.faces.size(), 0);
      for (const auto& [a, b] : pairs) crossing[size_t(a)] = crossing[size_t(b)] = 1;
      for (size_t m = moved_vertex.size(); m-- > kept_before;) {
        bool involved = false;
        for (const int32_t f : faces_of[size_t(moved_vertex[m])])
          involved = involved || crossing[size_t(f)];
        if (!involved) continue;
        out.points[size_t(moved_vertex[m])] = moved_from[m];
        moved_vertex.erase(moved_vertex.begin() + std::ptrdiff_t(m));
        moved_from.erase(moved_from.begin() + std::ptrdiff_t(m));
      }
    }
    if (moved_vertex.size() == kept_before) break;
  }
  return int64_t(moved_vertex.size());
}

}  // namespace

Result run(const std::vector<Eigen::Vector3d>& points, const std::vector<Piece>& pieces,
           const PolygonSoup& reference, const Options& options, const StageContext& context) {
  const auto start = std::chrono::steady_clock::now();
  Result result;
  PolygonSoup& out = result.mesh;
  auto& segment = out.face_ints["segment"];
  auto& kind = out.face_ints["kind"];
  std::vector<int32_t> output_of(points.size(), -1);  // segmented-mesh vertex -> output vertex
  for (size_t p = 0; p < pieces.size(); ++p) {
    context.cancel.throw_if_cancelled(kStage);
    const Piece& piece = pieces[p];
    const PolyMesh& m = piece.mesh;
    if (piece.shared.size() != m.n_vertices())
      throw InternalError(kStage, "piece of segment " + std::to_string(piece.segment) +
                                      " maps " + std::to_string(piece.shared.size()) + " of " +
                                      std::to_string(m.n_vertices()) + " vertices");
    std::vector<int32_t> local(m.n_vertices());
    for (auto v : m.vertices()) {
      const int32_t s = piece.shared[size_t(v.idx())];
      const auto& q = m.point(v);
      const Eigen::Vector3d position(q[0], q[1], q[2]);
      if (s < 0) {
        local[size_t(v.idx())] = int32_t(out.points.size());
        out.points.push_back(position);
        continue;
      }
      if (size_t(s) >= points.size())
        throw InternalError(kStage, "piece of segment " + std::to_string(piece.segment) +
                                        " maps a vertex outside the segmented mesh");
      if ((points[size_t(s)] - position).norm() > 1e-9)
        throw InternalError(kStage, "piece of segment " + std::to_string(piece.segment) +
                                        " moved the shared vertex " + std::to_string(s));
      if (output_of[size_t(s)] < 0) {
        output_of[size_t(s)] = int32_t(out.points.size());
        out.points.push_back(points[size_t(s)]);
        ++result.stats.shared_vertices;
      }
      local[size_t(v.idx())] = output_of[size_t(s)];
    }
    for (auto f : m.faces()) {
      std::vector<int32_t> face;
      for (auto v : m.fv_range(f)) face.push_back(local[size_t(v.idx())]);
      if (face.size() == 4) ++result.stats.quads;
      if (face.size() == 3) ++result.stats.triangles;
      out.faces.push_back(std::move(face));
      segment.push_back(piece.segment);
      kind.push_back(piece.kind);
    }
    context.progress(0.5 * double(p + 1) / double(pieces.size()), "merging");
  }
  result.stats.pieces = int64_t(pieces.size());
  result.stats.vertices = int64_t(out.points.size());
  result.stats.faces = int64_t(out.faces.size());

  if (options.follow_distance > 0 && !reference.faces.empty()) {
    context.progress(0.5, "following the reference's far points");
    result.stats.followed_points =
        follow_far_points(out, reference, options.follow_distance, context);
  }
  context.progress(0.6, "checking");
  mesh::ReportOptions ro;
  ro.self_intersections = options.self_intersections;
  result.report = mesh::report(out, reference.faces.empty() ? nullptr : &reference, ro);
  const auto& r = result.report;
  std::string defect;
  if (r.non_manifold_edges || r.non_manifold_vertices)
    defect = std::to_string(r.non_manifold_edges) + " non-manifold edges, " +
             std::to_string(r.non_manifold_vertices) + " non-manifold vertices";
  else if (!r.closed) defect = std::to_string(r.boundary_edges) + " boundary edges";
  else if (!r.oriented) defect = std::to_string(r.inconsistently_oriented_edges) + " edges oriented inconsistently";
  else if (r.components != 1) defect = std::to_string(r.components) + " components";
  else if (r.genus != 0) defect = "genus " + std::to_string(r.genus.value_or(-1));
  if (!defect.empty()) throw InternalError(kStage, "the assembled mesh has " + defect);
  result.stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  spdlog::info("assembly: {} pieces, {} vertices, {} faces ({} quads, {} triangles); {:.3f} s",
               result.stats.pieces, result.stats.vertices, result.stats.faces, result.stats.quads,
               result.stats.triangles, result.stats.seconds);
  context.progress(1, "assembled");
  return result;
}

nlohmann::json to_json(const Stats& s) {
  return {{"pieces", s.pieces},
          {"vertices", s.vertices},
          {"faces", s.faces},
          {"quads", s.quads},
          {"triangles", s.triangles},
          {"quad_ratio", s.faces ? double(s.quads) / double(s.faces) : 0.0},
          {"shared_vertices", s.shared_vertices},
          {"followed_points", s.followed_points}};
}

}  // namespace angiomesh::assembly
