#include "angiomesh/phantom/presets.h"

#include "angiomesh/phantom/field.h"

#include <spdlog/spdlog.h>
#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <queue>
#include <vector>

namespace angiomesh::phantom::detail {

uint64_t mix64(uint64_t x) {
  x ^= x >> 30;
  x *= 0xbf58476d1ce4e5b9ULL;
  x ^= x >> 27;
  x *= 0x94d049bb133111ebULL;
  x ^= x >> 31;
  return x;
}

uint64_t Random::next() {
  state_ += 0x9e3779b97f4a7c15ULL;
  return mix64(state_);
}

double Random::uniform() {
  return double(next() >> 11) * 0x1.0p-53;
}

double Random::uniform(double lo, double hi) {
  return lo + (hi - lo) * uniform();
}

double Random::normal() {
  const double u1 = 1.0 - uniform();  // (0, 1]
  const double u2 = uniform();
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
}

Eigen::Vector3d Random::unit_vector() {
  const double z = uniform(-1, 1);
  const double a = uniform(0, 2 * std::numbers::pi);
  const double s = std::sqrt(std::max(0.0, 1 - z * z));
  return {s * std::cos(a), s * std::sin(a), z};
}

namespace {

using Eigen::Vector3d;
constexpr double kPi = std::numbers::pi;
constexpr double kSmallMargin = 5.0;  // mm of background around the small presets' vessels

class GraphBuilder {
 public:
  int node(const Vector3d& position, double radius) {
    const int id = int(truth_.nodes.size());
    truth_.nodes.push_back(Node{id, position, radius});
    return id;
  }
  void edge(int a, int b) { truth_.edges.push_back(Edge{a, b}); }
  // A chain of new nodes from `from`; returns the last node.
  int chain(int from, const std::vector<std::pair<Vector3d, double>>& points) {
    int last = from;
    for (const auto& [p, r] : points) {
      const int next = node(p, r);
      edge(last, next);
      last = next;
    }
    return last;
  }
  Truth& truth() { return truth_; }
  const Truth& truth() const { return truth_; }

