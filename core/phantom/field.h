#pragma once
// Private to core/phantom: the implicit function phi of a Truth graph, precomputed for many
// evaluations, and its sampling onto a voxel grid.
//
// phi is built from three parts:
//  * the signed distance of each edge's round cone (the convex hull of the spheres of its two end
//    nodes, i.e. a tapered capsule whose radius varies linearly along the axis): exact inside and
//    outside (Quilez's round-cone distance);
//  * the hard union (min) of those cones, which is the exact signed distance outside the union;
//  * at every junction J (degree >= 3) a fillet between each pair of branches meeting there
//    (branch = maximal chain of edges through degree-2 nodes): the polynomial smooth minimum
//        smin_k(a, b) = min(a, b) - max(k - |a - b|, 0)^2 / (4k)
//    of the two branches' distances, with k = kBlendFactor * r_J inside the ball of radius
//    kBlendInner * r_J around J, fading linearly to k = 0 at kBlendOuter * r_J.
//  phi(p) = min( min_e d_e(p), min_J min_{i<j at J} smin_{k_J(p)}(c_i(p), c_j(p)) ).
// Being a min of (nearly) 1-Lipschitz functions, phi is continuous and ~1-Lipschitz, and it does
// not depend on the order of nodes or edges. Branches that do not share a junction are never
// blended, so vessels that pass each other closely (the kissing preset) keep their exact gap.
#include "angiomesh/phantom/phantom.h"

#include <Eigen/Core>
#include <span>
#include <vector>

namespace angiomesh::phantom::detail {

inline constexpr const char* kStage = "phantom";
inline constexpr double kBlendFactor = 0.25;  // fillet size k at a junction, fraction of r_J
inline constexpr double kBlendInner = 3.0;    // full fillet within this many r_J of the junction
inline constexpr double kBlendOuter = 4.5;    // no fillet beyond this many r_J

// Signed distance to the round cone between spheres (a, ra) and (b, rb). Exact.
double round_cone_distance(const Eigen::Vector3d& p, const Eigen::Vector3d& a, double ra,
                           const Eigen::Vector3d& b, double rb);

// Polynomial smooth minimum; k <= 0 gives min(a, b).
double smooth_min(double a, double b, double k);

class Field {
 public:
  // Throws InvalidInput when an edge names a node id that does not exist or joins a node to itself.
  explicit Field(const Truth& truth);

  // phi(p), mm. +infinity when the truth has no edges.
  double operator()(const Eigen::Vector3d& p) const;

  // Writes min(phi, truncation) at the centre of every voxel of `grid` (its dims, spacing, origin
  // and direction) into `out` (volume layout, grid.voxel_count() values, overwritten). Where
  // phi < truncation - k/4 the value equals phi to rounding; above that it is within k/4 of
  // min(phi, truncation). Parallel over slices with TBB; the result does not depend on the thread
  // count. (Writing into the caller's buffer spares a second volume-sized allocation.)
  void sample(const Volume& grid, double truncation, std::span<float> out) const;

  // Branch id of every edge (truth order) and the junctions (node indices, degree >= 3).
  const std::vector<int>& edge_branch() const { return edge_branch_; }
  int branch_count() const { return branch_count_; }

 private:
  struct Cone {
    Eigen::Vector3d a, b;
    double ra = 0, rb = 0;
    int branch = 0;
  };
  struct Junction {
    Eigen::Vector3d position;
    double radius = 0;
    std::vector<int> branches;  // distinct branches meeting here (>= 2 for a blend)
  };
  double branch_distance(int branch, const Eigen::Vector3d& p) const;
  double junction_term(const Junction& junction, const Eigen::Vector3d& p) const;

  std::vector<Cone> cones_;
  std::vector<Junction> junctions_;
  std::vector<std::vector<int>> branch_cones_;  // cone indices per branch
  std::vector<int> edge_branch_;
  int branch_count_ = 0;
};

}  // namespace angiomesh::phantom::detail
