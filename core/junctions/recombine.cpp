// Stage 7's quad fallback: triangles paired into quads, then split once (core/junctions/recombine.h).
#include "angiomesh/junctions/recombine.h"

#include "angiomesh/junctions/patch_internal.h"
#include "angiomesh/mesh/geometry.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/mesh/triangle_tree.h"
#include "angiomesh/util/error.h"

#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Polygon_mesh_processing/remesh.h>
#include <CGAL/Surface_mesh.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <complex>
#include <limits>
#include <numbers>
#include <queue>
#include <string>
#include <utility>

namespace angiomesh::junctions {
namespace {

namespace PMP = CGAL::Polygon_mesh_processing;
using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Coarse = CGAL::Surface_mesh<K::Point_3>;
using Halfedge = Coarse::Halfedge_index;
using Eigen::Vector3d;

Vector3d to_vec(const K::Point_3& p) { return {p.x(), p.y(), p.z()}; }

// A closed interface polyline, parametrised by arc length from its first point.
class Polyline {
 public:
  explicit Polyline(std::vector<Vector3d> points) : points_(std::move(points)) {
    at_.push_back(0);
    for (size_t i = 0; i < points_.size(); ++i)
      at_.push_back(at_.back() + (points_[(i + 1) % points_.size()] - points_[i]).norm());
  }
  double length() const { return at_.back(); }

  // The arc length of the polyline's point closest to p, and its distance from p.
  std::pair<double, double> locate(const Vector3d& p) const {
    double best = std::numeric_limits<double>::infinity(), s = 0;
    for (size_t i = 0; i < points_.size(); ++i) {
      const Vector3d& a = points_[i];
      const Vector3d e = points_[(i + 1) % points_.size()] - a;
      const double t =
          e.squaredNorm() > 0 ? std::clamp((p - a).dot(e) / e.squaredNorm(), 0.0, 1.0) : 0.0;
      const double d = (a + t * e - p).squaredNorm();
      if (d < best) {
        best = d;
        s = at_[i] + t * (at_[i + 1] - at_[i]);
      }
    }
    return {s, std::sqrt(best)};
  }

  // The point at arc length s (taken modulo the length).
  Vector3d point_at(double s) const {
    s = std::fmod(s, length());
    if (s < 0) s += length();
    const size_t i = size_t(std::upper_bound(at_.begin(), at_.end(), s) - at_.begin()) - 1;
    const size_t j = std::min(i, points_.size() - 1);
    const double span = at_[j + 1] - at_[j];
    const double t = span > 0 ? (s - at_[j]) / span : 0.0;
    return (1 - t) * points_[j] + t * points_[(j + 1) % points_.size()];
  }

 private:
  std::vector<Vector3d> points_;
  std::vector<double> at_;  // arc length at each point, the total last
};

void check_options(const RecombineOptions& o) {
  const double h = o.target_edge_length;
  if (!(h > 0) || !std::isfinite(h))
    throw InvalidInput("junctions", "target_edge_length " + std::to_string(h) +
                                        " mm is not a positive finite length");
  if (!(o.coarse_scale >= 1 && o.coarse_scale <= 4))
    throw InvalidInput("junctions", "coarse_scale " + std::to_string(o.coarse_scale) +
                                        " is outside [1, 4]");
  if (o.remeshing_iterations < 1 || o.remeshing_iterations > 20)
    throw InvalidInput("junctions", "remeshing_iterations " +
                                        std::to_string(o.remeshing_iterations) +
                                        " is outside [1, 20]");
  if (!(o.max_pair_deviation >= 0 && o.max_pair_deviation <= 90))
    throw InvalidInput("junctions", "max_pair_deviation " + std::to_string(o.max_pair_deviation) +
                                        " is outside [0, 90] degrees");
  if (!(o.max_hausdorff > 0))
    throw InvalidInput("junctions", "max_hausdorff " + std::to_string(o.max_hausdorff) +
                                        " is not positive");
  if (!(o.valence_weight >= 0 && o.valence_weight <= 10))
    throw InvalidInput("junctions", "valence_weight " + std::to_string(o.valence_weight) +
                                        " is outside [0, 10]");
  if (o.smoothing_iterations < 0 || o.smoothing_iterations > 100)
    throw InvalidInput("junctions", "smoothing_iterations " +
                                        std::to_string(o.smoothing_iterations) +
                                        " is outside [0, 100]");
}

// The largest corner-angle deviation from 90°, in degrees, of the quad (corners counter-clockwise
// about n); infinity where a corner is not convex about n.
double quad_deviation(const std::array<Vector3d, 4>& p, const Vector3d& n) {
  double worst = 0;
  for (size_t i = 0; i < 4; ++i) {
    const Vector3d next = p[(i + 1) % 4] - p[i], prev = p[(i + 3) % 4] - p[i];
    const double len = next.norm() * prev.norm();
    if (!(len > 0) || next.cross(prev).dot(n) <= 0) return std::numeric_limits<double>::infinity();
    const double angle =
        std::acos(std::clamp(next.dot(prev) / len, -1.0, 1.0)) * 180 / std::numbers::pi;
    worst = std::max(worst, std::abs(angle - 90));
  }
  return worst;
}

class Recombiner {
 public:
  Recombiner(const TriMesh& patch, const std::vector<std::vector<int32_t>>& loops,
             const RecombineOptions& options, const mesh::TriangleTree& tree, double coarse_length)
      : patch_(patch), loops_(loops), options_(options), tree_(tree), length_(coarse_length) {
    for (const auto& loop : loops) {
      std::vector<Vector3d> points;
      for (int32_t v : loop) points.push_back(to_eigen(patch.point(OpenMesh::VertexHandle(v))));
      polylines_.emplace_back(std::move(points));
    }
  }

