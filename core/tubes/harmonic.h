#pragma once
// Internal to the tube mesher (core/tubes/): the harmonic field of paper §2.3 "Ring generation"
// and the triangle structure it and the contour tracer work on. Included by tubes.cpp and the
// tests only.
//
// The paper writes Δ²f = 0; we solve the Laplace equation Δf = 0 (0 on one interface, 1 on the
// other). The paper calls f harmonic and needs non-intersecting single-loop iso-contours, which is
// what the maximum principle of Δ gives; Δ² has no maximum principle and needs a second boundary
// condition. The cotangent Laplacian keeps the maximum principle only where its weights are
// non-negative, so obtuse triangles are handled first (see ObtuseHandling).
#include "angiomesh/mesh/mesh.h"

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <vector>

namespace angiomesh::tubes {

// Triangles with per-halfedge twins and lengths. Halfedge s = 3·f + k goes from faces[f][k] to
// faces[f][(k+1)%3]; twin[s] is the opposite halfedge or -1 on the boundary; length[s] its
// (possibly intrinsic) length, equal on both twins.
struct Triangulation {
  int32_t vertices = 0;
  std::vector<std::array<int32_t, 3>> faces;  // counter-clockwise seen from outside
  std::vector<int32_t> twin;
  std::vector<double> length;
};

// The triangles of `mesh` (all faces must be triangles), vertex indices = OpenMesh indices, and
// the positions (#V) with it.
Triangulation triangulation(const TriMesh& mesh, std::vector<Eigen::Vector3d>* positions);

enum class ObtuseHandling {
  kNone,               // plain cotangent weights (negative across obtuse angles); for tests
  kClamp,              // cotangent weights clamped to a small positive minimum
  kIntrinsicDelaunay,  // weights of the intrinsic Delaunay triangulation (Bobenko & Springborn):
                       // edge flips on edge lengths until every interior edge is locally
                       // Delaunay, so all weights are >= 0; kClamp on the mesh if the result still
                       // has a local extremum on the mesh's own edges (never seen so far)
};

struct HarmonicOptions {
  ObtuseHandling obtuse = ObtuseHandling::kIntrinsicDelaunay;
};

struct HarmonicField {
  std::vector<double> values;     // #V, 0 on `zero`, 1 on `one`
  int64_t negative_weights = 0;   // interior edges of the input with a cotangent weight < 0
  int64_t flips = 0;              // intrinsic edge flips made
  bool clamped_fallback = false;  // kIntrinsicDelaunay fell back to kClamp
};

// Solves Δf = 0 with f = 0 on `zero`, f = 1 on `one` (vertex indices) by sparse Cholesky
// (Eigen SimplicialLDLT) on the free vertices. Throws InternalError if the factorisation fails.
HarmonicField harmonic_field(const Triangulation& mesh, const std::vector<int32_t>& zero,
                             const std::vector<int32_t>& one, const HarmonicOptions& options = {});

// Free vertices (not in `fixed`) of `mesh` that lack a neighbour (along the triangulation's own
// edges) with strictly smaller or one with strictly larger value: local extrema, which the
// maximum principle rules out and which make iso-contours split into extra loops.
int64_t local_extrema(const Triangulation& mesh, const std::vector<double>& f,
                      const std::vector<char>& fixed);

}  // namespace angiomesh::tubes