 private:
  Truth truth_;
};

// The box of the nodes' spheres plus a margin of background.
PresetGeometry fit_box(Truth truth, int root, double spacing) {
  Vector3d lo = Vector3d::Constant(1e300), hi = Vector3d::Constant(-1e300);
  for (const Node& n : truth.nodes) {
    lo = lo.cwiseMin(n.position - Vector3d::Constant(n.radius));
    hi = hi.cwiseMax(n.position + Vector3d::Constant(n.radius));
  }
  const double margin = std::max(kSmallMargin, 6 * spacing);
  PresetGeometry g;
  g.truth = std::move(truth);
  g.box_min = lo - Vector3d::Constant(margin);
  g.box_size = hi - lo + Vector3d::Constant(2 * margin);
  g.root = root;
  return g;
}

// Bifurcations, one trifurcation, radii 3 -> 1 mm.
PresetGeometry tree(double spacing) {
  GraphBuilder g;
  const int root = g.node({20, 20, 3}, 3.0);
  const int j1 = g.node({20, 20, 12}, 2.8);  // bifurcation
  const int j2 = g.node({11, 20, 20}, 2.0);  // trifurcation (degree 4)
  const int j3 = g.node({29, 20, 21}, 2.2);  // bifurcation
  g.edge(root, j1);
  g.edge(j1, j2);
  g.edge(j1, j3);
  g.chain(j2, {{{4, 14, 30}, 1.1}});
  g.chain(j2, {{{6, 27, 31}, 1.2}});
  g.chain(j2, {{{13, 21, 33}, 1.0}});
  g.chain(j3, {{{34, 13, 31}, 1.4}});
  const int j4 = g.chain(j3, {{{33, 28, 33}, 1.6}});  // bifurcation
  g.chain(j4, {{{37, 30, 38}, 1.0}});
  g.chain(j4, {{{28, 33, 38}, 1.0}});
  return fit_box(std::move(g.truth()), root, spacing);
}

// A ring (24-gon, radius 9 mm, in the x-z plane) fed from below, drained above and at both sides:
// one cycle, so the true surface has genus 1 (like the circle of Willis).
PresetGeometry loop(double spacing) {
  GraphBuilder g;
  constexpr int kRing = 24;
  constexpr double kRadius = 9;
  std::vector<int> ring(kRing);
  for (int s = 0; s < kRing; ++s) {
    const double angle = -kPi / 2 + 2 * kPi * s / kRing;  // s = 0 bottom, 6 right, 12 top, 18 left
    const double up = std::sin(angle);                    // -1 bottom .. 1 top
    const double r = 1.7 - 0.25 * up;                     // 1.95 at the bottom, 1.45 at the top
    ring[s] = g.node({kRadius * std::cos(angle), 0, kRadius * up}, r);
  }
  for (int s = 0; s < kRing; ++s) g.edge(ring[s], ring[(s + 1) % kRing]);
  const int inlet = g.node({0, 0, -kRadius - 10}, 2.2);
  g.edge(inlet, ring[0]);
  g.chain(ring[12], {{{0, 0, kRadius + 10}, 1.2}});
  g.chain(ring[6], {{{kRadius + 9, 0, 4}, 1.0}});
  g.chain(ring[18], {{{-kRadius - 9, 0, 4}, 1.0}});
  return fit_box(std::move(g.truth()), inlet, spacing);
}

// Two branches of one tree that cross each other with a surface gap of kKissingGap voxels: branch
// A leaves the trunk at j1 and rises through the crossing, branch B leaves at j2 and descends
// through it. Near the crossing both are straight with radius kKissingRadius, their axes skew lines
// whose closest points are (14, -a, 16) and (14, +a, 16), a = kKissingRadius + gap/2, so the
// closest surface gap is exactly kKissingGap * spacing. A and B share no junction, so phi does not
// blend them: the true surface has genus 0, but thresholding at voxel resolution fuses them.
constexpr double kKissingGap = 0.4;     // voxels
constexpr double kKissingRadius = 1.5;  // mm
PresetGeometry kissing(double spacing) {
  GraphBuilder g;
  const double a = kKissingRadius + 0.5 * kKissingGap * spacing;
  const double half = 7;  // mm of straight run on each side of the crossing
  const Vector3d centre_a(14, -a, 16), centre_b(14, a, 16);
  const double c = std::cos(25 * kPi / 180), s = std::sin(25 * kPi / 180);
  const Vector3d dir_a(c, 0, s), dir_b(c, 0, -s);

  const int root = g.node({0, 0, 0}, 2.5);
  const int j1 = g.node({0, 0, 8}, 2.4);
  const int j2 = g.node({0, 0, 24}, 2.2);
  g.edge(root, j1);
  g.edge(j1, j2);
  g.chain(j2, {{{0, 0, 32}, 2.0}});
  g.chain(j1, {{centre_a - half * dir_a, kKissingRadius},
               {centre_a + half * dir_a, kKissingRadius},
               {{26, -a, 26}, 1.2}});
  g.chain(j2, {{centre_b - half * dir_b, kKissingRadius},
               {centre_b + half * dir_b, kKissingRadius},
               {{26, a, 6}, 1.2}});
  PresetGeometry geometry = fit_box(std::move(g.truth()), root, spacing);
  // Put the plane y = 0 (the middle of the gap) half-way between two rows of voxel centres: the
  // rows on either side then lie inside A and inside B, face to face, as at an unlucky crossing in
  // a real scan. (With a row on y = 0 the gap would show up as one row of background.)
  const double rows = std::ceil(-geometry.box_min.y() / spacing - 0.5);
  const double shifted = -(rows + 0.5) * spacing;
  geometry.box_size.y() += geometry.box_min.y() - shifted;
  geometry.box_min.y() = shifted;
  return geometry;
}

// A helix (radius 5 mm, pitch 9 mm, two turns) and a sine wave (amplitude 3 mm, wavelength 16 mm)
// off one junction; curvature radii (5.4 and 2.2 mm) stay above the tube radii, so genus 0.
PresetGeometry tortuous(double spacing) {
  GraphBuilder g;
  const int root = g.node({0, 0, 0}, 2.0);
  const int j = g.node({0, 0, 6}, 1.8);
  g.edge(root, j);

  std::vector<std::pair<Vector3d, double>> helix;
  constexpr int kHelixSteps = 48;  // 15 degrees each
  const double rise = 9 / (2 * kPi);
  for (int s = 0; s <= kHelixSteps; ++s) {
    const double t = 4 * kPi * s / kHelixSteps;
    const double theta = kPi + t;
    helix.push_back({{8 + 5 * std::cos(theta), 5 * std::sin(theta), 7 + rise * t},
                     1.5 - 0.5 * s / kHelixSteps});
  }
  g.chain(j, helix);

  std::vector<std::pair<Vector3d, double>> wave;
  constexpr int kWaveSteps = 24;  // 1 mm each
  for (int s = 0; s <= kWaveSteps; ++s) {
    const double t = s;
    wave.push_back(
        {{-3 - 0.3 * t, 3 * std::sin(2 * kPi * t / 16), 8 + t}, 1.4 - 0.4 * s / kWaveSteps});
  }
  g.chain(j, wave);
  return fit_box(std::move(g.truth()), root, spacing);
}

// A carotid-like bifurcation whose internal branch narrows to kStenosisFraction of its radius
// over 2 * kStenosisHalfWidth mm (a cos^2 profile sampled every 0.5 mm).
constexpr double kStenosisFraction = 0.3;
constexpr double kStenosisHalfWidth = 4;  // mm
PresetGeometry stenosis(double spacing) {
  GraphBuilder g;
  const int root = g.node({0, 0, 0}, 3.0);
  const int j = g.node({0, 0, 14}, 3.0);
  g.edge(root, j);

  const Vector3d ica_end(-4, 0, 50);
  const double ica_length = (ica_end - g.truth().nodes[j].position).norm();
  const Vector3d ica_dir = (ica_end - g.truth().nodes[j].position) / ica_length;
  constexpr double kRadius = 2.5, kCentre = 14;  // ICA radius, stenosis centre (mm along the ICA)
  std::vector<double> stations = {4, 8};
  for (double s = kCentre - kStenosisHalfWidth; s <= kCentre + kStenosisHalfWidth + 1e-9;
       s += 0.5) {
    stations.push_back(s);
  }
  for (double s = 22; s < ica_length - 1; s += 4) stations.push_back(s);
  stations.push_back(ica_length);
  std::vector<std::pair<Vector3d, double>> ica;
  for (double s : stations) {
    double r = kRadius;
    const double u = (s - kCentre) / kStenosisHalfWidth;
    if (std::abs(u) < 1) {
      const double c = std::cos(kPi * u / 2);
      r = kRadius * (1 - (1 - kStenosisFraction) * c * c);
    }
    ica.push_back({g.truth().nodes[j].position + s * ica_dir, r});
  }
  g.chain(j, ica);
  g.chain(j, {{{9, 0, 24}, 2.0}, {{12, 0, 44}, 1.5}});
  return fit_box(std::move(g.truth()), root, spacing);
}

// ---- paper-scale: a random recursive branching tree -------------------------------------------

constexpr int kPaperDims[3] = {288, 384, 185};
constexpr double kPaperSpacing = 0.5;
constexpr int kPaperJunctions = 200;  // bifurcations to grow
constexpr double kPaperRootRadius = 4.0;
constexpr double kPaperMinRadius = 0.5;
constexpr double kTaper = 0.01;     // radius lost along one branch, fraction
constexpr double kAlphaMin = 0.2;   // smallest child/parent radius asymmetry at a bifurcation
constexpr double kClearance = 1.0;  // mm between the surfaces of vessels that do not touch

struct Segment {
  Vector3d a, b;
  double r = 0;  // larger end radius
  int node_a = 0, node_b = 0;
};

// Squared distance between segments p0p1 and q0q1 (Ericson, Real-Time Collision Detection 5.1.9).
double segment_distance_sq(const Vector3d& p0, const Vector3d& p1, const Vector3d& q0,
                           const Vector3d& q1) {
  const Vector3d d1 = p1 - p0, d2 = q1 - q0, r = p0 - q0;
  const double a = d1.squaredNorm(), e = d2.squaredNorm(), f = d2.dot(r);
  double s = 0, t = 0;
  if (a <= 1e-12 && e <= 1e-12) return r.squaredNorm();
  if (a <= 1e-12) {
    t = std::clamp(f / e, 0.0, 1.0);
  } else {
    const double c = d1.dot(r);
    if (e <= 1e-12) {
      s = std::clamp(-c / a, 0.0, 1.0);
    } else {
      const double b = d1.dot(d2), denom = a * e - b * b;
      s = denom > 1e-12 ? std::clamp((b * f - c * e) / denom, 0.0, 1.0) : 0.0;
      t = (b * s + f) / e;
      if (t < 0) {
        t = 0;
        s = std::clamp(-c / a, 0.0, 1.0);
      } else if (t > 1) {
        t = 1;
        s = std::clamp((b - c) / a, 0.0, 1.0);
      }
    }
  }
  return (p0 + d1 * s - (q0 + d2 * t)).squaredNorm();
}

// Grows a tree from one root (radius 4 mm, at the middle of the y = 0 face, pointing +y). Tips are
// taken largest radius first; each grows a branch of (6..10) r + 2 mm in segments of about 2.5 r
// with small random turns, bent away from the borders, then forks by Murray's law
// (r0^3 = r1^3 + r2^3, mostly asymmetric: a side branch off a continuing trunk) at Murray's optimal
// angles, until kPaperJunctions forks exist. Every segment keeps kClearance from all segments not
// meeting it at its start node, so vessels only touch at their junctions and the true surface has
// genus 0. One sequential generator: the same seed gives the same tree.
class PaperTree {
 public:
  PaperTree(uint64_t seed, const Vector3d& box_size) : random_(seed), size_(box_size) {}