  JunctionMesh run() {
    const auto t0 = std::chrono::steady_clock::now();
    auto mark = [&, last = t0](const char* step) mutable {
      const auto now = std::chrono::steady_clock::now();
      spdlog::debug("junctions: recombination at {:.3g} mm: {} {:.3f} s", length_, step,
                    std::chrono::duration<double>(now - last).count());
      last = now;
    };
    coarsen();
    mark("coarse remeshing");
    // CGAL's remeshing does not keep apart walls closer than a coarse edge (the conditioning
    // stage has to guard against the same): coarse triangles that cross each other give crossing
    // quads. A few are left to the repair after smoothing (resolve_crossings); a coarse mesh
    // crossing itself in more than kMaxCoarseCrossings of its faces is given up at once.
    if (out_.failure.empty() && length_ > 0)
      if (const auto pairs = mesh::self_intersecting_pairs(coarse_soup());
          double(pairs.size()) > kMaxCoarseCrossings * double(coarse_.number_of_faces()))
        fail(std::to_string(pairs.size()) + " pairs of coarse triangles cross each other");
    if (out_.failure.empty()) locate_boundary();
    if (out_.failure.empty()) pair_triangles();
    if (out_.failure.empty()) split();
    mark("pairing and split");
    if (out_.failure.empty()) smooth();
    if (out_.failure.empty()) untangle();
    mark("smoothing");
    if (out_.failure.empty()) resolve_crossings();
    mark("crossings");
    if (out_.failure.empty()) check();
    mark("checks");
    return std::move(out_);
  }

 private:
  void fail(const std::string& why) {
    if (out_.failure.empty()) out_.failure = why;
  }

  // 1. The patch remeshed at length_ (0: the patch's own triangles). CGAL treats the mesh border as constrained: with
  // protect_constraints off its edges are split (new points on them) and collapsed (to one of
  // their ends), and border vertices are not relaxed, so the coarse boundary runs through points
  // of the interface polylines.
  void coarsen() {
    std::vector<Coarse::Vertex_index> id;
    for (auto v : patch_.vertices()) id.push_back(coarse_.add_vertex(K::Point_3(
        patch_.point(v)[0], patch_.point(v)[1], patch_.point(v)[2])));
    for (auto f : patch_.faces()) {
      std::array<Coarse::Vertex_index, 3> c;
      int k = 0;
      for (auto v : patch_.fv_range(f)) c[size_t(k++)] = id[size_t(v.idx())];
      if (coarse_.add_face(c[0], c[1], c[2]) == Coarse::null_face())
        return fail("the patch cannot be copied for remeshing (not manifold)");
    }
    // Projection onto the patch on the side a vertex faces (as the conditioning stage does):
    // CGAL's own projection takes the nearest point of any triangle, across a gap narrower than
    // a relaxation step the other wall's.
    const auto side_projection = [this](Coarse::Vertex_index v) {
      Vector3d n = Vector3d::Zero();
      for (auto h : CGAL::halfedges_around_target(coarse_.halfedge(v), coarse_)) {
        if (coarse_.is_border(h)) continue;
        const Vector3d a = point(coarse_.source(h)), b = point(coarse_.target(h)),
                       c = point(coarse_.target(coarse_.next(h)));
        n += (b - a).cross(c - a);
      }
      const Vector3d p = point(v);
      const Vector3d q = n.squaredNorm() > 0 ? tree_.closest_point(p, &n) : tree_.closest_point(p);
      return K::Point_3(q.x(), q.y(), q.z());
    };
    if (length_ > 0)
      PMP::isotropic_remeshing(
          faces(coarse_), length_, coarse_,
          PMP::parameters::number_of_iterations(unsigned(options_.remeshing_iterations))
              .protect_constraints(false)
              .projection_functor(side_projection));
    coarse_.collect_garbage();
    face_normal_.assign(coarse_.number_of_faces(), Vector3d::Zero());
    for (auto f : coarse_.faces()) {
      const auto h = coarse_.halfedge(f);
      const Vector3d a = point(coarse_.source(h)), b = point(coarse_.target(h)),
                     c = point(coarse_.target(coarse_.next(h)));
      face_normal_[f.idx()] = (b - a).cross(c - a);
    }
  }

  Vector3d point(Coarse::Vertex_index v) const { return to_vec(coarse_.point(v)); }

  PolygonSoup coarse_soup() const {
    PolygonSoup soup;
    for (auto v : coarse_.vertices()) soup.points.push_back(point(v));
    for (auto f : coarse_.faces()) {
      std::vector<int32_t> face;
      for (auto v : CGAL::vertices_around_face(coarse_.halfedge(f), coarse_))
        face.push_back(int32_t(v.idx()));
      soup.faces.push_back(std::move(face));
    }
    return soup;
  }

