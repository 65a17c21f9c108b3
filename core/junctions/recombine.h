#pragma once
// Stage 7's quad fallback for a junction patch that MIQ cannot quadrangulate validly, or that is
// too large for it (junction_fallback=quads): triangles paired into quads, then split once, in the
// manner of gmsh's Blossom-quad full-quad recombination (Remacle et al., "Blossom-Quad: a
// non-uniform quadrilateral mesh generator using a minimum-cost perfect-matching algorithm", 2012):
//
//   1. coarse triangles: the patch remeshed isotropically at about 2h (CGAL, Botsch & Kobbelt),
//      its boundary split and collapsed along the interface polylines (never moved off them);
//   2. pairing: adjacent triangles joined into a quad across the edges where the quad comes
//      closest to a square, best first (greedy, ties by edge index); a pair whose quad would be
//      concave, have a corner outside [45°, 135°] or fold by more than 60° is never made;
//   3. one split as in Catmull–Clark: every quad into 4 quads, every triangle left unpaired into
//      3, so the result has only quads at edge length about h. New interior points lie on the
//      patch (its closest point on the side the coarse face faces); new boundary points halve the
//      interface polyline between their two neighbours by arc length, so they lie on it;
//   4. damped Laplacian smoothing of the interior vertices, each projected back onto the patch.
//
// The quads follow no cross field: every coarse vertex of valence ≠ 4 and every centre of an
// unpaired triangle is an irregular vertex, and the quad edges follow no principal direction.
// MIQ stays the method (paper §2.3); this keeps a junction it cannot mesh a quad patch rather
// than a triangle one. The result passes the same validity checks as mesh_junction's (all quads,
// no inverted or concave quad, k boundary loops with ≥ 3 vertices on the interface polylines,
// χ = 2 − k) or comes back with `failure` set. Where the coarse length leaves an interface with
// fewer than 6 coarse edges (a thin vessel), the coarse length is shortened to give it 6, down to
// h. If the checks fail at the chosen length (coarse triangles that cross each other where walls
// lie closer than a coarse edge, quads that still fold or cross after the repairs, quads further
// than max_hausdorff·h from the patch where the coarse triangles cut off a spike), once more at
// ¾ of it while that is over 1.2h, and last on the patch's own triangles (no remeshing: quads of
// h/2).
//
// Deterministic and thread-safe: patches can be recombined concurrently.
#include "angiomesh/junctions/junction_mesher.h"
#include "angiomesh/mesh/mesh.h"

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <memory>
#include <utility>
#include <vector>

