// Stage 4: smoothing and isotropic remeshing (core/conditioning/conditioning.h).
#include "angiomesh/conditioning/conditioning.h"

#include "angiomesh/mesh/closed_mesh.h"
#include "angiomesh/mesh/geometry.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/mesh/triangle_tree.h"
#include "angiomesh/util/error.h"
#include "angiomesh/util/huge_pages.h"

#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Polygon_mesh_processing/compute_normal.h>
#include <CGAL/Polygon_mesh_processing/orient_polygon_soup.h>
#include <CGAL/Polygon_mesh_processing/polygon_soup_to_polygon_mesh.h>
#include <CGAL/Polygon_mesh_processing/remesh.h>
#include <CGAL/Polygon_mesh_processing/self_intersections.h>
#include <CGAL/Polygon_mesh_processing/triangulate_hole.h>
#include <CGAL/Surface_mesh.h>
#include <CGAL/boost/graph/Euler_operations.h>
#include <CGAL/box_intersection_d.h>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_invoke.h>
#include <tbb/parallel_sort.h>
#include <tbb/task_arena.h>
#include <tbb/task_group.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <ctime>
#include <iterator>
#include <limits>
#include <optional>
#include <string>
#include <unordered_set>
#include <vector>

namespace angiomesh::conditioning {
namespace {

namespace PMP = CGAL::Polygon_mesh_processing;
using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = K::Point_3;
using SurfaceMesh = CGAL::Surface_mesh<Point>;
using Clock = std::chrono::steady_clock;
constexpr const char* kStage = "conditioning";
using mesh::ClosedMesh;
using mesh::ClosedMeshDefects;
using mesh::build_closed_mesh;
using mesh::collapse_short_edges;

double since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

// Process CPU seconds (all threads), for the debug log.
double cpu_seconds() {
  return double(std::clock()) / CLOCKS_PER_SEC;
}

// Fan-triangulates polygons and drops unreferenced points.
PolygonSoup triangles_only(const PolygonSoup& in, int64_t* split = nullptr,
                           int64_t* dropped = nullptr) {
  PolygonSoup out;
  std::vector<int32_t> remap(in.points.size(), -1);
  auto index = [&](int32_t v) {
    if (remap[size_t(v)] < 0) {
      remap[size_t(v)] = int32_t(out.points.size());
      out.points.push_back(in.points[size_t(v)]);
    }
    return remap[size_t(v)];
  };
  out.faces.reserve(in.faces.size());
  for (const auto& f : in.faces) {
    if (f.size() > 3 && split) ++*split;
    for (size_t c = 1; c + 1 < f.size(); ++c) out.faces.push_back({index(f[0]), index(f[c]), index(f[c + 1])});
  }
  if (dropped) *dropped = int64_t(in.points.size() - out.points.size());
  return out;
}

SurfaceMesh to_surface_mesh(const PolygonSoup& soup) {
  std::vector<Point> points;
  points.reserve(soup.points.size());
  for (const auto& p : soup.points) points.emplace_back(p.x(), p.y(), p.z());
  std::vector<std::array<size_t, 3>> faces;
  faces.reserve(soup.faces.size());
  for (const auto& f : soup.faces) faces.push_back({size_t(f[0]), size_t(f[1]), size_t(f[2])});
  SurfaceMesh sm;
  if (!PMP::is_polygon_soup_a_polygon_mesh(faces))
    throw InvalidInput(kStage, "surface is not an oriented 2-manifold (its faces do not form a "
                               "polygon mesh)");
  PMP::polygon_soup_to_polygon_mesh(points, faces, sm);
  return sm;
}

PolygonSoup to_soup(const SurfaceMesh& sm) {
  PolygonSoup soup;
  std::vector<int32_t> index(sm.number_of_vertices() + sm.number_of_removed_vertices(), -1);
  for (auto v : sm.vertices()) {
    index[size_t(v)] = int32_t(soup.points.size());
    const Point& p = sm.point(v);
    soup.points.emplace_back(p.x(), p.y(), p.z());
  }
  soup.faces.reserve(sm.number_of_faces());
  for (auto f : sm.faces()) {
    std::vector<int32_t> face;
    for (auto v : CGAL::vertices_around_face(sm.halfedge(f), sm)) face.push_back(index[size_t(v)]);
    soup.faces.push_back(std::move(face));
  }
  return soup;
}

double mean_edge_length(const PolygonSoup& soup) {
  double sum = 0;
  int64_t count = 0;
  for (const auto& f : soup.faces)
    for (size_t c = 0; c < f.size(); ++c) {
      sum += (soup.points[size_t(f[c])] - soup.points[size_t(f[(c + 1) % f.size()])]).norm();
      ++count;
    }
  return count ? sum / double(count) : 0;  // interior edges are counted twice, evenly
}

// Taubin λ|μ smoothing [17] with uniform weights: x ← x + λ·Δx, then x ← x + μ·Δx per iteration.
// Neighbours in CSR form; each step is a Jacobi update (every vertex reads the previous
// positions), so the result does not depend on the thread count.
//
// `cap` (optional, per vertex, mm): a vertex never ends a step farther than cap[v] from where it
// started (its displacement is scaled back onto that ball), see vertex_clearance.
void smooth_taubin(ClosedMesh& m, const Options& o, const StageContext& context,
                   const std::vector<double>* cap = nullptr) {
  const size_t n = m.points.size();
  std::vector<Eigen::Vector3d> start;
  if (cap) {
    reserve_in_huge_pages(start, n);
    start = m.points;
  }
  std::vector<int32_t> offset(n + 1, 0), neighbours;
  reserve_in_huge_pages(neighbours, m.corner.size());
  for (size_t v = 0; v < n; ++v) {
    if (m.outgoing[v] >= 0) {
      int32_t h = m.outgoing[v];
      do {
        neighbours.push_back(m.target(h));
        h = m.rotate(h);
      } while (h != m.outgoing[v]);
    }
    offset[v + 1] = int32_t(neighbours.size());
  }
  std::vector<Eigen::Vector3d> moved;
  reserve_in_huge_pages(moved, n);
  moved.resize(n);
  auto step = [&](double factor) {
    tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 4096), [&](const auto& range) {
      for (size_t v = range.begin(); v != range.end(); ++v) {
        const int32_t b = offset[v], e = offset[v + 1];
        if (b == e) {
          moved[v] = m.points[v];
          continue;
        }
        Eigen::Vector3d mean = Eigen::Vector3d::Zero();
        for (int32_t k = b; k < e; ++k) mean += m.points[size_t(neighbours[size_t(k)])];
        moved[v] = m.points[v] + factor * (mean / double(e - b) - m.points[v]);
        if (cap) {
          const Eigen::Vector3d shift = moved[v] - start[v];
          const double length = shift.norm(), limit = (*cap)[v];
          if (length > limit) moved[v] = start[v] + shift * (limit / length);
        }
      }
    });
    m.points.swap(moved);
  };
  for (int it = 0; it < o.smoothing_iterations; ++it) {
    context.cancel.throw_if_cancelled(kStage);
    step(o.smoothing_lambda);
    step(o.smoothing_mu);
  }
}

