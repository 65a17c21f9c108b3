// Stage 6, step 2: the planned cuts as loops on the mesh, and the segments between them
// (core/segmentation/segmentation.h).
#include "angiomesh/segmentation/segmentation.h"

#include "angiomesh/mesh/point_grid.h"
#include "angiomesh/util/error.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <numbers>
#include <optional>
#include <string>
#include <unordered_map>

namespace angiomesh::segmentation {
namespace {

constexpr const char* kStage = "segmentation";
using Clock = std::chrono::steady_clock;
using OpenMesh::EdgeHandle;
using OpenMesh::HalfedgeHandle;
using OpenMesh::VertexHandle;

Eigen::Vector3d to_eigen(const TriMesh::Point& p) { return {p[0], p[1], p[2]}; }

// The mesh's vertex ids in a mesh::PointGrid, for ball queries; split vertices are added as they
// appear.
class VertexGrid {
 public:
  VertexGrid(const TriMesh& mesh, double cell) : grid_(cell) {
    for (auto v : mesh.vertices()) add(v.idx(), to_eigen(mesh.point(v)));
  }
  void add(int32_t v, const Eigen::Vector3d& p) { grid_.add(v, p); }
  std::vector<int32_t> ball(const TriMesh& mesh, const Eigen::Vector3d& c, double r) const {
    std::vector<int32_t> out;
    grid_.candidates(c, r, [&](int32_t v) {
      if ((to_eigen(mesh.point(VertexHandle(v))) - c).squaredNorm() <= r * r) out.push_back(v);
    });
    std::sort(out.begin(), out.end());
    return out;
  }

 private:
  mesh::PointGrid grid_;
};

struct Plane {
  Eigen::Vector3d point, normal;
  double distance(const Eigen::Vector3d& p) const { return (p - point).dot(normal); }
};

// A closed loop where a plane crosses the mesh: the crossed edges in order, with the points.
struct Loop {
  Plane plane;
  std::vector<EdgeHandle> edges;
  std::vector<Eigen::Vector3d> points;
};

enum class Failure { kNone, kNoLoop, kCrossesInterface, kNearInterface, kNearVertex };

// A loop that passes closer than this many mean edge lengths to an earlier interface is moved
// like one that crosses it: two interfaces of one junction a fraction of an edge apart leave no
// room for a row of quads between them (the tree phantom's trifurcation once had two loops
// 0.25 mm apart at h = 0.5 mm, and MIQ folded the −1/4 singularity squeezed between them), and
// the two interfaces of a tube that close make its rings fold.
constexpr double kMinInterfaceGap = 1.0;

class Cutter {
 public:
  explicit Cutter(TriMesh& mesh) : mesh_(mesh) {
    double sum = 0;
    for (auto e : mesh.edges()) sum += mesh.calc_edge_length(e);
    h_ = mesh.n_edges() ? sum / double(mesh.n_edges()) : 1;
    grid_.emplace(mesh, 2 * h_);
    edge_interface_.assign(mesh.n_edges(), -1);
  }
  double edge_length() const { return h_; }
  const std::vector<int32_t>& edge_interface() const { return edge_interface_; }

