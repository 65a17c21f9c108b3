// Stage 8: tubes by harmonic rings and Bresenham-distributed transitions (core/tubes/tubes.h;
// paper §2.3 "Tubes", "Ring generation", "Connecting rings", "Geometric Optimization").
#include "angiomesh/tubes/tubes.h"

#include "angiomesh/tubes/bresenham.h"
#include "angiomesh/tubes/harmonic.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/mesh/triangle_tree.h"
#include "angiomesh/util/error.h"

#include <spdlog/spdlog.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <mutex>
#include <numbers>
#include <string>
#include <tuple>
#include <utility>

namespace angiomesh::tubes {
namespace {

using Clock = std::chrono::steady_clock;
using Eigen::Vector3d;
constexpr const char* kStage = "tubes";
constexpr int kFieldLevels = 32;   // levels whose contours measure the distance along the tube
constexpr int kSweeps = 4;         // Gauss-Seidel sweeps of the rotation optimisation
constexpr int kSearchSamples = 6;  // samples on each side of the current rotation
constexpr int kGoldenSteps = 20;   // golden-section refinements after the sampled search
constexpr int kRelaxSweeps = 4;    // Gauss-Seidel sweeps of the tangential relaxation
constexpr int kRelaxSamples = 8;   // samples over a ring sample's free interval
constexpr int kRelaxGolden = 12;   // golden-section refinements after them
constexpr double kRelaxGap = 0.3;  // least gap kept between ring neighbours, of an even spacing
constexpr double kRelaxMaxGap = 1.5;  // the widest gap a move may leave, of an even spacing
constexpr int kMaxRings = 100000;

template <typename... Args>
std::string format(const char* pattern, Args... args) {
  char buffer[512];
  std::snprintf(buffer, sizeof buffer, pattern, args...);
  return buffer;
}

double since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

// u modulo 1, in [0,1).
double wrap(double u) {
  u -= std::floor(u);
  return u >= 1 ? 0 : u;
}
// u modulo 1, in (-1/2, 1/2].
double wrap_signed(double u) {
  u = wrap(u);
  return u > 0.5 ? u - 1 : u;
}

// A closed polyline parametrised by normalised arc length u in [0,1).
class ClosedPolyline {
 public:
  ClosedPolyline() = default;
  explicit ClosedPolyline(const std::vector<Vector3d>& points) {
    for (const auto& p : points) {
      if (p_.empty() || p != p_.back()) p_.push_back(p);
    }
    while (p_.size() > 1 && p_.front() == p_.back()) p_.pop_back();
    s_.assign(p_.size() + 1, 0.0);
    for (size_t i = 0; i < p_.size(); ++i) s_[i + 1] = s_[i] + (p_[next(i)] - p_[i]).norm();
  }

  double length() const { return s_.empty() ? 0 : s_.back(); }
  size_t size() const { return p_.size(); }

  Vector3d at(double u) const {
    const double s = wrap(u) * length();
    size_t i = static_cast<size_t>(std::upper_bound(s_.begin(), s_.end(), s) - s_.begin());
    i = std::clamp<size_t>(i, 1, p_.size()) - 1;
    const double segment = s_[i + 1] - s_[i];
    const double t = segment > 0 ? std::clamp((s - s_[i]) / segment, 0.0, 1.0) : 0.0;
    return p_[i] + t * (p_[next(i)] - p_[i]);
  }

  struct Projection {
    double u = 0;
    double distance = std::numeric_limits<double>::infinity();
  };
  Projection project(const Vector3d& q) const {
    Projection best;
    for (size_t i = 0; i < p_.size(); ++i) {
      const Vector3d d = p_[next(i)] - p_[i];
      const double dd = d.squaredNorm();
      const double t = dd > 0 ? std::clamp((q - p_[i]).dot(d) / dd, 0.0, 1.0) : 0.0;
      const double distance = (p_[i] + t * d - q).norm();
      if (distance < best.distance) {
        best.distance = distance;
        best.u = length() > 0 ? wrap((s_[i] + t * (s_[i + 1] - s_[i])) / length()) : 0;
      }
    }
    return best;
  }

  // Arc-length weighted centroid.
  Vector3d centroid() const {
    Vector3d sum = Vector3d::Zero();
    for (size_t i = 0; i < p_.size(); ++i) sum += (s_[i + 1] - s_[i]) * 0.5 * (p_[i] + p_[next(i)]);
    return length() > 0 ? Vector3d(sum / length()) : (p_.empty() ? sum : p_[0]);
  }

