#pragma once
// Private to core/mesh: the CGAL parts of the mesh report (report_cgal.cpp keeps CGAL's headers).
#include "angiomesh/mesh/mesh.h"

#include <cstdint>
#include <vector>

namespace angiomesh::mesh::detail {

// Pairs of faces whose (fan-triangulated) interiors intersect, with exact predicates. Faces marked
// in skip (degenerate ones) are left out. Faces sharing vertices count only when they overlap
// beyond what they share.
int64_t count_self_intersections(const PolygonSoup& soup, const std::vector<char>& skip);

}  // namespace angiomesh::mesh::detail