  // Each coarse boundary loop matched to the interface polyline it runs along, its vertices
  // snapped onto it (a point CGAL put on a chord of a collapsed stretch lies off it by the
  // sagitta) with their arc lengths; the loop must go round its polyline once, forwards.
  void locate_boundary() {
    arc_.assign(coarse_.number_of_vertices(), -1);
    loop_of_.assign(coarse_.number_of_vertices(), -1);
    coarse_loops_.assign(loops_.size(), {});
    std::vector<char> seen(coarse_.number_of_halfedges(), 0);
    for (auto h0 : coarse_.halfedges()) {
      if (!coarse_.is_border(h0) || seen[h0.idx()]) continue;
      std::vector<Halfedge> loop;
      for (auto h = h0; !seen[h.idx()]; h = coarse_.next(h)) {
        seen[h.idx()] = 1;
        loop.push_back(h);
      }
      const Vector3d first = point(coarse_.source(loop[0]));
      size_t best = 0;
      double best_distance = std::numeric_limits<double>::infinity();
      for (size_t i = 0; i < polylines_.size(); ++i)
        if (const double d = polylines_[i].locate(first).second; d < best_distance) {
          best_distance = d;
          best = i;
        }
      if (!coarse_loops_[best].empty())
        return fail("the coarse remeshing split interface " + std::to_string(best) +
                    " into several boundary loops");
      const Polyline& line = polylines_[best];
      double turned = 0;
      for (size_t j = 0; j < loop.size(); ++j) {
        const auto v = coarse_.source(loop[j]);
        const double s = line.locate(point(v)).first;
        arc_[v.idx()] = s;
        loop_of_[v.idx()] = int32_t(best);
        coarse_.point(v) = [&] {
          const Vector3d p = line.point_at(s);
          return K::Point_3(p.x(), p.y(), p.z());
        }();
        coarse_loops_[best].push_back(loop[j]);
      }
      for (size_t j = 0; j < loop.size(); ++j) {
        const double step = forward(line, arc_[coarse_.source(loop[j]).idx()],
                                    arc_[coarse_.target(loop[j]).idx()]);
        if (!(step > 0)) return fail("a coarse boundary edge of interface " +
                                     std::to_string(best) + " runs backwards along it");
        turned += step;
      }
      if (std::abs(turned - line.length()) > 1e-6 * line.length())
        return fail("the coarse boundary of interface " + std::to_string(best) +
                    " does not go round it once");
      if (loop.size() < 3)
        return fail("interface " + std::to_string(best) + " has " +
                    std::to_string(loop.size()) + " coarse boundary edges, fewer than 3");
    }
    for (size_t i = 0; i < loops_.size(); ++i)
      if (coarse_loops_[i].empty())
        return fail("interface " + std::to_string(i) + " lost its boundary in the remeshing");
  }

  // The arc length from s to t going forwards along the polyline (in (0, length]; s == t gives 0).
  static double forward(const Polyline& line, double s, double t) {
    double d = std::fmod(t - s, line.length());
    if (d < 0) d += line.length();
    return d;
  }

