#include "angiomesh/junctions/quad_extraction.h"

#include "angiomesh/junctions/patch_internal.h"
#include "angiomesh/util/error.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <map>
#include <tuple>

namespace angiomesh::junctions {
namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;

double cross2(const Vector2d& a, const Vector2d& b) { return a.x() * b.y() - a.y() * b.x(); }

// The grid direction a ∈ {0, 1, 2, 3}: +u, +v, −u, −v (a quarter turn adds 1).
Vector2d axis(int32_t a) {
  static constexpr std::array<std::array<double, 2>, 4> kAxes{{{1, 0}, {0, 1}, {-1, 0}, {0, -1}}};
  const auto& d = kAxes[size_t(((a % 4) + 4) % 4)];
  return {d[0], d[1]};
}

Vector2d quarter_turns(Vector2d x, int32_t r) {
  for (int32_t k = 0; k < ((r % 4) + 4) % 4; ++k) x = Vector2d(-x.y(), x.x());
  return x;
}

// A chart change x ↦ R^r x + t between the uv charts of two adjacent triangles.
struct Chart {
  int32_t r = 0;
  Vector2d t = Vector2d::Zero();
  Vector2d apply(const Vector2d& x) const { return quarter_turns(x, r) + t; }
  int32_t turn(int32_t a) const { return (a + r) % 4; }
  Chart inverse() const {
    Chart c;
    c.r = (4 - r) % 4;
    c.t = -quarter_turns(t, c.r);
    return c;
  }
  Chart then(const Chart& next) const {  // next ∘ this
    Chart c;
    c.r = (r + next.r) % 4;
    c.t = next.apply(t);
    return c;
  }
};

struct Tri {
  std::array<int32_t, 3> v{};   // patch vertices in corner order
  std::array<int32_t, 3> he{};  // he[k]: the halfedge v[k] → v[k+1] of this face
  std::array<int32_t, 3> nb{};  // the face across he[k]; −1 on the boundary
  std::array<Chart, 3> to_nb;   // this face's chart → nb[k]'s chart
  std::array<Vector2d, 3> uv;
  double area2 = 0;  // twice the signed uv area
};

enum class Kind { kVertex, kEdge, kFace };

struct Location {
  Kind kind = Kind::kFace;
  int32_t k = -1;      // corner (vertex) or edge index (edge) in the face
  double lambda = 0;   // edge: parameter from uv[k] to uv[k+1]
};

struct Slot {
  int32_t face = 0, axis = 0;
  bool operator==(const Slot&) const = default;
};

struct GridPoint {
  Kind kind = Kind::kFace;
  int32_t id = 0;     // patch vertex, edge or face
  int32_t face = 0;   // the face whose chart `uv` is in (edge: its registration face)
  int32_t k = -1;     // edge index (edge) or corner (vertex) in `face`
  double lambda = 0;  // edge: parameter along he[k] of `face`
  Vector2d uv = Vector2d::Zero();
  bool boundary = false;
  std::vector<Slot> slots;  // outgoing grid directions, counter-clockwise; on the boundary from
                            // the direction with the patch on its left to the other one
};

struct HalfEdge {
  int32_t to = -1, slot = -1;  // the end point and the reverse direction's slot there
};

struct Failure {
  std::string what;
};

class Extractor {
 public:
  Extractor(const TriMesh& mesh, const CutGraph& cut, const Parametrisation& param,
            const QuadExtractionOptions& options)
      : mesh_(mesh), cut_(cut), param_(param), tol_(options.tolerance),
        max_steps_(options.max_trace_steps) {}

  QuadExtraction run() {
    check_input();
    build_triangles();
    try {
      find_grid_points();   // integer points per face / edge / vertex, deduplicated
      outgoing_slots();     // the ±u, ±v directions at each point, counter-clockwise
      trace_iso_lines();    // one half-edge per direction, to the next integer point
      check_reverses();     // every half-edge's reverse traces back to it
      walk_faces();         // next = clockwise after the reverse
      removed_.assign(points_.size(), 0);
      dissolve_valence_one();  // an index-3/4 singularity: its dangling edge goes
      dissolve_valence_two();  // an index-1/2 singularity: its two quads become one
      build_mesh();
    } catch (const Failure& f) {
      out_.failure = "quad extraction: " + f.what;
    }
    return std::move(out_);
  }

