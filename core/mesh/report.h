#pragma once
// The mesh report (foundation issue, DESIGN §1 assembly): topology, validity and quality figures
// of any polygon soup, and distances to a reference surface. Works on the raw soup so it can
// describe broken input (non-manifold, open, inconsistently oriented).
#include "angiomesh/mesh/mesh.h"

#include <nlohmann/json_fwd.hpp>
#include <cstdint>
#include <map>
#include <optional>
#include <utility>
#include <vector>

namespace angiomesh::mesh {

struct DistanceReport {
  double hausdorff_to_ref = 0;    // max over this mesh of the distance to the reference, mm
  double hausdorff_from_ref = 0;  // max over the reference of the distance to this mesh, mm
  double hausdorff = 0;           // two-sided: max of both
  double mean_to_ref = 0;         // mean distance of this mesh's samples to the reference, mm
  double mean_from_ref = 0;
  // Where those maxima are: the sample of this mesh farthest from the reference, and the
  // reference's sample farthest from this mesh (where to look at a defect).
  Eigen::Vector3d farthest_to_ref = Eigen::Vector3d::Zero();
  Eigen::Vector3d farthest_from_ref = Eigen::Vector3d::Zero();
};

struct Report {
  int64_t vertices = 0, edges = 0, faces = 0;
  std::map<int, int64_t> faces_by_size;    // polygon size -> count
  double quad_ratio = 0;                   // quads / faces
  std::map<int, int64_t> valence;          // vertex valence histogram
  int64_t boundary_loops = 0;
  int64_t components = 0;                  // connected via shared edges or vertices
  int64_t euler_characteristic = 0;        // V - E + F
  std::optional<int64_t> genus;            // sum over components, only when manifold and oriented
  int64_t non_manifold_edges = 0;          // edges with > 2 faces
  int64_t non_manifold_vertices = 0;       // vertices whose faces form more than one fan
  int64_t inconsistently_oriented_edges = 0;  // manifold edges used twice in the same direction
  bool oriented = false;                   // no inconsistent edge
  bool closed = false;                     // no boundary edge
  bool manifold = false;                   // no non-manifold edge or vertex
  int64_t degenerate_faces = 0;            // area < 1e-12 mm² or repeated vertex
  int64_t self_intersections = 0;          // pairs of intersecting non-adjacent triangles (CGAL)
  double angle_deviation_mean = 0;         // quads: mean |angle - 90°|, degrees
  double angle_deviation_max = 0;
  double aspect_ratio_mean = 0;            // longest edge / shortest altitude-like measure
  double aspect_ratio_max = 0;
  double scaled_jacobian_min = 1;          // quads: min corner scaled Jacobian, in [-1,1]
  double scaled_jacobian_mean = 1;
  int64_t inverted_faces = 0;              // quads with a corner scaled Jacobian <= 0
  std::optional<DistanceReport> distance;  // filled when a reference is given
  // Added with the implementation (foundation issue):
  int64_t boundary_edges = 0;              // edges with exactly one face
  int64_t unreferenced_vertices = 0;       // points no face uses (left out of V in χ and valence)
  bool self_intersections_checked = false; // false when ReportOptions::self_intersections is off
};

// Definitions (report.cpp, report_cgal.cpp):
// - Edges are the distinct unordered vertex pairs of consecutive face corners; V counts the
//   vertices some face uses, so euler_characteristic = (vertices - unreferenced) - edges + faces.
// - genus = Σ over components of (2 - χ_c - b_c) / 2 (b_c: boundary loops of the component).
// - Boundary loops follow each vertex's fans, so two holes meeting at one vertex count as two.
// - aspect ratio of an n-gon: L_max² / area, scaled so the regular n-gon scores 1
//   (triangle: L_max²·√3/(4A), quad: L_max²/A; a 2:1 rectangle scores 2); degenerate faces skipped.
// - Angle deviation and scaled Jacobian are over quad corners only (triangles and larger polygons
//   are left out). A corner's scaled Jacobian is (e_next × e_prev)·n / (|e_next||e_prev|) with n
//   the quad's own (Newell) normal: 1 for a right angle, <= 0 where the quad folds or is concave.
// - Self-intersections: polygons are fan-triangulated; degenerate triangles are skipped; pairs of
//   faces that share vertices count only if they overlap beyond the shared vertex or edge.
// - Distances: see distance() below.
struct ReportOptions {
  bool self_intersections = true;  // the CGAL check is the slowest part; off for quick checks
};

// Throws InvalidInput when a face index is out of range, a face has < 3 vertices or a point is not
// finite (the readers never return such soups). The face measures, the topology, the
// self-intersections and the distances run side by side (TBB); about 2 CPU s for 240k faces with
// a 270k-face reference, most of it in distance().
Report report(const PolygonSoup& soup, const PolygonSoup* reference = nullptr,
              const ReportOptions& options = {});
// The pairs of faces (indices into soup.faces, first < second; sorted, unique) that intersect,
// counted as Report::self_intersections counts them (degenerate faces left out). For callers
// that must know where a mesh crosses itself, not only how often.
std::vector<std::pair<int32_t, int32_t>> self_intersecting_pairs(const PolygonSoup& soup);
// Only the pairs with at least one face marked in `focus` (one entry per face; InvalidInput
// otherwise): after part of a mesh changed, the pairs among the unchanged faces stand.
std::vector<std::pair<int32_t, int32_t>> self_intersecting_pairs(const PolygonSoup& soup,
                                                                 const std::vector<char>& focus);
// Whether one of the first `own` triangles crosses another of `triangles` (corner indices into
// `points`): the same exact test as self_intersecting_pairs (degenerate triangles left out;
// triangles sharing corners count only where they overlap beyond what they share), for the many
// small local soups of a mesh being changed (junctions/recombine.cpp tests every collapse, flip
// and move so): no face measures, no grid, no threads, and it stops at the first crossing.
// Indices are not validated (the caller builds them).
bool crosses_any(const std::vector<Eigen::Vector3d>& points,
                 const std::vector<std::array<int32_t, 3>>& triangles, size_t own);

// Distances between two surfaces through a bounding-volume hierarchy of the other's
// (fan-triangulated) faces, each search starting from the previous sample's nearest triangle.
// Each surface is sampled at its vertices and at the centroids of a uniform k×k subdivision of
// each triangle, k chosen so sub-triangles are no larger than 1.5 × the other surface's mean edge
// length (coarse meshes are measured over their faces, not only at their vertices; at most ~4M
// samples, k <= 64). hausdorff_* are maxima over all samples; mean_* are area-weighted means over
// the face samples. Throws InvalidInput when either soup has no faces.
DistanceReport distance(const PolygonSoup& a, const PolygonSoup& reference);
nlohmann::json to_json(const Report& report);
// Human-readable multi-line text for `angiomesh check`.
std::string to_text(const Report& report);

}  // namespace angiomesh::mesh