  // 2. Greedy pairing, best quad first.
  void pair_triangles() {
    struct Candidate {
      double deviation;
      uint32_t edge;
    };
    std::vector<Candidate> candidates;
    for (auto e : coarse_.edges()) {
      if (coarse_.is_border(e)) continue;
      const auto h = coarse_.halfedge(e), o = coarse_.opposite(h);
      const Vector3d& n0 = face_normal_[coarse_.face(h).idx()];
      const Vector3d& n1 = face_normal_[coarse_.face(o).idx()];
      if (n0.dot(n1) < std::cos(kMaxFold) * n0.norm() * n1.norm()) continue;
      const auto corners = quad_corners(h);
      const std::array<Vector3d, 4> p{point(coarse_.source(corners[0])),
                                      point(coarse_.source(corners[1])),
                                      point(coarse_.source(corners[2])),
                                      point(coarse_.source(corners[3]))};
      const double deviation = quad_deviation(p, n0 + n1);
      if (deviation <= options_.max_pair_deviation) candidates.push_back({deviation, uint32_t(e.idx())});
    }
    std::sort(candidates.begin(), candidates.end(), [](const Candidate& a, const Candidate& b) {
      return a.deviation != b.deviation ? a.deviation < b.deviation : a.edge < b.edge;
    });
    admissible_.assign(coarse_.number_of_edges(), 0);
    for (const auto& c : candidates) admissible_[c.edge] = 1;
    mate_.assign(coarse_.number_of_faces(), -1);
    // Greedy by cost = deviation / max_pair_deviation + valence_weight × (the change in the two
    // diagonal ends' distance from the regular valence, 4 inside and 3 on the boundary: each
    // pair removes one edge at both, and the split keeps a coarse vertex's valence). Costs
    // change as pairs are made, so a candidate is re-costed when it comes up and goes back into
    // the queue if it got worse.
    valence_.assign(coarse_.number_of_vertices(), 0);
    for (auto v : coarse_.vertices()) valence_[v.idx()] = int32_t(coarse_.degree(v));
    auto cost = [&](const Candidate& c) {
      const auto h = coarse_.halfedge(Coarse::Edge_index(c.edge));
      double change = 0;
      for (const auto v : {coarse_.source(h), coarse_.target(h)}) {
        const int32_t regular = loop_of_[v.idx()] >= 0 ? 3 : 4;
        change += std::abs(valence_[v.idx()] - 1 - regular) - std::abs(valence_[v.idx()] - regular);
      }
      return c.deviation / std::max(options_.max_pair_deviation, 1e-9) +
             options_.valence_weight * change;
    };
    using Entry = std::pair<double, uint32_t>;  // (cost, candidate index): smallest first
    std::priority_queue<Entry, std::vector<Entry>, std::greater<>> queue;
    for (size_t i = 0; i < candidates.size(); ++i) queue.emplace(cost(candidates[i]), uint32_t(i));
    while (!queue.empty()) {
      const auto [was, i] = queue.top();
      queue.pop();
      const auto& c = candidates[i];
      const auto h = coarse_.halfedge(Coarse::Edge_index(c.edge));
      const auto f0 = coarse_.face(h), f1 = coarse_.face(coarse_.opposite(h));
      if (mate_[f0.idx()] >= 0 || mate_[f1.idx()] >= 0) continue;
      if (const double now = cost(c); now > was + 1e-12) {
        queue.emplace(now, i);
        continue;
      }
      mate_[f0.idx()] = mate_[f1.idx()] = int32_t(c.edge);
      --valence_[coarse_.source(h).idx()];
      --valence_[coarse_.target(h).idx()];
    }
    const auto greedy_left = std::count(mate_.begin(), mate_.end(), -1);
    // The greedy pass leaves triangles whose neighbours are all taken. An alternating path from one
    // to another unpaired triangle (unpaired edge, paired edge, …, unpaired edge, all admissible)
    // pairs both by shifting the pairs along it; short paths only (kAugmentDepth pairs shifted),
    // searched depth-first in edge order.
    stamp_.assign(coarse_.number_of_faces(), 0);
    for (auto f : coarse_.faces())
      if (mate_[f.idx()] < 0) {
        ++search_;
        stamp_[f.idx()] = search_;
        augment(f, kAugmentDepth);
      }
    diagonal_.assign(coarse_.number_of_edges(), 0);
    for (auto f : coarse_.faces()) {
      if (mate_[f.idx()] < 0) {
        const auto h = coarse_.halfedge(f);
        elements_.push_back({h, coarse_.next(h), coarse_.next(coarse_.next(h))});
        continue;
      }
      const auto e = Coarse::Edge_index(uint32_t(mate_[f.idx()]));
      if (diagonal_[e.idx()]) continue;
      diagonal_[e.idx()] = 1;
      elements_.push_back(quad_corners(coarse_.halfedge(e)));
    }
    spdlog::debug("junctions: recombination at {:.3g} mm: {} coarse triangles, {} admissible "
                  "pairs, {} unpaired after the greedy pass, {} after alternating paths",
                  length_, coarse_.number_of_faces(), candidates.size(), greedy_left,
                  std::count(mate_.begin(), mate_.end(), -1));
  }

  // From triangle x (just paired or unpaired), an alternating path to an unpaired triangle
  // within `depth` more pairs; on success the pairs along it are shifted and x is paired.
  bool augment(Coarse::Face_index x, int depth) {
    for (auto h : CGAL::halfedges_around_face(coarse_.halfedge(x), coarse_)) {
      const auto e = coarse_.edge(h);
      if (!admissible_[e.idx()] || int32_t(e.idx()) == mate_[x.idx()]) continue;
      const auto y = coarse_.face(coarse_.opposite(h));
      if (stamp_[y.idx()] == search_) continue;
      stamp_[y.idx()] = search_;
      if (mate_[y.idx()] < 0) {
        mate_[x.idx()] = mate_[y.idx()] = int32_t(e.idx());
        return true;
      }
      if (depth == 0) continue;
      const auto d = coarse_.halfedge(Coarse::Edge_index(uint32_t(mate_[y.idx()])));
      const auto z = coarse_.face(d) == y ? coarse_.face(coarse_.opposite(d)) : coarse_.face(d);
      if (stamp_[z.idx()] == search_) continue;
      stamp_[z.idx()] = search_;
      const int32_t old = mate_[z.idx()];
      mate_[z.idx()] = -1;  // z looks for a new partner; y is x's if it finds one
      if (augment(z, depth - 1)) {
        mate_[x.idx()] = mate_[y.idx()] = int32_t(e.idx());
        return true;
      }
      mate_[z.idx()] = old;
    }
    return false;
  }

  // The four halfedges around the quad of the two triangles of h's edge, counter-clockwise: with
  // h = a→b in triangle (a, b, c) and its opposite in (b, a, d), the quad (a, d, b, c).
  std::vector<Halfedge> quad_corners(Halfedge h) const {
    const auto o = coarse_.opposite(h);
    return {coarse_.next(o), coarse_.next(coarse_.next(o)), coarse_.next(h),
            coarse_.next(coarse_.next(h))};
  }