  Truth grow() {
    const Vector3d root_pos(0.5 * size_.x(), kBorder + kPaperRootRadius + 2, 0.5 * size_.z());
    const int root = builder_.node(root_pos, kPaperRootRadius);
    queue_.push(Tip{root, Vector3d::UnitY(), kPaperRootRadius, order_++, false});
    while (!queue_.empty()) {
      const Tip tip = queue_.top();
      queue_.pop();
      grow_branch(tip);
    }
    spdlog::debug(
        "phantom paper-scale: {} nodes, {} edges, {} bifurcations; branches ended "
        "blocked {}, too thin to fork {}, no room to fork {}",
        builder_.truth().nodes.size(), builder_.truth().edges.size(), junctions_, blocked_,
        too_thin_, no_fork_);
    return std::move(builder_.truth());
  }

 private:
  static constexpr double kBorder = 3.0;  // mm of background between vessel and volume border
  struct Tip {
    int node;
    Vector3d dir;
    double radius;  // radius of the branch to grow (its first node)
    int order;
    bool started;  // its first segment exists (children get it when their parent bifurcates)
    bool operator<(const Tip& o) const {  // max-heap: largest radius first, then oldest
      return radius != o.radius ? radius < o.radius : order > o.order;
    }
  };

  const Node& node(int id) const { return builder_.truth().nodes[id]; }