 private:
  void check_input() {
    if (!(tol_ > 0) || !std::isfinite(tol_) || tol_ > 0.1)
      throw InvalidInput("junctions", "quad extraction: tolerance " + std::to_string(tol_) +
                                          " is outside (0, 0.1]");
    if (max_steps_ <= 0)
      throw InvalidInput("junctions", "quad extraction: max_trace_steps must be > 0");
    const size_t nf = mesh_.n_faces();
    if (nf == 0 || cut_.corner_wedge.size() != 3 * nf || param_.corner_uv.size() != 3 * nf ||
        cut_.cut.size() != mesh_.n_edges() || cut_.rotation.size() != mesh_.n_edges())
      throw InvalidInput("junctions", "quad extraction: the cut graph or parametrisation was not "
                                      "computed on this patch");
  }

  void build_triangles() {
    tris_.resize(mesh_.n_faces());
    for (auto f : mesh_.faces()) {
      Tri& t = tris_[size_t(f.idx())];
      int k = 0;
      for (auto v : mesh_.fv_range(f)) {
        if (k == 3)
          throw InvalidInput("junctions", "quad extraction: face " + std::to_string(f.idx()) +
                                              " is not a triangle");
        t.v[size_t(k)] = v.idx();
        t.uv[size_t(k)] = param_.corner_uv[size_t(3 * f.idx() + k)];
        ++k;
      }
      for (auto h : mesh_.fh_range(f))
        for (size_t j = 0; j < 3; ++j)
          if (mesh_.from_vertex_handle(h).idx() == t.v[j]) {
            t.he[j] = h.idx();
            const auto g = mesh_.face_handle(mesh_.opposite_halfedge_handle(h));
            t.nb[j] = g.is_valid() ? g.idx() : -1;
          }
      t.area2 = cross2(t.uv[1] - t.uv[0], t.uv[2] - t.uv[0]);
    }
    std::map<int32_t, const Transition*> transition;
    for (const auto& tr : param_.transitions) transition[tr.edge] = &tr;
    for (auto f : mesh_.faces()) {
      Tri& t = tris_[size_t(f.idx())];
      for (size_t j = 0; j < 3; ++j) {
        if (t.nb[j] < 0) continue;
        const int32_t e = t.he[j] / 2;
        const auto it = transition.find(e);
        if (it == transition.end()) continue;  // uncut: both faces share the wedges
        // (u, v)|f0 = R^r (u, v)|f1 + t, f0 the face of halfedge 0 of e.
        Chart f1_to_f0;
        f1_to_f0.r = it->second->rotation;
        f1_to_f0.t = it->second->translation;
        for (int c = 0; c < 2; ++c)  // integers up to round-off after greedy rounding
          if (std::abs(f1_to_f0.t[c] - std::round(f1_to_f0.t[c])) < 1e-6)
            f1_to_f0.t[c] = std::round(f1_to_f0.t[c]);
        t.to_nb[j] = (t.he[j] % 2 == 0) ? f1_to_f0.inverse() : f1_to_f0;
      }
    }
    for (auto v : mesh_.vertices()) fans_.push_back(fan(v.idx()));
  }

  int32_t corner_of(int32_t f, int32_t v) const {
    for (int32_t k = 0; k < 3; ++k)
      if (tris_[size_t(f)].v[size_t(k)] == v) return k;
    throw Failure{"vertex " + std::to_string(v) + " is not a corner of face " + std::to_string(f)};
  }
  int32_t edge_index(int32_t f, int32_t e) const {
    for (int32_t k = 0; k < 3; ++k)
      if (tris_[size_t(f)].he[size_t(k)] / 2 == e) return k;
    throw Failure{"edge " + std::to_string(e) + " is not a side of face " + std::to_string(f)};
  }

  // The faces around v counter-clockwise (seen from outside); on the boundary from the face whose
  // edge v → v[k+1] is a boundary edge.
  std::vector<int32_t> fan(int32_t v) const {
    const auto vh = OpenMesh::VertexHandle(v);
    std::vector<int32_t> faces;
    int32_t start = -1;
    for (auto f : mesh_.vf_range(vh)) {
      if (start < 0) start = f.idx();
      const Tri& t = tris_[size_t(f.idx())];
      for (size_t k = 0; k < 3; ++k)
        if (t.v[k] == v && t.nb[k] < 0) start = f.idx();
    }
    if (start < 0) return faces;
    for (int32_t f = start;;) {
      faces.push_back(f);
      const int32_t k = corner_of(f, v);
      f = tris_[size_t(f)].nb[size_t((k + 2) % 3)];
      if (f < 0 || f == start || faces.size() > 1000) break;
    }
    return faces;
  }

  // ---- geometry in one triangle's chart ----

  // Signed distance of x from edge k's line, positive inside (for a positively oriented face).
  double edge_distance(const Tri& t, int32_t k, const Vector2d& x) const {
    const Vector2d a = t.uv[size_t(k)], e = t.uv[size_t((k + 1) % 3)] - a;
    const double len = e.norm();
    if (len <= tol_) return (x - a).norm();
    const double s = t.area2 >= 0 ? 1.0 : -1.0;
    return s * cross2(e, x - a) / len;
  }

