#pragma once
// Internal to core/junctions/: small conversions between OpenMesh and Eigen shared by the steps,
// and the patch preparation the mesher and its probe tool share.
#include "angiomesh/mesh/mesh.h"

#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cstdint>
#include <deque>
#include <string>
#include <vector>

namespace angiomesh::junctions {

inline Eigen::Vector3d to_eigen(const OpenMesh::Vec3d& p) { return {p[0], p[1], p[2]}; }

// The three corners of triangle f in the order of its halfedge cycle.
inline std::array<Eigen::Vector3d, 3> face_points(const TriMesh& mesh, OpenMesh::FaceHandle f) {
  std::array<Eigen::Vector3d, 3> p;
  int k = 0;
  for (auto v : mesh.fv_range(f)) {
    if (k == 3) break;
    p[size_t(k++)] = to_eigen(mesh.point(v));
  }
  return p;
}

// The patch with every chord split at its midpoint: an interior edge whose two ends are boundary
// vertices. A triangle with three boundary corners (an ear of two boundary edges, or a triangle
// on a chord) has all three on the interface's iso-line, since every interface is one iso-line of
// the map; its uv image is degenerate and the loop can fold back over it (the phantom tree's
// 4-interface junction has such ears). After the split every triangle has an interior corner.
// Boundary vertices, boundary halfedges and the geometry are unchanged; new vertices come last.
TriMesh split_chords(const TriMesh& patch);

// Connected components of a mesh (over its edges).
template <class Mesh>
int64_t components(const Mesh& m) {
  std::vector<int32_t> seen(m.n_vertices(), 0);
  int64_t count = 0;
  for (auto v0 : m.vertices()) {
    if (seen[size_t(v0.idx())]) continue;
    ++count;
    std::deque<OpenMesh::VertexHandle> queue{v0};
    seen[size_t(v0.idx())] = 1;
    while (!queue.empty()) {
      const auto v = queue.front();
      queue.pop_front();
      for (auto w : m.vv_range(v))
        if (!seen[size_t(w.idx())]) {
          seen[size_t(w.idx())] = 1;
          queue.push_back(w);
        }
    }
  }
  return count;
}

// V − E + F.
template <class Mesh>
int64_t euler(const Mesh& m) {
  return int64_t(m.n_vertices()) - int64_t(m.n_edges()) + int64_t(m.n_faces());
}

// The boundary loops, each as vertex ids along its boundary halfedges, starting at its lowest id;
// loops sorted.
template <class Mesh>
std::vector<std::vector<int32_t>> loops_of(const Mesh& m) {
  std::vector<char> seen(m.n_halfedges(), 0);
  std::vector<std::vector<int32_t>> out;
  for (auto h0 : m.halfedges()) {
    if (!m.is_boundary(h0) || seen[size_t(h0.idx())]) continue;
    std::vector<int32_t> loop;
    for (auto h = h0; !seen[size_t(h.idx())]; h = m.next_halfedge_handle(h)) {
      seen[size_t(h.idx())] = 1;
      loop.push_back(m.from_vertex_handle(h).idx());
    }
    std::rotate(loop.begin(), std::min_element(loop.begin(), loop.end()), loop.end());
    out.push_back(std::move(loop));
  }
  std::sort(out.begin(), out.end());
  return out;
}

// Throws InvalidInput unless `patch` is one manifold component homeomorphic to a sphere with
// k ≥ 1 holes and `loops` are exactly its k boundary loops, each along its boundary halfedges.
void check_patch(const TriMesh& patch, const std::vector<std::vector<int32_t>>& loops);

// Why a quad mesh of a patch with k boundary loops cannot be glued to the tubes, or empty: not one
// manifold component with k loops and χ = 2 − k, faces that are not quads (`other_faces`, counted
// by the caller), inverted faces (`inverted_faces`, against the patch normal, counted by the
// caller), concave quads, or `boundary` (per loop, the mesh's vertices on it in order) not exactly
// the mesh's boundary with ≥ 3 vertices per loop. The first failed check, in that order.
// `concave_counted`: the caller's inverted_faces already count the quads concave about their own
// (Newell) normal, so the final mesh report's test need not run again.
std::string quad_patch_failure(const PolyMesh& m, const std::vector<std::vector<int32_t>>& boundary,
                               int64_t k, int64_t other_faces, int64_t inverted_faces,
                               bool concave_counted = false);

}  // namespace angiomesh::junctions
