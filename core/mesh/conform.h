#pragma once
// Boundary conforming (stages 7-8): a triangle piece next to a junction meshed by MIQ must use, on
// their shared interface, exactly the junction's boundary vertices. conform_boundary rewrites one
// (or several) boundary loops of a triangle mesh so that the loop's vertices are exactly a given
// list of points on it:
//   1. each sample is located on the loop polyline (and must follow the loop's order);
//   2. a sample within `snap` of a loop vertex takes that vertex (moved onto the sample), the
//      others split the boundary edge they lie on;
//   3. each loop vertex that is not a sample is removed: its fan is re-triangulated (dynamic
//      programming over all triangulations of the fan's rim, which include both collapses into
//      its boundary neighbours), keeping the best triangle quality among those with no triangle
//      turned more than `max_normal_change_deg` away from the fan and none degenerate.
// Other boundary loops and interior vertices keep their positions; the result stays manifold and
// oriented with the same Euler characteristic.
#include "angiomesh/mesh/mesh.h"

#include <cstdint>
#include <vector>

namespace angiomesh::mesh {

struct ConformOptions {
  double on_loop_tolerance = 1e-6;    // a sample's largest distance to the loop polyline, as a
                                      // fraction of the loop's mean edge length (absolute floor
                                      // 1e-9 mm)
  double snap = 0.05;                 // a sample this close to a loop vertex (fraction of the
                                      // shorter loop edge at it, < 0.5) takes that vertex
  double max_normal_change_deg = 60;  // no new or moved triangle turns further from the normals
                                      // it replaces, degrees
};

struct ConformResult {
  TriMesh mesh;                        // the conformed mesh (garbage collected)
  std::vector<int32_t> sample_vertex;  // samples[i] -> its vertex in `mesh` (several loops: the
                                       // loops' samples one after the other)
  std::vector<int32_t> new_vertex;     // input vertex -> its vertex in `mesh`, -1 where removed
  int64_t split = 0;                   // boundary edges split at a sample
  int64_t collapsed = 0;               // loop vertices removed (fans re-triangulated)
  int64_t snapped = 0;                 // samples that took an existing loop vertex
};

// `loop`: a boundary loop of `mesh` (vertex indices, in the direction of its boundary halfedges,
// i.e. the halfedges without a face); `samples`: points on that loop's polyline, in the same
// direction, >= 3 (the first sample may be anywhere on the loop). Returns a triangle mesh whose
// boundary loop that replaced `loop` is exactly the samples (same positions, same order), with
// `sample_vertex[i]` the vertex of samples[i].
// Throws InvalidInput when the loop is not a boundary loop of `mesh`, when there are fewer than 3
// samples, when a sample is farther than the tolerance from the polyline, or when the samples are
// out of order (repeated, or winding around the loop other than exactly once); InternalError when a
// loop vertex cannot be removed without inverting or degenerating a triangle or breaking
// manifoldness (the message names the vertex and its position).
ConformResult conform_boundary(const TriMesh& mesh, const std::vector<int32_t>& loop,
                               const std::vector<Eigen::Vector3d>& samples,
                               const ConformOptions& options = {});

// Several disjoint loops at once (loops[k] with samples[k]); sample_vertex lists loop 0's samples,
// then loop 1's, and so on. Same errors, the message naming the loop.
ConformResult conform_boundaries(const TriMesh& mesh,
                                 const std::vector<std::vector<int32_t>>& loops,
                                 const std::vector<std::vector<Eigen::Vector3d>>& samples,
                                 const ConformOptions& options = {});

}  // namespace angiomesh::mesh
