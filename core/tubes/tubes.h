#pragma once
// Stage 8: tubes by harmonic rings and Bresenham-distributed transitions (paper §2.3 "Tubes",
// "Ring generation", "Connecting rings", "Geometric Optimization"; DESIGN §1 contract `tubes`).
//
// Each tube segment is a topological cylinder cut out of the conditioned surface by the
// segmentation (stage 6). Its two interface loops are given as vertex loops of the segment mesh;
// the samples the output must use on each interface are given separately (with triangle junctions
// they are the loop vertices themselves; with MIQ junctions, the junction's boundary vertices), so
// the tube mesher works for n_l != n_r and for positions that come from elsewhere.
#include "angiomesh/mesh/mesh.h"
#include "angiomesh/util/progress.h"

#include <nlohmann/json_fwd.hpp>
#include <Eigen/Core>
#include <cstdint>
#include <vector>

namespace angiomesh::tubes {

struct Tube {
  // Triangles, a topological cylinder (χ = 0, exactly two boundary loops), oriented outward.
  TriMesh mesh;
  // The interface loops as vertex indices of `mesh`, each in the direction of the mesh's boundary
  // halfedges (the boundary halfedge from loop[i] goes to loop[(i+1) % n]).
  std::vector<int32_t> left_loop, right_loop;
  // The samples the output's boundary rings must have, in the same direction as the loops; each
  // lies on its loop's polyline. n_l = left_samples.size(), n_r = right_samples.size(), both >= 3.
  std::vector<Eigen::Vector3d> left_samples, right_samples;
  double length = 0;  // l_tube, mm: length of the tube's skeleton part between its interfaces
                      // (0: the length of the path through the f-contours' centroids is used)
};

struct Options {
  double target_edge_length = 1;     // e_target, mm (> 0)
  double anisotropy = 3;             // s: rings are s·e_target apart along the tube; 1 isotropic
  bool rotation_optimisation = true; // rotate inner rings to bring quad angles closest to 90°
  bool tangential_relaxation = true; // then move each inner ring sample alone along its ring to
                                     // bring its quads' angles closer to 90° (only with the
                                     // rotation; see tubes.cpp relax_spacing)
};

struct TubeStats {
  int rings = 0;                     // n_iso, both interfaces included
  int transitions = 0;               // t
  int64_t quads = 0, triangles = 0;
  double angle_deviation_before = 0; // mean |quad angle − 90°| before the rotation, degrees
  double angle_deviation_after = 0;  // … and after the whole optimisation
  double angle_deviation_rotated = 0;  // … after the rotation alone, before the relaxation
  double seconds = 0;
  // Added with the implementation:
  double angle_rms_before = 0;       // sqrt(mean (quad angle − 90°)²), degrees: the rotation's
  double angle_rms_after = 0;        // objective, never larger after than before
  double centre_length = 0;          // mm: path through the centroids of the f-level contours
  int64_t negative_weights = 0;      // input edges whose cotangent weight is < 0 (obtuse)
  int64_t intrinsic_flips = 0;       // edge flips to the intrinsic Delaunay triangulation
  bool clamped_laplacian = false;    // fell back to clamped cotangent weights (harmonic.h)
  int extra_loops = 0;               // contractible contour loops left out at ring levels
  // The output checked alone (mesh::report): quads with a corner scaled Jacobian <= 0, and pairs
  // of its (fan-triangulated) faces that cross. Either > 0 means the tube mesh is not usable as
  // it is (a bend sharper than the ring spacing, a flattened vessel whose walls nearly touch).
  int64_t inverted_faces = 0;
  int64_t self_intersections = 0;
  int64_t degenerate_faces = 0;      // faces of area < 1e-12 mm² (mesh::report), from the same
                                     // check: callers need not run their own report on the output
  bool relaxation_undone = false;    // the tangential relaxation made more such defects: the
                                     // output has the rotated rings without it
  // mm: the largest distance of the input's vertices from the output (its faces fan-triangulated
  // from their first corner). Rings s·e_target apart cut across a bend or a bulge shorter than
  // that; the caller may mesh such a tube again with closer rings.
  double deviation = 0;
};

struct TubeMesh {
  // Quad-dominant, oriented as the input. Vertex i < n_l is left_samples[i] (same position,
  // same order); vertex n_l + j (j < n_r) is right_samples[j]; inner ring vertices follow.
  PolyMesh mesh;
  TubeStats stats;
};

// Meshes one tube. Throws InvalidInput (not a cylinder, loops or samples inconsistent, options out
// of range) naming the defect, Cancelled.
TubeMesh mesh_tube(const Tube& tube, const Options& options, const StageContext& context = {});

// Meshes all tubes in parallel (TBB); the result is the same for any thread count. result[i]
// belongs to tubes[i].
std::vector<TubeMesh> mesh_tubes(const std::vector<Tube>& tubes, const Options& options,
                                 const StageContext& context = {});

nlohmann::json to_json(const TubeStats& stats);

}  // namespace angiomesh::tubes