  bool inside(const Vector3d& p, double r) const {
    return (p.array() - r >= kBorder).all() && (p.array() + r <= size_.array() - kBorder).all();
  }

  // Whether the cone from node `from` to (b, rb) keeps kClearance from every segment not incident
  // to `from`. The part inside the sphere of `from` is skipped: it touches the neighbours there.
  bool free(int from, const Vector3d& b, double rb) const {
    const Vector3d a = node(from).position;
    const double ra = node(from).radius;
    const double length = (b - a).norm();
    const Vector3d start = a + (b - a) * std::min(0.9, (ra + kClearance) / length);
    const double r = std::max(ra, rb);
    const Vector3d lo = start.cwiseMin(b), hi = start.cwiseMax(b);
    for (const Segment& s : segments_) {
      if (s.node_a == from || s.node_b == from) continue;
      const double need = r + s.r + kClearance;
      const Vector3d slo = s.a.cwiseMin(s.b), shi = s.a.cwiseMax(s.b);
      if (((slo.array() - need) > hi.array()).any() || ((shi.array() + need) < lo.array()).any()) {
        continue;
      }
      if (segment_distance_sq(start, b, s.a, s.b) < need * need) return false;
    }
    return true;
  }

  int add_segment(int from, const Vector3d& b, double rb) {
    const int to = builder_.node(b, rb);
    builder_.edge(from, to);
    segments_.push_back(Segment{node(from).position, b, std::max(node(from).radius, rb), from, to});
    return to;
  }