  bool inside(const Tri& t, const Vector2d& x) const {
    for (int32_t k = 0; k < 3; ++k)
      if (edge_distance(t, k, x) < -tol_) return false;
    return true;
  }

  Location classify(const Tri& t, const Vector2d& x) const {
    for (int32_t k = 0; k < 3; ++k)
      if ((x - t.uv[size_t(k)]).norm() <= tol_) return {Kind::kVertex, k, 0};
    for (int32_t k = 0; k < 3; ++k) {
      const Vector2d a = t.uv[size_t(k)], e = t.uv[size_t((k + 1) % 3)] - a;
      if (std::abs(edge_distance(t, k, x)) > tol_ || e.squaredNorm() == 0) continue;
      const double lambda = (x - a).dot(e) / e.squaredNorm();
      if (lambda > -1e-9 && lambda < 1 + 1e-9) return {Kind::kEdge, k, lambda};
    }
    return {Kind::kFace, -1, 0};
  }

  // Whether direction d leaves corner k of t into its sector [uv[k+1] − uv[k], uv[k+2] − uv[k])
  // (closed at the end when `closed`, for the last face of a boundary vertex's fan).
  bool in_sector(const Tri& t, int32_t k, const Vector2d& d, bool closed) const {
    if (t.area2 <= 0) return false;
    const Vector2d c = t.uv[size_t(k)];
    const Vector2d A = (t.uv[size_t((k + 1) % 3)] - c).normalized();
    const Vector2d B = (t.uv[size_t((k + 2) % 3)] - c).normalized();
    const double ca = cross2(A, d), cb = cross2(d, B);
    if (std::abs(ca) <= tol_) return A.dot(d) > 0;
    if (ca < 0) return false;
    if (std::abs(cb) <= tol_) return closed && B.dot(d) > 0;
    return cb > 0;
  }

  // Whether face j of a boundary vertex's fan is its last face with a sector: the last face, or
  // one followed only by degenerate faces (zero uv area). A triangle with two boundary edges on
  // one interface has all three corners on the interface's iso-line, so its sector is empty; the
  // direction along that iso-line must then close the sector of the face before it, else a trace
  // along the interface finds no face to continue in.
  bool closes_fan(const std::vector<int32_t>& fan, size_t j) const {
    for (size_t i = j + 1; i < fan.size(); ++i)
      if (!degenerate(tris_[size_t(fan[i])])) return false;
    return true;
  }
  bool degenerate(const Tri& t) const {  // height ≤ tolerance over its longest side
    const double longest = std::max({(t.uv[1] - t.uv[0]).norm(), (t.uv[2] - t.uv[1]).norm(),
                                     (t.uv[0] - t.uv[2]).norm()});
    return std::abs(t.area2) <= tol_ * longest;
  }

  double angle_from(const Vector2d& from, const Vector2d& d) const {
    const double c = cross2(from, d), s = from.dot(d);
    if (std::abs(c) <= tol_) return s > 0 ? 0 : std::acos(-1.0);
    return std::atan2(c, s);
  }

  // ---- step 1: the integer points ----

  int32_t lookup(int32_t f, const Vector2d& x, bool add) {
    const Tri& t = tris_[size_t(f)];
    const Location loc = classify(t, x);
    if (loc.kind == Kind::kVertex) {
      const int32_t v = t.v[size_t(loc.k)];
      if (vertex_point_[size_t(v)] < 0 && add) {
        GridPoint p;
        p.kind = Kind::kVertex;
        p.id = v;
        p.face = f;
        p.k = loc.k;
        p.uv = t.uv[size_t(loc.k)];
        p.boundary = mesh_.is_boundary(OpenMesh::VertexHandle(v));
        vertex_point_[size_t(v)] = push(std::move(p));
      }
      return vertex_point_[size_t(v)];
    }
    if (loc.kind == Kind::kEdge) {
      const int32_t he = t.he[size_t(loc.k)], e = he / 2;
      const double lambda_e = he % 2 == 0 ? loc.lambda : 1 - loc.lambda;
      for (const auto& [lambda, id] : edge_points_[size_t(e)])
        if (std::abs(lambda - lambda_e) < 1e-6) return id;
      if (!add) return -1;
      // Registered in the face of halfedge 0 when it has one, so both sides agree.
      GridPoint p;
      p.kind = Kind::kEdge;
      p.id = e;
      p.boundary = t.nb[size_t(loc.k)] < 0;
      if (he % 2 == 1 && !p.boundary) {
        const int32_t g = t.nb[size_t(loc.k)];
        p.face = g;
        p.k = edge_index(g, e);
        p.lambda = 1 - loc.lambda;
        p.uv = t.to_nb[size_t(loc.k)].apply(x);
      } else {
        p.face = f;
        p.k = loc.k;
        p.lambda = loc.lambda;
        p.uv = x;
      }
      const int32_t id = push(std::move(p));
      edge_points_[size_t(e)].emplace_back(lambda_e, id);
      return id;
    }
    const auto key = std::make_tuple(f, std::llround(x.x()), std::llround(x.y()));
    const auto it = face_points_.find(key);
    if (it != face_points_.end()) return it->second;
    if (!add) return -1;
    GridPoint p;
    p.kind = Kind::kFace;
    p.id = f;
    p.face = f;
    p.uv = Vector2d(double(std::get<1>(key)), double(std::get<2>(key)));
    const int32_t id = push(std::move(p));
    face_points_[key] = id;
    return id;
  }

