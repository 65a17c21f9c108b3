#pragma once
// Stage 4: surface conditioning (paper §2.1, end): smoothing [17] and isotropic remeshing [18].
//
//   1. Taubin λ|μ smoothing (uniform Laplacian, λ = 0.5, μ = −0.53): a low-pass filter that,
//      unlike plain Laplacian smoothing, does not shrink the surface, so thin vessels keep their
//      radius while the marching-tetrahedra staircase is removed.
//   2. Short-edge pre-pass: edges < collapse_below × target collapse to their midpoints (link
//      condition, no flip, no edge > 4/3 target), so CGAL does not start from ~900k slivers.
//   3. Isotropic remeshing (Botsch & Kobbelt 2004, CGAL::Polygon_mesh_processing::
//      isotropic_remeshing): split long / collapse short edges, flip to valence 6, tangential
//      relaxation with projection back onto the smoothed surface, to `target_edge_length`.
//      Touching vessels (walls a fraction of a voxel apart, AVM.nii.gz, aorta.mha):
//      - smoothing is clearance-limited: before it, each vertex casts a ray along its outward
//        normal; a hit on the facing wall within 2 × target caps the vertex's total displacement
//        at clearance_fraction × that distance, so facing walls cannot meet;
//      - the remeshing projects a vertex onto the closest point of the triangles that face its
//        own way (not onto the facing wall, which CGAL's closest point often is);
//      - pairs still intersecting after remeshing are repaired locally: their vertices and two
//        rings around them take Laplacian + inward steps (repair_step × target, at most
//        repair_max_shift × target from where they were), a vertex whose own star stays folded
//        is collapsed into its nearest neighbour (link condition), and only faces near the moved
//        ones are tested again, until none is left (else the fallbacks below).
//      All Jacobi or serial in a fixed order: the result does not depend on the thread count.
//   4. Checks: closed, 2-manifold, one component, genus 0 (mesh::report), and no more
//      self-intersecting triangle pairs than the input had (the output is counted; the input
//      only when the output has any). Distances to the input (vertex/centroid samples).
// The result does not depend on StageContext::threads (see docs/conditioning-skeleton.md).
//
// Target edge length (mm), when Options::target_edge_length is unset ("auto"):
//   voxel_size > 0 (the surface came from a volume): target = voxel_size (the mean spacing);
//   otherwise (a surface file):                      target = the input's mean edge length.
//
// A triangle surface read from a file (STL, PLY, OBJ, OFF, VTP) enters through prepare_surface,
// which caps open vessel ends and rejects what conditioning cannot repair safely.
#include "angiomesh/mesh/mesh.h"
#include "angiomesh/util/progress.h"

#include <nlohmann/json_fwd.hpp>
#include <cstdint>
#include <optional>
#include <string>

namespace angiomesh::conditioning {

struct Options {
  std::optional<double> target_edge_length;  // mm; nullopt = auto (see above)
  double voxel_size = 0;           // mm, mean spacing of the source volume; 0 = unknown (surface)
  int smoothing_iterations = 10;   // Taubin λ|μ pairs; 0 disables smoothing
  double smoothing_lambda = 0.5;   // Taubin shrink step, (0, 1)
  double smoothing_mu = -0.53;     // Taubin inflate step, < −λ
  double collapse_below = 0.6;     // pre-pass: collapse edges < this × target first; 0 = off
  int remeshing_iterations = 2;    // isotropic remeshing rounds (split, collapse, flip, relax)
  int relaxation_steps = 3;        // tangential relaxation steps per round
  bool check_self_intersections = true;  // count intersecting pairs of the output (and input)
  // Clearance-limited smoothing: a vertex moves at most this × its clearance (distance along its
  // outward normal to the facing wall, looked up to 2 × target); 0 = off (plain Taubin).
  double clearance_fraction = 0.4;
  // Local repair of the intersecting pairs left after remeshing: at most this many inward steps
  // of repair_step × target, no vertex moved more than repair_max_shift × target; 0 = off.
  int repair_iterations = 40;
  double repair_step = 0.05;
  double repair_max_shift = 0.5;
};

struct Stats {
  int64_t vertices_in = 0, faces_in = 0;
  int64_t vertices_out = 0, faces_out = 0;
  double target_edge_length = 0;   // mm, the value used
  bool target_edge_length_automatic = false;
  // "none"; or, when smoothing and remeshing introduced self-intersections (touching vessels),
  // the attempt that was kept: "remeshed without smoothing", "input kept (no smoothing, no
  // remeshing)" (see conditioning.cpp, run_in_arena).
  std::string fallback = "none";
  double mean_edge_length = 0;     // mm, of the output
  // Sampled: output vertices and face centroids → input; input vertices → output.
  double hausdorff_to_input = 0;   // one-sided: max over the output of the distance to the input
  double hausdorff_from_input = 0; // one-sided: max over the input of the distance to the output
  double hausdorff = 0;            // two-sided
  double mean_distance = 0;        // mean distance of the output to the input, mm (area-weighted)
  int64_t self_intersections_in = -1;   // -1 when not counted (not needed: the output has none)
  int64_t self_intersections_out = -1;
  int64_t short_edges_collapsed = 0;    // by the pre-pass
  int64_t clearance_limited_vertices = 0;  // input vertices with a clearance below the look-up
  int64_t repair_pairs = 0;             // intersecting pairs found after remeshing (then repaired)
  int repair_iterations = 0;            // repair steps taken
  int64_t repair_vertices_moved = 0;
  double repair_max_shift = 0;          // mm, largest displacement of a vertex by the repair
  double seconds_smoothing = 0, seconds_collapse = 0, seconds_remeshing = 0;
  double seconds_checks = 0;       // topology, self-intersections and distance together
  double seconds_self_intersections = 0, seconds_distance = 0;
  double seconds_clearance = 0, seconds_repair = 0;
  double seconds = 0;
};

struct Result {
  TriMesh mesh;  // closed, 2-manifold, genus 0, oriented as the input
  PolygonSoup soup;  // the same surface as a soup: mesh::to_soup(mesh), without the conversion
  Stats stats;
};

// Throws InvalidInput (surface not a closed oriented 2-manifold sphere, bad options), Cancelled,
// InternalError (smoothing/remeshing broke an invariant: genus, closedness, manifoldness, new
// self-intersections; the message names it).
Result run(const PolygonSoup& surface, const Options& options = {},
           const StageContext& context = {});

// Surface input: what prepare_surface did.
struct SurfaceRepair {
  PolygonSoup surface;          // closed, oriented triangle surface, genus 0
  int64_t holes_filled = 0;     // open boundary loops capped
  int64_t cap_faces = 0;        // triangles added by the caps
  int64_t polygons_split = 0;   // non-triangles fan-triangulated
  int64_t unreferenced_removed = 0;  // points no face used
};

// Validates and caps a surface read from a file, before run():
//   - polygons are fan-triangulated, unreferenced points dropped;
//   - every open boundary loop (a clipped vessel end) is capped by
//     CGAL::Polygon_mesh_processing::triangulate_refine_and_fair_hole (minimum-area
//     triangulation, refined to the loop's edge density, faired to a smooth dome);
//   - non-manifold edges or vertices, inconsistent orientation, several components, genus > 0
//     after capping, or no faces → InvalidInput naming the defect and its count.
SurfaceRepair prepare_surface(const PolygonSoup& surface, const StageContext& context = {});

nlohmann::json to_json(const Stats& stats);

}  // namespace angiomesh::conditioning
