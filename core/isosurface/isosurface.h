#pragma once
// Stage 3: the isosurface of the level set (paper §2.1), closed and genus 0 by construction.
//
// Marching tetrahedra on the same Freudenthal triangulation the level set marched on (six
// tetrahedra per voxel cube, all sharing the cube's main diagonal). Each tetrahedron is cut by one
// triangle or one quad (two triangles) according to which corners are inside; there are no
// ambiguous cases, so the surface is the boundary of a regular neighbourhood of the conquered
// complex: closed, 2-manifold, consistently oriented and, because the level set keeps that complex
// contractible, one sphere (Euler characteristic 2). This replaces the marching-cubes case table
// with cut faces of the paper: the blocked voxels of the level set play the part of cut edges —
// the surface crosses every edge from a conquered voxel into a blocked one at cut_fraction, so the
// two fronts are kept apart by a sub-voxel membrane.
//
// Vertex placement on an edge from an inside voxel x to an outside voxel y (sub-voxel accuracy):
//   f(x) >= iso > f(y):  where the linear intensity interpolant crosses iso (half maximum);
//   else η(y) > t:       where the linear interpolant of η crosses the level t;
//   else (y blocked):    at cut_fraction from x.
// The fraction is clamped to [min_fraction, 1 − min_fraction] so no face degenerates.
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/mesh.h"
#include "angiomesh/util/progress.h"
#include "angiomesh/volume/volume.h"

#include <cstdint>
#include <vector>

namespace angiomesh::isosurface {

struct Options {
  double cut_fraction = 0.85;   // as levelset::Options::cut_fraction
  double iso_intensity = 0.5;   // as levelset::Options::iso_intensity
  double min_fraction = 0.02;   // clamp of edge fractions, keeps faces non-degenerate
};

struct Result {
  PolygonSoup mesh;          // triangles, mm in the volume's physical frame, oriented outward
  std::vector<uint8_t> cut_vertex;  // per vertex: 1 when placed on an edge into a blocked voxel
  int64_t cut_faces = 0;     // faces with a vertex on an edge into a blocked voxel
  int64_t intensity_vertices = 0;  // vertices placed by the intensity interpolant
  double seconds = 0;
};

// Throws InvalidInput("no vessel found") when the level set has no inside voxel.
Result run(const Volume& normalized, const levelset::Result& levelset, const Options& options = {},
           const StageContext& context = {});

}  // namespace angiomesh::isosurface