// CGAL::Surface_mesh straight from the halfedge arrays (no soup orientation or map lookups).
SurfaceMesh to_surface_mesh(const ClosedMesh& m) {
  using VI = SurfaceMesh::Vertex_index;
  using HI = SurfaceMesh::Halfedge_index;
  SurfaceMesh sm;
  sm.reserve(SurfaceMesh::size_type(m.live_vertices),
             SurfaceMesh::size_type(3 * m.live_faces / 2), SurfaceMesh::size_type(m.live_faces));
  std::vector<VI> vmap(m.points.size());
  for (size_t v = 0; v < m.points.size(); ++v)
    if (m.outgoing[v] >= 0) vmap[v] = sm.add_vertex(Point(m.points[v].x(), m.points[v].y(),
                                                          m.points[v].z()));
  std::vector<HI> hmap(m.corner.size());
  for (size_t h = 0; h < m.corner.size(); ++h) {
    if (!m.face_alive[h / 3] || int32_t(h) > m.opposite[h]) continue;
    const HI e = sm.add_edge();
    hmap[h] = e;
    hmap[size_t(m.opposite[h])] = sm.opposite(e);
    sm.set_target(e, vmap[size_t(m.target(int32_t(h)))]);
    sm.set_target(sm.opposite(e), vmap[size_t(m.corner[h])]);
  }
  for (size_t f = 0; f < m.face_alive.size(); ++f) {
    if (!m.face_alive[f]) continue;
    const auto fi = sm.add_face();
    sm.set_halfedge(fi, hmap[3 * f]);
    for (size_t c = 0; c < 3; ++c) {
      sm.set_face(hmap[3 * f + c], fi);
      sm.set_next(hmap[3 * f + c], hmap[3 * f + (c + 1) % 3]);
    }
  }
  for (size_t v = 0; v < m.points.size(); ++v)
    if (m.outgoing[v] >= 0)
      sm.set_halfedge(vmap[v], hmap[size_t(ClosedMesh::prev(m.outgoing[v]))]);
  return sm;
}

using Face = SurfaceMesh::Face_index;
using Vertex = SurfaceMesh::Vertex_index;
using FacePair = std::pair<Face, Face>;

// The intersecting pairs of sm, each as (smaller, larger) face index, sorted: the same list for
// any thread count. Through the mesh report's test (a grid of boxes, a floating-point filter,
// CGAL's exact predicates), which finds the pairs CGAL's PMP::self_intersections finds on these
// meshes (no degenerate faces) at a quarter of its time. `soup` is to_soup(sm).
std::vector<FacePair> intersecting_pairs(const SurfaceMesh& sm, const PolygonSoup& soup) {
  std::vector<Face> face_at;
  face_at.reserve(sm.number_of_faces());
  for (auto f : sm.faces()) face_at.push_back(f);  // the order of to_soup's faces
  std::vector<FacePair> pairs;
  for (const auto& [a, b] : mesh::self_intersecting_pairs(soup))
    pairs.emplace_back(face_at[size_t(a)], face_at[size_t(b)]);
  for (auto& [f, g] : pairs)
    if (g < f) std::swap(f, g);
  std::sort(pairs.begin(), pairs.end());
  return pairs;
}

int64_t count_self_intersections(const SurfaceMesh& sm) {
  return int64_t(intersecting_pairs(sm, to_soup(sm)).size());
}

Eigen::Vector3d to_eigen(const Point& p) { return {p.x(), p.y(), p.z()}; }

// Area-weighted normal of a vertex of sm (unit; zero when its faces have no area).
Eigen::Vector3d vertex_normal(const SurfaceMesh& sm, Vertex v) {
  Eigen::Vector3d n = Eigen::Vector3d::Zero();
  for (auto h : CGAL::halfedges_around_target(sm.halfedge(v), sm)) {
    if (sm.is_border(h)) continue;
    const Eigen::Vector3d a = to_eigen(sm.point(sm.source(h))), b = to_eigen(sm.point(v)),
                          c = to_eigen(sm.point(sm.target(sm.next(h))));
    n += (b - a).cross(c - b);
  }
  const double length = n.norm();
  return length > 0 ? Eigen::Vector3d(n / length) : n;
}

struct Repair {
  int64_t pairs = 0;          // intersecting pairs found after remeshing
  int iterations = 0;         // repair steps taken
  int64_t vertices_moved = 0; // distinct vertices moved
  double max_shift = 0;       // mm, the largest displacement of a vertex
  int64_t collapses = 0;      // folded vertices collapsed into a neighbour
  bool repaired = false;      // no intersecting pair left
};