 private:
  size_t next(size_t i) const { return i + 1 == p_.size() ? 0 : i + 1; }
  std::vector<Vector3d> p_;
  std::vector<double> s_;  // s_[i]: arc length at p_[i]; s_[size]: the length
};

// The closed iso-contours of f at `level`, each as the points where it crosses the triangles'
// edges, in the direction that keeps f < level on its left seen from outside (the direction of
// the f = 0 loop's boundary halfedges). f >= level counts as above, so every triangle is crossed
// by 0 or 2 of its edges (symbolic perturbation: a vertex exactly at the level is above it).
std::vector<std::vector<Vector3d>> trace_level(const Triangulation& t,
                                               const std::vector<Vector3d>& x,
                                               const std::vector<double>& f, double level) {
  const size_t n = t.faces.size();
  std::vector<int32_t> rising(n, -1), falling(n, -1);
  for (size_t face = 0; face < n; ++face) {
    for (int k = 0; k < 3; ++k) {
      const bool a = f[t.faces[face][k]] >= level, b = f[t.faces[face][(k + 1) % 3]] >= level;
      if (!a && b) rising[face] = static_cast<int32_t>(3 * face + k);
      if (a && !b) falling[face] = static_cast<int32_t>(3 * face + k);
    }
  }
  auto crossing = [&](int32_t s) {
    const int32_t a = t.faces[s / 3][s % 3], b = t.faces[s / 3][(s % 3 + 1) % 3];
    const double w = (level - f[a]) / (f[b] - f[a]);
    return Vector3d(x[a] + std::clamp(w, 0.0, 1.0) * (x[b] - x[a]));
  };
  std::vector<std::vector<Vector3d>> loops;
  std::vector<char> visited(n, 0);
  for (size_t start = 0; start < n; ++start) {
    if (rising[start] < 0 || visited[start]) continue;
    std::vector<Vector3d> loop;
    int32_t face = static_cast<int32_t>(start);
    bool closed = false;
    while (!visited[face]) {
      visited[face] = 1;
      loop.push_back(crossing(rising[face]));
      const int32_t across = t.twin[falling[face]];
      if (across < 0) break;  // cannot happen: boundary edges join vertices of equal f
      face = across / 3;
      closed = face == static_cast<int32_t>(start);
    }
    if (closed) loops.push_back(std::move(loop));
  }
  return loops;
}

// The longest loop at `level`; `extra` counts the other loops (contractible islands, which a
// field without interior extrema does not have).
ClosedPolyline main_contour(const Triangulation& t, const std::vector<Vector3d>& x,
                            const std::vector<double>& f, double level, int* extra) {
  const auto loops = trace_level(t, x, f, level);
  if (loops.empty()) {
    throw InternalError(kStage, format("the harmonic field has no contour at level %.6f", level));
  }
  ClosedPolyline best;
  for (const auto& loop : loops) {
    ClosedPolyline candidate(loop);
    if (candidate.length() > best.length()) best = std::move(candidate);
  }
  if (extra != nullptr) *extra += static_cast<int>(loops.size()) - 1;
  return best;
}

// Σ (angle − 90°)² over the corners, radians², plus a penalty for each corner whose scaled
// Jacobian against the quad's Newell normal is <= 0 (a fold the unsigned angles cannot see), so
// the rotation never trades a right angle for an inverted corner.
// `known` names a corner whose squared deviation the caller already has (`known_deviation2`, as
// corner_deviation2 gives it; the relaxation moves one corner and reuses the opposite one's), or
// is -1. The sum runs in the same order either way, so the result is the same to the bit.
double squared_deviation(const Vector3d& a, const Vector3d& b) {
  const double c = std::clamp(a.dot(b) / std::max(a.norm() * b.norm(), 1e-300), -1.0, 1.0);
  const double deviation = std::acos(c) - std::numbers::pi / 2;
  return deviation * deviation;
}
double corner_deviation2(const std::array<Vector3d, 4>& p, int k) {
  return squared_deviation(p[(k + 3) % 4] - p[k], p[(k + 1) % 4] - p[k]);
}
double quad_energy(const std::array<Vector3d, 4>& p, int known = -1,
                   double known_deviation2 = 0) {
  constexpr double kFoldPenalty = 10;
  Vector3d normal = Vector3d::Zero();
  for (int k = 0; k < 4; ++k) normal += p[k].cross(p[(k + 1) % 4]);
  double sum = 0;
  for (int k = 0; k < 4; ++k) {
    const Vector3d a = p[(k + 3) % 4] - p[k], b = p[(k + 1) % 4] - p[k];
    sum += k == known ? known_deviation2 : squared_deviation(a, b);
    if (b.cross(a).dot(normal) <= 0) sum += kFoldPenalty;
  }
  return sum;
}

// Σ |angle − 90°| and Σ (angle − 90°)² over the corners, degrees.
std::pair<double, double> quad_deviation_degrees(const std::array<Vector3d, 4>& p) {
  double sum = 0, squares = 0;
  for (int k = 0; k < 4; ++k) {
    const Vector3d a = p[(k + 3) % 4] - p[k], b = p[(k + 1) % 4] - p[k];
    const double c = std::clamp(a.dot(b) / std::max(a.norm() * b.norm(), 1e-300), -1.0, 1.0);
    const double deviation = std::acos(c) * 180 / std::numbers::pi - 90;
    sum += std::abs(deviation);
    squares += deviation * deviation;
  }
  return {sum, squares};
}

struct Ring {
  ClosedPolyline curve;          // the iso-contour, or the interface loop in ring direction
  int count = 0;                 // samples
  bool fixed = false;            // interface rings do not move
  std::vector<Vector3d> points;  // samples in ring order
  std::vector<double> spacing;   // u of sample i relative to `phase` (0 for sample 0 until the
                                 // tangential relaxation), increasing, within one turn
  double phase = 0;              // u of sample 0 on `curve`
  std::vector<int32_t> vertex;   // output vertex of each sample
};

struct RingRef {
  int ring = 0, index = 0;
};

struct Face {
  int size = 0;
  std::array<RingRef, 4> corner;  // counter-clockwise seen from outside
};

class TubeMesher {
 public:
  TubeMesher(const Tube& tube, const Options& options, const StageContext& context)
      : tube_(tube), options_(options), context_(context), mesh_(tube.mesh) {}

