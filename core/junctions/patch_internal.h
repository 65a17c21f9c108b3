#pragma once
// Internal to core/junctions/: small conversions between OpenMesh and Eigen shared by the steps.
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

}  // namespace angiomesh::junctions
