#pragma once
// Private to core/mesh: the CGAL parts of the mesh report (report_cgal.cpp keeps CGAL's headers).
#include "angiomesh/mesh/mesh.h"

#include <array>
#include <cstdint>
#include <utility>
#include <vector>

namespace angiomesh::mesh::detail {

// Pairs of faces whose (fan-triangulated) interiors intersect, with exact predicates. Faces marked
// in skip (degenerate ones) are left out. Faces sharing vertices count only when they overlap
// beyond what they share.
// Candidate pairs come from a uniform grid over the triangles' boxes (in parallel), then a
// floating-point filter with a proven error bound, then CGAL's exact predicates (Epick) where the
// filter cannot decide. Deterministic: the face pairs are sorted and counted.
int64_t count_self_intersections(const PolygonSoup& soup, const std::vector<char>& skip);
// The same pairs (face indices, first < second), sorted and unique.
// With `focus`: only the pairs with at least one face marked in it (the others are not tested).
std::vector<std::pair<int32_t, int32_t>> self_intersecting_pairs(
    const PolygonSoup& soup, const std::vector<char>& skip,
    const std::vector<char>* focus = nullptr);

// Whether a triangle below `own` and another triangle (neither marked in skip) intersect; see
// mesh::crosses_any.
bool crosses_any(const std::vector<Eigen::Vector3d>& points,
                 const std::vector<std::array<int32_t, 3>>& triangles,
                 const std::vector<char>& skip, size_t own);

// The same count by testing all pairs of triangles (O(F²), no filtering): the reference that
// count_self_intersections is tested against.
int64_t count_self_intersections_all_pairs(const PolygonSoup& soup, const std::vector<char>& skip);

}  // namespace angiomesh::mesh::detail