  // 3. Every coarse element (a quad, or a triangle left unpaired) into one quad per corner:
  // (corner, midpoint of its outgoing edge, centre, midpoint of its incoming edge).
  void split() {
    auto& m = out_.mesh;
    const size_t nv = coarse_.number_of_vertices();
    normal_.clear();
    std::vector<Vector3d> vertex_normal(nv, Vector3d::Zero());
    for (auto f : coarse_.faces())
      for (auto h : CGAL::halfedges_around_face(coarse_.halfedge(f), coarse_))
        vertex_normal[coarse_.target(h).idx()] += face_normal_[f.idx()];
    boundary_.assign(nv, 0);
    for (auto v : coarse_.vertices()) {
      m.add_vertex(OpenMesh::Vec3d(coarse_.point(v).x(), coarse_.point(v).y(),
                                   coarse_.point(v).z()));
      normal_.push_back(vertex_normal[v.idx()].normalized());
      boundary_[v.idx()] = loop_of_[v.idx()] >= 0;
    }
    std::vector<int32_t> midpoint(coarse_.number_of_edges(), -1);
    for (auto e : coarse_.edges()) {
      if (diagonal_[e.idx()]) continue;
      const auto h = coarse_.halfedge(e);
      const auto a = coarse_.source(h), b = coarse_.target(h);
      Vector3d p, n;
      if (coarse_.is_border(e)) {
        // Halfway along the interface polyline, from the edge's first end in the loop's direction.
        const auto hb = coarse_.is_border(h) ? h : coarse_.opposite(h);
        const auto s = coarse_.source(hb), t = coarse_.target(hb);
        const Polyline& line = polylines_[size_t(loop_of_[s.idx()])];
        p = line.point_at(arc_[s.idx()] + 0.5 * forward(line, arc_[s.idx()], arc_[t.idx()]));
        n = face_normal_[coarse_.face(coarse_.opposite(hb)).idx()].normalized();
      } else {
        n = (face_normal_[coarse_.face(h).idx()].normalized() +
             face_normal_[coarse_.face(coarse_.opposite(h)).idx()].normalized())
                .normalized();
        p = 0.5 * (point(a) + point(b));  // on the coarse mesh; projected below
      }
      midpoint[e.idx()] = add_vertex(p, n, coarse_.is_border(e));
    }
    for (const auto& element : elements_) {
      Vector3d centre = Vector3d::Zero(), n = Vector3d::Zero();
      for (auto h : element) {
        centre += point(coarse_.source(h));
        if (!coarse_.is_border(h)) n += face_normal_[coarse_.face(h).idx()];
      }
      n.normalize();
      const int32_t c = add_vertex(centre / double(element.size()), n, false);
      const size_t k = element.size();
      fine_face_normal_.insert(fine_face_normal_.end(), k, n);
      for (size_t i = 0; i < k; ++i) {
        const auto corner = coarse_.source(element[i]);
        const int32_t out = midpoint[coarse_.edge(element[i]).idx()];
        const int32_t in = midpoint[coarse_.edge(element[(i + k - 1) % k]).idx()];
        if (m.add_face(PolyMesh::VertexHandle(corner.idx()), PolyMesh::VertexHandle(out),
                       PolyMesh::VertexHandle(c), PolyMesh::VertexHandle(in))
                .is_valid() == false)
          return fail("the split quads do not form a manifold mesh");
      }
    }
    // Per interface: its coarse vertices and boundary midpoints in the loop's direction, from the
    // first at or after the interface's first vertex (arc length 0).
    out_.boundary.assign(loops_.size(), {});
    for (size_t i = 0; i < loops_.size(); ++i) {
      std::vector<std::pair<double, int32_t>> keyed;
      const Polyline& line = polylines_[i];
      for (auto h : coarse_loops_[i]) {
        const auto s = coarse_.source(h);
        keyed.emplace_back(arc_[s.idx()], int32_t(s.idx()));
        keyed.emplace_back(
            std::fmod(arc_[s.idx()] +
                          0.5 * forward(line, arc_[s.idx()], arc_[coarse_.target(h).idx()]),
                      line.length()),
            midpoint[coarse_.edge(h).idx()]);
      }
      std::sort(keyed.begin(), keyed.end());
      for (const auto& [s, v] : keyed) out_.boundary[i].push_back(v);
      out_.stats.boundary_vertices += int64_t(keyed.size());
    }
  }

  int32_t add_vertex(const Vector3d& p, const Vector3d& n, bool on_boundary) {
    out_.mesh.add_vertex(OpenMesh::Vec3d(p.x(), p.y(), p.z()));
    normal_.push_back(n);
    boundary_.push_back(on_boundary);
    return int32_t(out_.mesh.n_vertices() - 1);
  }