  // The loop of `plane` that winds once around its point, nearest first, within 3r + 2h.
  std::optional<Loop> find(const Plane& plane, double radius, Failure* why) {
    const double reach = 3 * radius + 2 * h_;
    const auto ball = grid_->ball(mesh_, plane.point, reach);
    auto dist = [&](VertexHandle v) { return plane.distance(to_eigen(mesh_.point(v))); };
    for (int32_t v : ball)
      if (std::abs(dist(VertexHandle(v))) < 1e-3 * h_) return *why = Failure::kNearVertex, std::nullopt;
    ++stamp_;
    edge_stamp_.resize(mesh_.n_edges(), 0);
    std::optional<Loop> best;
    bool best_crosses = false;
    double best_distance = 0;
    for (int32_t vi : ball) {
      const VertexHandle v(vi);
      if (dist(v) >= 0) continue;
      for (auto start : mesh_.voh_range(v)) {
        if (dist(mesh_.to_vertex_handle(start)) < 0 || edge_stamp_[size_t(start.edge().idx())] == stamp_)
          continue;
        bool inside = true, crosses = false;
        Loop loop = trace(plane, start, reach, &inside, &crosses);
        if (!inside || loop.points.size() < 3 || std::abs(winding(plane, loop.points)) != 1) continue;
        double mean = 0;
        for (const auto& p : loop.points) mean += (p - plane.point).norm();
        mean /= double(loop.points.size());
        if (!best || mean < best_distance) {
          best = std::move(loop);
          best_distance = mean;
          best_crosses = crosses;
        }
      }
    }
    if (!best) return *why = Failure::kNoLoop, std::nullopt;
    if (best_crosses) return *why = Failure::kCrossesInterface, std::nullopt;
    if (near_interface(best->points)) return *why = Failure::kNearInterface, std::nullopt;
    if (winding(plane, best->points) < 0) {  // counter-clockwise about the normal
      std::reverse(best->edges.begin(), best->edges.end());
      std::reverse(best->points.begin(), best->points.end());
    }
    *why = Failure::kNone;
    return best;
  }

  // Splits the loop's edges at the plane and marks the new edges as interface `id`. Returns the
  // loop's vertices in order.
  std::vector<int32_t> apply(const Loop& loop, int32_t id) {
    std::vector<int32_t> vertices;
    for (size_t i = 0; i < loop.edges.size(); ++i) {
      const Eigen::Vector3d& p = loop.points[i];
      const VertexHandle v = mesh_.split(loop.edges[i], TriMesh::Point(p.x(), p.y(), p.z()));
      vertices.push_back(v.idx());
      grid_->add(v.idx(), p);
      interface_vertex_.resize(mesh_.n_vertices(), 0);
      interface_vertex_[size_t(v.idx())] = 1;
    }
    edge_interface_.resize(mesh_.n_edges(), -1);
    for (size_t i = 0; i < vertices.size(); ++i) {
      const HalfedgeHandle h = mesh_.find_halfedge(VertexHandle(vertices[i]),
                                                   VertexHandle(vertices[(i + 1) % vertices.size()]));
      if (!h.is_valid()) throw InternalError(kStage, "a split loop is not connected");
      edge_interface_[size_t(mesh_.edge_handle(h).idx())] = id;
    }
    return vertices;
  }

 private:
  // Whether a point lies within kMinInterfaceGap · h of a vertex of an earlier interface.
  bool near_interface(const std::vector<Eigen::Vector3d>& points) const {
    if (interface_vertex_.empty()) return false;
    for (const auto& p : points)
      for (int32_t v : grid_->ball(mesh_, p, kMinInterfaceGap * h_))
        if (size_t(v) < interface_vertex_.size() && interface_vertex_[size_t(v)]) return true;
    return false;
  }

  // Follows the plane through the triangles from a crossed halfedge (negative to positive side)
  // until it closes. *inside turns false when the loop leaves the ball of radius `reach`.
  Loop trace(const Plane& plane, HalfedgeHandle start, double reach, bool* inside, bool* crosses) {
    Loop loop;
    loop.plane = plane;
    auto dist = [&](VertexHandle v) { return plane.distance(to_eigen(mesh_.point(v))); };
    const size_t limit = 8 * size_t(std::ceil(2 * std::numbers::pi * reach / h_)) + 64;
    HalfedgeHandle h = start;
    do {
      const EdgeHandle e = mesh_.edge_handle(h);
      edge_stamp_[size_t(e.idx())] = stamp_;
      const Eigen::Vector3d a = to_eigen(mesh_.point(mesh_.from_vertex_handle(h)));
      const Eigen::Vector3d b = to_eigen(mesh_.point(mesh_.to_vertex_handle(h)));
      const double da = plane.distance(a), db = plane.distance(b);
      const Eigen::Vector3d p = a + (da / (da - db)) * (b - a);
      if ((p - plane.point).norm() > reach || loop.points.size() > limit) {
        *inside = false;
        return loop;
      }
      if (edge_interface_[size_t(e.idx())] >= 0) *crosses = true;
      loop.edges.push_back(e);
      loop.points.push_back(p);
      if (mesh_.is_boundary(h)) throw InternalError(kStage, "the surface is not closed");
      const HalfedgeHandle h1 = mesh_.next_halfedge_handle(h);
      const HalfedgeHandle h2 = mesh_.next_halfedge_handle(h1);
      // h runs from the negative to the positive side; the face's other crossed edge leaves the
      // positive side: h1 if its far vertex is negative, else h2.
      const HalfedgeHandle out = dist(mesh_.to_vertex_handle(h1)) < 0 ? h1 : h2;
      h = mesh_.opposite_halfedge_handle(out);
    } while (h != start);
    return loop;
  }

