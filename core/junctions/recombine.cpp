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
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <complex>
#include <limits>
#include <map>
#include <numbers>
#include <queue>
#include <span>
#include <string>
#include <unordered_map>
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
  if (!(o.decimate_scale >= 1 && o.decimate_scale <= 4))
    throw InvalidInput("junctions",
                       "decimate_scale " + std::to_string(o.decimate_scale) + " is outside [1, 4]");
  if (!(o.decimate_reach > 0 && o.decimate_reach <= 1.5))
    throw InvalidInput(
        "junctions", "decimate_reach " + std::to_string(o.decimate_reach) + " is outside (0, 1.5]");
  if (o.remeshing_iterations < 1 || o.remeshing_iterations > 20)
    throw InvalidInput("junctions", "remeshing_iterations " +
                                        std::to_string(o.remeshing_iterations) +
                                        " is outside [1, 20]");
  if (!(o.rescue_pair_deviation >= 0 && o.rescue_pair_deviation <= 90))
    throw InvalidInput("junctions", "rescue_pair_deviation " +
                                        std::to_string(o.rescue_pair_deviation) +
                                        " is outside [0, 90] degrees");
  if (!(o.max_pair_fold >= 0 && o.max_pair_fold <= 180))
    throw InvalidInput("junctions", "max_pair_fold " + std::to_string(o.max_pair_fold) +
                                        " is outside [0, 180] degrees");
  if (!(o.max_pair_deviation >= 0 && o.max_pair_deviation <= 90))
    throw InvalidInput("junctions", "max_pair_deviation " + std::to_string(o.max_pair_deviation) +
                                        " is outside [0, 90] degrees");
  if (o.coarse_max_faces < 0)
    throw InvalidInput("junctions", "coarse_max_faces " + std::to_string(o.coarse_max_faces) +
                                        " is negative");
  if (!(o.max_hausdorff > 0))
    throw InvalidInput("junctions", "max_hausdorff " + std::to_string(o.max_hausdorff) +
                                        " is not positive");
  if (!(o.valence_weight >= 0 && o.valence_weight <= 10))
    throw InvalidInput("junctions", "valence_weight " + std::to_string(o.valence_weight) +
                                        " is outside [0, 10]");
  if (!(o.rest_radius >= 0 && std::isfinite(o.rest_radius)))
    throw InvalidInput("junctions", "rest_radius " + std::to_string(o.rest_radius) +
                                        " is not a finite length >= 0");
  if (o.smoothing_iterations < 0 || o.smoothing_iterations > 100)
    throw InvalidInput("junctions", "smoothing_iterations " +
                                        std::to_string(o.smoothing_iterations) +
                                        " is outside [0, 100]");
}