  // Fills `result` (default-constructed): OpenMesh meshes have no move operations, so the output
  // is built where it stays rather than copied there.
  void run(TubeMesh& result) {
    const auto start = Clock::now();
    check_options();
    check_cylinder();
    check_interfaces();
    context_.progress(0.05, "harmonic field");
    solve_field();  // Δf = 0, f = 0 on the left interface, 1 on the right
    context_.cancel.throw_if_cancelled(kStage);
    measure_along_tube();  // distance along the tube as a function of f
    choose_ring_count();   // n_iso = l_tube / (s·e_target) + 1, t transitions
    context_.progress(0.4, "rings");
    trace_rings();  // equidistant iso-contours
    context_.cancel.throw_if_cancelled(kStage);
    assign_sample_counts();  // doubling per transition ring, chosen by Bresenham
    align_rings();           // sample 0 of consecutive rings corresponds
    connect_rings();         // Bresenham connection: quads, triangles at transitions
    std::tie(stats_.angle_deviation_before, stats_.angle_rms_before) = angle_deviation();
    context_.progress(0.7, "rotation");
    std::vector<Ring> rotated;  // the rings before the relaxation
    if (options_.rotation_optimisation) {
      optimise_rotation();  // one rotation per inner ring, interface rings fixed
      std::tie(stats_.angle_deviation_rotated, std::ignore) = angle_deviation();
      if (options_.tangential_relaxation) {
        rotated = rings_;
        relax_spacing();  // each inner sample alone along its ring
      }
    } else {
      stats_.angle_deviation_rotated = stats_.angle_deviation_before;
    }
    std::tie(stats_.angle_deviation_after, stats_.angle_rms_after) = angle_deviation();
    build_mesh(result.mesh);
    check_output(result.mesh);
    // The relaxation only moves samples along their rings and penalises folds, but two faces of
    // the tube may still cross. Its result is kept when it has no more inverted faces and no more
    // self-intersections than the rotated rings, and it crosses itself only where the rotated
    // rings (with no inverted face) would have been used anyway: a tube whose rotated mesh is
    // inverted, which the caller rejects, is never turned into one that passes an inverted-face
    // check while crossing itself.
    if (!rotated.empty() && (stats_.inverted_faces > 0 || stats_.self_intersections > 0)) {
      std::swap(rings_, rotated);
      PolyMesh other;
      build_mesh(other);
      const TubeStats relaxed = stats_;
      check_output(other);
      const bool keep = relaxed.inverted_faces <= stats_.inverted_faces &&
                        relaxed.self_intersections <= stats_.self_intersections &&
                        (relaxed.self_intersections == 0 || stats_.inverted_faces == 0);
      if (keep) {
        std::swap(rings_, rotated);
        stats_ = relaxed;
      } else {
        result.mesh = std::move(other);
        std::tie(stats_.angle_deviation_after, stats_.angle_rms_after) = angle_deviation();
        stats_.relaxation_undone = true;
      }
    }
    stats_.deviation = deviation_from_input(result.mesh);
    stats_.seconds = since(start);
    result.stats = stats_;
    context_.progress(1, "tube");
  }

 private:
  // --- Preconditions -------------------------------------------------------------------------

  void check_options() const {
    if (!std::isfinite(options_.target_edge_length) || options_.target_edge_length <= 0) {
      throw InvalidInput(kStage,
                         format("target_edge_length must be a finite length > 0 mm (got %g)",
                                options_.target_edge_length));
    }
    if (!std::isfinite(options_.anisotropy) || options_.anisotropy <= 0) {
      throw InvalidInput(
          kStage, format("anisotropy must be a finite factor > 0 (got %g)", options_.anisotropy));
    }
    if (!std::isfinite(tube_.length) || tube_.length < 0) {
      throw InvalidInput(kStage,
                         format("tube length must be finite and >= 0 mm (got %g)", tube_.length));
    }
  }

  void check_cylinder() const {
    if (mesh_.n_faces() == 0) throw InvalidInput(kStage, "tube mesh has no faces");
    int64_t vertices = 0, edges = 0, faces = 0;
    for (const auto fh : mesh_.faces()) {
      if (mesh_.valence(fh) != 3) {
        throw InvalidInput(kStage, format("tube mesh face %d has %d corners (need triangles)",
                                          fh.idx(), static_cast<int>(mesh_.valence(fh))));
      }
      ++faces;
    }
    for (const auto vh : mesh_.vertices()) {
      if (!mesh_.is_isolated(vh)) ++vertices;
    }
    for ([[maybe_unused]] const auto eh : mesh_.edges()) ++edges;
    std::vector<char> seen(mesh_.n_halfedges(), 0);
    int64_t loops = 0;
    for (const auto hh : mesh_.halfedges()) {
      if (!mesh_.is_boundary(hh) || seen[hh.idx()]) continue;
      ++loops;
      for (auto h = hh; !seen[h.idx()]; h = mesh_.next_halfedge_handle(h)) seen[h.idx()] = 1;
    }
    const int64_t chi = vertices - edges + faces;
    if (chi != 0 || loops != 2) {
      throw InvalidInput(kStage,
                         format("tube mesh is not a cylinder: Euler characteristic %lld (need 0) "
                                "and %lld boundary loop(s) (need 2)",
                                static_cast<long long>(chi), static_cast<long long>(loops)));
    }
    // Connected (an annulus, not e.g. a disk beside a holed torus).
    std::vector<char> reached(mesh_.n_vertices(), 0);
    std::vector<OpenMesh::VertexHandle> stack;
    for (const auto vh : mesh_.vertices()) {
      if (!mesh_.is_isolated(vh)) {
        stack.push_back(vh);
        reached[vh.idx()] = 1;
        break;
      }
    }
    int64_t count = 0;
    while (!stack.empty()) {
      const auto v = stack.back();
      stack.pop_back();
      ++count;
      for (const auto w : mesh_.vv_range(v)) {
        if (!reached[w.idx()]) reached[w.idx()] = 1, stack.push_back(w);
      }
    }
    if (count != vertices) {
      throw InvalidInput(kStage, "tube mesh is not a cylinder: it has more than one component");
    }
  }

