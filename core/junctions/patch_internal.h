#pragma once
// Internal to core/junctions/: small conversions between OpenMesh and Eigen shared by the steps,
// and the patch preparation the mesher and its probe tool share.
#include "angiomesh/mesh/mesh.h"

#include <Eigen/Core>
#include <array>

namespace angiomesh::junctions {

inline Eigen::Vector3d to_eigen(const OpenMesh::Vec3d& p) { return {p[0], p[1], p[2]}; }

// The three corners of triangle f in the order of its halfedge cycle.
inline std::array<Eigen::Vector3d, 3> face_points(const TriMesh& mesh, OpenMesh::FaceHandle f) {
  std::array<Eigen::Vector3d, 3> p;
  int k = 0;
  for (auto v : mesh.fv_range(f)) {
    if (k == 3) break;
    p[size_t(k++)] = to_eigen(mesh.point(v));
  }
  return p;
}

// The patch with every chord split at its midpoint: an interior edge whose two ends are boundary
// vertices. A triangle with three boundary corners (an ear of two boundary edges, or a triangle
// on a chord) has all three on the interface's iso-line, since every interface is one iso-line of
// the map; its uv image is degenerate and the loop can fold back over it (the phantom tree's
// 4-interface junction has such ears). After the split every triangle has an interior corner.
// Boundary vertices, boundary halfedges and the geometry are unchanged; new vertices come last.
TriMesh split_chords(const TriMesh& patch);

}  // namespace angiomesh::junctions