  // 4. The new points onto the patch, then smoothing steps; every move is kept only where it
  // leaves the vertex's quads valid (each corner's scaled Jacobian against the coarse normals at
  // least kMinJacobian, or no worse than before), so a projection across a sharp crease or a step
  // that would fold a quad is not made. Vertices in index order, each seeing the moves before it
  // (deterministic). A smoothing step moves each interior vertex to the mean of the corners the
  // best-fitting squares of its quads give it (each quad's least-squares square in its own plane:
  // the corner angles pull to 90°, not only the edge lengths to equal as a Laplacian step does),
  // projected back onto the patch on the side its normal faces. Interface vertices stay.
  void smooth() {
    auto& m = out_.mesh;
    const size_t coarse_vertices = coarse_.number_of_vertices();
    for (auto v : m.vertices())
      if (size_t(v.idx()) >= coarse_vertices && !boundary_[size_t(v.idx())])
        try_move(v, tree_.closest_point(to_eigen(m.point(v)), &normal_[size_t(v.idx())]));
    for (auto v : m.vertices()) rest_.push_back(to_eigen(m.point(v)));
    // On the patch's own triangles the quads are h/2: twice the steps for the same reach
    // (aorta.mha's 11.9k-triangle patch: 11.45° after 20 steps, 10.81° after 40).
    const int steps = options_.smoothing_iterations * (length_ > 0 ? 1 : 2);
    for (int iteration = 0; iteration < steps; ++iteration) {
      // Steps in the tangent plane, projected onto the patch every kProjectEvery steps and at the
      // end (the projection is most of a step's cost; a tangential step of a fraction of h leaves
      // the surface by its square).
      const bool project = (iteration + 1) % kProjectEvery == 0 || iteration + 1 == steps;
      for (auto v : m.vertices()) {
        if (boundary_[size_t(v.idx())]) continue;
        Vector3d target = Vector3d::Zero();
        int n = 0;
        for (auto h : m.voh_range(v)) {
          if (m.is_boundary(h)) continue;
          target += square_corner(m.face_handle(h), v);
          ++n;
        }
        if (n == 0) continue;
        const Vector3d& normal = normal_[size_t(v.idx())];
        const Vector3d p = to_eigen(m.point(v));
        Vector3d step = target / double(n) - p;
        step -= step.dot(normal) * normal;
        try_move(v, project ? tree_.closest_point(p + step, &normal) : Vector3d(p + step));
      }
    }
  }

  // Vertices of quads still below kMinJacobian after smoothing (a projection across a crease, a
  // corner the split left concave) try, in rounds, the mean of their neighbours and the square
  // fits' corners, each projected or not and at full or half step, and keep the best.
  void untangle() {
    auto& m = out_.mesh;
    for (int round = 0; round < kUntangleRounds; ++round) {
      std::vector<PolyMesh::VertexHandle> movable;
      for (auto f : m.faces())
        if (min_jacobian(f) < kMinJacobian)
          for (auto v : m.fv_range(f))
            if (!boundary_[size_t(v.idx())]) movable.push_back(v);
      if (movable.empty()) return;
      std::sort(movable.begin(), movable.end());
      movable.erase(std::unique(movable.begin(), movable.end()), movable.end());
      for (auto v : movable) {
        const Vector3d p = to_eigen(m.point(v));
        Vector3d mean = Vector3d::Zero(), square = Vector3d::Zero();
        int n = 0, q = 0;
        for (auto w : m.vv_range(v)) {
          mean += to_eigen(m.point(w));
          ++n;
        }
        for (auto h : m.voh_range(v))
          if (!m.is_boundary(h)) {
            square += square_corner(m.face_handle(h), v);
            ++q;
          }
        std::vector<Vector3d> tries;
        for (const Vector3d& target : {Vector3d(mean / double(std::max(n, 1))),
                                       Vector3d(square / double(std::max(q, 1)))})
          for (const double step : {1.0, 0.5}) {
            const Vector3d x = p + step * (target - p);
            tries.push_back(x);
            tries.push_back(tree_.closest_point(x, &normal_[size_t(v.idx())]));
          }
        double best = min_jacobian_around(v);
        Vector3d keep = p;
        for (const Vector3d& x : tries) {
          m.set_point(v, {x.x(), x.y(), x.z()});
          if (const double j = min_jacobian_around(v); j > best) {
            best = j;
            keep = x;
          }
        }
        m.set_point(v, {keep.x(), keep.y(), keep.z()});
      }
    }
  }

  // Where two walls lie closer than a quad's sagitta (vessels against each other, a flattened
  // vessel, a thin tip), the quads of one can cut through the other's (the conditioned triangles
  // keep them apart at their finer spacing). The interior vertices of the crossing quads go back
  // to their positions before smoothing, then step inwards (against their normal) by
  // kCrossingStep·h per round, which opens a gap between vessels lying against each other; a
  // step that would leave a corner's scaled Jacobian below kMinJacobian is not made (on the last
  // attempt, the patch's own triangles, below kMinRepairJacobian: some crossings only yield to
  // flatter quads; a lower floor on the coarse attempts left more crossings on aorta.mha). A
  // crossing left after kCrossingRounds fails the patch (the next attempt is finer).
  void resolve_crossings() {
    auto& m = out_.mesh;
    const double step = kCrossingStep * options_.target_edge_length;
    for (int round = 0;; ++round) {
      const auto pairs = mesh::self_intersecting_pairs(mesh::to_soup(m));
      if (round > 0 || !pairs.empty())
        spdlog::debug("junctions: recombination at {:.3g} mm: {} crossing pairs after {} rounds "
                      "({} vertex steps)", length_, pairs.size(), round, crossing_moves_);
      if (pairs.empty()) return;
      if (round == kCrossingRounds)
        return fail(std::to_string(pairs.size()) + " pairs of quads cross each other (vessels "
                    "closer than the quads' sagitta)");
      std::vector<PolyMesh::VertexHandle> moving;
      for (const auto& [a, b] : pairs)
        for (const int32_t f : {a, b})
          for (auto v : m.fv_range(PolyMesh::FaceHandle(f)))
            if (!boundary_[size_t(v.idx())]) moving.push_back(v);
      std::sort(moving.begin(), moving.end());
      moving.erase(std::unique(moving.begin(), moving.end()), moving.end());
      // First back to where the split put them (smoothing can slide a quad across a gap), then
      // inwards. (Stepping away from the crossed quad instead — forwards where it lies behind,
      // as in a flattened vessel — left more crossings on aorta.mha's patches: 16 and 11 pairs
      // against 6 and 12.)
      for (auto v : moving)
        try_move(v,
                 round == 0 ? rest_[size_t(v.idx())]
                            : Vector3d(to_eigen(m.point(v)) - step * normal_[size_t(v.idx())]),
                 length_ > 0 ? kMinJacobian : kMinRepairJacobian);
      crossing_moves_ += int64_t(moving.size());
    }
  }

