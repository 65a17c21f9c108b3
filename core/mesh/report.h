#pragma once
// The mesh report (foundation issue, DESIGN §1 assembly): topology, validity and quality figures
// of any polygon soup, and distances to a reference surface. Works on the raw soup so it can
// describe broken input (non-manifold, open, inconsistently oriented).
#include "angiomesh/mesh/mesh.h"

#include <nlohmann/json_fwd.hpp>
#include <cstdint>
#include <map>
#include <optional>

namespace angiomesh::mesh {

struct DistanceReport {
  double hausdorff_to_ref = 0;    // max over this mesh of the distance to the reference, mm
  double hausdorff_from_ref = 0;  // max over the reference of the distance to this mesh, mm
  double hausdorff = 0;           // two-sided: max of both
  double mean_to_ref = 0;         // mean distance of this mesh's samples to the reference, mm
  double mean_from_ref = 0;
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
};

struct ReportOptions {
  bool self_intersections = true;  // the CGAL check is the slowest part; off for quick checks
};

Report report(const PolygonSoup& soup, const PolygonSoup* reference = nullptr,
              const ReportOptions& options = {});
DistanceReport distance(const PolygonSoup& a, const PolygonSoup& reference);
nlohmann::json to_json(const Report& report);
// Human-readable multi-line text for `angiomesh check`.
std::string to_text(const Report& report);

}  // namespace angiomesh::mesh