  int32_t push(GridPoint p) {
    points_.push_back(std::move(p));
    return int32_t(points_.size() - 1);
  }

  void find_grid_points() {
    vertex_point_.assign(mesh_.n_vertices(), -1);
    edge_points_.assign(mesh_.n_edges(), {});
    for (size_t f = 0; f < tris_.size(); ++f) {
      const Tri& t = tris_[f];
      if (t.area2 <= 0) continue;  // a fold: its points are found from the unfolded neighbours
      Vector2d lo = t.uv[0].cwiseMin(t.uv[1]).cwiseMin(t.uv[2]);
      Vector2d hi = t.uv[0].cwiseMax(t.uv[1]).cwiseMax(t.uv[2]);
      for (double i = std::ceil(lo.x() - tol_); i <= std::floor(hi.x() + tol_); ++i)
        for (double j = std::ceil(lo.y() - tol_); j <= std::floor(hi.y() + tol_); ++j) {
          const Vector2d x(i, j);
          if (inside(t, x)) lookup(int32_t(f), x, true);
        }
    }
    if (points_.empty()) throw Failure{"the parametrisation has no integer point"};
  }

  // ---- step 2: directions and traces ----

  void outgoing_slots() {
    for (auto& p : points_) {
      if (p.kind == Kind::kFace) {
        for (int32_t a = 0; a < 4; ++a) p.slots.push_back({p.face, a});
      } else if (p.kind == Kind::kEdge) {
        const Tri& t = tris_[size_t(p.face)];
        const Vector2d E = (t.uv[size_t((p.k + 1) % 3)] - t.uv[size_t(p.k)]).normalized();
        add_half_plane(p, p.face, E, true);
        const int32_t g = t.nb[size_t(p.k)];
        if (g >= 0) {
          const Chart& C = t.to_nb[size_t(p.k)];
          add_half_plane(p, g, quarter_turns(-E, C.r), false);
        }
      } else {
        const auto& fan = fans_[size_t(p.id)];
        for (size_t j = 0; j < fan.size(); ++j) {
          const Tri& t = tris_[size_t(fan[j])];
          const int32_t k = corner_of(fan[j], p.id);
          const bool closed = p.boundary && closes_fan(fan, j);
          const Vector2d A = (t.uv[size_t((k + 1) % 3)] - t.uv[size_t(k)]).normalized();
          std::vector<std::pair<double, int32_t>> dirs;
          for (int32_t a = 0; a < 4; ++a)
            if (in_sector(t, k, axis(a), closed)) dirs.emplace_back(angle_from(A, axis(a)), a);
          std::sort(dirs.begin(), dirs.end());
          for (const auto& [angle, a] : dirs) p.slots.push_back({fan[j], a});
        }
      }
    }
  }

  // The directions into the half-plane left of E in `face`'s chart, by angle from E; with
  // `along`, those along ±E too (they belong to the registration face).
  void add_half_plane(GridPoint& p, int32_t face, const Vector2d& E, bool along) const {
    std::vector<std::pair<double, int32_t>> dirs;
    for (int32_t a = 0; a < 4; ++a) {
      const double c = cross2(E, axis(a));
      if (c > tol_ || (along && std::abs(c) <= tol_)) dirs.emplace_back(angle_from(E, axis(a)), a);
    }
    std::sort(dirs.begin(), dirs.end());
    for (const auto& [angle, a] : dirs) p.slots.push_back({face, a});
  }

