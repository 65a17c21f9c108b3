#pragma once
// Closest-point and ray queries on a triangle surface: a bounding-volume hierarchy (median split
// along the longest axis of the centroids, leaves of up to 4 triangles), searched nearest child
// first; in a leaf, a triangle whose own box is beyond the bound is skipped before its closest
// point is computed. Plain double arithmetic: a distance, not a predicate, so no exact kernel is needed;
// ~10× cheaper per query than CGAL's AABB tree with Epick here. Used by conditioning (projection,
// clearances, distances) and by the mesh report's distances.
//
// Immutable after construction: queries are const and may run concurrently.
#include "angiomesh/mesh/mesh.h"

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <vector>

namespace angiomesh::mesh {

class TriangleTree {
 public:
  using Triangle = std::array<Eigen::Vector3d, 3>;

  // `soup`: triangles only (a polygon with more corners is an InvalidInput).
  explicit TriangleTree(const PolygonSoup& soup);
  // Loose triangles: no corner indices (first_hit's `skip` matches none of them).
  explicit TriangleTree(const std::vector<Triangle>& triangles);

  size_t size() const { return triangles_.size(); }
  double distance(const Eigen::Vector3d& q) const { return (closest_point(q) - q).norm(); }

  // Squared distance from q to the surface. `hint` (in/out): a triangle (tree position) likely
  // to be nearest, −1 when none; its distance starts the search as an upper bound, so a good hint
  // (the nearest triangle of a sample close by) prunes nearly everything. Set to the nearest
  // triangle found. The same value as closest_point's, whatever the hint.
  double squared_distance(const Eigen::Vector3d& q, int32_t& hint) const;

  // The closest point of the surface to q. With `facing`: only among the triangles whose normal
  // n_t has n_t · facing > 0 (the same side of a thin gap as a vertex with normal `facing`); q
  // itself when there is none.
  Eigen::Vector3d closest_point(const Eigen::Vector3d& q,
                                const Eigen::Vector3d* facing = nullptr) const;
  // The same with a `hint` (in/out) as squared_distance's: a point moved a little since its last
  // query prunes nearly the whole tree with its last nearest triangle.
  Eigen::Vector3d closest_point(const Eigen::Vector3d& q, const Eigen::Vector3d* facing,
                                int32_t& hint) const;

  // Distance t in (0, t_max) to the first triangle hit by the ray o + t·d (d a unit vector),
  // skipping the triangles with the soup vertex `skip` as a corner (the ray's own vertex; −1
  // skips none); t_max when none. Möller–Trumbore per triangle, slab test per box.
  double first_hit(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t_max,
                   int32_t skip) const;

 private:
  struct Node {
    Eigen::Vector3d lo, hi;
    int32_t first = 0;  // leaf: first triangle; inner node: right child (left is the next node)
    int32_t count = 0;  // triangles in a leaf; 0 for an inner node
  };
  struct Item {
    float c[3];  // centroid, the split key
    int32_t id;  // face
  };

  // Sorts items_ into tree order, writing nodes_ and the per-triangle arrays from `input`
  // (triangles and corners in input order).
  void build(const std::vector<Triangle>& input, const std::vector<std::array<int32_t, 3>>& corners,
             int32_t begin, int32_t end, int32_t index);
  void build_all(const std::vector<Triangle>& input,
                 const std::vector<std::array<int32_t, 3>>& corners);
  // The nearest-first descent shared by the distance queries: leaf(i) for every triangle i of a
  // leaf whose box is nearer than `best` (a squared distance that leaf lowers).
  template <class Leaf>
  void descend(const Eigen::Vector3d& q, const double& best, Leaf&& leaf) const;

  std::vector<Item> items_;  // only while building
  std::vector<std::array<Eigen::Vector3d, 3>> triangles_;  // tree order
  std::vector<Eigen::Vector3d> normals_;                   // (t1 − t0) × (t2 − t0), tree order
  std::vector<std::array<int32_t, 3>> corners_;  // the soup's vertex indices, tree order
  std::vector<Node> nodes_;
};

}  // namespace angiomesh::mesh