// Local repair of the self-intersections that smoothing and remeshing left (touching vessels:
// one wall pushed through the facing one). Each step moves the vertices of the intersecting faces
// (weight 1) and their 1- and 2-rings (weights 1/2, 1/4) inward along their vertex normals by
// `step` × weight: both walls of a kissing pair retreat into their own vessel, which opens the
// gap between them (the level set kept that gap outside the vessels). Jacobi update from the
// sorted pair list, so deterministic. Only the faces around moved vertices and the faces whose
// boxes overlap theirs are tested again; no other pair can have changed, so an empty list is
// exact for the whole mesh. No vertex ends farther than `max_shift` from where it was (its
// displacement is scaled back). Stops when no pair is left or after `max_iterations` steps (then
// sm is put back as it was and `repaired` is false; the caller falls back).
Repair repair_self_intersections(SurfaceMesh& sm, std::vector<FacePair> pairs, double step,
                                 double max_shift, int max_iterations,
                                 const StageContext& context) {
  using Box = CGAL::Box_intersection_d::Box_with_info_d<double, 3, uint32_t>;
  Repair r;
  r.pairs = int64_t(pairs.size());
  const size_t nv = sm.number_of_vertices() + sm.number_of_removed_vertices();
  const size_t nf = sm.number_of_faces() + sm.number_of_removed_faces();
  std::vector<Eigen::Vector3d> origin(nv);
  std::vector<char> touched(nv, 0);
  std::vector<signed char> level(nv, -1);
  std::vector<char> face_flag(nf, 0);
  std::vector<Vertex> region, frontier, next;
  std::vector<Eigen::Vector3d> moved;
  std::vector<Face> near;
  std::vector<Box> moved_boxes, all_boxes;
  std::unordered_set<uint64_t> marked;  // grid cells overlapped by moved boxes, see recheck
  auto face_box = [&](Face f) {
    CGAL::Bbox_3 b;
    for (auto v : CGAL::vertices_around_face(sm.halfedge(f), sm)) b += sm.point(v).bbox();
    return Box(b, uint32_t(f));
  };
  constexpr double kWeight[] = {1.0, 0.5, 0.25};
  constexpr double kUmbrella = 0.5;  // Laplacian step: unfolds creases the remeshing folded
  auto undo = [&] {  // back to the mesh as it was before the repair
    for (size_t v = 0; v < nv; ++v)
      if (touched[v]) {
        const auto& p = origin[v];
        sm.point(Vertex(uint32_t(v))) = Point(p.x(), p.y(), p.z());
      }
  };
  // Tests again the faces around `seeds` and every face whose box meets one of theirs.
  auto recheck = [&](const std::vector<Vertex>& seeds) {
    moved_boxes.clear();
    for (Vertex v : seeds) {
      // A survivor of one fold's collapse can be collapsed away by the next fold's: its halfedge
      // is gone, and circulating around it would never end.
      if (sm.is_removed(v)) continue;
      for (auto f : CGAL::faces_around_target(sm.halfedge(v), sm))
        if (f != SurfaceMesh::null_face() && !face_flag[size_t(f)]) {
          face_flag[size_t(f)] = 1;
          moved_boxes.push_back(face_box(f));
        }
    }
    // Only faces in a grid cell that a moved box overlaps can meet one: two boxes that meet share
    // a point, and its cell is overlapped by both. This sorts a few thousand boxes per step for
    // CGAL's box test instead of all ~300k; the faces found are the same. Cells (of the largest
    // moved box's size, so a moved box covers at most 2 per axis) are hashed; a collision, or a
    // face box too large to enumerate its cells, only lets one more box through to the exact test.
    double cell = 0;
    for (const Box& b : moved_boxes)
      for (int k = 0; k < 3; ++k) cell = std::max(cell, b.max_coord(k) - b.min_coord(k));
    // Calls visit(key) for the cells b overlaps until it returns true; true if it did, or if b
    // spans more than kMaxCells cells on an axis (not enumerated).
    constexpr int64_t kMaxCells = 4;
    auto any_cell = [&](const Box& b, auto&& visit) {
      int64_t lo[3], hi[3];
      for (int k = 0; k < 3; ++k) {
        lo[k] = int64_t(std::floor(b.min_coord(k) / cell));
        hi[k] = int64_t(std::floor(b.max_coord(k) / cell));
        if (hi[k] - lo[k] >= kMaxCells) return true;
      }
      for (int64_t i = lo[0]; i <= hi[0]; ++i)
        for (int64_t j = lo[1]; j <= hi[1]; ++j)
          for (int64_t k = lo[2]; k <= hi[2]; ++k)
            if (visit(uint64_t(i & 0x1FFFFF) | uint64_t(j & 0x1FFFFF) << 21 |
                      uint64_t(k & 0x1FFFFF) << 42))
              return true;
      return false;
    };
    marked.clear();
    all_boxes.clear();
    if (cell > 0) {
      for (const Box& b : moved_boxes)
        any_cell(b, [&](uint64_t key) {
          marked.insert(key);
          return false;  // every cell
        });
      for (auto f : sm.faces()) {
        const Box b = face_box(f);
        if (any_cell(b, [&](uint64_t key) { return marked.count(key) > 0; }))
          all_boxes.push_back(b);
      }
    }
    CGAL::box_intersection_d(moved_boxes.begin(), moved_boxes.end(), all_boxes.begin(),
                             all_boxes.end(), [&](const Box&, const Box& b) {
                               face_flag[b.info()] = 1;
                             });
    near.clear();
    for (size_t f = 0; f < nf; ++f)
      if (face_flag[f]) {
        near.push_back(Face(uint32_t(f)));
        face_flag[f] = 0;
      }
    pairs.clear();
    PMP::self_intersections<CGAL::Sequential_tag>(near, sm, std::back_inserter(pairs));
    for (auto& [f, g] : pairs)
      if (g < f) std::swap(f, g);
    std::sort(pairs.begin(), pairs.end());
  };
  size_t last_count = pairs.size();
  int stalled = 0;
  while (!pairs.empty()) {
    if (r.iterations == max_iterations) {
      undo();
      return r;
    }
    context.cancel.throw_if_cancelled(kStage);
    ++r.iterations;
    // The region: vertices of the intersecting faces, then two rings around them.
    for (Vertex v : region) level[size_t(v)] = -1;
    region.clear();
    frontier.clear();
    frontier.clear();
    for (const auto& [f, g] : pairs)
      for (Face x : {f, g})
        for (auto v : CGAL::vertices_around_face(sm.halfedge(x), sm))
          if (level[size_t(v)] < 0) {
            level[size_t(v)] = 0;
            frontier.push_back(v);
          }
    region = frontier;
    for (signed char ring = 1; ring <= 2; ++ring) {
      next.clear();
      for (Vertex v : frontier)
        for (auto w : CGAL::vertices_around_target(sm.halfedge(v), sm))
          if (level[size_t(w)] < 0) {
            level[size_t(w)] = ring;
            next.push_back(w);
          }
      region.insert(region.end(), next.begin(), next.end());
      frontier.swap(next);
    }
    std::sort(region.begin(), region.end());
    moved.resize(region.size());
    for (size_t i = 0; i < region.size(); ++i) {
      const Vertex v = region[i];
      const double w = kWeight[size_t(level[size_t(v)])];
      const Eigen::Vector3d x = to_eigen(sm.point(v));
      Eigen::Vector3d mean = Eigen::Vector3d::Zero();
      int valence = 0;
      for (auto u : CGAL::vertices_around_target(sm.halfedge(v), sm)) {
        mean += to_eigen(sm.point(u));
        ++valence;
      }
      mean /= double(std::max(valence, 1));
      moved[i] = x + w * (kUmbrella * (mean - x) - step * vertex_normal(sm, v));
      const Eigen::Vector3d& o = touched[size_t(v)] ? origin[size_t(v)] : x;
      const double shift = (moved[i] - o).norm();
      if (shift > max_shift) moved[i] = o + (moved[i] - o) * (max_shift / shift);
      r.max_shift = std::max(r.max_shift, std::min(shift, max_shift));
    }
    for (size_t i = 0; i < region.size(); ++i) {
      const Vertex v = region[i];
      if (!touched[size_t(v)]) {
        touched[size_t(v)] = 1;
        origin[size_t(v)] = to_eigen(sm.point(v));
        ++r.vertices_moved;
      }
      sm.point(v) = Point(moved[i].x(), moved[i].y(), moved[i].z());
    }
    recheck(region);
    // Stalled (a fold around one vertex: two faces of its own star overlap, which no smoothing
    // of the star undoes): collapse that vertex into its nearest neighbour (link condition
    // checked, so the topology is kept), then test again.
    stalled = pairs.size() >= last_count ? stalled + 1 : 0;
    last_count = pairs.size();
    if (stalled >= 2) {
      stalled = 0;
      std::vector<Vertex> seeds;
      for (const auto& [f, g] : pairs) {
        if (sm.is_removed(f) || sm.is_removed(g)) continue;
        Vertex shared = SurfaceMesh::null_vertex();
        for (auto a : CGAL::vertices_around_face(sm.halfedge(f), sm))
          for (auto b : CGAL::vertices_around_face(sm.halfedge(g), sm))
            if (a == b) shared = a;
        if (shared == SurfaceMesh::null_vertex()) continue;
        SurfaceMesh::Halfedge_index best;
        double best_length = std::numeric_limits<double>::infinity();
        for (auto h : CGAL::halfedges_around_source(sm.halfedge(shared), sm)) {
          const double length = (to_eigen(sm.point(sm.target(h))) - to_eigen(sm.point(shared)))
                                    .squaredNorm();
          if (length < best_length && CGAL::Euler::does_satisfy_link_condition(sm.edge(h), sm)) {
            best_length = length;
            best = h;
          }
        }
        if (best == SurfaceMesh::Halfedge_index()) continue;
        const Point keep = sm.point(sm.target(best));
        const Vertex survivor = CGAL::Euler::collapse_edge(sm.edge(best), sm);
        sm.point(survivor) = keep;
        seeds.push_back(survivor);
        ++r.collapses;
      }
      if (!seeds.empty()) {
        for (Vertex v : region)
          if (!sm.is_removed(v)) seeds.push_back(v);
        recheck(seeds);
      }
    }
    spdlog::trace("conditioning: repair step {}: {} vertices moved, {} faces tested, {} pairs left",
                  r.iterations, region.size(), near.size(), pairs.size());
  }
  r.repaired = true;
  return r;
}

using mesh::TriangleTree;

// The triangles of m's live faces as to_soup(to_surface_mesh(m)) lists them: faces in order, each
// from the target of its first halfedge (corner 1, 2, 0). A tree of these is the tree of that soup
// bit for bit (same centroids, same corner order in the closest-point arithmetic).
std::vector<TriangleTree::Triangle> live_triangles(const ClosedMesh& m) {
  std::vector<TriangleTree::Triangle> triangles;
  triangles.reserve(size_t(m.live_faces));
  for (size_t f = 0; f < m.face_alive.size(); ++f)
    if (m.face_alive[f])
      triangles.push_back({m.points[size_t(m.corner[3 * f + 1])],
                           m.points[size_t(m.corner[3 * f + 2])],
                           m.points[size_t(m.corner[3 * f])]});
  return triangles;
}