  // The slot of point p for direction `a` given in face g's chart; −1 when p has none.
  int32_t slot_of(const GridPoint& p, int32_t g, int32_t a) const {
    Slot s{g, a};
    if (p.kind == Kind::kEdge) {
      const Tri& t = tris_[size_t(p.face)];
      if (g != p.face) {
        const int32_t kg = edge_index(g, p.id);
        a = tris_[size_t(g)].to_nb[size_t(kg)].turn(a);
      }
      const Vector2d E = (t.uv[size_t((p.k + 1) % 3)] - t.uv[size_t(p.k)]).normalized();
      const double c = cross2(E, axis(a));
      if (c > tol_ || std::abs(c) <= tol_ || t.nb[size_t(p.k)] < 0)
        s = {p.face, a};
      else
        s = {t.nb[size_t(p.k)], t.to_nb[size_t(p.k)].turn(a)};
    } else if (p.kind == Kind::kVertex) {
      int32_t face = -1;
      Chart acc;
      if (!find_sector(p.id, g, a, face, acc)) return -1;
      s = {face, acc.turn(a)};
    }
    const auto it = std::find(p.slots.begin(), p.slots.end(), s);
    return it == p.slots.end() ? -1 : int32_t(it - p.slots.begin());
  }

  Vector2d uv_in(const GridPoint& p, int32_t g) const {
    if (g == p.face) return p.uv;
    if (p.kind == Kind::kVertex) return tris_[size_t(g)].uv[size_t(corner_of(g, p.id))];
    if (p.kind == Kind::kEdge) return tris_[size_t(p.face)].to_nb[size_t(p.k)].apply(p.uv);
    throw Failure{"a face point seen from another face"};
  }

  std::string where(const GridPoint& p) const {
    const char* kind = p.kind == Kind::kVertex ? "vertex" : p.kind == Kind::kEdge ? "edge" : "face";
    return std::string("the integer point (") + std::to_string(std::lround(p.uv.x())) + ", " +
           std::to_string(std::lround(p.uv.y())) + ") on patch " + kind + " " +
           std::to_string(p.id);
  }

  // Follows direction `slot` of point `from` to the next integer point.
  HalfEdge trace(int32_t from, int32_t slot_index) {
    const GridPoint& p = points_[size_t(from)];
    const Slot s = p.slots[size_t(slot_index)];
    int32_t g = s.face, a = s.axis;
    Vector2d x = uv_in(p, g);
    Vector2d target = x + axis(a);
    for (int64_t step = 0; step < max_steps_; ++step) {
      const Tri& t = tris_[size_t(g)];
      if (inside(t, target)) return arrive(from, g, target, a);
      const Vector2d d = axis(a);
      std::array<double, 3> o{};
      double best_s = tol_;
      int32_t best_vertex = -1, best_edge = -1;
      Vector2d best_y = x;
      for (size_t k = 0; k < 3; ++k) {
        const Vector2d r = t.uv[k] - x;
        o[k] = cross2(d, r);
        if (std::abs(o[k]) <= tol_ && d.dot(r) > best_s) {
          best_s = d.dot(r);
          best_vertex = int32_t(k);
        }
      }
      for (size_t k = 0; k < 3; ++k) {
        const double o0 = o[k], o1 = o[(k + 1) % 3];
        if (!((o0 > tol_ && o1 < -tol_) || (o0 < -tol_ && o1 > tol_))) continue;
        const double lambda = o0 / (o0 - o1);
        const Vector2d y = t.uv[k] + lambda * (t.uv[(k + 1) % 3] - t.uv[k]);
        if (d.dot(y - x) > best_s) {
          best_s = d.dot(y - x);
          best_vertex = -1;
          best_edge = int32_t(k);
          best_y = y;
        }
      }
      if (best_edge >= 0) {
        const int32_t n = t.nb[size_t(best_edge)];
        if (n < 0) throw Failure{"the iso-line from " + where(p) + " leaves the patch (uv fold)"};
        const Chart& C = t.to_nb[size_t(best_edge)];
        x = C.apply(best_y);
        target = C.apply(target);
        a = C.turn(a);
        g = n;
      } else if (best_vertex >= 0) {
        pass_vertex(p, t.v[size_t(best_vertex)], g, x, target, a);
      } else {
        throw Failure{"the iso-line from " + where(p) + " is stuck in face " + std::to_string(g)};
      }
    }
    throw Failure{"the iso-line from " + where(p) + " does not reach an integer point"};
  }