  // Direction d turned by a random angle of about `spread` radians.
  Vector3d jitter(const Vector3d& d, double spread) {
    return (d + spread * random_.unit_vector()).normalized();
  }

  // Direction d bent away from volume borders closer than kSteerDistance (branches that run into a
  // border stop growing; the tree should fill the volume instead).
  Vector3d steer(const Vector3d& p, const Vector3d& d) const {
    constexpr double kSteerDistance = 20;  // mm
    Vector3d push = Vector3d::Zero();
    for (int a = 0; a < 3; ++a) {
      push[a] += std::max(0.0, 1 - (p[a] - kBorder) / kSteerDistance);
      push[a] -= std::max(0.0, 1 - (size_[a] - kBorder - p[a]) / kSteerDistance);
    }
    return (d + 0.6 * push).normalized();
  }

  // Tries a segment from `from` along about `dir`; returns the new node or -1.
  int try_segment(int from, const Vector3d& dir, double length, double radius, double spread,
                  Vector3d* used_dir) {
    constexpr int kTries = 12;
    for (int t = 0; t < kTries; ++t) {
      const Vector3d d = t == 0 ? dir : jitter(dir, spread * (1 + 0.25 * t));
      const Vector3d b = node(from).position + length * d;
      if (!inside(b, radius) || !free(from, b, radius)) continue;
      *used_dir = d;
      return add_segment(from, b, radius);
    }
    return -1;
  }