// A triangle tree built by another worker while the caller goes on: the remeshing's projection
// target is built while CGAL splits, collapses, flips and relaxes the first round (the first
// projection comes after that). The tree is the same whenever it is built.
class PendingTree {
 public:
  explicit PendingTree(std::vector<TriangleTree::Triangle> triangles) {
    group_.run([this, t = std::move(triangles)] { tree_.emplace(t); });
  }
  PendingTree(const PendingTree&) = delete;
  PendingTree& operator=(const PendingTree&) = delete;
  // An exception of the build surfaced through get(), or the stage is already unwinding.
  ~PendingTree() {
    try {
      group_.wait();
    } catch (...) {
    }
  }
  const TriangleTree& get() {
    if (!ready_) {
      group_.wait();
      ready_ = true;
    }
    return *tree_;
  }

 private:
  tbb::task_group group_;
  std::optional<TriangleTree> tree_;
  bool ready_ = false;
};

// A value computed by another worker while the caller goes on (see PendingTree).
template <class T>
class Pending {
 public:
  template <class F>
  explicit Pending(F make) {
    group_.run([this, make] { value_.emplace(make()); });
  }
  Pending(const Pending&) = delete;
  Pending& operator=(const Pending&) = delete;
  ~Pending() {
    try {
      group_.wait();
    } catch (...) {
    }
  }
  const T& get() {
    if (!ready_) {
      group_.wait();
      ready_ = true;
    }
    return *value_;
  }

 private:
  tbb::task_group group_;
  std::optional<T> value_;
  bool ready_ = false;
};

// The projection step of the isotropic remeshing: a vertex goes to the closest point of the
// remeshing input among the triangles that face the same way as the vertex (its area-weighted
// normal on the mesh being remeshed). CGAL's own projection takes the closest point of any
// triangle; across a gap narrower than the relaxation's tangential moves (kissing vessels) that
// is often the facing wall, and the vertex jumps over (AVM.nii.gz: 1257 intersecting pairs after
// remeshing the unsmoothed isosurface). Serial, in CGAL's vertex order: deterministic.
struct SideProjection {
  const SurfaceMesh* mesh;
  PendingTree* tree;
  Point operator()(SurfaceMesh::Vertex_index v) const {
    const TriangleTree& t = tree->get();
    const Eigen::Vector3d p = to_eigen(mesh->point(v)), n = vertex_normal(*mesh, v);
    const Eigen::Vector3d c = n.squaredNorm() > 0 ? t.closest_point(p, &n) : t.closest_point(p);
    return {c.x(), c.y(), c.z()};
  }
};

using Vector = K::Vector_3;

// PMP::tangential_relaxation (CGAL 5.5, Polygon_mesh_processing/tangential_relaxation.h) on a
// closed mesh without constraints, step for step and in the same arithmetic, so the result is
// CGAL's bit for bit; but what reads only the positions of the previous step runs in parallel:
// the face and vertex normals (CGAL's most-visible-cone normal, three quarters of CGAL's
// relaxation time here, which it also stores in an unordered_map) and each vertex's target, the
// barycentre of its one-ring moved back into its tangent plane. The moves stay serial in vertex
// order, as in CGAL: each is halved (up to 5 times, else dropped) until no face of the vertex's
// star flips against the positions already moved (Gauss-Seidel).
void tangential_relaxation(SurfaceMesh& sm, int steps) {
  const size_t nv = sm.number_of_vertices() + sm.number_of_removed_vertices();
  const size_t nf = sm.number_of_faces() + sm.number_of_removed_faces();
  auto face_normal =
      sm.add_property_map<Face, Vector>("f:relaxation_normal", CGAL::NULL_VECTOR).first;
  std::vector<Point> target(nv);
  std::vector<char> moves(nv, 0);
  // CGAL's check_normals: the consecutive face normals around v (degenerate faces skipped) all
  // turn by less than 90°.
  auto star_is_unfolded = [&](Vertex v) {
    bool first_run = true;
    Vector prev = CGAL::NULL_VECTOR, first = CGAL::NULL_VECTOR;
    for (auto h : CGAL::halfedges_around_target(v, sm)) {
      if (sm.is_border(h)) continue;
      const Vector n = PMP::compute_face_normal(sm.face(h), sm);
      if (n == CGAL::NULL_VECTOR) continue;
      if (first_run) {
        first_run = false;
        first = n;
      } else if (CGAL::to_double(n * prev) <= 0) {
        return false;
      }
      prev = n;
    }
    return CGAL::to_double(first * prev) > 0;
  };
  for (int step = 0; step < steps; ++step) {
    tbb::parallel_for(tbb::blocked_range<size_t>(0, nf, 4096), [&](const auto& range) {
      for (size_t i = range.begin(); i != range.end(); ++i)
        if (!sm.is_removed(Face(uint32_t(i))))
          face_normal[Face(uint32_t(i))] = PMP::compute_face_normal(Face(uint32_t(i)), sm);
    });
    tbb::parallel_for(tbb::blocked_range<size_t>(0, nv, 4096), [&](const auto& range) {
      for (size_t i = range.begin(); i != range.end(); ++i) {
        const Vertex v{uint32_t(i)};
        moves[i] = !sm.is_removed(v) && sm.halfedge(v) != SurfaceMesh::null_halfedge();
        if (!moves[i]) continue;
        const Vector n =
            PMP::compute_vertex_normal(v, sm, PMP::parameters::face_normal_map(face_normal));
        const Point& p = sm.point(v);
        Vector move = CGAL::NULL_VECTOR;
        unsigned star = 0;
        for (auto h : CGAL::halfedges_around_target(v, sm)) {
          move = move + Vector(p, sm.point(sm.source(h)));
          ++star;
        }
        move = (1. / static_cast<double>(star)) * move;
        const Point q = p + move;
        target[i] = q + (n * Vector(q, p)) * n;
      }
    });
    for (size_t i = 0; i < nv; ++i) {
      if (!moves[i]) continue;
      const Vertex v{uint32_t(i)};
      const Point initial = sm.point(v);
      const Vector move(initial, target[i]);
      sm.point(v) = target[i];
      double fraction = 1.;
      while (fraction > 0.03 && !star_is_unfolded(v)) {
        fraction = 0.5 * fraction;
        sm.point(v) = initial + fraction * move;
      }
      if (fraction <= 0.02) sm.point(v) = initial;
    }
  }
  sm.remove_property_map(face_normal);
}

// Isotropic remeshing [18] of sm to `target` (mm) in `rounds` rounds: CGAL's split / collapse /
// flip (PMP::isotropic_remeshing, one iteration without relaxation or projection per call; the
// calls keep no state between them, so this is CGAL's loop), then the tangential relaxation above
// and the side-aware projection onto `projection`'s surface, in CGAL's vertex order.
void isotropic_remeshing(SurfaceMesh& sm, double target, int rounds, int relaxation_steps,
                         const SideProjection& projection) {
  for (int round = 0; round < rounds; ++round) {
    const auto start = Clock::now();
    // A projection functor, although unused (do_project false), keeps CGAL from building its own
    // AABB tree of the input.
    PMP::isotropic_remeshing(faces(sm), target, sm,
                             PMP::parameters::number_of_iterations(1)
                                 .number_of_relaxation_steps(0)
                                 .protect_constraints(false)
                                 .do_project(false)
                                 .projection_functor(projection));
    const auto relaxation = Clock::now();
    tangential_relaxation(sm, relaxation_steps);
    const auto projecting = Clock::now();
    for (Vertex v : sm.vertices())
      if (sm.halfedge(v) != SurfaceMesh::null_halfedge()) sm.point(v) = projection(v);
    spdlog::debug(
        "conditioning: remeshing round {}: split/collapse/flip {:.2f} s, relaxation "
        "{:.2f} s, projection {:.2f} s ({} faces)",
        round + 1, std::chrono::duration<double>(relaxation - start).count(),
        std::chrono::duration<double>(projecting - relaxation).count(), since(projecting),
        sm.number_of_faces());
  }
}