  // The face of v's fan whose corner sector contains direction a (given in face g's chart), and
  // the chart change from g to it: searched counter-clockwise from g around the whole fan, and on
  // the boundary then clockwise (the sectors are half-open, so exactly one face has it unless the
  // direction leaves the patch or meets a fold).
  bool find_sector(int32_t v, int32_t g, int32_t a, int32_t& face, Chart& chart) const {
    const auto& fan = fans_[size_t(v)];
    const bool boundary = mesh_.is_boundary(OpenMesh::VertexHandle(v));
    const auto at = std::find(fan.begin(), fan.end(), g);
    if (at == fan.end()) throw Failure{"a trace lost its vertex fan"};
    const size_t j0 = size_t(at - fan.begin());
    for (int dir : {1, -1}) {
      Chart acc;
      int32_t cur = g;
      for (size_t step = 0; step <= fan.size(); ++step) {
        const size_t j = (j0 + fan.size() + size_t(int64_t(dir) * int64_t(step))) % fan.size();
        if (fan[j] != cur) break;
        const int32_t k = corner_of(cur, v);
        const Tri& t = tris_[size_t(cur)];
        if (in_sector(t, k, axis(acc.turn(a)), boundary && closes_fan(fan, j))) {
          face = cur;
          chart = acc;
          return true;
        }
        const size_t side = dir > 0 ? size_t((k + 2) % 3) : size_t(k);
        if (t.nb[side] < 0) break;
        acc = acc.then(t.to_nb[side]);
        cur = t.nb[side];
      }
      if (!boundary) break;
    }
    return false;
  }

  // A trace through patch vertex v (not an integer point): continue in the face of v's fan whose
  // sector contains the direction, searching counter-clockwise, then clockwise on the boundary.
  void pass_vertex(const GridPoint& p, int32_t v, int32_t& g, Vector2d& x, Vector2d& target,
                   int32_t& a) const {
    int32_t face = -1;
    Chart acc;
    if (find_sector(v, g, a, face, acc)) {
      target = acc.apply(target);
      x = tris_[size_t(face)].uv[size_t(corner_of(face, v))];
      a = acc.turn(a);
      g = face;
      return;
    }
    throw Failure{"the iso-line from " + where(p) + " leaves the patch at vertex " +
                  std::to_string(v)};
  }

  HalfEdge arrive(int32_t from, int32_t g, const Vector2d& target, int32_t a) {
    const int32_t q = lookup(g, target, false);
    if (q < 0)
      throw Failure{"the iso-line from " + where(points_[size_t(from)]) +
                    " ends at (" + std::to_string(target.x()) + ", " +
                    std::to_string(target.y()) + ") in face " + std::to_string(g) +
                    ", an integer point that no unfolded triangle contains"};
    const int32_t s = slot_of(points_[size_t(q)], g, (a + 2) % 4);
    if (s < 0)
      throw Failure{"the iso-line from " + where(points_[size_t(from)]) + " arrives at " +
                    where(points_[size_t(q)]) + " from a direction it does not have"};
    return {q, s};
  }

  void trace_iso_lines() {
    edges_.resize(points_.size());
    for (size_t p = 0; p < points_.size(); ++p)
      for (size_t s = 0; s < points_[p].slots.size(); ++s) {
        edges_[p].push_back(trace(int32_t(p), int32_t(s)));
        ++out_.traces;
      }
  }

  void check_reverses() const {
    for (size_t p = 0; p < points_.size(); ++p)
      for (size_t s = 0; s < edges_[p].size(); ++s) {
        const HalfEdge& h = edges_[p][s];
        const HalfEdge& r = edges_[size_t(h.to)][size_t(h.slot)];
        if (r.to != int32_t(p) || r.slot != int32_t(s))
          throw Failure{"the iso-line from " + where(points_[p]) + " to " +
                        where(points_[size_t(h.to)]) + " does not trace back to it"};
      }
  }

  // ---- step 3: faces ----

  void walk_faces() {
    std::vector<std::vector<char>> used(points_.size());
    for (size_t p = 0; p < points_.size(); ++p) used[p].assign(edges_[p].size(), 0);
    auto boundary_halfedge = [&](const HalfEdge& h) {
      return points_[size_t(h.to)].boundary && h.slot == 0;
    };
    for (size_t p0 = 0; p0 < points_.size(); ++p0)
      for (size_t s0 = 0; s0 < edges_[p0].size(); ++s0) {
        if (used[p0][s0] || boundary_halfedge(edges_[p0][s0])) continue;
        std::vector<int32_t> face;
        size_t p = p0, s = s0;
        while (!used[p][s]) {
          used[p][s] = 1;
          face.push_back(int32_t(p));
          const HalfEdge& h = edges_[p][s];
          if (boundary_halfedge(h))
            throw Failure{"the face walk from " + where(points_[p0]) + " reaches the boundary"};
          const size_t n = points_[size_t(h.to)].slots.size();
          p = size_t(h.to);
          s = (size_t(h.slot) + n - 1) % n;
          if (face.size() > 64) throw Failure{"a face of more than 64 sides"};
        }
        if (p != p0 || s != s0)
          throw Failure{"the face walk from " + where(points_[p0]) + " does not close"};
        faces_.push_back(std::move(face));
      }
  }