  // The loop's polyline; throws unless `loop` is one whole boundary loop in halfedge direction.
  std::vector<Vector3d> check_loop(const std::vector<int32_t>& loop, const char* name,
                                   std::vector<char>& on_loop) const {
    if (loop.size() < 3) {
      throw InvalidInput(kStage, format("%s has %d vertices (need at least 3)", name,
                                        static_cast<int>(loop.size())));
    }
    std::vector<Vector3d> points;
    const int32_t n = static_cast<int32_t>(mesh_.n_vertices());
    for (size_t i = 0; i < loop.size(); ++i) {
      const int32_t a = loop[i];
      if (a < 0 || a >= n || mesh_.status(OpenMesh::VertexHandle(a)).deleted()) {
        throw InvalidInput(kStage, format("%s[%d] = %d is not a vertex of the tube mesh", name,
                                          static_cast<int>(i), a));
      }
    }
    for (size_t i = 0; i < loop.size(); ++i) {
      const int32_t a = loop[i], b = loop[(i + 1) % loop.size()];
      if (on_loop[a]) {
        throw InvalidInput(
            kStage, format("%s[%d] = %d repeats a loop vertex", name, static_cast<int>(i), a));
      }
      on_loop[a] = 1;
      const auto h = mesh_.find_halfedge(OpenMesh::VertexHandle(a), OpenMesh::VertexHandle(b));
      if (!h.is_valid() || !mesh_.is_boundary(h)) {
        throw InvalidInput(kStage,
                           format("%s does not follow the mesh boundary: no boundary halfedge "
                                  "from %s[%d] = %d to %s[%d] = %d",
                                  name, name, static_cast<int>(i), a, name,
                                  static_cast<int>((i + 1) % loop.size()), b));
      }
      const auto& p = mesh_.point(OpenMesh::VertexHandle(a));
      points.emplace_back(p[0], p[1], p[2]);
    }
    return points;
  }

  // Each sample's u on `curve`; throws unless the samples lie on it, in its direction, once round.
  std::vector<double> check_samples(const std::vector<Vector3d>& samples,
                                    const ClosedPolyline& curve, const char* name) const {
    if (samples.size() < 3) {
      throw InvalidInput(kStage, format("%s has %d samples (need at least 3)", name,
                                        static_cast<int>(samples.size())));
    }
    const double tolerance = 0.1 * curve.length() / static_cast<double>(curve.size()) + 1e-9;
    std::vector<double> u(samples.size());
    for (size_t i = 0; i < samples.size(); ++i) {
      if (!samples[i].allFinite()) {
        throw InvalidInput(kStage, format("%s[%d] is not finite", name, static_cast<int>(i)));
      }
      const auto projection = curve.project(samples[i]);
      if (projection.distance > tolerance) {
        throw InvalidInput(kStage,
                           format("%s[%d] lies %.3g mm off its interface loop "
                                  "(tolerance %.3g mm)",
                                  name, static_cast<int>(i), projection.distance, tolerance));
      }
      u[i] = projection.u;
    }
    double turns = 0;
    for (size_t i = 0; i < u.size(); ++i) {
      const double step = wrap(u[(i + 1) % u.size()] - u[i]);
      if (step <= 0) {
        throw InvalidInput(
            kStage, format("%s[%d] and the next sample coincide", name, static_cast<int>(i)));
      }
      turns += step;
    }
    if (std::abs(turns - 1) > 1e-6) {
      throw InvalidInput(kStage, format("%s do not go once round their loop in its direction "
                                        "(they wind %.2f times)",
                                        name, turns));
    }
    return u;
  }

  void check_interfaces() {
    std::vector<char> on_loop(mesh_.n_vertices(), 0);
    const auto left = check_loop(tube_.left_loop, "left_loop", on_loop);
    const auto right = check_loop(tube_.right_loop, "right_loop", on_loop);
    int64_t boundary_halfedges = 0;
    for (const auto hh : mesh_.halfedges()) boundary_halfedges += mesh_.is_boundary(hh) ? 1 : 0;
    if (static_cast<int64_t>(left.size() + right.size()) != boundary_halfedges) {
      throw InvalidInput(kStage, "left_loop and right_loop do not cover the mesh boundary");
    }
    left_curve_ = ClosedPolyline(left);
    right_u_ = check_samples(tube_.right_samples, ClosedPolyline(right), "right_samples");
    left_u_ = check_samples(tube_.left_samples, left_curve_, "left_samples");
    // The right loop runs against the rings (its boundary halfedges have the f = 1 side on
    // their left); rings use it reversed, starting at the same point: u' = -u.
    std::vector<Vector3d> reversed{right[0]};
    for (size_t i = right.size() - 1; i > 0; --i) reversed.push_back(right[i]);
    right_curve_ = ClosedPolyline(reversed);
    for (double& u : right_u_) u = wrap(-u);
  }

  // The largest distance of the input's vertices from the output's fan triangles (in vertex
  // order, each search starting from the previous vertex's nearest triangle).
  double deviation_from_input(const PolyMesh& mesh) const {
    std::vector<mesh::TriangleTree::Triangle> fan;
    std::vector<Vector3d> corner;
    for (auto f : mesh.faces()) {
      corner.clear();
      for (auto v : mesh.fv_range(f)) {
        const auto& p = mesh.point(v);
        corner.emplace_back(p[0], p[1], p[2]);
      }
      for (size_t k = 1; k + 1 < corner.size(); ++k)
        fan.push_back({corner[0], corner[k], corner[k + 1]});
    }
    const mesh::TriangleTree tree(fan);
    double farthest = 0;
    int32_t hint = -1;
    for (auto v : mesh_.vertices()) {
      const auto& p = mesh_.point(v);
      farthest = std::max(farthest, tree.squared_distance(Vector3d(p[0], p[1], p[2]), hint));
    }
    return std::sqrt(farthest);
  }