  // Where the least-squares square fitted to quad f puts its corner v.
  Vector3d square_corner(PolyMesh::FaceHandle f, PolyMesh::VertexHandle v) const {
    const auto& m = out_.mesh;
    std::array<Vector3d, 4> q;
    size_t k = 0, at = 0;
    for (auto w : m.fv_range(f)) {
      if (w == v) at = k;
      q[k++] = to_eigen(m.point(w));
    }
    const Vector3d c = 0.25 * (q[0] + q[1] + q[2] + q[3]);
    const Vector3d n = ((q[2] - q[0]).cross(q[3] - q[1])).normalized();
    const Vector3d u = (q[0] - c - (q[0] - c).dot(n) * n).normalized();
    const Vector3d w = n.cross(u);
    // Corners as complex numbers z_k in (u, w); the square s·i^k nearest to them has
    // s = ¼ Σ z_k (−i)^k.
    std::complex<double> s = 0, turn = 1;
    for (size_t i = 0; i < 4; ++i, turn *= std::complex<double>(0, -1))
      s += std::complex<double>((q[i] - c).dot(u), (q[i] - c).dot(w)) * turn;
    s *= 0.25;
    for (size_t i = 0; i < at; ++i) s *= std::complex<double>(0, 1);
    return c + s.real() * u + s.imag() * w;
  }

  // The smallest corner scaled Jacobian of v's quads, against the coarse normals.
  double min_jacobian_around(PolyMesh::VertexHandle v) const {
    const auto& m = out_.mesh;
    double worst = 1;
    for (auto f : m.vf_range(v)) worst = std::min(worst, min_jacobian(f));
    return worst;
  }

  double min_jacobian(PolyMesh::FaceHandle f) const {
    const auto& m = out_.mesh;
    std::array<Vector3d, 4> p;
    size_t k = 0;
    for (auto v : m.fv_range(f)) p[k++] = to_eigen(m.point(v));
    // Against the normal of the coarse quad or triangle the face was split from: a fine quad
    // folds if it turns over against its own coarse element (the coarse mesh's own creases,
    // sharp where CGAL's coarse triangles span a thin vessel, are not folds of the split).
    // And against the quad's own (Newell) normal, as the final mesh report tests it: a concave
    // corner.
    const Vector3d& n = fine_face_normal_[size_t(f.idx())];
    const Vector3d own = (p[2] - p[0]).cross(p[3] - p[1]).normalized();
    double worst = 1;
    for (size_t i = 0; i < 4; ++i) {
      const Vector3d next = p[(i + 1) % 4] - p[i], prev = p[(i + 3) % 4] - p[i];
      const double len = next.norm() * prev.norm();
      const Vector3d c = next.cross(prev);
      worst = std::min({worst, len > 0 ? c.dot(n) / len : -1.0, len > 0 ? c.dot(own) / len : -1.0});
    }
    return worst;
  }

  // Moves v to `to` unless that leaves one of its quads with a corner below `floor` (and worse
  // than before).
  void try_move(PolyMesh::VertexHandle v, const Vector3d& to, double floor = kMinJacobian) {
    auto& m = out_.mesh;
    const auto from = m.point(v);
    const double before = min_jacobian_around(v);
    m.set_point(v, {to.x(), to.y(), to.z()});
    const double after = min_jacobian_around(v);
    if (!(after >= floor || after >= before)) m.set_point(v, from);
  }



  void check() {
    auto& m = out_.mesh;
    auto& s = out_.stats;
    for (auto f : m.faces()) {
      const double j = min_jacobian(f);
      s.min_scaled_jacobian = std::min(s.min_scaled_jacobian, j);
      s.inverted_faces += !(j > 0);
    }
    s.faces = s.quads = int64_t(m.n_faces());
    s.vertices = int64_t(m.n_vertices());
    for (auto v : m.vertices())
      s.irregular_vertices += !m.is_boundary(v) && m.valence(v) != 4;
    fail(quad_patch_failure(m, out_.boundary, int64_t(loops_.size()), 0, s.inverted_faces));
    if (!out_.failure.empty()) return;
    s.hausdorff = mesh::distance(mesh::to_soup(m), mesh::to_soup(patch_)).hausdorff;
    // Coarse triangles 2h long cut off what is narrower than they are (a spike, a short stub):
    // such a result is not kept where a finer attempt follows (the last attempt, on the patch's
    // own triangles, keeps whatever it gets).
    if (length_ > 0 && s.hausdorff > options_.max_hausdorff * options_.target_edge_length)
      fail(fmt::format("the quads are {:.3g} mm from the patch, over max_hausdorff = {:g}·h",
                       s.hausdorff, options_.max_hausdorff));
  }

