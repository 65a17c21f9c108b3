#pragma once
// Stage 7, step 4 of Mixed-Integer Quadrangulation (Bommes, Zimmer, Kobbelt 2009, §6), done the
// way QEx does it (Ebke, Bommes, Campen, Kobbelt, "QEx: Robust Quad Mesh Extraction", SIGGRAPH
// Asia 2013): the quad mesh whose vertices are the integer points of a seamless integer-grid map
// and whose edges are the integer iso-lines between them.
//
//   1. Vertices: the integer (u, v) points of every triangle's closed uv image, classified as
//      lying on a patch vertex, on a patch edge (with its parameter along the edge) or inside a
//      face, so a point seen from several triangles (or from both sides of a cut, through the
//      transition) is one vertex.
//   2. Local edges: from each vertex, each of the grid directions ±u, ±v that points into the
//      patch is traced as a straight line through the triangles (crossing cut edges with their
//      transition functions, passing patch vertices by finding the sector the direction continues
//      in) to the next integer point, which is one unit away in every chart. The directions of a
//      vertex are kept in counter-clockwise order.
//   3. Faces: each traced half-edge is followed by the next direction clockwise from its reverse
//      at its end vertex; the orbits are the faces (quads where the map is valid).
//
// Robustness: all geometric tests are orientation tests in the triangle's uv chart with a
// tolerance (`tolerance`, in uv units); points and rays on patch edges and vertices are handled
// explicitly (half-open sectors around a vertex, a point on an edge belongs to the edge). Every
// trace is checked against its reverse; a trace that leaves the patch or loops, a half-edge whose
// reverse differs, or a face walk that reaches the boundary is reported in `failure` (typically a
// fold of the uv map) instead of producing a bad mesh.
#include "angiomesh/junctions/cut_graph.h"
#include "angiomesh/junctions/parametrisation.h"
#include "angiomesh/mesh/mesh.h"

#include <cstdint>
#include <string>
#include <vector>

namespace angiomesh::junctions {

struct QuadExtractionOptions {
  double tolerance = 1e-9;     // uv units: points and rays closer than this to a patch edge or
                               // vertex are on it; > 0
  int64_t max_trace_steps = 100000;  // triangles one iso-line trace may cross before it counts
                                     // as lost (a fold), > 0
};

struct QuadExtraction {
  PolyMesh mesh;  // oriented as the patch; points on the patch surface
  // Per output vertex: the patch face it lies in (for a point on a patch edge or vertex, one of
  // the faces around it) and its barycentric coordinates in that face (corner order of the face's
  // vertex circulator).
  std::vector<int32_t> vertex_face;
  std::vector<Eigen::Vector3d> vertex_barycentric;
  // Per output vertex: the patch's boundary halfedge (the one without a face) it lies on and the
  // parameter in [0, 1) from that halfedge's from-vertex to its to-vertex; −1 and 0 inside.
  std::vector<int32_t> boundary_halfedge;
  std::vector<double> boundary_parameter;
  int64_t quads = 0, other_faces = 0;
  int64_t traces = 0;  // half-edges traced
  std::string failure;  // empty on success; else the check that failed (the mesh is then partial)
};

// Preconditions: `cut` = cut_graph(patch, …) and `param` = parametrise(patch, …, cut, …) with
// greedy rounding (integer translations, singularities and interface iso-values). Throws
// InvalidInput if the inputs do not belong to `patch` or the options are out of range; problems of
// the map itself (folds) are reported in `failure`.
QuadExtraction extract_quads(const TriMesh& patch, const CutGraph& cut,
                             const Parametrisation& param,
                             const QuadExtractionOptions& options = {});

}  // namespace angiomesh::junctions