  // Inverted faces and self-intersections of the output (mesh::report; the tube alone).
  void check_output(const PolyMesh& mesh) {
    const auto report = mesh::report(mesh::to_soup(mesh), nullptr, {true});
    stats_.inverted_faces = report.inverted_faces;
    stats_.self_intersections = report.self_intersections;
    stats_.degenerate_faces = report.degenerate_faces;
  }

  // --- Steps ---------------------------------------------------------------------------------

  void solve_field() {
    triangles_ = triangulation(mesh_, &positions_);
    auto field = harmonic_field(triangles_, tube_.left_loop, tube_.right_loop);
    f_ = std::move(field.values);
    stats_.intrinsic_flips = field.flips;
    stats_.negative_weights = field.negative_weights;
    stats_.clamped_laplacian = field.clamped_fallback;
  }

  // Traces kFieldLevels levels and accumulates the distance between the centroids of consecutive
  // contours: distance_[k] is the distance along the tube at f = level_[k], increasing.
  void measure_along_tube() {
    level_.resize(kFieldLevels + 1);
    distance_.assign(kFieldLevels + 1, 0.0);
    Vector3d previous = left_curve_.centroid();
    for (int k = 1; k <= kFieldLevels; ++k) {
      if (k % 8 == 0) context_.cancel.throw_if_cancelled(kStage);
      level_[k] = static_cast<double>(k) / kFieldLevels;
      const Vector3d c =
          k == kFieldLevels
              ? right_curve_.centroid()
              : main_contour(triangles_, positions_, f_, level_[k], nullptr).centroid();
      distance_[k] = distance_[k - 1] + (c - previous).norm();
      previous = c;
    }
    stats_.centre_length = distance_.back();
  }

  void choose_ring_count() {
    const int n_small =
        static_cast<int>(std::min(tube_.left_samples.size(), tube_.right_samples.size()));
    const int n_big =
        static_cast<int>(std::max(tube_.left_samples.size(), tube_.right_samples.size()));
    int t = 0;
    for (int64_t n = n_small; n < n_big; n *= 2) ++t;
    // l_tube from the skeleton; when it is not given (0), the centroid path measured above.
    const double length = tube_.length > 0 ? tube_.length : stats_.centre_length;
    const double rings = std::round(length / (options_.anisotropy * options_.target_edge_length));
    if (!(rings < kMaxRings)) {
      throw InvalidInput(kStage,
                         format("%.0f rings for a %.3g mm tube: target_edge_length %g mm "
                                "and anisotropy %g are too small",
                                rings, length, options_.target_edge_length, options_.anisotropy));
    }
    // Transitions happen on inner rings, so at least t of them: short tubes get more rings.
    const int n_iso = std::max({static_cast<int>(rings) + 1, 2, t > 0 ? t + 2 : 2});
    stats_.rings = n_iso;
    stats_.transitions = t;
  }

  // Inner ring k sits at the level whose distance along the tube is k/(n_iso-1) of the whole.
  double iso_value(int k) const {
    const double target = distance_.back() * k / (stats_.rings - 1);
    const auto it = std::upper_bound(distance_.begin(), distance_.end(), target);
    const size_t j =
        std::clamp<size_t>(static_cast<size_t>(it - distance_.begin()), 1, distance_.size() - 1);
    const double d0 = distance_[j - 1], d1 = distance_[j];
    const double w = d1 > d0 ? std::clamp((target - d0) / (d1 - d0), 0.0, 1.0) : 0.0;
    return level_[j - 1] + w * (level_[j] - level_[j - 1]);
  }

  void trace_rings() {
    const int n = stats_.rings;
    rings_.resize(n);
    rings_.front().curve = left_curve_;
    rings_.front().fixed = true;
    rings_.back().curve = right_curve_;
    rings_.back().fixed = true;
    for (int k = 1; k + 1 < n; ++k) {
      rings_[k].curve = main_contour(triangles_, positions_, f_, iso_value(k), &stats_.extra_loops);
    }
  }

  void assign_sample_counts() {
    const int n = stats_.rings;
    const int n_l = static_cast<int>(tube_.left_samples.size());
    const int n_r = static_cast<int>(tube_.right_samples.size());
    const int n_small = std::min(n_l, n_r), n_big = std::max(n_l, n_r);
    // Counted from the side with fewer samples: ring x of the inner rings 1..n-2 doubles the
    // count when the Bresenham line (0,0)→(n-2, t) steps up there; the last doubling is clamped.
    std::vector<int> counts(n, n_small);
    int64_t count = n_small;
    const auto transitions = transition_rings(n - 2, stats_.transitions);
    size_t next_transition = 0;
    for (int x = 1; x + 1 < n; ++x) {
      if (next_transition < transitions.size() && transitions[next_transition] == x) {
        count = std::min<int64_t>(2 * count, n_big);
        ++next_transition;
      }
      counts[x] = static_cast<int>(count);
    }
    counts[n - 1] = n_big;
    if (n_l > n_r) std::reverse(counts.begin(), counts.end());
    for (int k = 0; k < n; ++k) rings_[k].count = counts[k];
  }