// Signed volume enclosed by the live faces of m (positive: normals point outward).
double enclosed_volume(const ClosedMesh& m) {
  double volume = 0;
  for (size_t f = 0; f < m.face_alive.size(); ++f)
    if (m.face_alive[f])
      volume += m.points[size_t(m.corner[3 * f])].dot(
          m.points[size_t(m.corner[3 * f + 1])].cross(m.points[size_t(m.corner[3 * f + 2])]));
  return volume / 6;
}

// Clearance of each vertex of m (the input, before smoothing): the distance along its outward
// area-weighted normal to the first other triangle of the input (`tree`, the same surface),
// capped at t_max; t_max where nothing is hit. Between kissing vessels this is the width of the
// gap to the facing wall. `outward` = ±1 orients the normals. Per-vertex, so thread-count
// independent.
std::vector<double> vertex_clearance(const ClosedMesh& m, const TriangleTree& tree, double t_max,
                                     double outward) {
  const size_t n = m.points.size();
  std::vector<Eigen::Vector3d> normal;
  reserve_in_huge_pages(normal, n);
  normal.assign(n, Eigen::Vector3d::Zero());
  for (size_t f = 0; f < m.face_alive.size(); ++f) {
    if (!m.face_alive[f]) continue;
    const int32_t* v = &m.corner[3 * f];
    const Eigen::Vector3d c = (m.points[size_t(v[1])] - m.points[size_t(v[0])])
                                  .cross(m.points[size_t(v[2])] - m.points[size_t(v[0])]);
    for (int k = 0; k < 3; ++k) normal[size_t(v[k])] += c;
  }
  std::vector<double> clearance(n, t_max);
  tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 1024), [&](const auto& range) {
    for (size_t v = range.begin(); v != range.end(); ++v) {
      const double length = normal[v].norm();
      if (m.outgoing[v] < 0 || !(length > 0)) continue;
      clearance[v] =
          tree.first_hit(m.points[v], normal[v] * (outward / length), t_max, int32_t(v));
    }
  });
  return clearance;
}

// Distances between the output and the input, sampled more sparsely than mesh::distance (which
// samples each triangle k×k times, ~2.5M queries on paper-scale, ~5 CPU s):
//   to the input:   the output's vertices and face centroids; the mean is area-weighted over the
//                   centroids;
//   from the input: the input's vertices (marching-tetrahedra output is finer than the target, so
//                   any input point is within one input edge of a sample).
// The samples are cut into fixed chunks whose partial sums are added in order, so the figures do
// not depend on the thread count.
struct Distances {
  double to_max = 0, to_mean = 0, from_max = 0;
};

// The largest distance from a vertex of a surface to another, exactly the maximum of every
// vertex's distance, with a fraction of the queries (AVM: 79k of 601k). A distance to a surface
// is 1-Lipschitz: d(v) <= d(u) + |v - u|. Seeds are picked so that every vertex is within two
// rings of one (greedy in index order) and queried; two sweeps over the neighbours carry the
// bounds d(seed) + path length to the rings; a vertex whose bound stays below the seeds' maximum
// cannot raise it and is not queried (a margin of 1e-9 mm covers the rounding of the bound), the
// others are. The maximum is order-independent, so thread-count independent.
//
// The rings and seeds (the serial part, ~0.2 s on AVM's input) depend on the input only: they are
// built beside the serial pre-pass and CGAL's first round.
struct DistanceSeeds {
  std::vector<int32_t> offset, neighbour;  // CSR: the targets of each vertex's halfedges
  std::vector<char> seed;                  // per vertex
  std::vector<int32_t> seeds;              // the seeds, ascending
};

DistanceSeeds distance_seeds(const PolygonSoup& soup) {
  const size_t n = soup.points.size();
  DistanceSeeds ds;
  // Neighbours: the targets of each vertex's outgoing halfedges (its one-ring on a closed mesh;
  // any neighbour list keeps the bounds valid).
  ds.offset.assign(n + 1, 0);
  ds.neighbour.resize(3 * soup.faces.size());
  for (const auto& f : soup.faces)
    for (size_t c = 0; c < f.size(); ++c) ++ds.offset[size_t(f[c]) + 1];
  for (size_t v = 0; v < n; ++v) ds.offset[v + 1] += ds.offset[v];
  {
    std::vector<int32_t> fill(ds.offset.begin(), ds.offset.end() - 1);
    for (const auto& f : soup.faces)
      for (size_t c = 0; c < f.size(); ++c)
        ds.neighbour[size_t(fill[size_t(f[c])]++)] = f[(c + 1) % f.size()];
  }
  std::vector<unsigned char> ring(n, 3);  // 0 seed, 1 and 2 its rings, 3 not reached yet
  for (size_t v = 0; v < n; ++v) {
    if (ring[v] != 3) continue;
    ring[v] = 0;
    ds.seeds.push_back(int32_t(v));
    for (int32_t k = ds.offset[v]; k < ds.offset[v + 1]; ++k) {
      const auto u = size_t(ds.neighbour[size_t(k)]);
      if (ring[u] > 1) ring[u] = 1;
      for (int32_t j = ds.offset[u]; j < ds.offset[u + 1]; ++j) {
        const auto w = size_t(ds.neighbour[size_t(j)]);
        if (ring[w] > 2) ring[w] = 2;
      }
    }
  }
  ds.seed.resize(n);
  for (size_t v = 0; v < n; ++v) ds.seed[v] = ring[v] == 0;
  return ds;
}

// max over the vertices of `soup` of the distance to `tree`'s surface; `ds`: its distance_seeds.
double max_vertex_distance(const PolygonSoup& soup, const DistanceSeeds& ds,
                           const TriangleTree& tree) {
  const size_t n = soup.points.size();
  std::vector<double> bound(n, std::numeric_limits<double>::infinity());
  auto query_all = [&](const std::vector<int32_t>& queries) {
    constexpr size_t kChunk = 1024;
    const size_t chunks = (queries.size() + kChunk - 1) / kChunk;
    std::vector<double> partial(chunks, 0);
    tbb::parallel_for(size_t(0), chunks, [&](size_t c) {
      double m = 0;
      for (size_t i = c * kChunk; i < std::min(queries.size(), (c + 1) * kChunk); ++i) {
        const auto v = size_t(queries[i]);
        bound[v] = tree.distance(soup.points[v]);
        m = std::max(m, bound[v]);
      }
      partial[c] = m;
    });
    return partial.empty() ? 0.0 : *std::max_element(partial.begin(), partial.end());
  };
  const double seeds_max = query_all(ds.seeds);
  for (int sweep = 0; sweep < 2; ++sweep)
    for (size_t v = 0; v < n; ++v) {
      if (ds.seed[v]) continue;
      double b = bound[v];
      for (int32_t k = ds.offset[v]; k < ds.offset[v + 1]; ++k) {
        const auto u = size_t(ds.neighbour[size_t(k)]);
        b = std::min(b, bound[u] + (soup.points[v] - soup.points[u]).norm());
      }
      bound[v] = b;
    }
  std::vector<int32_t> rest;
  for (size_t v = 0; v < n; ++v)
    if (!ds.seed[v] && !(bound[v] + 1e-9 <= seeds_max)) rest.push_back(int32_t(v));
  const double rest_max = query_all(rest);
  spdlog::debug("conditioning: distance from the input: {} + {} of {} vertices queried",
                ds.seeds.size(), rest.size(), n);
  return std::max(seeds_max, rest_max);
}