namespace angiomesh::junctions {

struct RecombineOptions {
  double target_edge_length = 0;  // h: the quad edge length in mm, > 0
  double coarse_scale = 2;        // the coarse triangles' edge length as a multiple of h, [1, 4]
  int remeshing_iterations = 3;   // of the coarse isotropic remeshing, [1, 20]
  double max_pair_deviation = 45;  // degrees: two triangles pair only if every corner of their
                                   // quad is within this of 90°, [0, 90]
  // Triangles the greedy pass and its paths leave unpaired search for paths again with pairs up
  // to this, >= max_pair_deviation to have any effect, [0, 90].
  double rescue_pair_deviation = 55;
  // Two triangles pair only if their normals are less than this apart, [0, 180]. (60° before
  // session 16: on AVM's nidus decimated at 2h, 90° pairs 1,300 more triangles across the
  // thinnest vessels, whose coarse triangles fold by more: corners 10.21° → 9.83°.)
  double max_pair_fold = 90;
  double valence_weight = 0.5;    // how much the pairing prefers regular coarse valences over
                                  // square quads (see pair_triangles), [0, 10]
  // Pairs are exchanged after the greedy pass so that the split has fewer irregular vertices
  // (see regularise_pairs in recombine.cpp); off: the greedy pass and its paths alone.
  bool regular_pairs = true;
  int smoothing_iterations = 20;  // square-fitting steps after the split (twice as many on the
                                  // patch's own triangles), [0, 100]
  double max_hausdorff = 1.5;     // a coarse attempt whose quads are further than this × h from
                                  // the patch (two-sided) gives way to the next, finer one, > 0
  int64_t coarse_max_faces = 50000;  // a patch with more triangles is not remeshed coarsely
                                     // (that crosses the walls of one that large: AVM's nidus)
                                     // but recombined on its own triangles (quads of h/2), >= 0
  // Such a patch is first coarsened by edge collapses, flips and a relaxation, each checked for
  // crossings, to decimate_scale·h: fewer, better quads (AVM's nidus: 143k quads at 9.2° in ~4 s
  // against 393k at 9.7° in ~4 s on its own triangles); the pipeline turns it on
  // (recombine_decimate).
  bool decimate_large = false;
  // The length, × h, such a patch is decimated to, [1, 4]. Not capped by the interfaces' lengths:
  // the decimation keeps their edges whole. AVM's nidus at 1.4 / 1.6 / 2 h: 187k / 143k / 97k
  // quads at 8.88° / 9.22° / 10.30° (the pipeline's bound is 10°).
  double decimate_scale = 1.6;
  // A decimation whose quads come out further than max_hausdorff·h from the patch is tried again
  // at the same length with every collapse and relaxation move keeping the patch points it
  // removed within decimate_reach·h of the triangles around the kept vertex, (0, 1.5]. (aorta.mha's
  // largest patch at 2h: 2.49 mm from the patch unbounded, 0.94 mm bounded; 13k quads instead of
  // 21k at 1.5h.)
  double decimate_reach = 0.35;
  bool collapse_fallback = true;  // a patch whose coarse attempts fail is next recombined on its
                                  // own triangles coarsened by collapses (quads of about h), before
                                  // its own triangles themselves (quads of h/2)
  // Vertices whose split position lies within rest_radius (mm) of one of these points are not
  // smoothed: they stay where the split put them (on the patch's own triangles where the split is
  // exact), and so do the corners of a quad that would fold beside them. Stage 8 sets the places
  // where a patch's smoothed quads crossed another piece; empty: everything is smoothed.
  std::vector<Eigen::Vector3d> rest_near;
  double rest_radius = 0;
  // The surface around the patch that its decimation (decimate_large, or a collapse fallback)
  // must not cross either: stage 7 passes the conditioned triangles of the other pieces near the
  // patch (vessels lying against it). A corner equal, bit for bit, to a boundary vertex of the
  // patch is that vertex (the pieces share their interfaces). Null: only the patch's own
  // triangles are checked.
  std::shared_ptr<const std::vector<std::array<Eigen::Vector3d, 3>>> obstacles;
};

// `loops` as for mesh_junction: the patch's boundary loops, each in the direction of its boundary
// halfedges. Throws InvalidInput for invalid options or a patch mesh_junction would refuse.
// The stats: faces, quads, vertices, boundary_vertices, irregular_vertices, inverted_faces,
// min_scaled_jacobian, hausdorff, seconds, attempts, edge_length (the coarse length / 2),
// mesher "recombined", collapses (the kept attempt's coarse triangles came from collapses).
JunctionMesh recombine_junction(const TriMesh& patch,
                                const std::vector<std::vector<int32_t>>& loops,
                                const RecombineOptions& options);

namespace detail {

// Where the exact split (a patch over coarse_max_faces) divides an unpaired triangle (b, b_next,
// y), counter-clockwise about n, whose edge b b_next is an interface edge kept whole. The split
// makes the quad (y, m', c, m) and, over the interface edge, the quad (b, b_next, c, m') with the
// triangle (b_next, m, c) or the mirror image (m and m' the midpoints of b_next y and y b). At the
// centroid both ways have a corner of exactly 180°: it lies on the medians from b_next to m' and
// from b to m. The crossing repair sends quads back to the split, so such a quad stayed flat (AVM's
// nidus decimated at 2h: 3 of them, and the patch failed). The centre returned is the point of a
// grid of barycentric weights (tenths) inside the triangle whose split has the largest smallest
// corner.
Eigen::Vector3d rim_triangle_centre(const Eigen::Vector3d& b, const Eigen::Vector3d& b_next,
                                    const Eigen::Vector3d& y, const Eigen::Vector3d& n);
// The smallest corner scaled Jacobian, against n, of that split with centre c.
double rim_triangle_split_jacobian(const Eigen::Vector3d& b, const Eigen::Vector3d& b_next,
                                   const Eigen::Vector3d& y, const Eigen::Vector3d& c,
                                   const Eigen::Vector3d& n);

// The attempts recombine_junction makes, in order, on a patch of `faces` triangles whose shortest
// interface loop is `shortest_loop` mm long: each the coarse length in mm (0: the patch's own
// triangles) and whether it runs on the patch's own triangles with an exact split (with a length,
// decimated by collapses) rather than on CGAL's coarse remeshing. A decimation that comes out
// too far from the patch is retried at its length, bounded (decimate_reach); that retry is not
// listed.
std::vector<std::pair<double, bool>> recombine_attempts(int64_t faces, double shortest_loop,
                                                        const RecombineOptions& options);

}  // namespace detail

}  // namespace angiomesh::junctions