  void align_rings() {
    const int n = stats_.rings;
    Ring& left = rings_.front();
    left.points = tube_.left_samples;
    left.spacing.resize(left.count);
    for (int i = 0; i < left.count; ++i) left.spacing[i] = wrap(left_u_[i] - left_u_[0]);
    left.phase = left_u_[0];
    for (int i = 0; i < left.count; ++i) left.vertex.push_back(i);

    // Sample 0 of each inner ring: the point of its contour nearest to the previous ring's.
    Vector3d previous = left.points[0];
    for (int k = 1; k + 1 < n; ++k) {
      rings_[k].phase = rings_[k].curve.project(previous).u;
      previous = rings_[k].curve.at(rings_[k].phase);
    }
    // The right ring starts at its sample nearest to where the chain arrives; the remaining
    // offset (at most half a sample spacing) is spread evenly over the inner rings as a twist.
    Ring& right = rings_.back();
    const double arrival = right.curve.project(previous).u;
    const int n_r = right.count;
    int first = 0;
    for (int o = 1; o < n_r; ++o) {
      if (std::abs(wrap_signed(right_u_[o] - arrival)) <
          std::abs(wrap_signed(right_u_[first] - arrival))) {
        first = o;
      }
    }
    const double twist = wrap_signed(right_u_[first] - arrival);
    // Ring order j runs against the original right order: original index (first - j) mod n_r.
    for (int j = 0; j < n_r; ++j) {
      const int o = ((first - j) % n_r + n_r) % n_r;
      right.points.push_back(tube_.right_samples[o]);
      right.vertex.push_back(static_cast<int32_t>(tube_.left_samples.size()) + o);
      right.spacing.push_back(wrap(right_u_[o] - right_u_[first]));
    }
    right.phase = right_u_[first];

    // Inner spacing: even by arc length, blended towards an interface's own spacing on the rings
    // that have its sample count, linearly in the ring index (interface samples come from a cut
    // polygon and are not evenly spaced).
    int left_run = 0, right_run = 0;  // rings sharing the interface's count
    while (left_run < n && rings_[left_run].count == left.count) ++left_run;
    while (right_run < n && rings_[n - 1 - right_run].count == right.count) ++right_run;
    const bool one_run = left_run == n;
    for (int k = 1; k + 1 < n; ++k) {
      Ring& ring = rings_[k];
      ring.phase += twist * k / (n - 1);
      double w_left = 0, w_right = 0;
      if (one_run) {
        w_left = 1 - static_cast<double>(k) / (n - 1);
        w_right = 1 - w_left;
      } else {
        if (k < left_run) w_left = 1 - static_cast<double>(k) / left_run;
        if (n - 1 - k < right_run) w_right = 1 - static_cast<double>(n - 1 - k) / right_run;
      }
      ring.spacing.resize(ring.count);
      for (int i = 0; i < ring.count; ++i) {
        double u = (1 - w_left - w_right) * i / ring.count;
        if (w_left > 0) u += w_left * left.spacing[i];
        if (w_right > 0) u += w_right * right.spacing[i];
        ring.spacing[i] = u;
      }
      place_samples(ring);
    }
  }

  void place_samples(Ring& ring) const {
    ring.points.resize(ring.count);
    for (int i = 0; i < ring.count; ++i)
      ring.points[i] = ring.curve.at(ring.phase + ring.spacing[i]);
  }

  // Faces between ring g (A) and g+1 (B): the Bresenham path of (i, j) pairs; a step is a quad
  // (B_j, B_j+1, A_i+1, A_i) where both advance, else a triangle. B lies to the right of A's
  // direction seen from outside, so these corners run counter-clockwise.
  void connect_rings() {
    const int n = stats_.rings;
    gaps_.assign(n - 1, {});
    for (int g = 0; g + 1 < n; ++g) {
      const int m = rings_[g].count, p = rings_[g + 1].count;
      const auto cells = ring_connection(m, p);
      for (size_t c = 0; c + 1 < cells.size(); ++c) {
        const Cell a = cells[c], b = cells[c + 1];
        Face face;
        face.corner[face.size++] = {g + 1, a.y % p};
        if (b.y > a.y) face.corner[face.size++] = {g + 1, b.y % p};
        if (b.x > a.x) face.corner[face.size++] = {g, b.x % m};
        face.corner[face.size++] = {g, a.x % m};
        gaps_[g].push_back(face);
        if (face.size == 4)
          ++stats_.quads;
        else
          ++stats_.triangles;
      }
    }
  }

  std::array<Vector3d, 4> corners(const Face& face) const {
    std::array<Vector3d, 4> p;
    for (int k = 0; k < 4; ++k) p[k] = rings_[face.corner[k].ring].points[face.corner[k].index];
    return p;
  }

  // Mean |angle − 90°| and its root mean square over all quad corners, degrees.
  std::pair<double, double> angle_deviation() const {
    double sum = 0, squares = 0;
    int64_t corners_counted = 0;
    for (const auto& gap : gaps_) {
      for (const auto& face : gap) {
        if (face.size != 4) continue;
        const auto [s, q] = quad_deviation_degrees(corners(face));
        sum += s;
        squares += q;
        corners_counted += 4;
      }
    }
    if (corners_counted == 0) return {0, 0};
    return {sum / corners_counted, std::sqrt(squares / corners_counted)};
  }

  // Σ (angle − 90°)² over the quads touching inner ring k.
  double ring_energy(int k) const {
    double sum = 0;
    for (int g : {k - 1, k}) {
      for (const auto& face : gaps_[g]) {
        if (face.size == 4) sum += quad_energy(corners(face));
      }
    }
    return sum;
  }

  double energy_at(int k, double phase) {
    rings_[k].phase = phase;
    place_samples(rings_[k]);
    return ring_energy(k);
  }