// `in_tree`: the tree of `in`. The two directions run side by side, the one from the input with
// the output's tree it builds.
Distances sampled_distances(const PolygonSoup& out, const PolygonSoup& in,
                            const TriangleTree& in_tree, const DistanceSeeds& in_seeds) {
  struct Partial {
    double max = 0, weighted = 0, weight = 0;
  };
  constexpr size_t kChunk = 2048;
  // Samples 0..n-1 of one direction; sample(i) returns {point, weight (0: max only)}.
  auto measure = [&](const TriangleTree& tree, size_t n, auto&& sample) {
    const size_t chunks = (n + kChunk - 1) / kChunk;
    std::vector<Partial> partial(chunks);
    tbb::parallel_for(size_t(0), chunks, [&](size_t c) {
      Partial p;
      for (size_t i = c * kChunk; i < std::min(n, (c + 1) * kChunk); ++i) {
        const auto [q, w] = sample(i);
        const double d = tree.distance(q);
        p.max = std::max(p.max, d);
        p.weighted += w * d;
        p.weight += w;
      }
      partial[c] = p;
    });
    Partial all;
    for (const auto& p : partial) {
      all.max = std::max(all.max, p.max);
      all.weighted += p.weighted;
      all.weight += p.weight;
    }
    return all;
  };
  const size_t nv = out.points.size();
  Partial to, from;
  tbb::parallel_invoke(
      [&] {
        const auto t0 = Clock::now();
        auto sample = [&](size_t i) {
          if (i < nv) return std::pair{out.points[i], 0.0};
          const auto& f = out.faces[i - nv];
          const auto &a = out.points[size_t(f[0])], &b = out.points[size_t(f[1])],
                     &c = out.points[size_t(f[2])];
          return std::pair{Eigen::Vector3d((a + b + c) / 3), 0.5 * (b - a).cross(c - a).norm()};
        };
        // In Z order: the queries of the 1.2M-triangle input tree then mostly hit the cache
        // (AVM: ~0.9 → ~0.65 CPU s). The mean's chunks follow that fixed order.
        const size_t n = nv + out.faces.size();
        std::vector<std::pair<Eigen::Vector3d, double>> samples(n);
        tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 8192), [&](const auto& range) {
          for (size_t i = range.begin(); i != range.end(); ++i) samples[i] = sample(i);
        });
        const std::vector<uint32_t> order =
            mesh::z_order(n, [&](size_t i) -> const Eigen::Vector3d& { return samples[i].first; });
        to = measure(in_tree, n, [&](size_t i) { return samples[order[i]]; });
        spdlog::debug("conditioning: distance to the input: {:.3f} s", since(t0));
      },
      [&] {
        const auto t0 = Clock::now();
        const TriangleTree out_tree(out);
        const auto t1 = Clock::now();
        from.max = max_vertex_distance(in, in_seeds, out_tree);
        spdlog::debug("conditioning: distance from the input: tree {:.3f} s, queries {:.3f} s",
                      std::chrono::duration<double>(t1 - t0).count(), since(t1));
      });
  return {to.max, to.weight > 0 ? to.weighted / to.weight : 0, from.max};
}

void validate_options(const Options& o) {
  if (o.target_edge_length && !(*o.target_edge_length > 0 && std::isfinite(*o.target_edge_length)))
    throw InvalidInput(kStage, "target_edge_length must be > 0 mm, got " +
                                   std::to_string(*o.target_edge_length));
  if (!(o.voxel_size >= 0)) throw InvalidInput(kStage, "voxel_size must be >= 0 mm");
  if (o.smoothing_iterations < 0 || o.smoothing_iterations > 1000)
    throw InvalidInput(kStage, "smoothing_iterations must be in [0, 1000], got " +
                                   std::to_string(o.smoothing_iterations));
  if (!(o.smoothing_lambda > 0 && o.smoothing_lambda < 1))
    throw InvalidInput(kStage, "smoothing_lambda must be in (0, 1)");
  if (!(o.smoothing_mu < -o.smoothing_lambda && o.smoothing_mu > -1))
    throw InvalidInput(kStage, "smoothing_mu must be in (-1, -smoothing_lambda)");
  if (o.remeshing_iterations < 1 || o.remeshing_iterations > 100)
    throw InvalidInput(kStage, "remeshing_iterations must be in [1, 100]");
  if (o.relaxation_steps < 0 || o.relaxation_steps > 100)
    throw InvalidInput(kStage, "relaxation_steps must be in [0, 100]");
  if (!(o.clearance_fraction >= 0 && o.clearance_fraction <= 1))
    throw InvalidInput(kStage, "clearance_fraction must be in [0, 1]");
  if (o.repair_iterations < 0 || o.repair_iterations > 1000)
    throw InvalidInput(kStage, "repair_iterations must be in [0, 1000]");
  if (!(o.repair_step > 0 && o.repair_step <= 1))
    throw InvalidInput(kStage, "repair_step must be in (0, 1] (a fraction of the target)");
  if (!(o.repair_max_shift > 0 && o.repair_max_shift <= 5))
    throw InvalidInput(kStage, "repair_max_shift must be in (0, 5] (a multiple of the target)");
  if (!(o.collapse_below >= 0 && o.collapse_below <= 0.8))
    throw InvalidInput(kStage, "collapse_below must be in [0, 0.8] (a fraction of the target)");
}

// The invariants of DESIGN §1 conditioning, on the raw soup; `what` names the input or output.
void expect_sphere(const mesh::Report& r, const std::string& what, bool internal) {
  std::string defect;
  if (r.faces == 0) defect = "has no faces";
  else if (!r.manifold)
    defect = "is non-manifold (" + std::to_string(r.non_manifold_edges) + " non-manifold edges, " +
             std::to_string(r.non_manifold_vertices) + " non-manifold vertices)";
  else if (!r.oriented)
    defect = "is not consistently oriented (" + std::to_string(r.inconsistently_oriented_edges) +
             " edges)";
  else if (r.components != 1)
    defect = "has " + std::to_string(r.components) + " components (one vessel tree expected)";
  else if (!r.closed)
    defect = "is not closed (" + std::to_string(r.boundary_loops) + " boundary loops)";
  else if (r.genus && *r.genus != 0)
    defect = "has genus " + std::to_string(*r.genus) + " (handles; a sphere is expected)";
  else if (r.degenerate_faces > 0)
    defect = "has " + std::to_string(r.degenerate_faces) + " degenerate faces";
  if (defect.empty()) return;
  if (internal) throw InternalError(kStage, what + " " + defect);
  throw InvalidInput(kStage, what + " " + defect);
}

mesh::Report topology(const PolygonSoup& soup) {
  mesh::ReportOptions ro;
  ro.self_intersections = false;
  return mesh::report(soup, nullptr, ro);
}


bool is_triangle_soup_without_unused_points(const PolygonSoup& soup) {
  std::vector<char> used(soup.points.size(), 0);
  for (const auto& f : soup.faces) {
    if (f.size() != 3) return false;
    for (int32_t v : f) {
      if (v < 0 || size_t(v) >= used.size()) return false;
      used[size_t(v)] = 1;
    }
  }
  return std::all_of(used.begin(), used.end(), [](char u) { return u != 0; });
}

