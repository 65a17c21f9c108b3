#pragma once
// Stage 9: the pieces meshed by stages 7–8 (or kept as triangles) merged along their interfaces into
// one closed, 2-manifold, genus-0 quad-dominant mesh with per-face labels (DESIGN §1 `assembly`).
//
// Each piece says which of its vertices are shared: a vertex mapped to a vertex of the segmented
// mesh (an interface vertex, or any vertex of a junction kept as triangles) becomes that one vertex
// in the output, so pieces meeting at an interface share its vertices and no duplicates remain;
// unmapped vertices are the piece's own. The result is checked (mesh::report): anything but one
// closed, oriented 2-manifold of genus 0 is an InternalError naming the defect.
#include "angiomesh/mesh/mesh.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/util/progress.h"

#include <nlohmann/json_fwd.hpp>
#include <cstdint>
#include <vector>

namespace angiomesh::assembly {

struct Piece {
  int32_t segment = 0;  // segment id (the output's "segment" face property)
  int32_t kind = 0;     // 0 tube, 1 junction, 2 endpoint (the "kind" face property)
  PolyMesh mesh;        // oriented as the surface
  // Per vertex of `mesh`: the index of the segmented-mesh vertex it is, or -1 for its own vertex.
  std::vector<int32_t> shared;
};

struct Options {
  bool self_intersections = true;  // count intersecting face pairs in the report (CGAL)
  // Where a vertex of the reference lies further than this (mm) from the merged mesh, the mesh
  // vertex nearest to it (on the same side) moves onto it, if that brings the mesh nearer to the
  // reference there without a corner below a scaled Jacobian of 0.2 or a new crossing (see
  // assembly.cpp). 0: off.
  double follow_distance = 0;
};

struct Stats {
  int64_t pieces = 0, vertices = 0, faces = 0, quads = 0, triangles = 0;
  int64_t shared_vertices = 0;  // output vertices that came from the segmented mesh
  int64_t followed_points = 0;  // mesh vertices moved onto far points of the reference
  double seconds = 0;
};

struct Result {
  PolygonSoup mesh;  // face_ints "segment" and "kind"
  mesh::Report report;
  Stats stats;
};

// `points`: the segmented mesh's vertex positions (what Piece::shared indexes). `reference`: the
// conditioned surface the distances of the report are measured to (may be empty: no distances).
// Throws InternalError when the merged mesh is not one closed oriented genus-0 2-manifold, or a
// piece's map is inconsistent; Cancelled.
Result run(const std::vector<Eigen::Vector3d>& points, const std::vector<Piece>& pieces,
           const PolygonSoup& reference, const Options& options = {},
           const StageContext& context = {});

nlohmann::json to_json(const Stats& stats);

}  // namespace angiomesh::assembly
