#pragma once
// A compact halfedge mesh for closed triangle surfaces, and the operations stages 4 and 5 run on
// it before handing a surface to CGAL: building it from a soup (which proves the soup is a closed
// oriented sphere) and shortest-edge collapses. Flat arrays, no CGAL: a collapse pass over a
// million faces costs a fraction of CGAL's Surface_mesh_simplification.
#include "angiomesh/mesh/mesh.h"

#include <Eigen/Core>

#include <cstdint>
#include <vector>

namespace angiomesh::mesh {

// A compact closed triangle mesh: halfedge h = 3f + c runs from corner c of face f to corner
// (c + 1) % 3, so `corner` is the face array and next/prev are implicit; `opposite` pairs them.
// Built only for a closed, oriented, edge- and vertex-manifold surface (see build_closed_mesh).
struct ClosedMesh {
  std::vector<Eigen::Vector3d> points;
  std::vector<int32_t> corner;    // 3F: origin vertex of halfedge h
  std::vector<int32_t> opposite;  // 3F
  std::vector<int32_t> outgoing;  // V: one halfedge leaving the vertex (-1: vertex removed)
  std::vector<char> face_alive;   // F
  int64_t live_vertices = 0, live_faces = 0;

  static int32_t next(int32_t h) { return h % 3 == 2 ? h - 2 : h + 1; }
  static int32_t prev(int32_t h) { return h % 3 == 0 ? h + 2 : h - 1; }
  int32_t target(int32_t h) const { return corner[size_t(next(h))]; }
  // The next halfedge leaving the same vertex (counter-clockwise around a closed manifold).
  int32_t rotate(int32_t h) const { return opposite[size_t(prev(h))]; }
};

// What build_closed_mesh found wrong; empty when the soup is a closed oriented sphere.
struct ClosedMeshDefects {
  int64_t boundary_or_non_manifold_edges = 0;  // directed edges without exactly one opposite
  int64_t non_manifold_vertices = 0;           // vertices with more than one fan
  int64_t degenerate_faces = 0;
  int64_t components = 0;
  int64_t euler_characteristic = 0;
  bool sphere() const {
    return boundary_or_non_manifold_edges == 0 && non_manifold_vertices == 0 &&
           degenerate_faces == 0 && components == 1 && euler_characteristic == 2;
  }
};

// Halfedge connectivity of a triangle soup in O(F · valence), through per-vertex lists of the
// outgoing halfedges (CSR). `defects` says whether it is a closed oriented 2-manifold sphere with
// no degenerate face (area < 1e-12 mm² or a repeated vertex, as mesh::report counts them); the
// mesh is only usable when defects.sphere().
ClosedMesh build_closed_mesh(const PolygonSoup& soup, ClosedMeshDefects& defects);

// Pre-pass before isotropic remeshing: collapses edges shorter than `low` to their midpoints, in
// order of increasing length (ties by index, so deterministic), while
//   - the link condition holds (the one-rings of both ends share exactly the two opposite
//     vertices), so the topology is kept;
//   - no edge of the merged star becomes longer than `high`;
//   - no triangle of the star flips or turns by more than `max_turn` (cosine bound), and none
//     becomes degenerate.
// Marching tetrahedra leave many edges far shorter than a voxel; this brings the vertex count
// near the target's at a fraction of the cost of CGAL's collapse step. Stops once `min_vertices`
// are left. Returns the collapses.
int64_t collapse_short_edges(ClosedMesh& m, double low, double high, int passes,
                             int64_t min_vertices = 8);

// Shortest-edge-first collapses to the midpoint (a priority queue updated after each collapse, as
// CGAL's Surface_mesh_simplification with Edge_length_cost and Midpoint_placement) until
// `target_vertices` are left or no edge can go; the same validity checks as
// collapse_short_edges, without the length bound. Returns the collapses.
int64_t collapse_to_vertex_count(ClosedMesh& m, int64_t target_vertices);

// The live vertices and faces as a soup (vertices renumbered in index order).
PolygonSoup to_soup(const ClosedMesh& m);

}  // namespace angiomesh::mesh
