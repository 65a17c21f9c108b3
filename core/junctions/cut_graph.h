#pragma once
// Stage 7, step 2 of Mixed-Integer Quadrangulation (Bommes, Zimmer, Kobbelt 2009, §5 "cut graph";
// libigl's cut_mesh_from_singularities follows the same idea): cut the junction patch (a sphere
// with k ≥ 1 holes) into a topological disk whose boundary passes through every singularity of
// the cross field, and comb the field so that it is continuous across every edge that is not cut.
//
//   1. A dual spanning tree of the faces, grown breadth-first from the lowest-index boundary face
//      (face order breaks ties, so the cut is deterministic). Every primal edge the tree does not
//      cross starts as a cut edge; with the boundary edges this graph is connected and meets
//      every vertex.
//   2. Pruning: cut edges hanging from a vertex of cut degree 1 are removed until every such
//      vertex is a singularity. What stays is the boundary loops, k − 1 paths joining them, and
//      paths from the loops to the interior singularities.
//   3. Combing: a breadth-first walk over the faces across uncut edges turns each face's cross by
//      quarter turns so that the period jump of the edge it was reached through becomes 0. On a
//      disk with all singularities on its boundary every uncut edge then has p_e ≡ 0 (mod 4): the
//      parametrisation's transition functions live on cut edges only.
//
// The cut patch: each vertex splits into its wedges, the maximal fans of faces around it that no
// cut edge separates; a wedge is a vertex of the disk (the unknowns of the parametrisation).
#include "angiomesh/junctions/cross_field.h"
#include "angiomesh/mesh/mesh.h"

#include <cstdint>
#include <vector>

namespace angiomesh::junctions {

struct CutGraph {
  std::vector<char> cut;              // #E, 1 on cut edges; boundary edges are cut edges
  CrossField field;                   // the input field combed (θ_f changed by multiples of π/2)
  std::vector<int32_t> rotation;      // #E, p_e mod 4 in [0, 4) of the combed field
  std::vector<int32_t> corner_wedge;  // #F·3, wedge of corner k of face f at 3f + k (k in the
                                      // order of the face's vertex circulator)
  std::vector<int32_t> wedge_vertex;  // #wedges, the patch vertex each wedge belongs to
  int64_t cut_edges = 0;              // cut edges that are not boundary edges
};

// Precondition: `field` is cross_field(patch). Throws InvalidInput if the patch has no boundary
// (the junction meshes always have k ≥ 1 interfaces) or is not connected.
CutGraph cut_graph(const TriMesh& patch, const CrossField& field);

// The disk: one vertex per wedge (positions of the patch), the patch's faces on the wedges.
TriMesh cut_open(const TriMesh& patch, const CutGraph& cut);

}  // namespace angiomesh::junctions