  void grow_branch(const Tip& tip) {
    // The tip's first segment already exists (made when its parent bifurcated, or none for the
    // root); walk on with small turns and a slight taper.
    const double r0 = tip.radius;
    const double length = r0 * random_.uniform(6, 10) + 2;
    const double seg_length = std::max(2.5 * r0, 3.0);
    const int segments = std::max(1, int(std::round(length / seg_length)));
    int current = tip.node;
    Vector3d dir = tip.dir;
    for (int s = tip.started ? 1 : 0; s < segments; ++s) {
      const double r = std::max(kPaperMinRadius, r0 * (1 - kTaper * (s + 1) / segments));
      Vector3d used;
      const Vector3d want = steer(node(current).position, jitter(dir, 0.25));
      const int next = try_segment(current, want, length / segments, r, 0.35, &used);
      if (next < 0) {  // blocked: the branch ends here, it may still fork
        ++blocked_;
        break;
      }
      current = next;
      dir = used;
    }
    if ((tip.started || current != tip.node) && junctions_ < kPaperJunctions) {
      bifurcate(current, steer(node(current).position, dir));
    }
  }
  // Murray's law r0^3 = r1^3 + r2^3 with a random asymmetry and Murray's optimal angles; both
  // children's first segments must fit, else the branch ends.
  void bifurcate(int at, const Vector3d& dir) {
    const double r0 = node(at).radius;
    // Mostly side branches off a continuing trunk, as in real arterial trees.
    const double skew = random_.uniform();
    const double alpha = kAlphaMin + (1 - kAlphaMin) * skew * skew;
    const double r1 = r0 / std::cbrt(1 + alpha * alpha * alpha);
    const double r2 = std::max(kPaperMinRadius, alpha * r1);
    if (r1 < kPaperMinRadius) {
      ++too_thin_;
      return;
    }
    auto murray_angle = [&](double ra, double rb) {
      const double c =
          (std::pow(r0, 4) + std::pow(ra, 4) - std::pow(rb, 4)) / (2 * r0 * r0 * ra * ra);
      return std::clamp(std::acos(std::clamp(c, -1.0, 1.0)), 0.3, 1.4);
    };
    const double theta1 = murray_angle(r1, r2), theta2 = murray_angle(r2, r1);
    constexpr int kTries = 16;
    for (int t = 0; t < kTries; ++t) {
      Vector3d u = random_.unit_vector();
      u = (u - u.dot(dir) * dir);
      if (u.norm() < 1e-6) continue;
      u.normalize();
      const Vector3d d1 = std::cos(theta1) * dir + std::sin(theta1) * u;
      const Vector3d d2 = std::cos(theta2) * dir - std::sin(theta2) * u;
      const double l1 = std::max(2.5 * r1, 3.0), l2 = std::max(2.5 * r2, 3.0);
      const Vector3d b1 = node(at).position + l1 * d1, b2 = node(at).position + l2 * d2;
      if (!inside(b1, r1) || !inside(b2, r2) || !free(at, b1, r1) || !free(at, b2, r2)) continue;
      // The siblings share `at`, so neither check sees the other: their angle keeps them apart.
      const int c1 = add_segment(at, b1, r1);
      const int c2 = add_segment(at, b2, r2);
      ++junctions_;
      queue_.push(Tip{c1, d1, r1, order_++, true});
      queue_.push(Tip{c2, d2, r2, order_++, true});
      return;
    }
    ++no_fork_;
  }

  Random random_;
  Vector3d size_;
  GraphBuilder builder_;
  std::vector<Segment> segments_;
  std::priority_queue<Tip> queue_;
  int order_ = 0;
  int junctions_ = 0;
  int blocked_ = 0, too_thin_ = 0, no_fork_ = 0;  // why branches ended, for the debug log
};

PresetGeometry paper_scale(double spacing, uint64_t seed) {
  PresetGeometry g;
  g.box_min = Vector3d::Zero();
  g.box_size = Vector3d(kPaperDims[0] - 1, kPaperDims[1] - 1, kPaperDims[2] - 1) * kPaperSpacing;
  (void)spacing;  // the box is fixed in mm; the spacing only changes the dims
  g.truth = PaperTree(mix64(seed ^ 0x7061706572ULL), g.box_size).grow();
  g.root = 0;
  return g;
}

}  // namespace

double default_spacing(Preset preset) {
  return preset == Preset::kPaperScale ? kPaperSpacing : 0.5;
}

PresetGeometry build_preset(Preset preset, double spacing, uint64_t seed) {
  switch (preset) {
    case Preset::kTree:
      return tree(spacing);
    case Preset::kLoop:
      return loop(spacing);
    case Preset::kKissing:
      return kissing(spacing);
    case Preset::kTortuous:
      return tortuous(spacing);
    case Preset::kStenosis:
      return stenosis(spacing);
    case Preset::kPaperScale:
      return paper_scale(spacing, seed);
  }
  return tree(spacing);
}

}  // namespace angiomesh::phantom::detail
