#pragma once
// Private to core/skeleton: the CGAL contraction (skeleton_mcf.cpp) hands its raw graph to the
// tree rules and radii (skeleton.cpp), so CGAL's headers stay in one file.
#include "angiomesh/skeleton/skeleton.h"

#include <utility>

namespace angiomesh::skeleton::detail {

struct RawSkeleton {
  std::vector<Eigen::Vector3d> positions;            // per node, mm
  std::vector<std::vector<int32_t>> parents;         // per node: full-mesh vertex indices
  std::vector<std::pair<int32_t, int32_t>> edges;    // may contain cycles
  int64_t contraction_vertices = 0;
  int iterations = 0;
  double seconds_coarsening = 0, seconds_contraction = 0;
};

// Steps 1-3 of skeleton.h: coarse copy, mean curvature flow contraction, parent mapping.
RawSkeleton contract(const TriMesh& mesh, const Options& options, const StageContext& context);

}  // namespace angiomesh::skeleton::detail