  // Gauss-Seidel over the inner rings; each ring's rotation (its phase, keeping the relative
  // spacing) minimises its energy by a sampled search over ±1/2 sample spacing, refined by golden
  // section around the best sample. A ring only moves when its energy drops.
  void optimise_rotation() {
    const int n = stats_.rings;
    for (int sweep = 0; sweep < kSweeps; ++sweep) {
      context_.cancel.throw_if_cancelled(kStage);
      for (int k = 1; k + 1 < n; ++k) {
        const double start = rings_[k].phase;
        double best_phase = start, best = ring_energy(k);
        const double step = 0.5 / rings_[k].count / kSearchSamples / (sweep + 1);
        for (int i = -kSearchSamples; i <= kSearchSamples; ++i) {
          if (i == 0) continue;
          const double e = energy_at(k, start + i * step);
          if (e < best) best = e, best_phase = start + i * step;
        }
        constexpr double kInvPhi = 0.6180339887498949;
        double a = best_phase - step, b = best_phase + step;
        double c = b - kInvPhi * (b - a), d = a + kInvPhi * (b - a);
        double ec = energy_at(k, c), ed = energy_at(k, d);
        for (int it = 0; it < kGoldenSteps; ++it) {
          if (ec < ed) {
            b = d, d = c, ed = ec;
            c = b - kInvPhi * (b - a);
            ec = energy_at(k, c);
          } else {
            a = c, c = d, ec = ed;
            d = a + kInvPhi * (b - a);
            ed = energy_at(k, d);
          }
        }
        if (std::min(ec, ed) < best) best = std::min(ec, ed), best_phase = ec < ed ? c : d;
        rings_[k].phase = best_phase;
        place_samples(rings_[k]);
      }
    }
  }

  // The faces (gap, index) at each sample of ring k.
  std::vector<std::vector<std::pair<int, int>>> faces_at(int k) const {
    std::vector<std::vector<std::pair<int, int>>> at(rings_[k].count);
    for (int g : {k - 1, k}) {
      for (size_t f = 0; f < gaps_[g].size(); ++f) {
        const Face& face = gaps_[g][f];
        for (int c = 0; c < face.size; ++c) {
          if (face.corner[c].ring == k) at[face.corner[c].index].emplace_back(g, f);
        }
      }
    }
    return at;
  }

  // Σ (angle − 90°)² over the quads at one sample (quad_energy, fold penalty included), plus the
  // fold penalty for each triangle there whose normal turned against (or collapsed to below 5 %
  // of) its normal before the relaxation.
  struct SampleFace {
    int gap = 0, face = 0;
    int opposite = -1;             // quads: the corner opposite the sample, which does not move
    double opposite_deviation2 = 0;  // its squared deviation (corner_deviation2)
  };
  double sample_energy(const std::vector<SampleFace>& faces) const {
    constexpr double kFoldPenalty = 10;
    double sum = 0;
    for (const auto& [g, f, opposite, opposite_deviation2] : faces) {
      const Face& face = gaps_[g][f];
      const auto p = corners(face);
      if (face.size == 4) {
        sum += quad_energy(p, opposite, opposite_deviation2);
      } else {
        const Vector3d n = (p[1] - p[0]).cross(p[2] - p[0]);
        const Vector3d& n0 = triangle_normal_[g][f];
        if (n.dot(n0) <= 0.05 * n0.squaredNorm()) sum += kFoldPenalty;
      }
    }
    return sum;
  }

  // Tangential relaxation (added to the paper's rotation, which moves a ring's samples as one):
  // Gauss-Seidel over the samples of the inner rings, each moving alone along its ring curve
  // (so it stays on the iso-contour) to the position that minimises the squared angle deviation of
  // the quads at it; it keeps its order on the ring, at least kRelaxGap of an even spacing from
  // its neighbours. Sampled search over that interval, refined by golden section; a sample only
  // moves when its energy drops, so the objective never rises. This straightens the shear that
  // the rotation leaves where a ring's neighbours are spaced unevenly: next to an interface
  // (junction samples are not evenly spaced), at transitions, and between rings whose contours
  // are not parallel.
  void relax_spacing() {
    const int n = stats_.rings;
    triangle_normal_.assign(n - 1, {});
    for (int g = 0; g + 1 < n; ++g) {
      triangle_normal_[g].resize(gaps_[g].size(), Vector3d::Zero());
      for (size_t f = 0; f < gaps_[g].size(); ++f) {
        if (gaps_[g][f].size != 3) continue;
        const auto p = corners(gaps_[g][f]);
        triangle_normal_[g][f] = (p[1] - p[0]).cross(p[2] - p[0]);
      }
    }
    std::vector<std::vector<std::vector<std::pair<int, int>>>> at(n);
    for (int k = 1; k + 1 < n; ++k) at[k] = faces_at(k);
    constexpr double kInvPhi = 0.6180339887498949;
    std::vector<SampleFace> faces;  // at the sample being moved
    for (int sweep = 0; sweep < kRelaxSweeps; ++sweep) {
      context_.cancel.throw_if_cancelled(kStage);
      for (int k = 1; k + 1 < n; ++k) {
        Ring& ring = rings_[k];
        const int m = ring.count;
        const double gap = kRelaxGap / m, widest = kRelaxMaxGap / m;
        for (int i = 0; i < m; ++i) {
          const double current = ring.spacing[i];
          const double before = i > 0 ? ring.spacing[i - 1] : ring.spacing[m - 1] - 1;
          const double after = i + 1 < m ? ring.spacing[i + 1] : ring.spacing[0] + 1;
          const double lo = std::min(current, std::max(before + gap, after - widest));
          const double hi = std::max(current, std::min(after - gap, before + widest));
          if (!(hi > lo)) continue;
          faces.clear();
          for (const auto& [g, f] : at[k][i]) {
            SampleFace entry{g, f};
            const Face& face = gaps_[g][f];
            if (face.size == 4) {
              for (int c = 0; c < 4; ++c) {
                if (face.corner[c].ring == k && face.corner[c].index == i)
                  entry.opposite = (c + 2) % 4;
              }
              if (entry.opposite >= 0)
                entry.opposite_deviation2 = corner_deviation2(corners(face), entry.opposite);
            }
            faces.push_back(entry);
          }
          auto place = [&](double u) {
            ring.spacing[i] = u;
            ring.points[i] = ring.curve.at(ring.phase + u);
          };
          auto energy = [&](double u) {
            place(u);
            return sample_energy(faces);
          };
          double best_u = current, best = energy(current);
          const double step = (hi - lo) / kRelaxSamples;
          for (int j = 0; j <= kRelaxSamples; ++j) {
            const double u = lo + j * step;
            const double e = energy(u);
            if (e < best) best = e, best_u = u;
          }
          double a = std::max(lo, best_u - step), b = std::min(hi, best_u + step);
          double c = b - kInvPhi * (b - a), d = a + kInvPhi * (b - a);
          double ec = energy(c), ed = energy(d);
          for (int it = 0; it < kRelaxGolden; ++it) {
            if (ec < ed) {
              b = d, d = c, ed = ec;
              c = b - kInvPhi * (b - a);
              ec = energy(c);
            } else {
              a = c, c = d, ec = ed;
              d = a + kInvPhi * (b - a);
              ed = energy(d);
            }
          }
          if (std::min(ec, ed) < best) best_u = ec < ed ? c : d;
          place(best_u);
        }
      }
    }
  }