  // An interior point p in one face only, as (…, q, p, q, …): the integer point of an index +3/4
  // singularity (the apex of a cone sharper than ~20°, on the smallest endpoint caps), a vertex of
  // valence 1 whose one edge dangles into the face around it. The face would pass q twice, which
  // no mesh can hold; the dangling edge and p are dropped ((…, q, …)). If that leaves a face of
  // two sides (q, x) — the quad (q, p, q, x) — it goes too, and the faces beside it meet across
  // one edge q–x; the singularity is then inside the faces around q.
  void dissolve_valence_one() {
    std::vector<int32_t> count(points_.size(), 0);
    for (const auto& f : faces_)
      for (int32_t v : f) ++count[size_t(v)];
    std::vector<char> dead(faces_.size(), 0);
    for (size_t i = 0; i < faces_.size(); ++i) {
      auto& f = faces_[i];
      for (size_t j = 0; j < f.size() && f.size() >= 3;) {
        const size_t n = f.size();
        const int32_t p = f[j], q = f[(j + n - 1) % n];
        if (points_[size_t(p)].boundary || count[size_t(p)] != 1 || f[(j + 1) % n] != q) {
          ++j;
          continue;
        }
        removed_[size_t(p)] = 1;
        const size_t next = (j + 1) % n;  // drop p and the second q, then look again from 0
        f.erase(f.begin() + long(std::max(j, next)));
        f.erase(f.begin() + long(std::min(j, next)));
        j = 0;
      }
      // A 2-gon (q, x) goes: its neighbours across q → x and x → q name the same two points,
      // so they now share one edge.
      if (f.size() == 2) dead[i] = 1;
    }
    erase_faces(dead);
  }

  // An interior point in exactly two quads (p, a, b, c) and (p, c, d, a) — the integer point of an
  // index +1/2 singularity (the cross field puts one on small, strongly curved caps) — has two
  // corners of ≈ 180°, which invert once the quads are flat in 3D. The two quads become
  // (a, b, c, d) and p is dropped: still all quads, the singularity inside the merged one.
  void dissolve_valence_two() {
    std::vector<std::vector<size_t>> incident(points_.size());
    for (size_t i = 0; i < faces_.size(); ++i)
      for (int32_t v : faces_[i]) incident[size_t(v)].push_back(i);
    std::vector<char> dead(faces_.size(), 0);
    for (size_t p = 0; p < points_.size(); ++p) {
      if (removed_[p] || points_[p].boundary || incident[p].size() != 2) continue;
      const size_t i = incident[p][0], j = incident[p][1];
      if (i == j || dead[i] || dead[j] || faces_[i].size() != 4 || faces_[j].size() != 4) continue;
      auto from_p = [&](std::vector<int32_t> f) {
        std::rotate(f.begin(), std::find(f.begin(), f.end(), int32_t(p)), f.end());
        return f;
      };
      const auto f = from_p(faces_[i]), g = from_p(faces_[j]);
      if (g[1] != f[3] || g[3] != f[1] || g[2] == f[2]) continue;
      faces_[i] = {f[1], f[2], f[3], g[2]};
      dead[j] = 1;
      removed_[p] = 1;
      for (int32_t v : g)
        for (auto& k : incident[size_t(v)])
          if (k == j) k = i;
    }
    erase_faces(dead);
  }

  // Removes the faces flagged in `dead`, keeping the others in order.
  void erase_faces(const std::vector<char>& dead) {
    size_t kept = 0;
    for (size_t i = 0; i < faces_.size(); ++i)
      if (!dead[i]) {
        if (kept != i) faces_[kept] = std::move(faces_[i]);
        ++kept;
      }
    faces_.resize(kept);
  }

