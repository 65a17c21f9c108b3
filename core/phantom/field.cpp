#include "angiomesh/phantom/field.h"

#include "angiomesh/util/error.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <string>
#include <unordered_map>

namespace angiomesh::phantom::detail {

namespace {

constexpr double kFar =
    1e30;  // "no vessel nearby" inside sample(); finite so smooth_min stays finite

double sign(double x) {
  return x > 0 ? 1.0 : (x < 0 ? -1.0 : 0.0);
}

// Axis-aligned box in voxel indices, inclusive, clamped to the grid; empty when lo > hi.
struct VoxelBox {
  std::array<int64_t, 3> lo{0, 0, 0}, hi{-1, -1, -1};
  bool empty() const { return lo[0] > hi[0] || lo[1] > hi[1] || lo[2] > hi[2]; }
};

// Voxel box covering the physical box [pmin, pmax] (any direction matrix: all 8 corners mapped).
VoxelBox voxel_box(const Volume& grid, const Eigen::Vector3d& pmin, const Eigen::Vector3d& pmax) {
  Eigen::Vector3d vmin = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
  Eigen::Vector3d vmax = -vmin;
  for (int c = 0; c < 8; ++c) {
    const Eigen::Vector3d corner((c & 1) ? pmax.x() : pmin.x(), (c & 2) ? pmax.y() : pmin.y(),
                                 (c & 4) ? pmax.z() : pmin.z());
    const Eigen::Vector3d v = grid.to_voxel(corner);
    vmin = vmin.cwiseMin(v);
    vmax = vmax.cwiseMax(v);
  }
  VoxelBox box;
  for (int a = 0; a < 3; ++a) {
    box.lo[a] = std::max<int64_t>(0, static_cast<int64_t>(std::floor(vmin[a])));
    box.hi[a] = std::min<int64_t>(grid.dims[a] - 1, static_cast<int64_t>(std::ceil(vmax[a])));
  }
  return box;
}

}  // namespace

double round_cone_distance(const Eigen::Vector3d& p, const Eigen::Vector3d& a, double ra,
                           const Eigen::Vector3d& b, double rb) {
  // Quilez, "Round cone - exact" (iquilezles.org/articles/distfunctions): the convex hull of the
  // two spheres. When one sphere contains the other the hull is the bigger sphere.
  const Eigen::Vector3d ba = b - a;
  const double l2 = ba.squaredNorm();
  const double rr = ra - rb;
  const double a2 = l2 - rr * rr;
  if (a2 <= 1e-12 * std::max(l2, 1.0)) {
    return std::min((p - a).norm() - ra, (p - b).norm() - rb);
  }
  const double il2 = 1.0 / l2;
  const Eigen::Vector3d pa = p - a;
  const double y = pa.dot(ba);
  const double z = y - l2;
  const double x2 = (pa * l2 - ba * y).squaredNorm();
  const double y2 = y * y * l2;
  const double z2 = z * z * l2;
  const double k = sign(rr) * rr * rr * x2;
  if (sign(z) * a2 * z2 > k) return std::sqrt(x2 + z2) * il2 - rb;
  if (sign(y) * a2 * y2 < k) return std::sqrt(x2 + y2) * il2 - ra;
  return (std::sqrt(x2 * a2 * il2) + y * rr) * il2 - ra;
}

double smooth_min(double a, double b, double k) {
  const double m = std::min(a, b);
  if (!(k > 0)) return m;
  const double h = std::max(k - std::abs(a - b), 0.0);
  return m - h * h / (4 * k);
}

Field::Field(const Truth& truth) {
  std::unordered_map<int, int> index_of;
  index_of.reserve(truth.nodes.size());
  for (size_t i = 0; i < truth.nodes.size(); ++i) index_of.emplace(truth.nodes[i].id, int(i));
  const int n = int(truth.nodes.size());
  const int m = int(truth.edges.size());

  std::vector<std::array<int, 2>> ends(m);
  std::vector<std::vector<int>> incident(n);
  for (int e = 0; e < m; ++e) {
    const Edge& edge = truth.edges[e];
    const auto ia = index_of.find(edge.a), ib = index_of.find(edge.b);
    if (ia == index_of.end() || ib == index_of.end()) {
      throw InvalidInput(kStage, "edge " + std::to_string(e) + " (" + std::to_string(edge.a) + "," +
                                     std::to_string(edge.b) + ") names a node id that " +
                                     "does not exist");
    }
    if (ia->second == ib->second) {
      throw InvalidInput(kStage, "edge " + std::to_string(e) + " joins node " +
                                     std::to_string(edge.a) + " to itself");
    }
    ends[e] = {ia->second, ib->second};
    incident[ia->second].push_back(e);
    incident[ib->second].push_back(e);
  }

  // Branches: maximal chains of edges through degree-2 nodes, walked from junctions and endpoints;
  // whatever remains lies on cycles without any junction and gets one branch per cycle.
  edge_branch_.assign(m, -1);
  auto walk = [&](int start_node, int first_edge, int branch) {
    int node = start_node, edge = first_edge;
    while (edge >= 0 && edge_branch_[edge] < 0) {
      edge_branch_[edge] = branch;
      node = ends[edge][0] == node ? ends[edge][1] : ends[edge][0];
      if (incident[node].size() != 2) break;
      edge = incident[node][0] == edge ? incident[node][1] : incident[node][0];
    }
  };
  for (int v = 0; v < n; ++v) {
    if (incident[v].size() == 2) continue;
    for (int e : incident[v]) {
      if (edge_branch_[e] < 0) walk(v, e, branch_count_++);
    }
  }
  for (int e = 0; e < m; ++e) {
    if (edge_branch_[e] < 0) walk(ends[e][0], e, branch_count_++);
  }

  cones_.resize(m);
  branch_cones_.assign(branch_count_, {});
  for (int e = 0; e < m; ++e) {
    const Node& a = truth.nodes[ends[e][0]];
    const Node& b = truth.nodes[ends[e][1]];
    cones_[e] = Cone{a.position, b.position, a.radius, b.radius, edge_branch_[e]};
    branch_cones_[edge_branch_[e]].push_back(e);
  }

  for (int v = 0; v < n; ++v) {
    if (incident[v].size() < 3) continue;
    Junction junction{truth.nodes[v].position, truth.nodes[v].radius, {}};
    for (int e : incident[v]) junction.branches.push_back(edge_branch_[e]);
    std::sort(junction.branches.begin(), junction.branches.end());
    junction.branches.erase(std::unique(junction.branches.begin(), junction.branches.end()),
                            junction.branches.end());
    if (junction.branches.size() >= 2) junctions_.push_back(std::move(junction));
  }
}

double Field::branch_distance(int branch, const Eigen::Vector3d& p) const {
  double d = std::numeric_limits<double>::infinity();
  for (int c : branch_cones_[branch]) {
    const Cone& cone = cones_[c];
    d = std::min(d, round_cone_distance(p, cone.a, cone.ra, cone.b, cone.rb));
  }
  return d;
}

namespace {

// Fillet size at distance `dist` from a junction of radius r (see field.h).
double blend_k(double dist, double r) {
  const double w =
      std::clamp((kBlendOuter * r - dist) / ((kBlendOuter - kBlendInner) * r), 0.0, 1.0);
  return kBlendFactor * r * w;
}

// min over pairs of smooth_min(c_i, c_j, k).
template <typename Distances>
double pairwise_blend(const Distances& c, size_t count, double k) {
  double best = std::numeric_limits<double>::infinity();
  for (size_t i = 0; i < count; ++i) {
    for (size_t j = i + 1; j < count; ++j) best = std::min(best, smooth_min(c[i], c[j], k));
  }
  return best;
}

}  // namespace

double Field::junction_term(const Junction& junction, const Eigen::Vector3d& p) const {
  const double k = blend_k((p - junction.position).norm(), junction.radius);
  if (!(k > 0)) return std::numeric_limits<double>::infinity();
  std::vector<double> c(junction.branches.size());
  for (size_t i = 0; i < c.size(); ++i) c[i] = branch_distance(junction.branches[i], p);
  return pairwise_blend(c, c.size(), k);
}

double Field::operator()(const Eigen::Vector3d& p) const {
  double phi = std::numeric_limits<double>::infinity();
  for (const Cone& cone : cones_) {
    phi = std::min(phi, round_cone_distance(p, cone.a, cone.ra, cone.b, cone.rb));
  }
  for (const Junction& junction : junctions_) {
    if ((p - junction.position).norm() >= kBlendOuter * junction.radius) continue;
    phi = std::min(phi, junction_term(junction, p));
  }
  return phi;
}

void Field::sample(const Volume& grid, double truncation, std::span<float> out) const {
  const int64_t nx = grid.dims[0], ny = grid.dims[1], nz = grid.dims[2];
  if (int64_t(out.size()) != grid.voxel_count()) {
    throw InternalError(kStage, "Field::sample: buffer size does not match the grid");
  }
  if (out.empty()) return;

  // p(i,j,k) = origin + i*step_i + j*step_j + k*step_k.
  const Eigen::Vector3d step_i = grid.direction.col(0) * grid.spacing[0];
  const Eigen::Vector3d step_j = grid.direction.col(1) * grid.spacing[1];
  const Eigen::Vector3d step_k = grid.direction.col(2) * grid.spacing[2];
  const double skip_per_mm = (1 - 1e-9) / step_i.norm();  // voxels along i per mm, rounded down
  auto point = [&](int64_t i, int64_t j, int64_t k) {
    return Eigen::Vector3d(grid.origin + double(i) * step_i + double(j) * step_j +
                           double(k) * step_k);
  };

  // Every cone only touches the voxels of its bounding box grown by the truncation.
  std::vector<VoxelBox> cone_box(cones_.size());
  std::vector<Eigen::Vector3d> cone_min(cones_.size()), cone_max(cones_.size());
  for (size_t c = 0; c < cones_.size(); ++c) {
    const Cone& cone = cones_[c];
    cone_min[c] = (cone.a.array() - cone.ra).min(cone.b.array() - cone.rb) - truncation;
    cone_max[c] = (cone.a.array() + cone.ra).max(cone.b.array() + cone.rb) + truncation;
    cone_box[c] = voxel_box(grid, cone_min[c], cone_max[c]);
  }

  // Junction fillets only act within kBlendOuter * r_J; there each branch's distance needs only the
  // cones whose grown box meets that ball (the others are beyond the truncation).
  struct JunctionWork {
    VoxelBox box;
    std::vector<std::vector<int>> cones;  // per junction branch
  };
  std::vector<JunctionWork> junction_work(junctions_.size());
  for (size_t jn = 0; jn < junctions_.size(); ++jn) {
    const Junction& junction = junctions_[jn];
    const double reach = kBlendOuter * junction.radius;
    const Eigen::Vector3d bmin = junction.position.array() - reach;
    const Eigen::Vector3d bmax = junction.position.array() + reach;
    JunctionWork& work = junction_work[jn];
    work.box = voxel_box(grid, bmin, bmax);
    work.cones.resize(junction.branches.size());
    for (size_t b = 0; b < junction.branches.size(); ++b) {
      for (int c : branch_cones_[junction.branches[b]]) {
        if ((cone_min[c].array() <= bmax.array()).all() &&
            (cone_max[c].array() >= bmin.array()).all()) {
          work.cones[b].push_back(c);
        }
      }
    }
  }

  tbb::parallel_for(tbb::blocked_range<int64_t>(0, nz), [&](const tbb::blocked_range<int64_t>& r) {
    std::vector<double> c;
    for (int64_t k = r.begin(); k != r.end(); ++k) {
      float* slice = out.data() + k * nx * ny;
      std::fill(slice, slice + nx * ny, float(truncation));
      for (size_t ci = 0; ci < cones_.size(); ++ci) {
        const VoxelBox& box = cone_box[ci];
        if (box.empty() || k < box.lo[2] || k > box.hi[2]) continue;
        const Cone& cone = cones_[ci];
        for (int64_t j = box.lo[1]; j <= box.hi[1]; ++j) {
          for (int64_t i = box.lo[0]; i <= box.hi[0];) {
            const double d = round_cone_distance(point(i, j, k), cone.a, cone.ra, cone.b, cone.rb);
            if (d < truncation) {
              float& v = slice[i + nx * j];
              v = std::min(v, float(d));
              ++i;
            } else {
              // d is an exact distance (1-Lipschitz): the next voxels within d - truncation stay
              // beyond the truncation, where they cannot lower the sample.
              i += 1 + static_cast<int64_t>((d - truncation) * skip_per_mm);
            }
          }
        }
      }
      for (size_t jn = 0; jn < junctions_.size(); ++jn) {
        const JunctionWork& work = junction_work[jn];
        const VoxelBox& box = work.box;
        if (box.empty() || k < box.lo[2] || k > box.hi[2]) continue;
        const Junction& junction = junctions_[jn];
        c.resize(work.cones.size());
        for (int64_t j = box.lo[1]; j <= box.hi[1]; ++j) {
          for (int64_t i = box.lo[0]; i <= box.hi[0]; ++i) {
            // Beyond the truncation the fillet could lower the sample by at most k/4 (field.h).
            float& v = slice[i + nx * j];
            if (v >= truncation) continue;
            const Eigen::Vector3d p = point(i, j, k);
            const double kb = blend_k((p - junction.position).norm(), junction.radius);
            if (!(kb > 0)) continue;
            for (size_t b = 0; b < work.cones.size(); ++b) {
              double d = kFar;
              for (int ci : work.cones[b]) {
                const Cone& cone = cones_[ci];
                d = std::min(d, round_cone_distance(p, cone.a, cone.ra, cone.b, cone.rb));
              }
              c[b] = d;
            }
            v = std::min(v, float(pairwise_blend(c, c.size(), kb)));
          }
        }
      }
    }
  });
}

}  // namespace angiomesh::phantom::detail