  // Turns of the loop about the plane's point, seen along the normal.
  static int winding(const Plane& plane, const std::vector<Eigen::Vector3d>& points) {
    const Eigen::Vector3d u = plane.normal.unitOrthogonal(), w = plane.normal.cross(u);
    double turn = 0;
    for (size_t i = 0; i < points.size(); ++i) {
      const Eigen::Vector3d a = points[i] - plane.point, b = points[(i + 1) % points.size()] - plane.point;
      const double a0 = std::atan2(a.dot(w), a.dot(u)), b0 = std::atan2(b.dot(w), b.dot(u));
      double d = b0 - a0;
      if (d > std::numbers::pi) d -= 2 * std::numbers::pi;
      if (d < -std::numbers::pi) d += 2 * std::numbers::pi;
      turn += d;
    }
    return int(std::lround(turn / (2 * std::numbers::pi)));
  }

  TriMesh& mesh_;
  double h_ = 1;
  std::optional<VertexGrid> grid_;
  std::vector<int32_t> edge_interface_;
  std::vector<char> interface_vertex_;  // per vertex: 1 if on an interface
  std::vector<int> edge_stamp_;
  int stamp_ = 0;
};

// Arc-length access to a chain's polyline.
class ChainPath {
 public:
  explicit ChainPath(const Chain& chain) : chain_(chain), arc_(chain.polyline.size(), 0) {
    for (size_t i = 1; i < arc_.size(); ++i)
      arc_[i] = arc_[i - 1] + (chain.polyline[i] - chain.polyline[i - 1]).norm();
  }
  double length() const { return arc_.back(); }
  // Index i of the polyline segment [i, i+1] holding arc length s.
  size_t segment(double s) const {
    const auto it = std::upper_bound(arc_.begin(), arc_.end(), s);
    return std::min(size_t(std::max<std::ptrdiff_t>(it - arc_.begin() - 1, 0)), arc_.size() - 2);
  }
  Eigen::Vector3d at(double s) const {
    s = std::clamp(s, 0.0, length());
    const size_t i = segment(s);
    const double span = arc_[i + 1] - arc_[i];
    const double t = span > 0 ? (s - arc_[i]) / span : 0;
    return chain_.polyline[i] + t * (chain_.polyline[i + 1] - chain_.polyline[i]);
  }
  double radius(double s) const { return chain_.radii[segment(std::clamp(s, 0.0, length()))]; }
  // Unit tangent from the start towards the end: the chord over s ± w.
  Eigen::Vector3d tangent(double s, double w) const {
    Eigen::Vector3d d = at(std::min(length(), s + w)) - at(std::max(0.0, s - w));
    if (d.norm() == 0) d = chain_.polyline.back() - chain_.polyline.front();
    return d.normalized();
  }

 private:
  const Chain& chain_;
  std::vector<double> arc_;
};

// Tree paths between points on skeleton edges (the skeleton of a tube segment).
class TreePaths {
 public:
  explicit TreePaths(const skeleton::Skeleton& s) : parent_(s.nodes.size(), -1), depth_(s.nodes.size(), -1) {
    std::vector<std::vector<int32_t>> adjacency(s.nodes.size());
    for (const auto& e : s.edges) {
      adjacency[size_t(e.a)].push_back(e.b);
      adjacency[size_t(e.b)].push_back(e.a);
    }
    std::vector<int32_t> queue = {0};
    depth_[0] = 0;
    for (size_t q = 0; q < queue.size(); ++q)
      for (int32_t k : adjacency[size_t(queue[q])])
        if (depth_[size_t(k)] < 0) {
          depth_[size_t(k)] = depth_[size_t(queue[q])] + 1;
          parent_[size_t(k)] = queue[q];
          queue.push_back(k);
        }
  }
  std::vector<int32_t> path(int32_t a, int32_t b) const {
    std::vector<int32_t> front, back;
    while (a != b) {
      if (depth_[size_t(a)] >= depth_[size_t(b)]) {
        front.push_back(a);
        a = parent_[size_t(a)];
      } else {
        back.push_back(b);
        b = parent_[size_t(b)];
      }
    }
    front.push_back(a);
    front.insert(front.end(), back.rbegin(), back.rend());
    return front;
  }

