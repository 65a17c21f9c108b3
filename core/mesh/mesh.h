#pragma once
// Mesh types that cross stage boundaries.
//
// - PolygonSoup: indexed faces as read from or written to files. It can hold anything, including
//   non-manifold input, so the mesh report and the readers work on it before any conversion.
// - TriMesh (stages 3-6) and PolyMesh (stages 7-9): OpenMesh half-edge meshes with double
//   precision points in millimetres. Named properties follow "v:…", "e:…", "f:…".
#include <OpenMesh/Core/Mesh/PolyMesh_ArrayKernelT.hh>
#include <OpenMesh/Core/Mesh/TriMesh_ArrayKernelT.hh>
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

namespace angiomesh {

struct MeshTraits : public OpenMesh::DefaultTraits {
  using Point = OpenMesh::Vec3d;
  using Normal = OpenMesh::Vec3d;
  VertexAttributes(OpenMesh::Attributes::Status);
  EdgeAttributes(OpenMesh::Attributes::Status);
  HalfedgeAttributes(OpenMesh::Attributes::Status | OpenMesh::Attributes::PrevHalfedge);
  FaceAttributes(OpenMesh::Attributes::Status);
};

using TriMesh = OpenMesh::TriMesh_ArrayKernelT<MeshTraits>;
using PolyMesh = OpenMesh::PolyMesh_ArrayKernelT<MeshTraits>;

struct PolygonSoup {
  std::vector<Eigen::Vector3d> points;            // #V positions, mm
  std::vector<std::vector<int32_t>> faces;        // #F polygons, counter-clockwise seen from outside
  std::map<std::string, std::vector<int32_t>> face_ints;  // per-face integer properties ("segment")

  size_t vertex_count() const { return points.size(); }
  size_t face_count() const { return faces.size(); }
};

}  // namespace angiomesh
