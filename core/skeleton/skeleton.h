#pragma once
// Stage 5: the curve skeleton T = (V, E) of the conditioned surface, with parent vertices S_i per
// node and a radius r(e) per edge (paper §2.2).
//
//   1. Coarse copy: when the mesh has more than N = max(max_contraction_vertices, V/4) vertices,
//      a copy is simplified by shortest-edge collapses to midpoints (CGAL
//      Surface_mesh_simplification) to N vertices and evened out by one round of isotropic
//      remeshing (the V/4 floor keeps the thin vessels of large trees). The contraction's cost grows
//      faster than linearly and it can stall on fine real surfaces (325 s on a 98k-vertex aorta
//      with CGAL's defaults), while the skeleton of a vessel tree does not need fine triangles.
//   2. Mesh contraction [19]: CGAL::Mean_curvature_flow_skeletonization (Tagliasacchi et al.
//      2012, the mean-curvature-flow member of the family of Au et al. [19]) contracts the copy to
//      a meso-skeleton by implicit Laplacian steps, then collapses it to a graph whose nodes keep
//      the mesh vertices that contracted into them.
//   3. Parent vertices: every vertex of the full mesh takes the skeleton node of its nearest
//      coarse vertex, so S_i partitions the full mesh's vertices.
//   4. Tree: T must be a tree (the mesh is genus 0), but the collapse can leave spurious cycles.
//      Rule: keep the minimum spanning tree by edge length (each cycle loses its longest edge).
//   5. Pruning: an endpoint branch (leaf to the first junction, through degree-2 nodes) shorter
//      than prune_factor × R, R the largest radius of the junction's other edges, is a bump, not a
//      vessel: it is removed and its parent vertices go to the junction. At most one branch per
//      junction per round (the shortest), repeated until none is left.
//   6. Junction merging: two junctions joined by a chain shorter than junction_merge_factor × R
//      (R the largest radius at either) are one branching split by the collapse (a trifurcation
//      comes out as two bifurcations); they become one node at their midpoint.
//   7. Junction placement: the contraction puts a branching where the medial axis branches,
//      which for a Y lies up to one radius beyond where the vessel axes meet. Each junction moves
//      to the least-squares point of its branch axes (lines fitted to the branch nodes between 1
//      and 3 R from it, R its largest edge radius), by at most R; skipped when the axes are
//      nearly parallel.
//   8. Radii (§2.2): r(i,j) = 1/|L_e| Σ_{p ∈ L_e} ‖(I − d dᵀ)(p − v_i)‖, d = (v_j − v_i)/‖v_j − v_i‖,
//      L_e the parent vertices of i with a mesh neighbour among the parents of j and vice versa.
//      An edge with empty L_e takes the mean distance of its nodes' parents to the nodes.
//      A node's radius is the mean radius of its edges.
#include "angiomesh/mesh/mesh.h"
#include "angiomesh/util/progress.h"

#include <nlohmann/json_fwd.hpp>
#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

namespace angiomesh::skeleton {

struct Node {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();  // mm
  double radius = 0;                                   // mm, mean r(e) of its edges
  std::vector<int32_t> parents;                        // S_i: vertex indices of the input mesh
};

struct Edge {
  int32_t a = 0, b = 0;  // node indices
  double radius = 0;     // r(e), mm (§2.2)
};

struct Skeleton {
  std::vector<Node> nodes;
  std::vector<Edge> edges;  // a tree: edges.size() == nodes.size() - 1, connected
  std::vector<int> degrees() const;  // per node
};

struct Options {
  int max_contraction_vertices = 6000;  // above this the contraction runs on a coarse copy
  int max_iterations = 60;              // contraction steps (CGAL's default is 500)
  double area_variation_factor = 1e-4;  // stop when the area changes by less (fraction of initial)
  double quality_speed_tradeoff = 0.1;  // CGAL w_H: larger contracts faster, less regular
  bool medially_centered = true;        // pull towards the Voronoi poles (better centring)
  double medially_centered_speed_tradeoff = 0.2;  // CGAL w_M
  double prune_factor = 1;              // endpoint branches shorter than this × local radius go
  double junction_merge_factor = 1;     // junctions closer than this × radius merge
};

struct Stats {
  int64_t vertices = 0;              // input mesh
  int64_t contraction_vertices = 0;  // vertices of the mesh that was contracted
  int iterations = 0;                // contraction steps run
  int64_t raw_nodes = 0, raw_edges = 0;  // CGAL's graph before the tree rules
  int64_t cycles_broken = 0;
  int64_t branches_pruned = 0;
  int64_t junctions_merged = 0;
  int64_t junctions_placed = 0;      // junctions moved to their branches' axes (step 8)
  int64_t nodes = 0, edges = 0, junctions = 0, endpoints = 0;  // the final tree
  int64_t empty_radius_sets = 0;     // edges whose L_e was empty (fallback radius)
  double seconds_coarsening = 0, seconds_contraction = 0, seconds_tree = 0;
  double seconds = 0;
};

struct Result {
  Skeleton skeleton;
  Stats stats;
};

// Precondition: `mesh` is closed, one component, triangles only (the conditioned surface).
// Throws InvalidInput (empty, open or non-triangle mesh, bad options), Cancelled, InternalError
// (the contraction failed).
Result run(const TriMesh& mesh, const Options& options = {}, const StageContext& context = {});

// {"nodes":[{"id","position":[x,y,z],"degree","radius","parents"(count)}],
//  "edges":[{"a","b","radius","length"}]}, mm.
nlohmann::json to_json(const Skeleton& skeleton);

nlohmann::json to_json(const Stats& stats);
// Reads what to_json(Skeleton) wrote (positions, radii, edges; parents as empty sets of the
// stored count's size are not restored). Throws InvalidInput on a malformed document.
Skeleton from_json(const nlohmann::json& document);

// VTK legacy polydata: one line cell per edge, POINT_DATA scalars "radius" (node radius) and
// CELL_DATA scalars "radius" (r(e)).
std::string to_vtk(const Skeleton& skeleton);

}  // namespace angiomesh::skeleton