// The smallest corner scaled Jacobian of the quad p against n.
double corner_jacobian(const std::array<Vector3d, 4>& p, const Vector3d& n) {
  double worst = 1;
  for (size_t i = 0; i < 4; ++i) {
    const Vector3d next = p[(i + 1) % 4] - p[i], prev = p[(i + 3) % 4] - p[i];
    const double len = next.norm() * prev.norm();
    worst = std::min(worst, len > 0 ? next.cross(prev).dot(n) / len : -1.0);
  }
  return worst;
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
             const RecombineOptions& options, const mesh::TriangleTree& tree, double coarse_length,
             bool large, bool bounded = false)
      : patch_(patch),
        loops_(loops),
        options_(options),
        tree_(tree),
        length_(coarse_length),
        large_(large),
        decimate_(large && coarse_length > 0),
        bounded_(bounded) {
    for (const auto& loop : loops) {
      std::vector<Vector3d> points;
      for (int32_t v : loop) points.push_back(to_eigen(patch.point(OpenMesh::VertexHandle(v))));
      polylines_.emplace_back(std::move(points));
    }
  }
  Recombiner(const Recombiner&) = delete;  // local_ refers to this object
  Recombiner& operator=(const Recombiner&) = delete;

  // After run(): whether the result failed only by being further than max_hausdorff·h from the
  // patch, or by crossing itself.
  bool too_far() const { return too_far_; }
  bool crossed() const { return crossed_; }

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
          double(pairs.size()) > kMaxCoarseCrossings * double(coarse_.number_of_faces())) {
        crossed_ = true;
        fail(std::to_string(pairs.size()) + " pairs of coarse triangles cross each other");
      }
    if (out_.failure.empty()) locate_boundary();
    if (out_.failure.empty()) pair_triangles();
    if (out_.failure.empty()) split();
    mark("pairing and split");
    if (out_.failure.empty()) smooth();
    if (out_.failure.empty()) untangle();
    // The split's own positions can leave a quad below the Jacobian floor (against the coarse
    // normals): untangled again.
    if (out_.failure.empty() && rest_near()) untangle();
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
    if (length_ == 0 || decimate_) remove_flat_folds();
    coarse_.collect_garbage();  // decimate() indexes by element
    if (decimate_) {
      // Its crossing tests are on a handful of triangles each: TBB's fork and join inside the
      // mesh report's test would cost more than the test.
      tbb::task_arena serial(1);
      serial.execute([this] { decimate(); });
    }
    if (length_ > 0 && !decimate_)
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

  Vector3d area_normal(Coarse::Face_index f) const {
    const auto h = coarse_.halfedge(f);
    const Vector3d a = point(coarse_.source(h)), b = point(coarse_.target(h)),
                   c = point(coarse_.target(coarse_.next(h)));
    return (b - a).cross(c - a);
  }

  Eigen::AlignedBox3d box_of(Coarse::Face_index f) const {
    Eigen::AlignedBox3d box;
    for (auto v : CGAL::vertices_around_face(coarse_.halfedge(f), coarse_)) box.extend(point(v));
    return box;
  }

  // A few coarse triangles for the mesh report's exact crossing test (mesh::crosses_any), coarse
  // vertices shared by index (triangles that meet at a corner or an edge touch, they do not
  // cross). One is kept for all tests: clear() resets only the vertices it numbered.
  struct LocalSoup {
    const Recombiner& r;
    std::vector<Eigen::Vector3d> points;
    std::vector<std::array<int32_t, 3>> triangles;
    std::vector<int32_t> index;      // coarse vertex → point, −1 when not in
    std::vector<uint32_t> numbered;  // the coarse vertices with an index
    explicit LocalSoup(const Recombiner& recombiner) : r(recombiner) {}
    void clear() {
      for (const uint32_t v : numbered) index[v] = -1;
      numbered.clear();
      points.clear();
      triangles.clear();
    }
    int32_t id(Coarse::Vertex_index v) {
      if (index.size() <= v.idx()) index.resize(r.coarse_.number_of_vertices() + v.idx() + 1, -1);
      int32_t& at = index[v.idx()];
      if (at < 0) {
        at = int32_t(points.size());
        points.push_back(r.point(v));
        numbered.push_back(uint32_t(v.idx()));
      }
      return at;
    }
    void add(Coarse::Face_index f) {
      std::array<int32_t, 3> t{};
      size_t k = 0;
      for (auto v : CGAL::vertices_around_face(r.coarse_.halfedge(f), r.coarse_))
        if (k < 3) t[k++] = id(v);
      triangles.push_back(t);
    }
    // Obstacle k (RecombineOptions::obstacles): its corners on the patch's boundary are those
    // vertices (they touch the patch there, they do not cross it), the others its own points.
    void add_obstacle(size_t k) {
      const auto& corners = (*r.options_.obstacles)[k];
      std::array<int32_t, 3> t{};
      for (size_t c = 0; c < 3; ++c) {
        const int32_t v = r.obstacle_corner_[k][c];
        if (v >= 0) {
          t[c] = id(Coarse::Vertex_index(uint32_t(v)));
        } else {
          t[c] = int32_t(points.size());
          points.push_back(corners[c]);
        }
      }
      triangles.push_back(t);
    }
    // Whether one of the first `own` triangles crosses another.
    bool crosses(size_t own) const { return mesh::crosses_any(points, triangles, own); }
  };
  mutable LocalSoup local_{*this};  // decimate()'s tests, one at a time
  // Per obstacle corner, the boundary vertex of coarse_ at exactly its position, or −1.
  std::vector<std::array<int32_t, 3>> obstacle_corner_;

  void locate_obstacle_corners() {
    obstacle_corner_.clear();
    if (!options_.obstacles) return;
    std::map<std::array<double, 3>, int32_t> border;
    for (auto v : coarse_.vertices())
      if (CGAL::is_border(v, coarse_)) {
        const Vector3d p = point(v);
        border.emplace(std::array<double, 3>{p.x(), p.y(), p.z()}, int32_t(v.idx()));
      }
    obstacle_corner_.resize(options_.obstacles->size());
    for (size_t k = 0; k < obstacle_corner_.size(); ++k)
      for (size_t c = 0; c < 3; ++c) {
        const Vector3d& p = (*options_.obstacles)[k][c];
        const auto it = border.find({p.x(), p.y(), p.z()});
        obstacle_corner_[k][c] = it == border.end() ? -1 : it->second;
      }
  }

  // Adds to `local` the triangles `near(box, take, take_obstacle)` offers: the patch's (but the
  // removed ones and those of `star`, which the caller adds as it needs them) and the obstacles.
  template <class Near>
  void add_near(LocalSoup& local, const std::vector<Coarse::Face_index>& star,
                const Eigen::AlignedBox3d& box, Near&& near) const {
    near(
        box,
        [&](Coarse::Face_index f) {
          if (coarse_.is_removed(f) || std::find(star.begin(), star.end(), f) != star.end()) return;
          local.add(f);
        },
        [&](size_t k) { local.add_obstacle(k); });
  }

  // Whether collapsing pq's source p into its target q (which stays where it is) keeps the
  // triangles that p's others become turned by less than acos(min_turn) (0: the same way), with
  // no edge from q longer than √longest2, and crossing no triangle: the mesh report's exact test
  // on them and the triangles `near(box, take)` offers (take(f) for each whose box may meet
  // `box`; p's own triangles and removed ones are dropped here).
  template <class Near>
  bool collapse_keeps_apart(Halfedge pq, double min_turn, double longest2, Near&& near) const {
    const auto p = coarse_.source(pq), q = coarse_.target(pq);
    const auto gone0 = coarse_.face(pq), gone1 = coarse_.face(coarse_.opposite(pq));
    LocalSoup& local = local_;
    local.clear();
    Eigen::AlignedBox3d box;
    std::vector<Coarse::Face_index> star;
    for (auto f : CGAL::faces_around_target(coarse_.opposite(pq), coarse_)) {
      if (f == Coarse::null_face()) continue;
      star.push_back(f);
      if (f == gone0 || f == gone1) continue;
      std::array<Vector3d, 3> c;
      std::array<int32_t, 3> face{};
      size_t k = 0;
      for (auto v : CGAL::vertices_around_face(coarse_.halfedge(f), coarse_)) {
        const auto w = v == p ? q : v;
        c[k] = point(w);
        face[k++] = local.id(w);
        if (v != p && (point(v) - point(q)).squaredNorm() > longest2) return false;
      }
      const Vector3d before = area_normal(f), after = (c[1] - c[0]).cross(c[2] - c[0]);
      if (!(after.dot(before) > min_turn * after.norm() * before.norm())) return false;
      for (const auto& x : c) box.extend(x);
      local.triangles.push_back(face);
    }
    const size_t moved = local.triangles.size();
    add_near(local, star, box, near);
    return !local.crosses(moved);
  }

  // 1'. The patch coarsened to about length_ by edge collapses, for a patch too large for the
  // remeshing to keep its walls apart (AVM's nidus: vessels lying against each other a fraction
  // of a voxel apart; CGAL's relaxation and projection cross them): an edge collapses only if
  // that keeps the topology (link condition), turns no triangle by more than kMaxTurn, makes no
  // edge longer than kLongest × length_ and makes no triangle cross another (the mesh report's
  // exact test, against the triangles near it). Shortest edges first, while shorter than
  // kShortest × length_ (Botsch and Kobbelt's bounds). Then Botsch and Kobbelt's other two steps,
  // each under the same turn and crossing checks: edge flips towards valence 6 where the two
  // triangles are nearly flat, and a tangential relaxation that keeps ridges and tips. Interface
  // vertices all stay: the interfaces keep the patch's own edges (and, split without their
  // midpoints, the tubes meet the junction at the interface's own vertices).
  void decimate() {
    const double shortest = kShortest * length_, longest2 = std::pow(kLongest * length_, 2);
    const double min_turn = std::cos(kMaxTurn);
    // Triangles by cell of a grid (cells length_ wide; a triangle in every cell its current box
    // meets). A triangle that changes leaves the cells of its old box first, and a removed one
    // leaves the grid: stale entries made the cell lists grow with every relaxation move, and
    // scanning them took 14 % of the nidus's recombination.
    std::vector<Eigen::AlignedBox3d> boxes(coarse_.number_of_faces());
    std::vector<char> filed(coarse_.number_of_faces(), 0);
    // Each entry carries its triangle's box in floats rounded outwards, so a scan reads its cell
    // list in order; only an entry whose float box meets the query is tested against the exact
    // box (the boxes array is far larger than the caches).
    struct Filed {
      uint32_t face;
      std::array<float, 6> box;  // lo xyz, hi xyz
    };
    const auto outwards = [](const Eigen::AlignedBox3d& b) {
      std::array<float, 6> r{};
      for (int a = 0; a < 3; ++a) {
        r[size_t(a)] = float(b.min()[a]);
        if (double(r[size_t(a)]) > b.min()[a])
          r[size_t(a)] = std::nextafter(r[size_t(a)], -std::numeric_limits<float>::infinity());
        r[size_t(a) + 3] = float(b.max()[a]);
        if (double(r[size_t(a) + 3]) < b.max()[a])
          r[size_t(a) + 3] =
              std::nextafter(r[size_t(a) + 3], std::numeric_limits<float>::infinity());
      }
      return r;
    };
    std::unordered_map<int64_t, std::vector<Filed>> grid;
    const auto cells = [&](const Eigen::AlignedBox3d& box, auto&& visit) {
      const Eigen::Array3i lo = (box.min().array() / length_).floor().cast<int>();
      const Eigen::Array3i hi = (box.max().array() / length_).floor().cast<int>();
      for (int x = lo.x(); x <= hi.x(); ++x)
        for (int y = lo.y(); y <= hi.y(); ++y)
          for (int z = lo.z(); z <= hi.z(); ++z)
            visit((int64_t(x) * 73856093) ^ (int64_t(y) * 19349663) ^ (int64_t(z) * 83492791));
    };
    const auto unfile = [&](Coarse::Face_index f) {
      if (!filed[f.idx()]) return;
      filed[f.idx()] = 0;
      cells(boxes[f.idx()], [&](int64_t key) {
        auto& list = grid[key];  // hash collisions share a list: f is in it once per key visit
        const auto at = std::find_if(list.begin(), list.end(),
                                     [&](const Filed& e) { return e.face == uint32_t(f.idx()); });
        if (at == list.end()) return;
        *at = list.back();
        list.pop_back();
      });
    };
    const auto file = [&](Coarse::Face_index f) {
      unfile(f);
      boxes[f.idx()] = box_of(f);
      const Filed entry{uint32_t(f.idx()), outwards(boxes[f.idx()])};
      cells(boxes[f.idx()], [&](int64_t key) { grid[key].push_back(entry); });
      filed[f.idx()] = 1;
    };
    for (auto f : coarse_.faces()) file(f);
    // The obstacles go into the same grid, numbered after the patch's triangles; they never move.
    const size_t own_faces = boxes.size();
    locate_obstacle_corners();
    if (options_.obstacles) {
      boxes.resize(own_faces + options_.obstacles->size());
      for (size_t k = 0; k < options_.obstacles->size(); ++k) {
        Eigen::AlignedBox3d& b = boxes[own_faces + k];
        for (const Vector3d& c : (*options_.obstacles)[k]) b.extend(c);
        const Filed entry{uint32_t(own_faces + k), outwards(b)};
        cells(b, [&](int64_t key) { grid[key].push_back(entry); });
      }
    }
    std::vector<uint32_t> stamp(boxes.size(), 0);
    uint32_t search = 0;

    // take(f) for each patch triangle and take_obstacle(k) for each obstacle whose box may meet
    // `box`, once.
    const auto near = [&](const Eigen::AlignedBox3d& box, auto&& take, auto&& take_obstacle) {
      ++search;
      const std::array<float, 6> q = outwards(box);
      cells(box, [&](int64_t key) {
        const auto it = grid.find(key);
        if (it == grid.end()) return;
        for (const Filed& e : it->second) {
          const auto& b = e.box;
          if (b[0] > q[3] || b[1] > q[4] || b[2] > q[5] || b[3] < q[0] || b[4] < q[1] ||
              b[5] < q[2])
            continue;  // the float boxes hold the exact ones: these cannot meet
          const uint32_t i = e.face;
          if (stamp[i] != search && boxes[i].intersects(box)) {
            stamp[i] = search;  // filed in several cells
            if (i < own_faces)
              take(Coarse::Face_index(i));
            else
              take_obstacle(size_t(i) - own_faces);
          }
        }
      });
    };
    // Bounded (bounded_): each vertex stands for the patch's points collapsed into it, its own
    // first, and a collapse must keep every one of them, of both ends, within decimate_reach·h of
    // the triangles around the kept end (an error-bounded simplification); so must a relaxation
    // move. Unbounded, a thin stub or a spike can be eaten one collapse at a time, each turning
    // its triangles by little: aorta.mha's largest patch at 2h came out 2.49 mm from the patch,
    // over max_hausdorff, at every coarse length.
    std::vector<std::vector<Vector3d>> stands_for(bounded_ ? coarse_.number_of_vertices() : 0);
    for (auto v : coarse_.vertices())
      if (bounded_) stands_for[v.idx()].push_back(point(v));
    const double reach2 = std::pow(options_.decimate_reach * options_.target_edge_length, 2);
    std::vector<std::array<Vector3d, 3>> fan;
    const auto all_within_reach = [&](const std::vector<Vector3d>& points) {
      for (const Vector3d& x : points) {
        bool near_one = false;
        for (const auto& t : fan)
          if ((mesh::closest_on_triangle(x, t[0], t[1], t[2]) - x).squaredNorm() <= reach2) {
            near_one = true;
            break;
          }
        if (!near_one) return false;
      }
      return true;
    };
    // The triangles around q once p → q has collapsed.
    const auto fan_after = [&](Halfedge pq) {
      const auto p = coarse_.source(pq), q = coarse_.target(pq);
      const auto gone0 = coarse_.face(pq), gone1 = coarse_.face(coarse_.opposite(pq));
      fan.clear();
      for (const auto around : {coarse_.opposite(pq), pq})
        for (auto f : CGAL::faces_around_target(around, coarse_)) {
          if (f == Coarse::null_face() || f == gone0 || f == gone1) continue;
          std::array<Vector3d, 3> t;
          size_t k = 0;
          for (auto v : CGAL::vertices_around_face(coarse_.halfedge(f), coarse_))
            t[k++] = point(v == p ? q : v);
          fan.push_back(t);
        }
    };
    // Whether p → q (p removed, q kept where it is) passes every test but the link condition.
    const auto acceptable = [&](Halfedge pq) {
      if (CGAL::is_border(coarse_.source(pq), coarse_)) return false;
      if (!collapse_keeps_apart(pq, min_turn, longest2, near)) return false;
      if (!bounded_) return true;
      fan_after(pq);
      return all_within_reach(stands_for[coarse_.source(pq).idx()]) &&
             all_within_reach(stands_for[coarse_.target(pq).idx()]);
    };

    using Entry = std::pair<double, uint32_t>;  // squared length, edge
    std::priority_queue<Entry, std::vector<Entry>, std::greater<>> queue;
    const auto length2 = [&](Coarse::Edge_index e) {
      const auto h = coarse_.halfedge(e);
      return (point(coarse_.target(h)) - point(coarse_.source(h))).squaredNorm();
    };
    for (auto e : coarse_.edges())
      if (const double l = length2(e); l < shortest * shortest) queue.emplace(l, uint32_t(e.idx()));
    int64_t collapses = 0;
    while (!queue.empty()) {
      const auto [l, i] = queue.top();
      queue.pop();
      const Coarse::Edge_index e(i);
      if (coarse_.is_removed(e) || length2(e) != l) continue;  // gone, or queued again since
      Halfedge best;
      for (const auto pq : {coarse_.halfedge(e), coarse_.opposite(coarse_.halfedge(e))}) {
        if (CGAL::Euler::does_satisfy_link_condition(e, coarse_) && acceptable(pq)) {
          best = pq;
          break;
        }
      }
      if (best == Halfedge()) continue;
      const auto p = coarse_.source(best), q = coarse_.target(best);
      const auto keep = coarse_.point(q);
      for (const auto h : {best, coarse_.opposite(best)})  // the edge's triangles go
        if (!coarse_.is_border(h)) unfile(coarse_.face(h));
      // collapse_edge removes the source of the edge's own halfedge: point the kept one at q.
      const auto kept = CGAL::Euler::collapse_edge(e, coarse_);
      coarse_.point(kept) = keep;
      if (bounded_) {
        auto& merged = stands_for[kept.idx()];
        auto& other = stands_for[(kept == p ? q : p).idx()];
        merged.insert(merged.end(), other.begin(), other.end());
        other = {};
      }
      ++collapses;
      for (auto f : CGAL::faces_around_target(coarse_.halfedge(kept), coarse_))
        if (f != Coarse::null_face()) file(f);
      for (auto h : CGAL::halfedges_around_target(coarse_.halfedge(kept), coarse_))
        if (const double d = length2(coarse_.edge(h)); d < shortest * shortest)
          queue.emplace(d, uint32_t(coarse_.edge(h).idx()));
    }
    spdlog::debug("junctions: recombination at {:.3g} mm: {} collapses, {} triangles left",
                  length_, collapses, coarse_.number_of_faces());

    int64_t flips = 0, moves = 0;
    // Edge flips towards valence 6 (4 on an interface): an interior edge whose two triangles
    // fold by less than 30° flips where that lowers the squared valence excess of its four
    // vertices, the new triangles turn by less than kMaxTurn from the old ones and cross none
    // near them. Rounds over the edges in index order until none flips, at most kFlipRounds.
    // (Flips alone made aorta.mha's largest patch pair worse — thinner triangles — the
    // relaxation after them is what pays: corners 11.65° → 10.20°, unpaired 1,753 → 771.)
    // The fold bound was 10° until session 14: in AVM's curved nidus few edges passed it. At 30°
    // (the turn check bounds each flip too) the nidus at 1.6 h has 21,812 irregular vertices
    // instead of 24,705, corners 9.22° instead of 9.59° off 90°, and is 0.877 instead of 0.971 mm
    // from the patch; 45° and 60° change nothing more.
    const auto excess = [&](Coarse::Vertex_index v, int change) {
      const int target = CGAL::is_border(v, coarse_) ? 4 : 6;
      const int d = int(coarse_.degree(v)) + change - target;
      return d * d;
    };
    for (int round = 0; round < kFlipRounds; ++round) {
      int64_t flipped = 0;
      for (auto e : coarse_.edges()) {
        if (coarse_.is_removed(e) || coarse_.is_border(e)) continue;
        const auto h = coarse_.halfedge(e), o = coarse_.opposite(h);
        const auto a = coarse_.target(h), b = coarse_.source(h);
        const auto c = coarse_.target(coarse_.next(h)), d = coarse_.target(coarse_.next(o));
        if (excess(a, -1) + excess(b, -1) + excess(c, 1) + excess(d, 1) >=
            excess(a, 0) + excess(b, 0) + excess(c, 0) + excess(d, 0))
          continue;
        if (coarse_.degree(a) <= 3 || coarse_.degree(b) <= 3) continue;
        if (coarse_.halfedge(c, d) != Halfedge()) continue;
        const Vector3d n0 = area_normal(coarse_.face(h)), n1 = area_normal(coarse_.face(o));
        // Only nearly flat pairs: a flip across a ridge would move the surface.
        if (!(n0.dot(n1) > kFlipFlat * n0.norm() * n1.norm())) continue;
        const std::array<std::array<Vector3d, 3>, 2> fresh{
            {{point(b), point(d), point(c)}, {point(a), point(c), point(d)}}};
        bool turns = false;
        for (const auto& t : fresh) {
          const Vector3d nn = (t[1] - t[0]).cross(t[2] - t[0]);
          for (const Vector3d& before : {n0, n1})
            turns = turns || !(nn.dot(before) > min_turn * nn.norm() * before.norm());
        }
        if (turns) continue;
        CGAL::Euler::flip_edge(h, coarse_);
        const std::vector<Coarse::Face_index> pair{coarse_.face(h),
                                                   coarse_.face(coarse_.opposite(h))};
        Eigen::AlignedBox3d box;
        for (auto f : pair) box.extend(box_of(f));
        for (auto f : pair) file(f);
        if (!star_crosses_nothing(pair, box, near)) {
          CGAL::Euler::flip_edge(h, coarse_);  // back (the two faces may trade triangles)
          file(coarse_.face(h));
          file(coarse_.face(coarse_.opposite(h)));
          continue;
        }
        ++flipped;
      }
      flips += flipped;
      if (flipped == 0) break;
    }

    // Then a tangential relaxation under the same checks: collapses alone keep every vertex
    // where it was and leave triangles that pair badly (aorta.mha's largest patch: 25 % of them
    // unpaired, against 7 % on CGAL's remeshing). Each interior vertex, in index order, moves
    // halfway to the mean of its neighbours in its tangent plane and onto the patch on the side
    // it faces; the move is kept only if no triangle of its star turns by more than kMaxTurn,
    // the moved star still passes within kRelaxReach·h of where the vertex was (a ridge or a tip
    // stays) and crosses no triangle near it. kRelaxRounds rounds (more drift: 6 rounds gave
    // 11.2° and a larger distance on that patch).
    std::vector<Coarse::Face_index> star;
    std::vector<Vector3d> before;
    for (int round = 0; round < kRelaxRounds; ++round)
      for (auto v : coarse_.vertices()) {
        if (CGAL::is_border(v, coarse_)) continue;
        Vector3d mean = Vector3d::Zero(), normal = Vector3d::Zero();
        int n = 0;
        star.clear();
        for (auto h : CGAL::halfedges_around_target(coarse_.halfedge(v), coarse_)) {
          mean += point(coarse_.source(h));
          ++n;
          star.push_back(coarse_.face(h));
          normal += area_normal(coarse_.face(h));
        }
        if (n < 3 || !(normal.squaredNorm() > 0)) continue;
        const Vector3d p = point(v), unit = normal.normalized();
        Vector3d step = 0.5 * (mean / n - p);
        step -= step.dot(unit) * unit;
        const Vector3d to = tree_.closest_point(p + step, &normal);
        before.clear();
        for (auto f : star) before.push_back(area_normal(f));
        coarse_.point(v) = K::Point_3(to.x(), to.y(), to.z());
        bool keep = true;
        Eigen::AlignedBox3d box;
        double left = std::numeric_limits<double>::infinity();  // from p to the moved star
        for (size_t i = 0; i < star.size() && keep; ++i) {
          const Vector3d after = area_normal(star[i]);
          keep = after.dot(before[i]) > min_turn * after.norm() * before[i].norm();
          box.extend(box_of(star[i]));
          const auto h = coarse_.halfedge(star[i]);
          left = std::min(left, (mesh::closest_on_triangle(p, point(coarse_.source(h)),
                                                           point(coarse_.target(h)),
                                                           point(coarse_.target(coarse_.next(h)))) -
                                 p).norm());
        }
        // A vertex on a ridge or a tip stays: the moved star must still pass close to it, and
        // to the points collapsed into it.
        keep = keep && left <= kRelaxReach * options_.target_edge_length;
        if (keep && bounded_) {
          fan.clear();
          for (auto f : star) {
            const auto h = coarse_.halfedge(f);
            fan.push_back({point(coarse_.source(h)), point(coarse_.target(h)),
                           point(coarse_.target(coarse_.next(h)))});
          }
          keep = all_within_reach(stands_for[v.idx()]);
        }
        keep = keep && star_crosses_nothing(star, box, near);
        if (!keep) {
          coarse_.point(v) = K::Point_3(p.x(), p.y(), p.z());
          continue;
        }
        for (auto f : star) file(f);
        ++moves;
      }
    spdlog::debug("junctions: recombination at {:.3g} mm: {} flips, {} relaxation moves", length_,
                  flips, moves);
  }

  // Whether the triangles `star` cross none of the triangles `near(box, take)` offers
  // (the mesh report's exact test; removed ones and the star's own are dropped here).
  template <class Near>
  bool star_crosses_nothing(const std::vector<Coarse::Face_index>& star,
                            const Eigen::AlignedBox3d& box, Near&& near) const {
    LocalSoup& local = local_;
    local.clear();
    for (auto f : star) local.add(f);
    add_near(local, star, box, near);
    return !local.crosses(star.size());
  }

  // A conditioned surface can hold flat folds: the two triangles of an edge folded onto each
  // other (normals opposite), or a triangle whose corners are collinear — zero-volume flaps that
  // the self-intersection test passes only by rounding (AVM's nidus: 5 edges folded by more than
  // 179°, 37 by more than 170°). Split into quads they cross, since the split's midpoints round
  // differently. Each fold goes by collapsing the shortest edge among the vertices of its two
  // triangles (a degenerate triangle: among its own) whose collapse keeps the topology (link
  // condition) and moves no interface vertex (the removed end is interior), the kept end staying
  // where it is; rounds until none is left. Only on the patch's own triangles: CGAL's remeshing
  // of the coarse attempts makes its own.
  void remove_flat_folds() {
    const double folded = std::cos(kFlatFold);
    auto flat = [&](Coarse::Face_index f) {
      const auto h = coarse_.halfedge(f);
      double longest = 0;
      for (auto g : CGAL::halfedges_around_face(h, coarse_))
        longest = std::max(
            longest, (point(coarse_.target(g)) - point(coarse_.source(g))).squaredNorm());
      return area_normal(f).norm() <= kFlatArea * longest;
    };
    std::vector<Eigen::AlignedBox3d> boxes(coarse_.number_of_faces());
    for (auto f : coarse_.faces()) boxes[f.idx()] = box_of(f);
    int64_t collapsed = 0;
    for (int round = 0; round < kFoldRounds; ++round) {
      bool changed = false;
      for (auto e : coarse_.edges()) {
        if (coarse_.is_removed(e) || coarse_.is_border(e)) continue;
        const auto h = coarse_.halfedge(e), o = coarse_.opposite(h);
        const Vector3d n0 = area_normal(coarse_.face(h)), n1 = area_normal(coarse_.face(o));
        std::vector<Coarse::Vertex_index> around;
        if (n0.dot(n1) < folded * n0.norm() * n1.norm())
          around = {coarse_.source(h), coarse_.target(h), coarse_.target(coarse_.next(h)),
                    coarse_.target(coarse_.next(o))};
        else if (flat(coarse_.face(h)))
          around = {coarse_.source(h), coarse_.target(h), coarse_.target(coarse_.next(h))};
        else
          continue;
        // The shortest collapsible halfedge among them, its source removed.
        Halfedge best;
        double shortest = std::numeric_limits<double>::infinity();
        const auto u = coarse_.source(h), v = coarse_.target(h);
        for (auto p : around)
          for (auto q : around) {
            const bool folded_edge =
                around.size() == 4 && ((p == u && q == v) || (p == v && q == u));
            if (p == q || folded_edge) continue;
            const auto [pq, exists] = CGAL::halfedge(p, q, coarse_);
            if (!exists || CGAL::is_border(p, coarse_)) continue;
            const double length = (point(q) - point(p)).squaredNorm();
            if (length < shortest &&
                CGAL::Euler::does_satisfy_link_condition(coarse_.edge(pq), coarse_) &&
                collapse_keeps_apart(pq, 0.0, std::numeric_limits<double>::infinity(),
                                     [&](const Eigen::AlignedBox3d& box, auto&& take, auto&&) {
                                       for (auto f : coarse_.faces())
                                         if (boxes[f.idx()].intersects(box)) take(f);
                                     })) {
              shortest = length;
              best = pq;
            }
          }
        if (best == Halfedge()) continue;
        // collapse_edge removes the source of the edge's halfedge: make it `best`'s source.
        const auto keep = coarse_.point(coarse_.target(best));
        const auto kept = CGAL::Euler::collapse_edge(coarse_.edge(best), coarse_);
        coarse_.point(kept) = keep;
        for (auto f : CGAL::faces_around_target(coarse_.halfedge(kept), coarse_))
          if (f != Coarse::null_face()) boxes[f.idx()] = box_of(f);
        ++collapsed;
        changed = true;
      }
      if (!changed) break;
    }
    if (collapsed > 0)
      spdlog::debug("junctions: recombination on the patch's own triangles: {} collapses "
                    "removed its flat folds", collapsed);
  }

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
    const double cos_max_fold = std::cos(options_.max_pair_fold * std::numbers::pi / 180);
    const double rescue = std::max(options_.rescue_pair_deviation, options_.max_pair_deviation);
    for (auto e : coarse_.edges()) {
      if (coarse_.is_border(e)) continue;
      const auto h = coarse_.halfedge(e), o = coarse_.opposite(h);
      const Vector3d& n0 = face_normal_[coarse_.face(h).idx()];
      const Vector3d& n1 = face_normal_[coarse_.face(o).idx()];
      if (n0.dot(n1) < cos_max_fold * n0.norm() * n1.norm()) continue;
      const auto corners = quad_corners(h);
      const std::array<Vector3d, 4> p{point(coarse_.source(corners[0])),
                                      point(coarse_.source(corners[1])),
                                      point(coarse_.source(corners[2])),
                                      point(coarse_.source(corners[3]))};
      const double deviation = quad_deviation(p, n0 + n1);
      if (deviation <= rescue && (!exact_split() || exact_split_convex(h, (n0 + n1).normalized())))
        candidates.push_back({deviation, uint32_t(e.idx())});
    }
    pair_deviation_.assign(coarse_.number_of_edges(), 0);
    for (const auto& c : candidates) pair_deviation_[c.edge] = c.deviation;
    std::sort(candidates.begin(), candidates.end(), [](const Candidate& a, const Candidate& b) {
      return a.deviation != b.deviation ? a.deviation < b.deviation : a.edge < b.edge;
    });
    admissible_.assign(coarse_.number_of_edges(), 0);
    for (const auto& c : candidates)
      admissible_[c.edge] = c.deviation <= options_.max_pair_deviation;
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
    for (size_t i = 0; i < candidates.size(); ++i)
      if (admissible_[candidates[i].edge]) queue.emplace(cost(candidates[i]), uint32_t(i));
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
    const auto augment_unpaired = [&] {
      for (auto f : coarse_.faces())
        if (mate_[f.idx()] < 0) {
          ++search_;
          stamp_[f.idx()] = search_;
          augment(f, kAugmentDepth);
        }
    };
    augment_unpaired();
    // Triangles still unpaired look for paths again with pairs up to rescue_pair_deviation.
    // (AVM's nidus decimated at 2h: 4,265 of its 7,942 unpaired triangles had no pair within 45°;
    // with the rescue at 55°, 2,962 are left and the corners come out nearer 90°, 9.83° → 9.57°,
    // since an unpaired triangle's three quads are the worst.)
    if (rescue > options_.max_pair_deviation) {
      for (const auto& c : candidates) admissible_[c.edge] = 1;
      augment_unpaired();
    }
    const auto augmented_left = std::count(mate_.begin(), mate_.end(), -1);
    const int64_t regularised = options_.regular_pairs ? regularise_pairs() : 0;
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
    spdlog::debug(
        "junctions: recombination at {:.3g} mm: {} coarse triangles, {} admissible "
        "pairs, {} unpaired after the greedy pass, {} after alternating paths, {} "
        "after {} regularising exchanges",
        length_, coarse_.number_of_faces(), candidates.size(), greedy_left, augmented_left,
        std::count(mate_.begin(), mate_.end(), -1), regularised);
  }

  // The split gives an interior coarse vertex the valence of its coarse edges that are not a
  // pair's diagonal, and an unpaired triangle's centre valence 3. The greedy pass and the paths
  // choose pairs one at a time and leave many coarse vertices irregular (AVM's nidus decimated
  // at 2h: 24k irregular vertices among 132k). Here pairs are exchanged along alternating cycles
  // (the pairs of a closed chain of triangles re-paired with their other neighbours) and along
  // alternating paths that move an unpaired triangle or pair two, of up to kRegularDepth pairs,
  // wherever that lowers
  //   Σ over interior coarse vertices (valence after the split − 4)² + kUnpairedCost per unpaired
  //   triangle + kDeviationCost × Σ over pairs deviation / max_pair_deviation,
  // the best exchange per starting triangle, in face order, until a round finds none (at most
  // kRegularRounds): deterministic. Every pair made is admissible, so the quads' bounds hold as
  // before. Returns the number of exchanges made.
  int64_t regularise_pairs() {
    const size_t nv = coarse_.number_of_vertices();
    interior_.assign(nv, 0);
    diagonal_ends_.assign(nv, 0);
    for (auto v : coarse_.vertices())
      interior_[v.idx()] = !coarse_.is_border(v, false) && loop_of_[v.idx()] < 0;
    for (auto f : coarse_.faces()) {
      if (mate_[f.idx()] < 0) continue;
      const auto h = coarse_.halfedge(Coarse::Edge_index(uint32_t(mate_[f.idx()])));
      if (coarse_.face(h) != f) continue;  // each pair once
      ++diagonal_ends_[coarse_.source(h).idx()];
      ++diagonal_ends_[coarse_.target(h).idx()];
    }
    int64_t exchanges = 0;
    for (int round = 0; round < kRegularRounds; ++round) {
      int64_t made = 0;
      for (auto f : coarse_.faces()) {
        best_gain_ = 1e-9;
        best_removed_.clear();
        best_added_.clear();
        removed_.clear();
        added_.clear();
        ++search_;
        stamp_[f.idx()] = search_;
        if (mate_[f.idx()] < 0) {
          extend(f, Coarse::Face_index(), kRegularDepth);
        } else {
          const auto e = uint32_t(mate_[f.idx()]);
          const auto g = other_face(e, f);
          stamp_[g.idx()] = search_;
          removed_.push_back(e);
          extend(g, f, kRegularDepth - 1);
        }
        if (best_removed_.empty() && best_added_.empty()) continue;
        apply_exchange();
        ++made;
      }
      exchanges += made;
      if (made == 0) break;
    }
    return exchanges;
  }

  Coarse::Face_index other_face(uint32_t e, Coarse::Face_index f) const {
    const auto h = coarse_.halfedge(Coarse::Edge_index(e));
    return coarse_.face(h) == f ? coarse_.face(coarse_.opposite(h)) : coarse_.face(h);
  }

  // The free triangle x of the exchange being built looks for a partner. `anchor` is the
  // triangle the exchange began by unpairing (null when it began at an unpaired triangle).
  void extend(Coarse::Face_index x, Coarse::Face_index anchor, int depth) {
    const bool from_unpaired = anchor == Coarse::Face_index();
    for (auto h : CGAL::halfedges_around_face(coarse_.halfedge(x), coarse_)) {
      const auto e = uint32_t(coarse_.edge(h).idx());
      if (!admissible_[e]) continue;
      const auto y = coarse_.face(coarse_.opposite(h));
      added_.push_back(e);
      if (y == anchor) {
        consider(0);  // the cycle closes
      } else if (stamp_[y.idx()] != search_) {
        if (mate_[y.idx()] < 0) {
          // y was unpaired: a path between two unpaired triangles, or the anchor stays unpaired
          consider(from_unpaired ? -2 : 0);
        } else if (depth > 0) {
          const auto d = uint32_t(mate_[y.idx()]);
          const auto z = other_face(d, y);
          if (stamp_[z.idx()] != search_) {
            stamp_[y.idx()] = stamp_[z.idx()] = search_;
            removed_.push_back(d);
            if (from_unpaired) consider(0);  // z is left unpaired instead
            extend(z, anchor, depth - 1);
            removed_.pop_back();
            stamp_[y.idx()] = stamp_[z.idx()] = 0;
          }
        }
      }
      added_.pop_back();
    }
  }

  // Keeps the exchange removed_ → added_ if it lowers the energy more than the best so far;
  // `unpaired`: the change in unpaired triangles it makes.
  void consider(int unpaired) {
    changed_.clear();
    const auto change = [&](uint32_t e, int32_t by) {
      const auto h = coarse_.halfedge(Coarse::Edge_index(e));
      for (const auto v : {coarse_.source(h), coarse_.target(h)}) {
        if (!interior_[v.idx()]) continue;
        auto it = std::find_if(changed_.begin(), changed_.end(),
                               [&](const auto& c) { return c.first == v.idx(); });
        if (it == changed_.end())
          changed_.emplace_back(v.idx(), by);
        else
          it->second += by;
      }
    };
    const double scale = kDeviationCost / std::max(options_.max_pair_deviation, 1e-9);
    double gain = -kUnpairedCost * unpaired;
    for (const auto e : removed_) {
      change(e, -1);
      gain += scale * pair_deviation_[e];
    }
    for (const auto e : added_) {
      change(e, 1);
      gain -= scale * pair_deviation_[e];
    }
    for (const auto& [v, by] : changed_) {
      const int32_t before =
          int32_t(coarse_.degree(Coarse::Vertex_index(v))) - diagonal_ends_[v] - 4;
      gain += double(before * before) - double((before - by) * (before - by));
    }
    if (gain > best_gain_) {
      best_gain_ = gain;
      best_removed_ = removed_;
      best_added_ = added_;
    }
  }

  void apply_exchange() {
    for (const auto e : best_removed_) {
      const auto h = coarse_.halfedge(Coarse::Edge_index(e));
      mate_[coarse_.face(h).idx()] = mate_[coarse_.face(coarse_.opposite(h)).idx()] = -1;
      --diagonal_ends_[coarse_.source(h).idx()];
      --diagonal_ends_[coarse_.target(h).idx()];
    }
    for (const auto e : best_added_) {
      const auto h = coarse_.halfedge(Coarse::Edge_index(e));
      mate_[coarse_.face(h).idx()] = mate_[coarse_.face(coarse_.opposite(h)).idx()] = int32_t(e);
      ++diagonal_ends_[coarse_.source(h).idx()];
      ++diagonal_ends_[coarse_.target(h).idx()];
    }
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

  // Whether the exact split (split()) of the pair across h's edge keeps every corner's scaled
  // Jacobian above kSplitFloor, against n and against each face's own normal: its quads sit at
  // the split's positions until smoothing moves them, and the crossing repair sends quads back
  // there, so a pair whose split has a concave quad could leave it so. (AVM's nidus decimated at
  // 2h: a pair along an interface, the stretch over the interface edge a quad with a corner
  // Jacobian of −0.24, failed the whole attempt.) Mirrors split()'s rim: corners and the
  // midpoints of the non-interface edges, each stretch between two midpoints a quad, an odd one
  // a quad and a triangle, whichever way round has the better quads.
  bool exact_split_convex(Halfedge h, const Vector3d& n) const {
    std::vector<Vector3d> rim;
    std::vector<char> mid;
    size_t start = 0;
    for (auto c : quad_corners(h)) {
      rim.push_back(point(coarse_.source(c)));
      mid.push_back(0);
      if (!coarse_.is_border(coarse_.opposite(c))) {
        if (start == 0) start = rim.size();
        rim.push_back(0.5 * (point(coarse_.source(c)) + point(coarse_.target(c))));
        mid.push_back(1);
      }
    }
    if (start == 0) return false;
    std::rotate(rim.begin(), rim.begin() + std::ptrdiff_t(start), rim.end());
    std::rotate(mid.begin(), mid.begin() + std::ptrdiff_t(start), mid.end());
    rim.push_back(rim.front());
    mid.push_back(1);
    const auto corners = quad_corners(h);
    const Vector3d centre =
        0.5 * (point(coarse_.source(corners[0])) + point(coarse_.source(corners[2])));
    const auto quad = [&](size_t i) {  // (rim[i + 1], rim[i + 2], centre, rim[i])
      const std::array<Vector3d, 4> q{rim[i + 1], rim[i + 2], centre, rim[i]};
      const Vector3d own = (q[2] - q[0]).cross(q[3] - q[1]);
      return own.norm() > 0 ? std::min(corner_jacobian(q, n), corner_jacobian(q, own.normalized()))
                            : -1.0;
    };
    double worst = 1;
    for (size_t from = 0; from + 1 < rim.size();) {
      size_t to = from + 1;
      while (!mid[to]) ++to;
      const auto stretch = [&](size_t first, size_t last) {  // the quads from first to last
        double w = 1;
        for (size_t i = first; i + 2 <= last; i += 2) w = std::min(w, quad(i));
        return w;
      };
      worst = std::min(worst, (to - from) % 2 == 1
                                  ? std::max(stretch(from + 1, to), stretch(from, to - 1))
                                  : stretch(from, to));
      from = to;
    }
    return worst > kSplitFloor;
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
    boundary_.clear();
    new_point_.clear();
    // Output vertices are numbered as the elements first use them (coarse corners, midpoints,
    // centres alike), so a quad's corners lie close together in memory: the smoothing and the
    // checks below read each quad's corners millions of times (on AVM's nidus the smoothing was
    // mostly waiting for memory with coarse vertices, midpoints and centres in three far-apart
    // ranges).
    // The elements in Z order (of their first corner) for the same reason: CGAL's remeshing
    // leaves the coarse faces in no spatial order.
    {
      const auto order = mesh::z_order(elements_.size(), [&](size_t i) {
        return point(coarse_.source(elements_[i][0]));
      });
      std::vector<std::vector<Halfedge>> sorted;
      sorted.reserve(elements_.size());
      for (const uint32_t i : order) sorted.push_back(std::move(elements_[i]));
      elements_.swap(sorted);
    }
    std::vector<int32_t> vertex_id(nv, -1);
    const auto corner_id = [&](Coarse::Vertex_index v) {
      if (vertex_id[v.idx()] < 0)
        vertex_id[v.idx()] = add_vertex(point(v), vertex_normal[v.idx()].normalized(),
                                        loop_of_[v.idx()] >= 0, false);
      return vertex_id[v.idx()];
    };
    // Where the split is exact (a patch over coarse_max_faces) the interface edges stay whole:
    // the tubes then meet the junction at the interface's own vertices, as if it had kept its
    // triangles (at h/2 a short tube beside it would have to halve its rings; AVM's tube 98,
    // 2.4 mm long, inverted).
    const bool whole_border = exact_split();
    struct Midpoint {
      Vector3d p, n;
      int32_t id = -1;  // the output vertex, once an element uses it
      bool exists = false;
    };
    std::vector<Midpoint> midpoint(coarse_.number_of_edges());
    const auto midpoint_id = [&](Coarse::Edge_index e) {
      Midpoint& mid = midpoint[e.idx()];
      if (!mid.exists) return int32_t(-1);
      if (mid.id < 0) mid.id = add_vertex(mid.p, mid.n, coarse_.is_border(e), true);
      return mid.id;
    };
    for (auto e : coarse_.edges()) {
      if (diagonal_[e.idx()] || (whole_border && coarse_.is_border(e))) continue;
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
        p = 0.5 * (point(a) + point(b));  // on the coarse mesh; projected below (on the
                                          // patch's own triangles: on the patch already)
      }
      midpoint[e.idx()] = {p, n, -1, true};
    }
    for (const auto& element : elements_) {
      Vector3d centre = Vector3d::Zero(), n = Vector3d::Zero();
      for (auto h : element) {
        centre += point(coarse_.source(h));
        if (!coarse_.is_border(h)) n += face_normal_[coarse_.face(h).idx()];
      }
      n.normalize();
      // Where the split is exact the centre of a quad is the midpoint of its diagonal (an
      // unpaired triangle's, its centroid): every split quad, fan-triangulated from its corner
      // as the mesh report and the assembly do, then covers exactly a part of the two triangles
      // of its pair, so the split mesh is the coarse triangles subdivided and crosses nothing
      // they do not. resolve_crossings falls back on these positions.
      // The element's rim, counter-clockwise: each corner, then its outgoing edge's midpoint
      // where the edge has one. Each stretch of the rim from one midpoint to the next makes,
      // with the centre, the quad (corner, next midpoint, centre, previous midpoint); a stretch
      // over a whole interface edge has two corners, and makes a quad and a triangle.
      std::vector<int32_t> rim;
      size_t start = 0;
      for (auto h : element) {
        rim.push_back(corner_id(coarse_.source(h)));
        if (const int32_t mid = midpoint_id(coarse_.edge(h)); mid >= 0) {
          if (start == 0) start = rim.size();
          rim.push_back(mid);
        }
      }
      if (start == 0) return fail("a coarse element has only interface edges");
      std::rotate(rim.begin(), rim.begin() + std::ptrdiff_t(start), rim.end());
      rim.push_back(rim.front());  // the rim now runs from a midpoint round to it again
      const auto add = [&](std::initializer_list<int32_t> corners) {
        std::vector<PolyMesh::VertexHandle> face;
        for (const int32_t v : corners) face.emplace_back(v);
        fine_face_normal_.push_back(n);
        return m.add_face(face).is_valid();
      };
      // A triangle with two interface edges has one midpoint, and its centroid lies on the line
      // from that midpoint to the opposite corner: two triangles from the midpoint instead.
      if (rim.size() == 5) {
        if (!add({rim[1], rim[2], rim[0]}) || !add({rim[2], rim[3], rim[0]}))
          return fail("the split quads do not form a manifold mesh");
        continue;
      }
      Vector3d centre_point = exact_split() && element.size() == 4
                                  ? Vector3d(0.5 * (point(coarse_.source(element[0])) +
                                                    point(coarse_.source(element[2]))))
                                  : Vector3d(centre / double(element.size()));
      // An unpaired triangle (b, b', y) with the interface edge b b': its rim is [m, y, m', b, b',
      // m] or [m', b, b', m, y, m'] (m, m' the midpoints of b'y and yb).
      if (whole_border && rim.size() == 6) {
        const bool y_first = new_point_[size_t(rim[2])];
        centre_point = detail::rim_triangle_centre(position(rim[y_first ? 3 : 1]),
                                                   position(rim[y_first ? 4 : 2]),
                                                   position(rim[y_first ? 1 : 4]), n);
      }
      const int32_t c = add_vertex(centre_point, n, false, true);

      for (size_t from = 0; from + 1 < rim.size();) {
        size_t to = from + 1;
        while (!new_point_[size_t(rim[to])]) ++to;
        // An odd stretch leaves a triangle, at its start or its end: where the quads come out
        // better (a corner of 180° where the centre lies on the line of two rim points).
        size_t j = from;
        if ((to - from) % 2 == 1) {
          const auto worst = [&](size_t first) {
            double w = 1;
            for (size_t i = first; i + 2 <= first + (to - from - 1); i += 2)
              w = std::min(w, corner_jacobian({position(rim[i + 1]), position(rim[i + 2]),
                                               position(c), position(rim[i])}, n));
            return w;
          };
          if (worst(from + 1) > worst(from)) {
            if (!add({rim[from], rim[from + 1], c}))
              return fail("the split quads do not form a manifold mesh");
            j = from + 1;
          }
        }
        for (; j + 2 <= to; j += 2)
          if (!add({rim[j + 1], rim[j + 2], c, rim[j]}))
            return fail("the split quads do not form a manifold mesh");
        if (j + 1 == to && !add({rim[j], rim[j + 1], c}))
          return fail("the split quads do not form a manifold mesh");
        from = to;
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
        keyed.emplace_back(arc_[s.idx()], vertex_id[s.idx()]);
        if (whole_border) continue;
        keyed.emplace_back(
            std::fmod(arc_[s.idx()] +
                          0.5 * forward(line, arc_[s.idx()], arc_[coarse_.target(h).idx()]),
                      line.length()),
            midpoint[coarse_.edge(h).idx()].id);
      }
      std::sort(keyed.begin(), keyed.end());
      for (const auto& [s, v] : keyed) out_.boundary[i].push_back(v);
      out_.stats.boundary_vertices += int64_t(keyed.size());
    }
  }

  // Whether the split's points lie on the coarse triangles as they are, without projection.
  // (Only on a patch over coarse_max_faces: on a smaller one the fallback to its own triangles
  // keeps the split of the coarse attempts — centres at the corners' mean, projected, interface
  // edges halved — whose corners come out closer to 90°: carotid 9.53° against 9.61°, aorta.mha
  // 9.60° against 9.90°; the repair resolves its few crossings.)
  bool exact_split() const { return large_; }

  int32_t add_vertex(const Vector3d& p, const Vector3d& n, bool on_boundary, bool new_point) {
    out_.mesh.add_vertex(OpenMesh::Vec3d(p.x(), p.y(), p.z()));
    normal_.push_back(n);
    boundary_.push_back(on_boundary);
    new_point_.push_back(new_point);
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
    // The quads' corners and each vertex's quads as flat tables: the smoothing, untangling and
    // repair below read them millions of times (OpenMesh's circulators cost 2× as much).
    corners_.clear();
    for (auto f : m.faces()) {
      std::array<int32_t, 4> c{-1, -1, -1, -1};  // a triangle's fourth is −1
      size_t k = 0;
      for (auto v : m.fv_range(f)) c[k++] = v.idx();
      corners_.push_back(c);
    }
    faces_at_.assign(m.n_vertices() + 1, 0);
    for (const auto& c : corners_)
      for (const int32_t v : c)
        if (v >= 0) ++faces_at_[size_t(v) + 1];
    for (size_t i = 1; i < faces_at_.size(); ++i) faces_at_[i] += faces_at_[i - 1];
    vertex_faces_.resize(size_t(faces_at_.back()));
    {
      std::vector<int32_t> next(faces_at_.begin(), faces_at_.end() - 1);
      for (size_t f = 0; f < corners_.size(); ++f)
        for (const int32_t v : corners_[f])
          if (v >= 0) vertex_faces_[size_t(next[size_t(v)]++)] = int32_t(f);
    }
    if (exact_split())
      for (size_t f = 0; f < corners_.size(); ++f)
        out_.stats.split_min_scaled_jacobian =
            std::min(out_.stats.split_min_scaled_jacobian, min_jacobian(int32_t(f)));
    if (!exact_split())
      for (auto v : m.vertices())
        if (new_point_[size_t(v.idx())] && !boundary_[size_t(v.idx())])
          try_move(v, tree_.closest_point(to_eigen(m.point(v)), &normal_[size_t(v.idx())]));
    for (auto v : m.vertices()) rest_.push_back(to_eigen(m.point(v)));
    nearest_.assign(m.n_vertices(), -1);
    // On the patch's own triangles the quads are h/2: twice the steps for the same reach
    // (aorta.mha's 11.9k-triangle patch: 11.45° after 20 steps, 10.81° after 40).
    // On a large patch (the exact split) each step goes kOverRelaxation times as far, and its own
    // triangles get 1.5× the steps instead of 2× (AVM's nidus, 512k quads: 40 plain steps 10.05°,
    // 30 over-relaxed 9.78°, 20 over-relaxed 10.00°). The Jacobian floor of every move still holds.
    const double relaxation = exact_split() ? kOverRelaxation : 1.0;
    // (There the projection is a quarter of the smoothing's time; every 8th step instead of every
    // 4th: the same 9.78° on the nidus, Hausdorff 0.680 against 0.673 mm, 7.2 s against 8.4 s.)
    const int project_every = exact_split() ? 2 * kProjectEvery : kProjectEvery;
    // A large patch decimated (decimate_large) gets twice the steps: its quads are larger than
    // the patch's triangles, and its vertices have further to go (AVM's nidus at 1.6 h: 9.85° after
    // 20 steps, 9.59° after 40; at 2h 10.63°, 10.44°, 10.37° after 20, 40, 80; with flips up to
    // 10°).
    const bool decimated_large = decimate_ && int64_t(patch_.n_faces()) > options_.coarse_max_faces;
    const int steps = length_ > 0 ? options_.smoothing_iterations * (decimated_large ? 2 : 1)
                                  : options_.smoothing_iterations * (exact_split() ? 3 : 4) / 2;
    // Vertices in colour classes, no two of a class on one quad (greedy, index order): a class
    // moves in parallel, each vertex reading only other classes' positions, so a step is the
    // same as moving them one after the other in class order, whatever the thread count.
    const auto classes = colour_classes();
    for (int iteration = 0; iteration < steps; ++iteration) {
      // Steps in the tangent plane, projected onto the patch every kProjectEvery steps and at the
      // end (the projection is most of a step's cost; a tangential step of a fraction of h leaves
      // the surface by its square).
      const bool project = (iteration + 1) % project_every == 0 || iteration + 1 == steps;
      for (const auto& members : classes)
        tbb::parallel_for(tbb::blocked_range<size_t>(0, members.size(), 512),
                          [&](const tbb::blocked_range<size_t>& range) {
        for (size_t i = range.begin(); i != range.end(); ++i) {
        const PolyMesh::VertexHandle v(members[i]);
        Vector3d target = Vector3d::Zero();
        int n = 0;
        for (const int32_t f : faces_of(v)) {
          if (!is_quad(f)) continue;
          target += square_corner(f, v);
          ++n;
        }
        if (n == 0) continue;
        const Vector3d& normal = normal_[size_t(v.idx())];
        const Vector3d p = to_eigen(m.point(v));
        Vector3d step = relaxation * (target / double(n) - p);
        step -= step.dot(normal) * normal;
        try_move(v, project ? tree_.closest_point(p + step, &normal, nearest_[size_t(v.idx())])
                            : Vector3d(p + step));
        }
      });
    }
  }

  // The interior vertices in classes such that no quad has two corners of one class; each class
  // in index order.
  std::vector<std::vector<int32_t>> colour_classes() const {
    std::vector<int32_t> colour(boundary_.size(), -1);
    std::vector<std::vector<int32_t>> classes;
    std::vector<char> taken;
    for (size_t v = 0; v < boundary_.size(); ++v) {
      if (boundary_[v]) continue;
      taken.assign(classes.size() + 1, 0);
      for (const int32_t f : faces_of(PolyMesh::VertexHandle(int32_t(v))))
        for (const int32_t w : corners_[size_t(f)])
          if (w >= 0 && colour[size_t(w)] >= 0) taken[size_t(colour[size_t(w)])] = 1;
      const auto c = size_t(std::find(taken.begin(), taken.end(), 0) - taken.begin());
      if (c == classes.size()) classes.emplace_back();
      classes[c].push_back(int32_t(v));
      colour[v] = int32_t(c);
    }
    return classes;
  }

  // Vertices of quads still below kMinJacobian after smoothing (a projection across a crease, a
  // corner the split left concave) try, in rounds, the mean of their neighbours and the square
  // fits' corners, each projected or not and at full or half step, and keep the best.
  void untangle() {
    auto& m = out_.mesh;
    for (int round = 0; round < kUntangleRounds; ++round) {
      std::vector<PolyMesh::VertexHandle> movable;
      for (size_t f = 0; f < corners_.size(); ++f)
        if (min_jacobian(int32_t(f)) < kMinJacobian)
          for (const int32_t v : corners_[f])
            if (v >= 0 && !boundary_[size_t(v)]) movable.push_back(PolyMesh::VertexHandle(v));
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
        for (const int32_t f : faces_of(v)) {
          if (!is_quad(f)) continue;
          square += square_corner(f, v);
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
  // The obstacles as faces after the quads: a corner at a boundary vertex's exact position is
  // that vertex, the others are points of their own.
  void append_obstacles(PolygonSoup& soup) const {
    std::map<std::array<double, 3>, int32_t> border;
    for (size_t v = 0; v < boundary_.size(); ++v)
      if (boundary_[v]) {
        const Vector3d p = position(int32_t(v));
        border.emplace(std::array<double, 3>{p.x(), p.y(), p.z()}, int32_t(v));
      }
    for (const auto& t : *options_.obstacles) {
      std::vector<int32_t> face;
      for (const Vector3d& c : t) {
        const auto it = border.find({c.x(), c.y(), c.z()});
        if (it != border.end()) {
          face.push_back(it->second);
        } else {
          face.push_back(int32_t(soup.points.size()));
          soup.points.push_back(c);
        }
      }
      soup.faces.push_back(std::move(face));
    }
  }

  void resolve_crossings() {
    auto& m = out_.mesh;
    const double step = kCrossingStep * options_.target_edge_length;
    PolygonSoup soup = mesh::to_soup(m);  // its points follow the moves below
    const size_t quads = soup.faces.size();  // the obstacles come after them
    // Where the split is exact its boundary vertices are the interface's own, so the obstacles
    // (the surface around the patch) can be told apart from what merely touches it there: the
    // quads crossing them go back to the split like those crossing each other.
    if (exact_split() && options_.obstacles) append_obstacles(soup);
    std::vector<char> own(soup.faces.size(), 0);
    std::fill(own.begin(), own.begin() + long(quads), 1);
    auto pairs = soup.faces.size() == quads ? mesh::self_intersecting_pairs(soup)
                                                 : mesh::self_intersecting_pairs(soup, own);
    for (int round = 0;; ++round) {
      if (round > 0 || !pairs.empty())
        spdlog::debug("junctions: recombination at {:.3g} mm: {} crossing pairs after {} rounds "
                      "({} vertex steps)", length_, pairs.size(), round, crossing_moves_);
      if (pairs.empty()) return;
      if (round == kCrossingRounds) {
        crossed_ = true;
        return fail(std::to_string(pairs.size()) + " pairs of quads cross each other (vessels "
                    "closer than the quads' sagitta)");
      }
      std::vector<PolyMesh::VertexHandle> moving;
      for (const auto& [a, b] : pairs)
        for (const int32_t f : {a, b}) {
          if (size_t(f) >= quads) continue;  // an obstacle
          for (auto v : m.fv_range(PolyMesh::FaceHandle(f)))
            if (!boundary_[size_t(v.idx())]) moving.push_back(v);
        }
      // Where the split is exact (the patch's own triangles, or collapses of them: the split
      // quads then cover the crossing-free coarse triangles), from the second round on the
      // crossing quads and `round` rings around them go back to the split's positions outright.
      if (exact_split() && round > 0) {
        for (int ring = 0; ring < round; ++ring) {
          const size_t n = moving.size();
          for (size_t i = 0; i < n; ++i)
            for (const int32_t f : faces_of(moving[i]))
              for (const int32_t w : corners_[size_t(f)])
                if (w >= 0 && !boundary_[size_t(w)]) moving.emplace_back(w);
          std::sort(moving.begin(), moving.end());
          moving.erase(std::unique(moving.begin(), moving.end()), moving.end());
        }
        back_to_rest(moving);
        crossing_moves_ += int64_t(moving.size());
        pairs = crossings_after_moving(soup, pairs, moving);
        continue;
      }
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
      pairs = crossings_after_moving(soup, pairs, moving);
    }
  }

  // `moving` back to where the split put them outright, then also the corners of any quad that
  // now folds (a corner back and its neighbour not), until none does. `moving` ends sorted,
  // without repeats, holding every vertex moved.
  void back_to_rest(std::vector<PolyMesh::VertexHandle>& moving) {
    auto& m = out_.mesh;
    for (size_t done = 0; done < moving.size();) {
      const size_t n = moving.size();
      for (size_t i = done; i < n; ++i) {
        const Vector3d& r = rest_[size_t(moving[i].idx())];
        m.set_point(moving[i], {r.x(), r.y(), r.z()});
      }
      for (size_t i = done; i < n; ++i)
        for (const int32_t f : faces_of(moving[i]))
          if (!(min_jacobian(f) > 0))
            for (const int32_t w : corners_[size_t(f)])
              if (w >= 0 && !boundary_[size_t(w)] &&
                  to_eigen(m.point(PolyMesh::VertexHandle(w))) != rest_[size_t(w)])
                moving.emplace_back(w);
      done = n;
    }
    std::sort(moving.begin(), moving.end());
    moving.erase(std::unique(moving.begin(), moving.end()), moving.end());
  }

  // RecombineOptions::rest_near: the vertices whose split position lies that close to one of
  // the points go back to it (as resolve_crossings does with the quads that cross). Returns
  // whether any did.
  bool rest_near() {
    if (options_.rest_near.empty()) return false;
    const double r2 = options_.rest_radius * options_.rest_radius;
    std::vector<PolyMesh::VertexHandle> moving;
    for (size_t v = 0; v < rest_.size(); ++v) {
      if (boundary_[v]) continue;
      for (const Vector3d& p : options_.rest_near)
        if ((rest_[v] - p).squaredNorm() <= r2) {
          moving.emplace_back(int32_t(v));
          break;
        }
    }
    back_to_rest(moving);
    spdlog::debug("junctions: recombination at {:.3g} mm: {} vertices kept where the split put "
                  "them (within {:.3g} mm of {} points)", length_, moving.size(),
                  options_.rest_radius, options_.rest_near.size());
    return !moving.empty();
  }

  // The crossing pairs of quads after `moved` moved, given those before: the pairs of quads
  // that did not move stand; the moved quads (those around a moved vertex) are tested again
  // against every quad whose box meets one of theirs (the same exact test, on that part).
  // `soup`: the quads as mesh::to_soup gives them; its points are brought up to date here.
  std::vector<std::pair<int32_t, int32_t>> crossings_after_moving(
      PolygonSoup& soup, const std::vector<std::pair<int32_t, int32_t>>& before,
      const std::vector<PolyMesh::VertexHandle>& moved) const {
    std::vector<char> is_moved(soup.faces.size(), 0);  // the obstacles after the quads never move
    for (auto v : moved)
      for (const int32_t f : faces_of(v)) is_moved[size_t(f)] = 1;
    std::vector<std::pair<int32_t, int32_t>> pairs;
    for (const auto& [a, b] : before)
      if (!is_moved[size_t(a)] && !is_moved[size_t(b)]) pairs.emplace_back(a, b);
    for (size_t v = 0; v < out_.mesh.n_vertices(); ++v) soup.points[v] = position(int32_t(v));
    const auto again = mesh::self_intersecting_pairs(soup, is_moved);
    pairs.insert(pairs.end(), again.begin(), again.end());
    std::sort(pairs.begin(), pairs.end());
    return pairs;
  }

  // The corner at v of the square nearest (least squares) to quad f's corners q_k, in the quad's
  // plane through their centroid c. With R the quarter turn about the quad's normal n
  // (R x = n × x on the plane), the square's corners are c + Rᵏa and the best a is
  // ¼ Σ R⁻ᵏ(q_k − c)_⊥ = ¼ ((q₀ − q₂)_⊥ + n × (q₃ − q₁)): the centroid cancels.
  Vector3d square_corner(int32_t f, PolyMesh::VertexHandle v) const {
    const auto& corner = corners_[size_t(f)];
    const Vector3d q0 = position(corner[0]), q1 = position(corner[1]), q2 = position(corner[2]),
                   q3 = position(corner[3]);
    const Vector3d diagonal = q0 - q2, other = q3 - q1;
    const Vector3d n = (-diagonal).cross(other).normalized();
    const Vector3d a = 0.25 * (diagonal - diagonal.dot(n) * n + n.cross(other));
    const Vector3d c = 0.25 * (q0 + q1 + q2 + q3);
    if (corner[0] == v.idx()) return c + a;
    if (corner[1] == v.idx()) return c + n.cross(a);
    if (corner[2] == v.idx()) return c - a;
    return c - n.cross(a);
  }

  // The smallest corner scaled Jacobian of v's quads, against the coarse normals.
  double min_jacobian_around(PolyMesh::VertexHandle v) const {
    double worst = 1;
    for (const int32_t f : faces_of(v)) worst = std::min(worst, min_jacobian(f));
    return worst;
  }

  std::span<const int32_t> faces_of(PolyMesh::VertexHandle v) const {
    return {vertex_faces_.data() + faces_at_[size_t(v.idx())],
            vertex_faces_.data() + faces_at_[size_t(v.idx()) + 1]};
  }

  Vector3d position(int32_t v) const {
    const auto& p = out_.mesh.point(PolyMesh::VertexHandle(v));
    return {p[0], p[1], p[2]};
  }

  bool is_quad(int32_t f) const { return corners_[size_t(f)][3] >= 0; }

  // Quad f's corner data: edge k runs from corner k to k + 1, corner k's two edges are k and
  // k − 1 (reversed), and its cross product is e_{k−1} × e_k (next × prev); `own` is the quad's
  // unnormalised own (Newell) normal.
  struct QuadCorners {
    std::array<Vector3d, 4> cross;
    std::array<double, 4> length2;  // |e_k|²
    Vector3d own;
  };
  QuadCorners quad_corners(int32_t f) const {
    std::array<Vector3d, 4> p, e;
    for (size_t k = 0; k < 4; ++k) p[k] = position(corners_[size_t(f)][k]);
    QuadCorners q;
    q.own = (p[2] - p[0]).cross(p[3] - p[1]);
    for (size_t k = 0; k < 4; ++k) {
      e[k] = p[(k + 1) % 4] - p[k];
      q.length2[k] = e[k].squaredNorm();
    }
    for (size_t k = 0; k < 4; ++k) q.cross[k] = e[(k + 3) % 4].cross(e[k]);
    return q;
  }

  double min_jacobian(int32_t f) const {
    if (!is_quad(f)) return triangle_jacobian(f);
    const QuadCorners q = quad_corners(f);
    // Against the normal of the coarse quad or triangle the face was split from: a fine quad
    // folds if it turns over against its own coarse element (the coarse mesh's own creases,
    // sharp where CGAL's coarse triangles span a thin vessel, are not folds of the split).
    // And against the quad's own (Newell) normal, as the final mesh report tests it: a concave
    // corner.
    const Vector3d& n = fine_face_normal_[size_t(f)];
    const Vector3d own = q.own.normalized();
    std::array<double, 4> length;
    for (size_t k = 0; k < 4; ++k) length[k] = std::sqrt(q.length2[k]);
    double worst = 1;
    for (size_t i = 0; i < 4; ++i) {
      const double len = length[i] * length[(i + 3) % 4];
      const Vector3d& c = q.cross[i];
      worst = std::min(worst, len > 0 ? std::min(c.dot(n), c.dot(own)) / len : -1.0);
    }
    return worst;
  }

  // Whether every face of v has min_jacobian >= floor (> 0), decided without square roots or
  // divisions for the quads: corner k passes when c·n >= floor·|e_k||e_k−1| for the coarse normal
  // n and c·u >= floor·|e_k||e_k−1||u| for the quad's unnormalised own normal u, both compared
  // squared. The smoothing asks this for every move (most pass); only a move that fails here
  // computes the Jacobians themselves. (The two differ only where a corner lies within rounding
  // of the floor.)
  bool corners_at_least_around(PolyMesh::VertexHandle v, double floor) const {
    const double floor2 = floor * floor;
    for (const int32_t f : faces_of(v)) {
      if (!is_quad(f)) {
        if (!(triangle_jacobian(f) >= floor)) return false;
        continue;
      }
      const QuadCorners q = quad_corners(f);
      const Vector3d& n = fine_face_normal_[size_t(f)];
      const double u2 = q.own.squaredNorm();
      if (!(u2 > 0)) return false;
      for (size_t i = 0; i < 4; ++i) {
        const double len2 = q.length2[i] * q.length2[(i + 3) % 4];
        if (!(len2 > 0)) return false;
        const double cn = q.cross[i].dot(n), cu = q.cross[i].dot(q.own);
        if (!(cn >= 0 && cu >= 0 && cn * cn >= floor2 * len2 && cu * cu >= floor2 * len2 * u2))
          return false;
      }
    }
    return true;
  }

  // A triangle's (one per interface edge on the patch's own triangles): its corners' sines
  // against the coarse normal, scaled so an equilateral triangle scores 1 (as the scaled
  // Jacobian of triangles is usually normalised).
  double triangle_jacobian(int32_t f) const {
    const auto& c = corners_[size_t(f)];
    const std::array<Vector3d, 3> p{position(c[0]), position(c[1]), position(c[2])};
    const Vector3d& n = fine_face_normal_[size_t(f)];
    double worst = 1;
    for (size_t i = 0; i < 3; ++i) {
      const Vector3d next = p[(i + 1) % 3] - p[i], prev = p[(i + 2) % 3] - p[i];
      const double len = next.norm() * prev.norm();
      worst = std::min(worst, len > 0 ? next.cross(prev).dot(n) / len * 2 / std::sqrt(3.0) : -1.0);
    }
    return worst;
  }

  // Moves v to `to` unless that leaves one of its quads with a corner below `floor` (and worse
  // than before).
  void try_move(PolyMesh::VertexHandle v, const Vector3d& to, double floor = kMinJacobian) {
    auto& m = out_.mesh;
    const auto from = m.point(v);
    m.set_point(v, {to.x(), to.y(), to.z()});
    if (corners_at_least_around(v, floor)) return;  // most moves: no square root needed
    const double after = min_jacobian_around(v);
    if (after >= floor) return;
    m.set_point(v, from);
    if (after < min_jacobian_around(v)) return;  // worse than before
    m.set_point(v, {to.x(), to.y(), to.z()});
  }



  void check() {
    auto& m = out_.mesh;
    auto& s = out_.stats;
    for (auto f : m.faces()) {
      const double j = min_jacobian(f.idx());
      if (is_quad(f.idx())) {
        s.min_scaled_jacobian = std::min(s.min_scaled_jacobian, j);
        ++s.quads;
      }
      if (!(j > 0)) {
        ++s.inverted_faces;
        const auto p = m.point(*m.cfv_begin(f));
        spdlog::debug(
            "junctions: recombination at {:.3g} mm: face {} ({} corners, at {:.2f} {:.2f} "
            "{:.2f}) has a corner scaled Jacobian of {:.3f}",
            length_, f.idx(), m.valence(f), p[0], p[1], p[2], j);
      }
    }
    s.faces = int64_t(m.n_faces());
    s.vertices = int64_t(m.n_vertices());
    for (auto v : m.vertices())
      s.irregular_vertices += !m.is_boundary(v) && m.valence(v) != 4;
    // min_jacobian tests every corner against the quad's own normal too: concave quads are in
    // inverted_faces.
    fail(quad_patch_failure(m, out_.boundary, int64_t(loops_.size()), 0, s.inverted_faces, true));
    if (!out_.failure.empty()) return;
    s.hausdorff = hausdorff();
    // Coarse triangles 2h long cut off what is narrower than they are (a spike, a short stub):
    // such a result is not kept where a finer attempt follows (the last attempt, on the patch's
    // own triangles, keeps whatever it gets).
    if (length_ > 0 && s.hausdorff > options_.max_hausdorff * options_.target_edge_length) {
      too_far_ = true;
      fail(fmt::format("the quads are {:.3g} mm from the patch, over max_hausdorff = {:g}·h",
                       s.hausdorff, options_.max_hausdorff));
    }
  }

  // The two-sided distance between the quads and the patch, sampled at the vertices of each
  // against the other's triangles (the quads fan-triangulated from their first corner, as the
  // final mesh's report does): what the attempts are judged by, a spike cut off or a quad lifted
  // off the surface. Vertices only — 5× cheaper than mesh::distance's dense sampling on a
  // 500k-quad patch, and within its noise on the tests' patches.
  double hausdorff() const {
    std::vector<mesh::TriangleTree::Triangle> fan;
    fan.reserve(2 * corners_.size());
    for (const auto& c : corners_) {
      fan.push_back({position(c[0]), position(c[1]), position(c[2])});
      if (c[3] >= 0) fan.push_back({position(c[0]), position(c[2]), position(c[3])});
    }
    const mesh::TriangleTree quads(fan);
    const auto farthest = [](size_t n, auto&& distance) {
      return tbb::parallel_reduce(
          tbb::blocked_range<size_t>(0, n, 4096), 0.0,
          [&](const tbb::blocked_range<size_t>& r, double d) {
            for (size_t i = r.begin(); i != r.end(); ++i) d = std::max(d, distance(i));
            return d;
          },
          [](double a, double b) { return std::max(a, b); });
    };
    const double from_quads = farthest(boundary_.size(), [&](size_t v) {
      int32_t hint = nearest_.empty() ? -1 : nearest_[v];
      return std::sqrt(tree_.squared_distance(position(int32_t(v)), hint));
    });
    const double from_patch = farthest(patch_.n_vertices(), [&](size_t v) {
      return quads.distance(to_eigen(patch_.point(OpenMesh::VertexHandle(int32_t(v)))));
    });
    return std::max(from_quads, from_patch);
  }

  static constexpr double kMinJacobian = 0.2;      // a move may not bring a corner below this
  static constexpr int kProjectEvery = 4;          // smoothing steps per projection onto the patch
  static constexpr double kOverRelaxation = 1.8;  // the smoothing step on a large patch
  static constexpr int kUntangleRounds = 10;
  static constexpr int kCrossingRounds = 10;
  static constexpr double kMaxCoarseCrossings = 0.01;
  static constexpr double kMinRepairJacobian = 0.05;  // the repair floor on the own triangles
  static constexpr double kCrossingStep = 0.05;
  static constexpr int kAugmentDepth = 8;          // pairs an alternating path may shift
  static constexpr double kSplitFloor = 0.05;      // exact_split_convex
  static constexpr int kRegularDepth = 5;  // pairs an exchange may re-pair (regularise_pairs)
  static constexpr int kRegularRounds = 10;
  static constexpr double kUnpairedCost = 2;  // its centre's valence 3 and its 3 poorer quads
  static constexpr double kDeviationCost = 0.5;
  static constexpr double kShortest = 0.8, kLongest = 4.0 / 3;  // × length_ (decimate)
  static constexpr double kMaxTurn = 30 * std::numbers::pi / 180;  // a collapse's (decimate)
  static constexpr double kFlatFold = 170 * std::numbers::pi / 180;  // normals this far apart
  static constexpr double kFlatArea = 1e-8;  // 2·area / longest edge² of a flat triangle
  static constexpr int kFoldRounds = 10;
  static constexpr int kRelaxRounds = 3;  // of decimate()'s checked relaxation
  static constexpr double kRelaxReach = 0.25;  // × h: how far a relaxed star may leave its vertex
  static constexpr int kFlipRounds = 5;   // of decimate()'s valence flips
  // decimate()'s flips only where the two triangles' normals are closer than 30°.
  static const inline double kFlipFlat = std::cos(30 * std::numbers::pi / 180);

  const TriMesh& patch_;
  const std::vector<std::vector<int32_t>>& loops_;
  const RecombineOptions& options_;
  const mesh::TriangleTree& tree_;
  const double length_;
  const bool large_;     // over coarse_max_faces: the split is exact (exact_split())
  const bool decimate_;  // coarsen by collapses alone (decimate()), not CGAL's remeshing
  const bool bounded_;   // decimate() keeps the removed points within decimate_reach·h
  bool too_far_ = false;                       // check() failed on max_hausdorff alone
  bool crossed_ = false;                       // the coarse triangles or the quads crossed
  std::vector<Polyline> polylines_;            // per interface
  Coarse coarse_;
  std::vector<Vector3d> face_normal_;          // per coarse face, area-weighted
  std::vector<double> arc_;                    // per coarse vertex: arc length on its interface
  std::vector<int32_t> loop_of_;               // per coarse vertex: its interface, −1 inside
  std::vector<std::vector<Halfedge>> coarse_loops_;  // per interface: coarse border halfedges
  std::vector<char> admissible_;               // per coarse edge: its two triangles may pair
  std::vector<int32_t> mate_;                  // per coarse face: the edge it is paired across
  std::vector<int32_t> valence_;               // per coarse vertex: edges left after the pairs
  std::vector<double> pair_deviation_;         // per coarse edge: its pair's quad_deviation
  std::vector<char> interior_;                 // per coarse vertex: on no interface
  std::vector<int32_t> diagonal_ends_;         // per coarse vertex: pairs' diagonals at it
  std::vector<uint32_t> removed_, added_;      // the exchange being built (pair edges)
  std::vector<uint32_t> best_removed_, best_added_;
  double best_gain_ = 0;
  std::vector<std::pair<uint32_t, int32_t>> changed_;  // per exchange: diagonal ends by vertex
  std::vector<int64_t> stamp_;                 // per coarse face: the search that last saw it
  int64_t search_ = 0;
  std::vector<char> diagonal_;                 // per coarse edge: inside a pair's quad
  std::vector<std::vector<Halfedge>> elements_;  // coarse quads and triangles, corners ccw
  std::vector<Vector3d> normal_;  // per output vertex: the coarse normal there (unit)
  std::vector<Vector3d> fine_face_normal_;  // per output face: its coarse element's (unit)
  std::vector<char> boundary_;    // per output vertex: on an interface
  std::vector<char> new_point_;   // per output vertex: a midpoint or centre of the split
  int64_t crossing_moves_ = 0;    // vertex steps resolve_crossings made
  std::vector<Vector3d> rest_;    // per output vertex: its position before smoothing
  std::vector<int32_t> nearest_;  // per output vertex: its last projection's triangle (a hint)
  std::vector<std::array<int32_t, 4>> corners_;  // per output quad, from smooth() on
  std::vector<int32_t> faces_at_, vertex_faces_;  // per output vertex: its quads (CSR)
  JunctionMesh out_;
};

}  // namespace

namespace detail {

double rim_triangle_split_jacobian(const Vector3d& b, const Vector3d& b_next, const Vector3d& y,
                                   const Vector3d& c, const Vector3d& n) {
  const Vector3d m = 0.5 * (b_next + y), m_prev = 0.5 * (y + b);
  // The quad at y, and the better of the two ways of splitting the interface stretch, as split()
  // chooses between them.
  const double at_y = corner_jacobian({y, m_prev, c, m}, n);
  const double stretch =
      std::max(corner_jacobian({b, b_next, c, m_prev}, n), corner_jacobian({b_next, m, c, b}, n));
  return std::min(at_y, stretch);
}

Vector3d rim_triangle_centre(const Vector3d& b, const Vector3d& b_next, const Vector3d& y,
                             const Vector3d& n) {
  Vector3d best = (b + b_next + y) / 3;
  double best_worst = -std::numeric_limits<double>::infinity();
  constexpr int kSteps = 10;  // barycentric weights in tenths, each at least one tenth
  for (int i = 1; i < kSteps; ++i)
    for (int j = 1; i + j < kSteps; ++j) {
      const double wb = double(i) / kSteps, wb_next = double(j) / kSteps;
      const Vector3d c = wb * b + wb_next * b_next + (1 - wb - wb_next) * y;
      if (const double worst = rim_triangle_split_jacobian(b, b_next, y, c, n);
          worst > best_worst) {
        best_worst = worst;
        best = c;
      }
    }
  return best;
}

std::vector<std::pair<double, bool>> recombine_attempts(int64_t faces, double shortest_loop,
                                                        const RecombineOptions& options) {
  const double h = options.target_edge_length;
  // A thin vessel's interface gets at least kMinCoarseEdges coarse edges (2× as many quads).
  constexpr double kMinCoarseEdges = 6;
  const double first =
      std::max(h, std::min(options.coarse_scale * h, shortest_loop / kMinCoarseEdges));
  // Coarse triangles at `first`, then (where walls closer than a coarse edge made the coarse
  // triangles cross or the split quads fold) at ¾ of it if that is still over kMinSecond·h, then
  // the patch's own triangles coarsened by collapses to two lengths in the same way (no
  // remeshing, so no new triangle reaches across a gap; quads of about h, corners further off
  // 90°), else the patch's own triangles as the coarse ones (0: they do not cross each other, and
  // their quads come out h/2). On aorta.mha a 25k-triangle patch of touching vessels crossed
  // itself at both coarse lengths; its collapses to 1.63 mm gave 27,167 faces in all and a
  // Hausdorff distance of 1.06 mm, against 58,921 faces and 1.18 mm on its own triangles (since
  // session 15, bounded collapses to 2.17 mm: 18,366 faces, 0.954 mm).
  constexpr double kMinSecond = 1.2;
  const bool coarse = faces <= options.coarse_max_faces;
  const bool collapse_first = coarse ? options.collapse_fallback : options.decimate_large;
  // A decimation keeps every interface vertex, so a thin vessel's interface needs no
  // kMinCoarseEdges there: AVM's nidus (an interface loop of 5.3 mm) was decimated at 1.26 h
  // instead of 1.6 h, 246k quads instead of ~143k. A smaller patch's collapse fallback keeps the
  // coarse length where that is longer (2h), else goes to decimate_scale·h: carotid's main patch
  // (a 7.9 mm loop) at 1.32 h gave 4,002 quads, at 1.6 h 2,544; whole carotid 4,416 → 2,968
  // faces, AVM 245,388 → 240,550.
  const double decimated_first = std::max(coarse ? first : 0.0, options.decimate_scale * h);
  std::vector<std::pair<double, bool>> attempts;
  const auto add = [&](double length, double from, bool collapses) {
    if (length < from && length < kMinSecond * h) return;  // ¾ of it, below kMinSecond·h
    attempts.emplace_back(length, collapses);
  };
  if (coarse) {
    add(first, first, false);
    add(0.75 * first, first, false);
  }
  if (collapse_first) {
    add(decimated_first, decimated_first, true);
    add(0.75 * decimated_first, decimated_first, true);
  }
  attempts.emplace_back(0.0, !coarse);
  return attempts;
}

}  // namespace detail

JunctionMesh recombine_junction(const TriMesh& patch,
                                const std::vector<std::vector<int32_t>>& loops,
                                const RecombineOptions& options) {
  const auto t0 = std::chrono::steady_clock::now();
  check_options(options);
  check_patch(patch, loops);
  const double h = options.target_edge_length;
  double shortest = std::numeric_limits<double>::infinity();
  for (const auto& loop : loops) {
    double length = 0;
    for (size_t j = 0; j < loop.size(); ++j)
      length += (patch.point(OpenMesh::VertexHandle(loop[j])) -
                 patch.point(OpenMesh::VertexHandle(loop[(j + 1) % loop.size()])))
                    .norm();
    shortest = std::min(shortest, length);
  }
  const mesh::TriangleTree tree(mesh::to_soup(patch));
  JunctionMesh result;
  std::string failures;
  int attempt = 0;
  // A decimation whose quads came out too far from the patch (it ate a spike or a stub) is tried
  // again at the same length with its collapses bounded (decimate_reach): only then, since the
  // bound costs quads and corners where nothing was eaten (AVM with every decimation bounded:
  // 251,756 faces at 9.54° and 0.995 mm against 245,388 at 9.40° and 0.881 mm).
  // Coarse triangles that crossed each other (walls closer than a coarse edge: vessels against
  // each other) are not remeshed again at ¾ of the length, since the walls are closer than that
  // too; the decimation, which crosses nothing, goes next. (aorta.mha with close_notches=on: its
  // 28k-triangle patch crossed at 2h and passed at 1.5 h with 23,882 quads, 1.254 mm from the
  // patch; decimated at 2h instead, the whole mesh has 17,530 faces at 0.954 mm, against 26,097.)
  bool remeshing_crossed = false;
  for (const auto& [length, collapses] :
       detail::recombine_attempts(int64_t(patch.n_faces()), shortest, options)) {
    const bool decimated = collapses && length > 0;
    if (!collapses && length > 0 && remeshing_crossed) continue;
    bool too_far = false;
    for (const bool bounded : {false, true}) {
      if (bounded && !(decimated && too_far)) break;
      ++attempt;
      Recombiner recombiner(patch, loops, options, tree, length, collapses, bounded);
      result = recombiner.run();
      too_far = recombiner.too_far();
      remeshing_crossed = remeshing_crossed || (!collapses && length > 0 && recombiner.crossed());
      result.stats.attempts = attempt;
      result.stats.edge_length = (length > 0 ? length : h) / 2;
      result.stats.mesher = "recombined";
      result.stats.collapses = decimated;
      if (result.failure.empty()) break;
      spdlog::debug("junctions: recombination of a {}-face patch at coarse length {:.3g} mm{}: {}",
                    patch.n_faces(), length, bounded ? ", collapses bounded" : "", result.failure);
      failures += (failures.empty() ? "" : "; ") +
                  (length > 0 ? fmt::format("at coarse length {:.3g} mm{}: {}", length,
                                            bounded ? " (collapses bounded)" : "", result.failure)
                              : "on the patch's own triangles: " + result.failure);
      result.failure = failures;
    }
    if (result.failure.empty()) break;
  }
  result.stats.seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return result;
}

}  // namespace angiomesh::junctions