 private:
  std::vector<int32_t> parent_, depth_;
};

// Where an interface lies on the skeleton: a point on tree edge (u, w).
struct Location {
  Eigen::Vector3d point;
  int32_t u = 0, w = 0;
};

std::vector<Eigen::Vector3d> skeleton_between(const skeleton::Skeleton& s, const TreePaths& paths,
                                              const Location& a, const Location& b) {
  std::vector<Eigen::Vector3d> line = {a.point};
  const bool same_edge = (a.u == b.u && a.w == b.w) || (a.u == b.w && a.w == b.u);
  if (!same_edge) {
    std::vector<int32_t> q = paths.path(a.u, b.u);
    size_t first = 0, last = q.size();
    if (q.size() > 1 && q[1] == a.w) first = 1;  // the path leaves a's edge through w
    if (q.size() - first > 1 && q[q.size() - 2] == b.w) last = q.size() - 1;
    for (size_t i = first; i < last; ++i) line.push_back(s.nodes[size_t(q[i])].position);
  }
  line.push_back(b.point);
  return line;
}

// A tube's wall lies about one radius from its skeleton; a vertex farther than this many radii
// (plus one edge length) belongs to a side branch the skeleton does not have (pruned as a bump, or
// lost by the contraction). The tube mesher would replace such a branch by a plain tube wall.
constexpr double kSideBranchFactor = 1.5;

// Whether a vertex of `faces` lies farther than kSideBranchFactor local radii (plus h) from the
// chain's polyline; the local radius is that of the nearest polyline segment.
bool has_side_branch(const TriMesh& m, const std::vector<int32_t>& faces, const Chain& chain,
                     double h) {
  const auto& line = chain.polyline;
  for (int32_t f : faces)
    for (auto v : m.fv_range(m.face_handle(f))) {
      const Eigen::Vector3d p = to_eigen(m.point(v));
      double nearest = std::numeric_limits<double>::infinity(), radius = 0;
      for (size_t i = 0; i + 1 < line.size(); ++i) {
        const Eigen::Vector3d ab = line[i + 1] - line[i];
        const double t = ab.squaredNorm() > 0
                             ? std::clamp((p - line[i]).dot(ab) / ab.squaredNorm(), 0.0, 1.0)
                             : 0.0;
        const double d = (p - line[i] - t * ab).norm();
        if (d < nearest) {
          nearest = d;
          radius = std::max(chain.radii[i], chain.radii[i + 1]);
        }
      }
      if (nearest > kSideBranchFactor * radius + h) return true;
    }
  return false;
}

const char* kind_name(Kind k) {
  switch (k) {
    case Kind::kTube: return "tube";
    case Kind::kJunction: return "junction";
    case Kind::kEndpoint: return "endpoint";
  }
  return "?";
}

}  // namespace

Result run(const TriMesh& mesh, const skeleton::Skeleton& skeleton, const Options& options,
           const StageContext& context) {
  const auto start = Clock::now();
  if (mesh.n_faces() == 0) throw InvalidInput(kStage, "the surface is empty");
  if (!(options.min_tube_length >= 0 && options.min_tube_length <= 1000))
    throw InvalidInput(kStage, "min_tube_length must be in [0, 1000] mm, got " +
                                   std::to_string(options.min_tube_length));
  const Plan plan = plan_cuts(skeleton, options.junction_radius_factor);
  Result result;
  result.mesh = mesh;
  Stats& stats = result.stats;
  stats.junction_sets = int64_t(plan.sets.size());
  stats.sets_merged = plan.sets_merged;
  stats.cuts_planned = int64_t(plan.cuts.size());

  Cutter cutter(result.mesh);
  const double h = cutter.edge_length();
  std::vector<Location> locations;  // per interface
  for (size_t c = 0; c < plan.chains.size(); ++c) {
    const Chain& chain = plan.chains[c];
    if (chain.length < options.min_tube_length) {
      ++stats.short_tubes_merged;  // no cut: the tube joins the junctions at both of its ends
      continue;
    }
    const ChainPath path(chain);
    for (int end = 0; end < 2; ++end) {
      context.cancel.throw_if_cancelled(kStage);
      context.progress(double(2 * c + size_t(end)) / double(plan.cuts.size()), "cutting");
      // Try the planned place, then steps of r/4 into the tube, up to its middle.
      const double r0 = path.radius(end == 0 ? 0 : path.length());
      const double step = std::max(r0 / 4, 1e-6);
      bool placed = false;
      for (int m = 0; !placed; ++m) {
        const double offset = m * step;
        if (m > 0 && offset > path.length() / 2 - step / 2) break;
        const double s = end == 0 ? offset : path.length() - offset;
        const double r = path.radius(s);
        Plane plane{path.at(s), path.tangent(s, r / 2) * (end == 0 ? 1.0 : -1.0)};
        Failure why = Failure::kNone;
        std::optional<Loop> loop;
        for (double shift : {0.0, 0.05, -0.05, 0.1, -0.1, 0.15, -0.15}) {
          Plane shifted{plane.point + shift * h * plane.normal, plane.normal};
          loop = cutter.find(shifted, r, &why);
          if (why != Failure::kNearVertex) break;
        }
        if (!loop) continue;
        Interface face;
        face.point = loop->plane.point;
        face.normal = loop->plane.normal;
        face.radius = r;
        face.chain = int32_t(c);
        face.loop = cutter.apply(*loop, int32_t(result.interfaces.size()));
        stats.edges_split += int64_t(face.loop.size());
        result.interfaces.push_back(std::move(face));
        const size_t i = path.segment(s);
        const SkeletonCut& ca = plan.cuts[size_t(chain.cut_a)];
        const SkeletonCut& cb = plan.cuts[size_t(chain.cut_b)];
        locations.push_back({result.interfaces.back().point, i == 0 ? ca.from : chain.nodes[i],
                             i + 2 == chain.polyline.size() ? cb.from : chain.nodes[i + 1]});
        if (m > 0) ++stats.cuts_moved;
        placed = true;
      }
      if (!placed) ++stats.cuts_dropped;
    }
  }
  stats.cuts_applied = int64_t(result.interfaces.size());

  // Segments: face components between the interfaces.
  TriMesh& m = result.mesh;
  const auto& edge_interface = cutter.edge_interface();
  result.face_segment.assign(m.n_faces(), -1);
  for (auto f0 : m.faces()) {
    if (result.face_segment[size_t(f0.idx())] >= 0) continue;
    const int32_t id = int32_t(result.segments.size());
    result.segments.emplace_back();
    std::vector<int32_t> stack = {f0.idx()};
    result.face_segment[size_t(f0.idx())] = id;
    while (!stack.empty()) {
      const auto f = m.face_handle(stack.back());
      stack.pop_back();
      result.segments.back().faces.push_back(f.idx());
      for (auto fh : m.fh_range(f)) {
        if (edge_interface[size_t(m.edge_handle(fh).idx())] >= 0) continue;
        const auto g = m.face_handle(m.opposite_halfedge_handle(fh));
        if (g.is_valid() && result.face_segment[size_t(g.idx())] < 0) {
          result.face_segment[size_t(g.idx())] = id;
          stack.push_back(g.idx());
        }
      }
    }
    std::sort(result.segments.back().faces.begin(), result.segments.back().faces.end());
  }
  if (result.segments.size() != result.interfaces.size() + 1)
    throw InternalError(kStage, std::to_string(result.interfaces.size()) + " loops gave " +
                                    std::to_string(result.segments.size()) +
                                    " segments; each loop must split one segment in two");

  for (size_t i = 0; i < result.interfaces.size(); ++i) {
    Interface& face = result.interfaces[i];
    const HalfedgeHandle hh = m.find_halfedge(VertexHandle(face.loop[0]), VertexHandle(face.loop[1]));
    int32_t sides[2] = {-1, -1};
    double away[2] = {0, 0};
    for (int k = 0; k < 2; ++k) {
      const HalfedgeHandle side = k == 0 ? hh : m.opposite_halfedge_handle(hh);
      sides[k] = result.face_segment[size_t(m.face_handle(side).idx())];
      const auto far = m.to_vertex_handle(m.next_halfedge_handle(side));
      away[k] = (to_eigen(m.point(far)) - face.point).dot(face.normal);
    }
    const bool first_is_tube = away[0] > away[1];
    face.tube_segment = sides[first_is_tube ? 0 : 1];
    face.junction_segment = sides[first_is_tube ? 1 : 0];
    if (face.tube_segment == face.junction_segment)
      throw InternalError(kStage, "interface " + std::to_string(i) + " has one segment on both sides");
    result.segments[size_t(face.tube_segment)].interfaces.push_back(int32_t(i));
    result.segments[size_t(face.junction_segment)].interfaces.push_back(int32_t(i));
  }

  // Kinds, Euler characteristics (interface vertices cloned) and the tubes' skeletons.
  const TreePaths paths(skeleton);
  std::vector<int32_t> vertex_stamp(m.n_vertices(), -1);
  for (size_t id = 0; id < result.segments.size(); ++id) {
    Segment& seg = result.segments[id];
    std::sort(seg.interfaces.begin(), seg.interfaces.end());
    const size_t k = seg.interfaces.size();
    const bool one_chain = k == 2 && result.interfaces[size_t(seg.interfaces[0])].chain ==
                                         result.interfaces[size_t(seg.interfaces[1])].chain;
    seg.kind = one_chain ? Kind::kTube : k == 1 ? Kind::kEndpoint : Kind::kJunction;
    int64_t vertices = 0, boundary = 0, interior = 0;
    for (int32_t fi : seg.faces)
      for (auto fh : m.fh_range(m.face_handle(fi))) {
        const int32_t v = m.to_vertex_handle(fh).idx();
        if (vertex_stamp[size_t(v)] != int32_t(id)) {
          vertex_stamp[size_t(v)] = int32_t(id);
          ++vertices;
        }
        const auto g = m.face_handle(m.opposite_halfedge_handle(fh));
        (g.is_valid() && result.face_segment[size_t(g.idx())] == int32_t(id)) ? ++interior : ++boundary;
      }
    seg.euler_characteristic = vertices - (boundary + interior / 2) + int64_t(seg.faces.size());
    if (seg.euler_characteristic != 2 - int64_t(k))
      throw InternalError(kStage, std::string(kind_name(seg.kind)) + " segment " + std::to_string(id) +
                                      " with " + std::to_string(k) + " interfaces has χ = " +
                                      std::to_string(seg.euler_characteristic) + ", expected " +
                                      std::to_string(2 - int64_t(k)));
    if (seg.kind == Kind::kTube) {
      seg.skeleton = skeleton_between(skeleton, paths, locations[size_t(seg.interfaces[0])],
                                      locations[size_t(seg.interfaces[1])]);
      for (size_t i = 1; i < seg.skeleton.size(); ++i)
        seg.length += (seg.skeleton[i] - seg.skeleton[i - 1]).norm();
      const auto& chain = plan.chains[size_t(result.interfaces[size_t(seg.interfaces[0])].chain)];
      if (has_side_branch(m, seg.faces, chain, h)) {
        seg.kind = Kind::kJunction;  // a vessel the skeleton lacks branches off here
        ++stats.tubes_with_branches;
      }
    }
    if (seg.kind == Kind::kTube) {
      ++stats.tubes;
    } else if (seg.kind == Kind::kEndpoint) {
      ++stats.endpoints;
    } else {
      ++stats.junctions;
    }
  }
  stats.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  spdlog::info("segmentation: {} sets ({} merged), {} cuts planned, {} applied ({} moved, {} "
               "dropped, {} short tubes merged): {} tubes, {} junctions, {} endpoints; {:.3f} s",
               stats.junction_sets, stats.sets_merged, stats.cuts_planned, stats.cuts_applied,
               stats.cuts_moved, stats.cuts_dropped, stats.short_tubes_merged, stats.tubes,
               stats.junctions, stats.endpoints, stats.seconds);
  context.progress(1, "segmented");
  return result;
}

TriMesh extract(const Result& result, int32_t segment, std::vector<int32_t>* to_result_vertex) {
  return extract(result, std::vector<int32_t>{segment}, to_result_vertex);
}

TriMesh extract(const Result& result, const std::vector<int32_t>& segments,
                std::vector<int32_t>* to_result_vertex) {
  const TriMesh& m = result.mesh;
  std::vector<int32_t> faces;
  for (int32_t s : segments) {
    const auto& f = result.segments.at(size_t(s)).faces;
    faces.insert(faces.end(), f.begin(), f.end());
  }
  std::sort(faces.begin(), faces.end());
  TriMesh out;
  std::unordered_map<int32_t, VertexHandle> local;
  if (to_result_vertex) to_result_vertex->clear();
  for (int32_t fi : faces) {
    std::vector<VertexHandle> corners;
    for (auto v : m.fv_range(m.face_handle(fi))) {
      auto [it, added] = local.try_emplace(v.idx());
      if (added) {
        it->second = out.add_vertex(m.point(v));
        if (to_result_vertex) to_result_vertex->push_back(v.idx());
      }
      corners.push_back(it->second);
    }
    if (!out.add_face(corners).is_valid())
      throw InternalError(kStage, "face " + std::to_string(fi) +
                                      " does not fit the extracted segments as a manifold");
  }
  return out;
}

PolygonSoup to_soup(const Result& result) {
  const TriMesh& m = result.mesh;
  PolygonSoup soup;
  soup.points.reserve(m.n_vertices());
  for (auto v : m.vertices()) soup.points.push_back(to_eigen(m.point(v)));
  auto& segment = soup.face_ints["segment"];
  auto& kind = soup.face_ints["kind"];
  for (auto f : m.faces()) {
    std::vector<int32_t> face;
    for (auto v : m.fv_range(f)) face.push_back(v.idx());
    soup.faces.push_back(std::move(face));
    const int32_t s = result.face_segment[size_t(f.idx())];
    segment.push_back(s);
    kind.push_back(int32_t(result.segments[size_t(s)].kind));
  }
  return soup;
}

nlohmann::json to_json(const Result& result) {
  auto vec = [](const Eigen::Vector3d& v) { return nlohmann::json{v.x(), v.y(), v.z()}; };
  nlohmann::json segments = nlohmann::json::array(), interfaces = nlohmann::json::array();
  for (size_t i = 0; i < result.segments.size(); ++i) {
    const Segment& s = result.segments[i];
    segments.push_back({{"id", i},
                        {"kind", kind_name(s.kind)},
                        {"faces", s.faces.size()},
                        {"interfaces", s.interfaces},
                        {"euler_characteristic", s.euler_characteristic},
                        {"length", s.length}});
  }
  for (size_t i = 0; i < result.interfaces.size(); ++i) {
    const Interface& f = result.interfaces[i];
    interfaces.push_back({{"id", i},
                          {"vertices", f.loop.size()},
                          {"point", vec(f.point)},
                          {"normal", vec(f.normal)},
                          {"radius", f.radius},
                          {"segments", {f.junction_segment, f.tube_segment}}});
  }
  return {{"segments", segments}, {"interfaces", interfaces}};
}

nlohmann::json to_json(const Stats& s) {
  return {{"junction_sets", s.junction_sets}, {"sets_merged", s.sets_merged},
          {"cuts_planned", s.cuts_planned},   {"cuts_applied", s.cuts_applied},
          {"cuts_moved", s.cuts_moved},       {"cuts_dropped", s.cuts_dropped},
          {"tubes", s.tubes},                 {"junctions", s.junctions},
          {"endpoints", s.endpoints},         {"edges_split", s.edges_split},
          {"tubes_with_branches", s.tubes_with_branches},
          {"short_tubes_merged", s.short_tubes_merged}};
}

}  // namespace angiomesh::segmentation
