#pragma once
// Closest-point and ray queries on a triangle surface: a bounding-volume hierarchy (median split
// along the longest axis of the centroids, leaves of up to 4 triangles), searched nearest child
// first. Plain double arithmetic: a distance, not a predicate, so no exact kernel is needed;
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
  // `soup`: triangles only (a polygon with more corners is an InvalidInput).
  explicit TriangleTree(const PolygonSoup& soup);

  size_t size() const { return triangles_.size(); }
  double distance(const Eigen::Vector3d& q) const { return (closest_point(q) - q).norm(); }

  // The closest point of the surface to q. With `facing`: only among the triangles whose normal
  // n_t has n_t · facing > 0 (the same side of a thin gap as a vertex with normal `facing`); q
  // itself when there is none.
  Eigen::Vector3d closest_point(const Eigen::Vector3d& q,
                                const Eigen::Vector3d* facing = nullptr) const;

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

  void build(const PolygonSoup& soup, int32_t begin, int32_t end, int32_t index);

  std::vector<Item> items_;  // only while building
  std::vector<std::array<Eigen::Vector3d, 3>> triangles_;  // tree order
  std::vector<Eigen::Vector3d> normals_;                   // (t1 − t0) × (t2 − t0), tree order
  std::vector<std::array<int32_t, 3>> corners_;  // the soup's vertex indices, tree order
  std::vector<Node> nodes_;
};

}  // namespace angiomesh::mesh