  static constexpr double kMinJacobian = 0.2;      // a move may not bring a corner below this
  static constexpr int kProjectEvery = 4;
  static constexpr int kUntangleRounds = 10;
  static constexpr int kCrossingRounds = 10;
  static constexpr double kMaxCoarseCrossings = 0.01;
  static constexpr double kMinRepairJacobian = 0.05;  // the repair floor on the own triangles
  static constexpr double kCrossingStep = 0.05;
  static constexpr int kAugmentDepth = 8;          // pairs an alternating path may shift          // smoothing steps per projection onto the patch
  static constexpr double kMaxFold = 60 * std::numbers::pi / 180;

  const TriMesh& patch_;
  const std::vector<std::vector<int32_t>>& loops_;
  const RecombineOptions& options_;
  const mesh::TriangleTree& tree_;
  const double length_;
  std::vector<Polyline> polylines_;            // per interface
  Coarse coarse_;
  std::vector<Vector3d> face_normal_;          // per coarse face, area-weighted
  std::vector<double> arc_;                    // per coarse vertex: arc length on its interface
  std::vector<int32_t> loop_of_;               // per coarse vertex: its interface, −1 inside
  std::vector<std::vector<Halfedge>> coarse_loops_;  // per interface: coarse border halfedges
  std::vector<char> admissible_;               // per coarse edge: its two triangles may pair
  std::vector<int32_t> mate_;                  // per coarse face: the edge it is paired across
  std::vector<int32_t> valence_;               // per coarse vertex: edges left after the pairs
  std::vector<int64_t> stamp_;                 // per coarse face: the search that last saw it
  int64_t search_ = 0;
  std::vector<char> diagonal_;                 // per coarse edge: inside a pair's quad
  std::vector<std::vector<Halfedge>> elements_;  // coarse quads and triangles, corners ccw
  std::vector<Vector3d> normal_;  // per output vertex: the coarse normal there (unit)
  std::vector<Vector3d> fine_face_normal_;  // per output face: its coarse element's (unit)
  std::vector<char> boundary_;    // per output vertex: on an interface
  int64_t crossing_moves_ = 0;    // vertex steps resolve_crossings made
  std::vector<Vector3d> rest_;    // per output vertex: its position before smoothing
  JunctionMesh out_;
};

}  // namespace

JunctionMesh recombine_junction(const TriMesh& patch,
                                const std::vector<std::vector<int32_t>>& loops,
                                const RecombineOptions& options) {
  const auto t0 = std::chrono::steady_clock::now();
  check_options(options);
  check_patch(patch, loops);
  const double h = options.target_edge_length;
  // A thin vessel's interface gets at least kMinCoarseEdges coarse edges (2× as many quads).
  constexpr double kMinCoarseEdges = 6;
  double shortest = std::numeric_limits<double>::infinity();
  for (const auto& loop : loops) {
    double length = 0;
    for (size_t j = 0; j < loop.size(); ++j)
      length += (patch.point(OpenMesh::VertexHandle(loop[j])) -
                 patch.point(OpenMesh::VertexHandle(loop[(j + 1) % loop.size()])))
                    .norm();
    shortest = std::min(shortest, length);
  }
  const double first = std::max(h, std::min(options.coarse_scale * h, shortest / kMinCoarseEdges));
  const mesh::TriangleTree tree(mesh::to_soup(patch));
  JunctionMesh result;
  std::string failures;
  int attempt = 0;
  // Coarse triangles at `first`, then (where walls closer than a coarse edge made the coarse
  // triangles cross or the split quads fold) at ¾ of it if that is still over kMinSecond·h,
  // else the patch's own triangles as the coarse ones (0: no remeshing; they do not cross each
  // other, and their quads come out h/2).
  constexpr double kMinSecond = 1.2;
  for (const double length : {first, 0.75 * first, 0.0}) {
    if (length > 0 && length < first && length < kMinSecond * h) continue;
    ++attempt;
    result = Recombiner(patch, loops, options, tree, length).run();
    result.stats.attempts = attempt;
    result.stats.edge_length = (length > 0 ? length : h) / 2;
    result.stats.mesher = "recombined";
    if (result.failure.empty()) break;
    spdlog::debug("junctions: recombination of a {}-face patch at coarse length {:.3g} mm: {}",
                  patch.n_faces(), length, result.failure);
    failures += (failures.empty() ? "" : "; ") +
                (length > 0 ? fmt::format("at coarse length {:.3g} mm: {}", length, result.failure)
                            : "on the patch's own triangles: " + result.failure);
    result.failure = failures;
  }
  result.stats.seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return result;
}

}  // namespace angiomesh::junctions