Result run_in_arena(const PolygonSoup& surface, const Options& options,
                    const StageContext& context) {
  const auto start = Clock::now();
  // (step, CPU s, wall s) at the end of each step, for the debug log.
  struct Mark {
    const char* step;
    double cpu, wall;
  };
  std::vector<Mark> cpu{{"start", cpu_seconds(), 0}};
  auto cpu_mark = [&](const char* step) { cpu.push_back({step, cpu_seconds(), since(start)}); };
  validate_options(options);
  Result result;
  Stats& s = result.stats;
  auto checks = Clock::now();
  std::optional<PolygonSoup> triangulated;
  if (!is_triangle_soup_without_unused_points(surface)) triangulated = triangles_only(surface);
  const PolygonSoup& input = triangulated ? *triangulated : surface;
  s.vertices_in = int64_t(input.points.size());
  s.faces_in = int64_t(input.faces.size());
  // Fast path: the halfedge build proves a closed oriented manifold sphere; anything else goes
  // through mesh::report for a message that names the defect. The input's triangle tree (the
  // clearances before smoothing, the distances at the end) is built beside it.
  ClosedMeshDefects defects;
  ClosedMesh m;
  std::optional<TriangleTree> in_tree;
  tbb::parallel_invoke([&] { m = build_closed_mesh(input, defects); },
                       [&] { in_tree.emplace(input); });
  if (!defects.sphere()) {
    expect_sphere(topology(input), "input surface", false);
    throw InvalidInput(kStage, "input surface is not a closed oriented 2-manifold sphere");
  }
  s.seconds_checks += since(checks);
  cpu_mark("input check");
  context.progress(0.05, "smoothing");

  s.target_edge_length_automatic = !options.target_edge_length;
  s.target_edge_length = options.target_edge_length ? *options.target_edge_length
                         : options.voxel_size > 0    ? options.voxel_size
                                                     : mean_edge_length(input);

  // Steps 1-2, then the self-intersection check of step 3, in up to three attempts. Where two
  // vessels touch, the level set keeps their walls apart by a fraction of a voxel (topology
  // control); smoothing and remeshing move vertices by more than that and can push one wall
  // through the other (seen on AVM.nii.gz and aorta.mha). An output with new intersections is
  // never handed on: the stage retries without smoothing, and then keeps the input surface as
  // it is (valid by construction, only finer). Stats::fallback says which attempt was kept.
  struct Attempt {
    bool smooth, remesh;
    const char* name;
  };
  static constexpr Attempt kAttempts[] = {{true, true, "none"},
                                          {false, true, "remeshed without smoothing"},
                                          {false, false, "input kept (no smoothing, no remeshing)"}};
  const double outward = enclosed_volume(m) >= 0 ? 1.0 : -1.0;
  std::vector<double> cap;
  if (options.smoothing_iterations > 0 && options.clearance_fraction > 0) {
    const auto t = Clock::now();
    const double look_up = 2 * s.target_edge_length;
    cap = vertex_clearance(m, *in_tree, look_up, outward);
    for (double& c : cap) {
      if (c < look_up) ++s.clearance_limited_vertices;
      c = c < look_up ? options.clearance_fraction * c : std::numeric_limits<double>::infinity();
    }
    s.seconds_clearance = since(t);
    cpu_mark("clearance");
  }
  // Built on another worker while smoothing, the pre-pass and CGAL's first round run.
  Pending<DistanceSeeds> in_seeds([&input] { return distance_seeds(input); });
  SurfaceMesh sm;
  PolygonSoup out;  // to_soup(sm) when it has faces (sm unchanged since)
  for (size_t attempt = 0;; ++attempt) {
    const Attempt& plan = kAttempts[attempt];
    out = PolygonSoup();  // nothing of an earlier attempt's surface
    if (attempt > 0) m = build_closed_mesh(input, defects);
    // 1. Taubin smoothing [17], each vertex within its clearance cap.
    auto t = Clock::now();
    if (plan.smooth) smooth_taubin(m, options, context, cap.empty() ? nullptr : &cap);
    s.seconds_smoothing += since(t);
    cpu_mark("smoothing");

    // 2. Isotropic remeshing [18] to the target edge length, after collapsing the short edges.
    context.progress(0.1, "collapsing short edges");
    t = Clock::now();
    s.short_edges_collapsed = 0;
    if (plan.remesh && options.collapse_below > 0)
      s.short_edges_collapsed =
          collapse_short_edges(m, options.collapse_below * s.target_edge_length,
                               4.0 / 3.0 * s.target_edge_length, 3);
    s.seconds_collapse += since(t);
    cpu_mark("collapse");
    context.cancel.throw_if_cancelled(kStage);
    context.progress(0.2, "remeshing");
    t = Clock::now();
    std::optional<PendingTree> surface_tree;
    if (plan.remesh) surface_tree.emplace(live_triangles(m));
    sm = to_surface_mesh(m);
    m = ClosedMesh();
    if (plan.remesh) {
      // Projection onto the remeshing input, on the side a vertex faces (see SideProjection).
      isotropic_remeshing(sm, s.target_edge_length, options.remeshing_iterations,
                          options.relaxation_steps, SideProjection{&sm, &*surface_tree});
      sm.collect_garbage();
    }
    s.seconds_remeshing += since(t);
    cpu_mark("remeshing");
    context.cancel.throw_if_cancelled(kStage);

    // 3. Checks: self-intersections first (they decide the attempt), then topology, distance.
    context.progress(0.75, "checking");
    checks = Clock::now();
    s.fallback = plan.name;
    if (!options.check_self_intersections) break;
    if (!plan.remesh) {  // the input itself: as many intersecting pairs as it had
      s.self_intersections_out = s.self_intersections_in;
      break;
    }
    // Only an output with intersecting pairs needs the input's count to compare against.
    {
      out = to_soup(sm);
      std::vector<FacePair> pairs = intersecting_pairs(sm, out);
      s.self_intersections_out = int64_t(pairs.size());
      if (!pairs.empty() && options.repair_iterations > 0) {
        const auto tr = Clock::now();
        const Repair r = repair_self_intersections(
            sm, std::move(pairs), outward * options.repair_step * s.target_edge_length,
            options.repair_max_shift * s.target_edge_length, options.repair_iterations, context);
        s.repair_pairs = r.pairs;
        s.repair_iterations = r.iterations;
        s.repair_vertices_moved = r.vertices_moved;
        s.repair_max_shift = r.max_shift;
        s.seconds_repair += since(tr);
        if (r.collapses > 0) sm.collect_garbage();
        out.faces.clear();  // sm has moved on
        if (r.repaired) s.self_intersections_out = 0;
        else if (r.collapses > 0) s.self_intersections_out = count_self_intersections(sm);
        spdlog::log(r.repaired ? spdlog::level::debug : spdlog::level::warn,
                    "conditioning: {} intersecting pairs after remeshing {} in {} steps "
                    "({} vertices moved, at most {:.3f} mm; {} folded vertices collapsed)",
                    r.pairs, r.repaired ? "repaired" : "not repaired", r.iterations,
                    r.vertices_moved, r.max_shift, r.collapses);
      }
    }
    if (s.self_intersections_out == 0) break;
    if (s.self_intersections_in < 0) {
      ClosedMeshDefects unused;
      s.self_intersections_in =
          count_self_intersections(to_surface_mesh(build_closed_mesh(input, unused)));
    }
    if (s.self_intersections_out <= s.self_intersections_in) break;
    spdlog::warn("conditioning: {} introduced self-intersections ({} before, {} after); "
                 "trying again {}",
                 attempt == 0 ? "smoothing and remeshing" : "remeshing", s.self_intersections_in,
                 s.self_intersections_out, attempt == 0 ? "without smoothing" : "with the input kept");
    s.seconds_self_intersections += since(checks);
  }
  s.seconds_self_intersections += since(checks);
  cpu_mark("self-intersections");
  context.cancel.throw_if_cancelled(kStage);

  // 4. The output's topology, its distances to the input and its TriMesh, side by side (each only
  // reads `out`); the topology is checked before anything is handed on. The three seconds
  // overlap.
  context.progress(0.85, "distance to input");
  if (out.faces.empty()) out = to_soup(sm);
  mesh::Report out_topology;
  bool out_sphere = false;
  const DistanceSeeds& seeds = in_seeds.get();  // waited for here, on this thread
  Distances d;
  double seconds_topology = 0;
  tbb::parallel_invoke(
      [&] {
        // Fast path as for the input: the halfedge build proves a closed oriented manifold
        // sphere without degenerate faces (every point used); mesh::report only for the message.
        const auto t = Clock::now();
        ClosedMeshDefects out_defects;
        const ClosedMesh built = build_closed_mesh(out, out_defects);
        out_sphere = out_defects.sphere() && built.live_vertices == int64_t(out.points.size());
        if (!out_sphere) out_topology = topology(out);
        seconds_topology = since(t);
      },
      [&] {
        const auto t = Clock::now();
        d = sampled_distances(out, input, *in_tree, seeds);
        s.seconds_distance = since(t);
      },
      [&] { result.mesh = mesh::to_trimesh(out); });
  if (!out_sphere) {
    expect_sphere(out_topology, "remeshed surface", true);
    throw InternalError(kStage, "remeshed surface is not a closed oriented 2-manifold sphere");
  }
  s.seconds_self_intersections += seconds_topology;
  s.seconds_checks += s.seconds_self_intersections + s.seconds_distance;
  s.hausdorff_to_input = d.to_max;
  s.hausdorff_from_input = d.from_max;
  s.hausdorff = std::max(d.to_max, d.from_max);
  s.mean_distance = d.to_mean;
  s.vertices_out = int64_t(out.points.size());
  s.faces_out = int64_t(out.faces.size());
  s.mean_edge_length = mean_edge_length(out);
  result.soup = std::move(out);
  s.seconds = since(start);
  cpu_mark("topology+distance+output");
  std::string cpu_text;
  for (size_t i = 1; i < cpu.size(); ++i)
    cpu_text += fmt::format(" {} {:.2f}/{:.2f}", cpu[i].step, cpu[i].cpu - cpu[i - 1].cpu,
                            cpu[i].wall - cpu[i - 1].wall);
  spdlog::debug("conditioning: CPU/wall seconds:{}", cpu_text);
  spdlog::debug("conditioning: {} -> {} vertices, target {:.3f} mm, mean edge {:.3f} mm, "
                "Hausdorff {:.3f} mm, {:.2f} s",
                s.vertices_in, s.vertices_out, s.target_edge_length, s.mean_edge_length,
                s.hausdorff, s.seconds);
  context.progress(1, "conditioned");
  return result;
}

}  // namespace