  void build_mesh() {
    auto& m = out_.mesh;
    std::vector<int32_t> vertex(points_.size(), -1);  // point → output vertex
    for (size_t i = 0; i < points_.size(); ++i) {
      if (removed_[i]) continue;
      vertex[i] = int32_t(m.n_vertices());
      const auto& p = points_[i];
      const Tri& t = tris_[size_t(p.face)];
      Vector3d b = Vector3d::Zero();
      if (p.kind == Kind::kVertex) {
        b[p.k] = 1;
      } else if (p.kind == Kind::kEdge) {
        b[p.k] = 1 - p.lambda;
        b[(p.k + 1) % 3] = p.lambda;
      } else {
        const double total = t.area2;
        for (int32_t k = 0; k < 3; ++k)
          b[k] = cross2(t.uv[size_t((k + 1) % 3)] - p.uv, t.uv[size_t((k + 2) % 3)] - p.uv) /
                 total;
      }
      Vector3d x = Vector3d::Zero();
      for (size_t k = 0; k < 3; ++k)
        x += b[Eigen::Index(k)] * to_eigen(mesh_.point(OpenMesh::VertexHandle(t.v[k])));
      m.add_vertex({x.x(), x.y(), x.z()});
      out_.vertex_face.push_back(p.face);
      out_.vertex_barycentric.push_back(b);
      int32_t hb = -1;
      double param = 0;
      if (p.boundary && p.kind == Kind::kVertex) {
        for (auto h : mesh_.voh_range(OpenMesh::VertexHandle(p.id)))
          if (mesh_.is_boundary(h)) hb = h.idx();
      } else if (p.boundary) {
        hb = t.he[size_t(p.k)] ^ 1;  // the opposite of the face's halfedge has no face
        param = 1 - p.lambda;
      }
      out_.boundary_halfedge.push_back(hb);
      out_.boundary_parameter.push_back(param);
    }
    check_manifold();
    for (const auto& f : faces_) {
      std::vector<PolyMesh::VertexHandle> vs;
      for (int32_t v : f) vs.emplace_back(vertex[size_t(v)]);
      if (!m.add_face(vs).is_valid())
        throw Failure{"the faces do not form a manifold mesh (a face through " +
                      where(points_[size_t(f[0])]) + " cannot be added)"};
      (f.size() == 4 ? out_.quads : out_.other_faces) += 1;
    }
  }

  // OpenMesh asserts (or fails) on non-manifold input, so the faces are checked first: every
  // directed edge used once, and the faces around every vertex forming one fan.
  void check_manifold() const {
    std::map<std::pair<int32_t, int32_t>, int32_t> directed;
    std::vector<std::vector<std::pair<int32_t, int32_t>>> arcs(points_.size());
    for (size_t i = 0; i < faces_.size(); ++i) {
      const auto& f = faces_[i];
      if (f.size() < 3)  // a two-sided face (a fold) makes OpenMesh assert
        throw Failure{"a face of " + std::to_string(f.size()) + " sides at " +
                      where(points_[size_t(f[0])])};
      auto sorted = f;  // a face through one point twice (a fold) makes OpenMesh assert
      std::sort(sorted.begin(), sorted.end());
      if (const auto d = std::adjacent_find(sorted.begin(), sorted.end()); d != sorted.end())
        throw Failure{"the faces do not form a manifold mesh (a face passes " +
                      where(points_[size_t(*d)]) + " twice)"};
      for (size_t j = 0; j < f.size(); ++j) {
        const int32_t a = f[j], b = f[(j + 1) % f.size()], c = f[(j + f.size() - 1) % f.size()];
        if (a == b || directed[{a, b}]++ > 0)
          throw Failure{"the faces do not form a manifold mesh (edge " + where(points_[size_t(a)]) +
                        " to " + where(points_[size_t(b)]) + " used twice)"};
        arcs[size_t(a)].emplace_back(b, c);  // around a: from the next corner to the previous
      }
    }
    for (size_t v = 0; v < points_.size(); ++v) {
      if (removed_[v]) continue;
      const auto& arc = arcs[v];
      if (arc.empty())
        throw Failure{where(points_[v]) + " is in no face"};
      std::map<int32_t, int32_t> next;
      std::map<int32_t, int32_t> in_degree;
      for (const auto& [from, to] : arc) {
        next[from] = to;
        ++in_degree[to];
      }
      int32_t start = arc.front().first;
      for (const auto& [from, to] : arc)
        if (!in_degree.count(from)) start = from;
      size_t walked = 0;
      for (int32_t x = start; next.count(x) && walked <= arc.size(); x = next[x]) {
        ++walked;
        if (next[x] == start) break;
      }
      if (walked != arc.size())
        throw Failure{"the faces do not form a manifold mesh at " + where(points_[v])};
    }
  }

  const TriMesh& mesh_;
  const CutGraph& cut_;
  const Parametrisation& param_;
  double tol_;
  int64_t max_steps_;
  QuadExtraction out_;
  std::vector<Tri> tris_;
  std::vector<std::vector<int32_t>> fans_;
  std::vector<GridPoint> points_;
  std::vector<int32_t> vertex_point_;
  std::vector<std::vector<std::pair<double, int32_t>>> edge_points_;
  std::map<std::tuple<int32_t, long long, long long>, int32_t> face_points_;
  std::vector<std::vector<HalfEdge>> edges_;
  std::vector<std::vector<int32_t>> faces_;
  std::vector<char> removed_;  // per point: dropped by dissolve_valence_two
};

}  // namespace

QuadExtraction extract_quads(const TriMesh& patch, const CutGraph& cut,
                             const Parametrisation& param, const QuadExtractionOptions& options) {
  return Extractor(patch, cut, param, options).run();
}

}  // namespace angiomesh::junctions
