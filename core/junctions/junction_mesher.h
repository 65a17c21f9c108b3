#pragma once
// Stage 7 in one call (paper §2.3 "Junctions"; DESIGN §1 junctions): the quad mesh of one
// junction patch by Mixed-Integer Quadrangulation, the chain of the four steps of this folder:
//   cross_field  →  cut_graph  →  parametrise (greedy rounding, stiffening)  →  extract_quads
// followed by the checks that make the result safe to glue to the tubes. A result that fails a
// check is returned with `failure` naming the check (never a silent bad mesh); the caller decides
// on a fallback (the pipeline's junction_fallback).
//
// Where straight quad edges form darts (a concave corner at a distorted singularity), up to 10
// damped Laplacian steps of the interior vertices, projected back onto the patch, remove them
// (the interface vertices do not move).
//
// Validity: one component, manifold, oriented as the patch (outward), Euler characteristic 2 − k
// with exactly k boundary loops, each matching one given loop and having ≥ 3 vertices (the tube
// mesher needs ≥ 3), boundary vertices on the patch's boundary polylines (within 1e-9·h), every
// face a quad (an integer-grid map without folds gives only quads; anything else means a fold),
// no inverted face (every corner's scaled Jacobian > 0 against the patch normal there).
//
// Deterministic, and thread-safe: no global state; junctions can be meshed concurrently.
#include "angiomesh/mesh/mesh.h"

#include <nlohmann/json_fwd.hpp>
#include <cstdint>
#include <string>
#include <vector>

namespace angiomesh::junctions {

struct JunctionOptions {
  double target_edge_length = 0;  // h, the quad edge length in mm; must be > 0
  int stiffening_iterations = 10;  // MIQ's local stiffening passes while the uv map folds,
                                   // [0, 100]
  double retry_edge_length_scale = 0.9;  // a failed patch is meshed once more at this
                                         // fraction of h, (0, 1]
  int64_t retry_max_faces = 4000;  // only patches of at most this many triangles are retried
                                   // (a large patch that fails costs seconds and rarely meshes at
                                   // the retry); 0: no retry, ≥ 0
  double second_retry_edge_length_scale = 0.6;  // a patch whose retry fails too is meshed once
                                                // more at this fraction of h (much finer quads
                                                // over a small, strongly curved cap); 0: none,
                                                // [0, 1]
  int64_t second_retry_max_faces = 2000;  // only patches of at most this many triangles get the
                                          // second retry (small patches: cheap), ≥ 0
};

struct JunctionStats {
  int64_t faces = 0, quads = 0, other_faces = 0;  // of the output mesh
  int64_t singularities = 0;     // cross-field singularities of the patch (interior + boundary)
  int64_t flipped_uv_faces = 0;  // patch triangles whose (u, v) image is folded
  int64_t inverted_faces = 0;    // output faces with a corner scaled Jacobian ≤ 0
  double hausdorff = 0;          // two-sided Hausdorff distance to the patch, mm
  double seconds = 0;            // wall time of mesh_junction
  // Added with the implementation:
  int64_t vertices = 0;               // of the output mesh
  int64_t boundary_vertices = 0;      // on the interfaces, all loops
  double min_scaled_jacobian = 1;     // over all output corners, against the patch normal
  double parametrisation_seconds = 0; // of `seconds`, the mixed-integer solve
  int64_t relax_iterations = 0;       // smoothing steps spent removing darts (0: none needed)
  int64_t attempts = 1;               // 2: the first attempt failed and the retry at
                                      // retry_edge_length_scale·h was kept; 3: the retry failed
                                      // too and the second retry's result was kept (see
                                      // mesh_junction)
  double edge_length = 0;             // mm, the quad edge length of the kept attempt
  std::string first_failure;          // why the first attempt failed (empty if it did not)
  std::string mesher = "miq";         // "miq", or "recombined" (recombine.h, the quad fallback)
  int64_t irregular_vertices = 0;     // interior vertices of valence ≠ 4 (set by the recombiner;
                                      // MIQ's are its singularities)
  bool collapses = false;             // recombined on its own triangles coarsened by collapses
  double split_min_scaled_jacobian = 1;  // recombined with the exact split: the smallest corner
                                         // scaled Jacobian of the split's own positions, before
                                         // any smoothing (where the crossing repair falls back)
};

struct JunctionMesh {
  PolyMesh mesh;  // oriented as the patch (outward), quads where valid
  // Per boundary loop of the patch, in the order `loops` were given: the output vertex ids on
  // it, ordered in the direction of the patch's boundary halfedges along that loop, starting at
  // the first one at or after loops[i][0].
  std::vector<std::vector<int32_t>> boundary;
  JunctionStats stats;
  std::string failure;  // empty when the mesh is valid; else why not (names the check)
};

// If the first attempt fails a check and the patch has at most retry_max_faces triangles, the
// chain is run once more at retry_edge_length_scale·h (slightly finer quads: the greedy rounding
// takes another path and bumpy caps are better resolved) and that result is returned, valid or
// not; stats.attempts, edge_length and first_failure say so. If the retry fails too and the
// patch has at most second_retry_max_faces triangles, once more at
// second_retry_edge_length_scale·h, and that result is returned.
// `loops`: the patch's boundary loops as patch vertex indices, each in the direction of its
// boundary halfedges (loop[i] → loop[i+1] is a boundary halfedge, i.e. one without a face).
// Throws InvalidInput for bad input: h not > 0, stiffening_iterations outside [0, 100],
// retry_edge_length_scale outside (0, 1], retry_max_faces < 0, second_retry_edge_length_scale
// outside [0, 1], second_retry_max_faces < 0, a patch
// that is not one manifold component homeomorphic to a sphere with k ≥ 1 holes, loops that are not
// exactly its boundary loops. Failures of the method on valid input are reported in `failure`.
JunctionMesh mesh_junction(const TriMesh& patch, const std::vector<std::vector<int32_t>>& loops,
                           const JunctionOptions& options);

// The boundary loops of `patch` in the form mesh_junction takes, each starting at its lowest
// vertex index; loops ordered by that index.
std::vector<std::vector<int32_t>> boundary_loops(const TriMesh& patch);

nlohmann::json to_json(const JunctionStats& stats);

}  // namespace angiomesh::junctions