Result run(const PolygonSoup& surface, const Options& options, const StageContext& context) {
  tbb::task_arena arena(context.threads > 0 ? context.threads : tbb::task_arena::automatic);
  return arena.execute([&] { return run_in_arena(surface, options, context); });
}

SurfaceRepair prepare_surface(const PolygonSoup& surface, const StageContext& context) {
  SurfaceRepair repair;
  if (surface.faces.empty()) throw InvalidInput(kStage, "surface has no faces");
  PolygonSoup soup = triangles_only(surface, &repair.polygons_split, &repair.unreferenced_removed);
  const mesh::Report before = topology(soup);
  if (!before.manifold)
    throw InvalidInput(kStage, "surface is non-manifold: " +
                                   std::to_string(before.non_manifold_edges) +
                                   " non-manifold edges, " +
                                   std::to_string(before.non_manifold_vertices) +
                                   " non-manifold vertices");
  if (!before.oriented)
    throw InvalidInput(kStage, "surface is not consistently oriented: " +
                                   std::to_string(before.inconsistently_oriented_edges) +
                                   " edges are used twice in the same direction");
  if (before.components != 1)
    throw InvalidInput(kStage, "surface has " + std::to_string(before.components) +
                                   " components; one connected vessel tree is expected");
  if (before.degenerate_faces > 0)
    throw InvalidInput(kStage, "surface has " + std::to_string(before.degenerate_faces) +
                                   " degenerate faces (zero area or a repeated vertex)");
  if (before.genus && *before.genus != 0)
    throw InvalidInput(kStage, "surface has genus " + std::to_string(*before.genus) +
                                   " (handles); conditioning needs genus 0");

  SurfaceMesh sm = to_surface_mesh(soup);
  // Cap each open boundary loop (clipped vessel ends).
  std::vector<SurfaceMesh::Halfedge_index> loops;
  std::vector<bool> seen(sm.number_of_halfedges(), false);
  for (auto h : sm.halfedges()) {
    if (!sm.is_border(h) || seen[size_t(h)]) continue;
    loops.push_back(h);
    for (auto g : CGAL::halfedges_around_face(h, sm)) seen[size_t(g)] = true;
  }
  for (auto h : loops) {
    context.cancel.throw_if_cancelled(kStage);
    std::vector<SurfaceMesh::Face_index> added;
    std::vector<SurfaceMesh::Vertex_index> vertices;
    const bool faired = std::get<0>(PMP::triangulate_refine_and_fair_hole(
        sm, h, std::back_inserter(added), std::back_inserter(vertices)));
    if (!faired) spdlog::warn("conditioning: fairing a hole cap failed; cap kept unfaired");
    if (added.empty())
      throw InvalidInput(kStage, "an open boundary loop could not be capped");
    ++repair.holes_filled;
    repair.cap_faces += int64_t(added.size());
  }
  repair.surface = to_soup(sm);
  // Outward orientation: positive enclosed volume.
  double volume = 0;
  for (const auto& f : repair.surface.faces) {
    const auto& p = repair.surface.points;
    volume += p[size_t(f[0])].dot(p[size_t(f[1])].cross(p[size_t(f[2])]));
  }
  if (volume < 0)
    for (auto& f : repair.surface.faces) std::reverse(f.begin(), f.end());
  expect_sphere(topology(repair.surface), "capped surface", false);
  if (repair.holes_filled > 0)
    spdlog::info("conditioning: capped {} open ends with {} triangles", repair.holes_filled,
                 repair.cap_faces);
  return repair;
}

nlohmann::json to_json(const Stats& s) {
  return {{"vertices_in", s.vertices_in},
          {"faces_in", s.faces_in},
          {"vertices_out", s.vertices_out},
          {"faces_out", s.faces_out},
          {"target_edge_length", s.target_edge_length},
          {"target_edge_length_automatic", s.target_edge_length_automatic},
          {"mean_edge_length", s.mean_edge_length},
          {"hausdorff_to_input", s.hausdorff_to_input},
          {"hausdorff_from_input", s.hausdorff_from_input},
          {"hausdorff", s.hausdorff},
          {"mean_distance", s.mean_distance},
          {"self_intersections_in", s.self_intersections_in},
          {"self_intersections_out", s.self_intersections_out},
          {"seconds_smoothing", s.seconds_smoothing},
          {"seconds_remeshing", s.seconds_remeshing},
          {"seconds_checks", s.seconds_checks},
          {"seconds_collapse", s.seconds_collapse},
          {"seconds_self_intersections", s.seconds_self_intersections},
          {"seconds_distance", s.seconds_distance},
          {"short_edges_collapsed", s.short_edges_collapsed},
          {"clearance_limited_vertices", s.clearance_limited_vertices},
          {"repair_pairs", s.repair_pairs},
          {"repair_iterations", s.repair_iterations},
          {"repair_vertices_moved", s.repair_vertices_moved},
          {"repair_max_shift", s.repair_max_shift},
          {"seconds_clearance", s.seconds_clearance},
          {"seconds_repair", s.seconds_repair},
          {"fallback", s.fallback},
          {"seconds", s.seconds}};
}

}  // namespace angiomesh::conditioning