  // Into `out`, which must be empty.
  void build_mesh(PolyMesh& out) const {
    std::vector<PolyMesh::VertexHandle> handles;
    auto add = [&](const Vector3d& p) { handles.push_back(out.add_vertex({p[0], p[1], p[2]})); };
    for (const auto& p : tube_.left_samples) add(p);
    for (const auto& p : tube_.right_samples) add(p);
    std::vector<std::vector<int32_t>> vertex(rings_.size());
    for (size_t k = 0; k < rings_.size(); ++k) {
      if (rings_[k].fixed) {
        vertex[k] = rings_[k].vertex;
        continue;
      }
      for (const auto& p : rings_[k].points) {
        vertex[k].push_back(static_cast<int32_t>(handles.size()));
        add(p);
      }
    }
    std::vector<PolyMesh::VertexHandle> corners;
    for (const auto& gap : gaps_) {
      for (const auto& face : gap) {
        corners.clear();
        for (int c = 0; c < face.size; ++c) {
          corners.push_back(handles[vertex[face.corner[c].ring][face.corner[c].index]]);
        }
        if (!out.add_face(corners).is_valid()) {
          throw InternalError(kStage, format("tube output: face between rings %d and %d cannot "
                                             "be added (complex edge)",
                                             face.corner[face.size - 1].ring, face.corner[0].ring));
        }
      }
    }
  }

  const Tube& tube_;
  const Options& options_;
  const StageContext& context_;
  const TriMesh& mesh_;
  TubeStats stats_;
  ClosedPolyline left_curve_, right_curve_;  // interface loops in ring direction
  std::vector<double> left_u_, right_u_;     // samples' u on those curves (original order)
  Triangulation triangles_;
  std::vector<Vector3d> positions_;
  std::vector<double> f_;
  std::vector<double> level_, distance_;
  std::vector<Ring> rings_;
  std::vector<std::vector<Face>> gaps_;
  std::vector<std::vector<Vector3d>> triangle_normal_;  // per gap and face, before the relaxation
};

}  // namespace

TubeMesh mesh_tube(const Tube& tube, const Options& options, const StageContext& context) {
  TubeMesh result;
  TubeMesher(tube, options, context).run(result);
  return result;
}

std::vector<TubeMesh> mesh_tubes(const std::vector<Tube>& tubes, const Options& options,
                                 const StageContext& context) {
  const auto start = Clock::now();
  std::vector<TubeMesh> result(tubes.size());
  StageContext inner;  // each tube runs on one thread, reports through the counter below
  inner.cancel = context.cancel;
  inner.threads = 1;
  std::mutex progress_mutex;
  size_t done = 0;
  auto body = [&](const tbb::blocked_range<size_t>& range) {
    for (size_t i = range.begin(); i != range.end(); ++i) {
      try {
        TubeMesher(tubes[i], options, inner).run(result[i]);
      } catch (const InvalidInput& e) {
        throw InvalidInput(kStage, "tube " + std::to_string(i) + ": " + e.message());
      }
      std::lock_guard lock(progress_mutex);
      ++done;
      context.progress(static_cast<double>(done) / tubes.size(), "tubes");
    }
  };
  const tbb::blocked_range<size_t> all(0, tubes.size(), 1);
  if (context.threads > 0) {
    tbb::task_arena arena(context.threads);
    arena.execute([&] { tbb::parallel_for(all, body); });
  } else {
    tbb::parallel_for(all, body);
  }
  context.cancel.throw_if_cancelled(kStage);
  spdlog::debug("tubes: {} tubes in {:.3f} s", tubes.size(), since(start));
  return result;
}

nlohmann::json to_json(const TubeStats& stats) {
  return {{"rings", stats.rings},
          {"transitions", stats.transitions},
          {"quads", stats.quads},
          {"triangles", stats.triangles},
          {"angle_deviation_before", stats.angle_deviation_before},
          {"angle_deviation_rotated", stats.angle_deviation_rotated},
          {"angle_deviation_after", stats.angle_deviation_after},
          {"angle_rms_before", stats.angle_rms_before},
          {"angle_rms_after", stats.angle_rms_after},
          {"seconds", stats.seconds},
          {"centre_length", stats.centre_length},
          {"intrinsic_flips", stats.intrinsic_flips},
          {"negative_weights", stats.negative_weights},
          {"clamped_laplacian", stats.clamped_laplacian},
          {"extra_loops", stats.extra_loops},
          {"inverted_faces", stats.inverted_faces},
          {"self_intersections", stats.self_intersections},
          {"degenerate_faces", stats.degenerate_faces},
          {"relaxation_undone", stats.relaxation_undone}};
}

}  // namespace angiomesh::tubes
