#pragma once
// Stage 6: the junction / tube split of the conditioned surface (paper §2.2, Algorithm 1; DESIGN
// §1 contract `segmentation`). Two steps, each usable on its own:
//
//   1. plan_cuts (Algorithm 1, on the skeleton only). From every junction (degree >= 3) and every
//      endpoint (degree 1, "a junction with one neighbour") grow the connected subtree V_J of
//      nodes within factor·r of it (r the largest radius r(e) of its edges) and cut each edge
//      leaving V_J where the distance to the junction reaches factor·r (the cut (e, α)). Sets
//      overlap, and are merged, by the algorithm's three conditions: a cut edge of one is an edge
//      of the other (either way), or both cut one edge from opposite sides with α + β > 1. A
//      merged set holds every tree edge between its nodes and the cuts on edges that leave it.
//      What lies between the sets are chains of degree-2 nodes, each with one cut at either end:
//      the tubes.
//
//   2. run: each cut becomes a closed loop on the mesh. The plane of a cut goes through its point
//      with the skeleton tangent as normal (the tangent is the chord over ±r/2 along the tube,
//      steadier than one short skeleton edge). The plane meets the mesh in several loops; the cut
//      keeps the one loop that winds once around the cut point and lies within 3r + 2h of it (r the
//      tube radius, h the mean edge length), nearest first — never a vessel passing nearby. Mesh
//      edges along the loop are split at the plane (OpenMesh edge splits; no vertex moves), and the
//      loop's edges are marked as the interface. Segments are the face components between
//      interfaces; the loop's vertices are cloned into both adjacent segments by extract().
//
//      Degenerate cuts: a cut whose plane has no such loop (a bend sharper than the cut radius, a
//      plane through a neighbouring branch), whose loop would cross or touch an earlier cut's loop,
//      or whose plane passes within 1e-3·h of a vertex (after trying small offsets) is moved
//      along its tube, away from its junction, in steps of r/4 up to the middle of the tube (its
//      partner cut moves from the other end); a cut that finds no valid place there is dropped and
//      its tube joins the junction. Both counts are in Stats.
//
//   Segments are labelled by what they hold: a tube is the part of one chain between its two cuts
//   (k = 2 interfaces, a topological cylinder, χ = 0); an endpoint cap has k = 1 (a disk); every
//   other segment is a junction (a sphere with k holes, χ = 2 − k; k = 0 when no cut survives).
//   A junction can have k = 2: an endpoint merged into a junction close to it leaves the merged set
//   with two cuts, and that segment is an elbow with a blind end, not a tube; and a chain segment
//   whose surface reaches farther than 1.5 r + h from its skeleton carries a side branch the
//   skeleton lacks, and is a junction too (Stats::tubes_with_branches).
#include "angiomesh/mesh/mesh.h"
#include "angiomesh/skeleton/skeleton.h"
#include "angiomesh/util/progress.h"

#include <nlohmann/json_fwd.hpp>
#include <Eigen/Core>
#include <cstdint>
#include <vector>

namespace angiomesh::segmentation {

// Algorithm 1's output: a cut on skeleton edge (from, to) at parameter alpha in [0, 1) from
// `from`, which lies in the junction set `set`.
struct SkeletonCut {
  int32_t from = 0, to = 0;
  double alpha = 0;
  int32_t set = 0;  // index into Plan::sets
};

struct JunctionSet {
  std::vector<int32_t> nodes;    // V_J, sorted
  std::vector<int32_t> centres;  // the junctions/endpoints merged into this set
};

// A tube of the plan: the skeleton chain between two cuts of different sets.
struct Chain {
  int32_t cut_a = 0, cut_b = 0;           // indices into Plan::cuts; cut_a is the start
  std::vector<Eigen::Vector3d> polyline;  // cut point a, the chain's nodes, cut point b (mm)
  std::vector<double> radii;              // per polyline point: radius of the edges it lies on
  std::vector<int32_t> nodes;             // per polyline point: skeleton node, -1 at the cuts
  double length = 0;                      // mm
};

struct Plan {
  std::vector<JunctionSet> sets;
  std::vector<SkeletonCut> cuts;
  std::vector<Chain> chains;  // each cut is an end of exactly one chain
  int64_t sets_merged = 0;    // merges performed by the while loop of Algorithm 1
};

// Algorithm 1 on a skeleton tree. factor: the growth radius factor (1.5 in the paper).
// Throws InvalidInput if the skeleton is empty or not a tree, or factor is out of (0, 10].
Plan plan_cuts(const skeleton::Skeleton& skeleton, double factor);

struct Options {
  double junction_radius_factor = 1.5;  // Algorithm 1's growth factor, (0, 10]
  // A tube whose skeleton between its two planned cuts is shorter than this (mm) is not cut out:
  // its two junctions and the tube become one junction segment. Such a tube would be one ring of
  // quads whose length is a fraction of their width (down to 0.005 mm on paper-scale), folding
  // wherever its interfaces are not parallel. 0 keeps every tube (Algorithm 1 as printed); the
  // pipeline passes short_tube_factor × target_edge_length. [0, 1000].
  double min_tube_length = 0;
};

enum class Kind : int32_t { kTube = 0, kJunction = 1, kEndpoint = 2 };

struct Interface {
  std::vector<int32_t> loop;      // vertex indices of Result::mesh, a closed polygon on the plane
  Eigen::Vector3d point = Eigen::Vector3d::Zero();   // where the plane meets the skeleton
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();  // unit, from the junction side to the tube
  double radius = 0;             // tube radius at the cut, mm
  int32_t junction_segment = -1; // the segment on the junction side (negative normal side)
  int32_t tube_segment = -1;     // the segment on the tube side
  int32_t chain = -1;            // the Plan chain (tube) this cut is an end of
};

struct Segment {
  Kind kind = Kind::kJunction;
  std::vector<int32_t> faces;       // face indices of Result::mesh
  std::vector<int32_t> interfaces;  // indices into Result::interfaces (k = size)
  int64_t euler_characteristic = 0; // of the segment mesh (interface vertices cloned)
  // Tubes: the skeleton between the two interfaces (interfaces[0] end first) and its length.
  std::vector<Eigen::Vector3d> skeleton;
  double length = 0;
};

struct Stats {
  int64_t junction_sets = 0, sets_merged = 0;
  int64_t cuts_planned = 0, cuts_applied = 0, cuts_moved = 0, cuts_dropped = 0;
  int64_t tubes = 0, junctions = 0, endpoints = 0;
  int64_t edges_split = 0;  // mesh edges split by the loops (= interface vertices)
  // Chain segments with a side branch the skeleton lacks (a vertex farther than 1.5 r + h from
  // the tube's skeleton): labelled junction, so the branch keeps its triangles instead of being
  // replaced by a plain tube wall.
  int64_t tubes_with_branches = 0;
  // Planned tubes shorter than Options::min_tube_length, whose junctions were merged (both cuts
  // not applied).
  int64_t short_tubes_merged = 0;
  double seconds = 0;
};

struct Result {
  TriMesh mesh;  // the input with the loops' edges split; same vertex positions otherwise
  std::vector<int32_t> face_segment;  // per face of `mesh`
  std::vector<Interface> interfaces;
  std::vector<Segment> segments;
  Stats stats;
};

// Precondition: `mesh` is the closed genus-0 triangle surface the skeleton was computed on.
// Throws InvalidInput (bad options, empty skeleton), Cancelled, InternalError (an invariant
// failed: a loop did not separate the mesh, a segment with the wrong Euler characteristic).
Result run(const TriMesh& mesh, const skeleton::Skeleton& skeleton, const Options& options = {},
           const StageContext& context = {});

// One segment as its own mesh: faces and used vertices of Result::mesh, so vertices on an
// interface exist once in each of the two segments that share it. `to_result_vertex` (optional)
// receives, per vertex of the returned mesh, its index in Result::mesh.
TriMesh extract(const Result& result, int32_t segment,
                std::vector<int32_t>* to_result_vertex = nullptr);
// Several segments as one mesh (faces in index order): interfaces between two of them are inside
// the result, the others are its boundary. `to_result_vertex` as above.
TriMesh extract(const Result& result, const std::vector<int32_t>& segments,
                std::vector<int32_t>* to_result_vertex = nullptr);

// The segmented mesh with per-face integer properties "segment" and "kind" (0 tube, 1 junction,
// 2 endpoint), the stage's mesh artifact.
PolygonSoup to_soup(const Result& result);

// {"segments":[{"id","kind","faces","interfaces":[…],"euler_characteristic","length"}],
//  "interfaces":[{"id","vertices","point","normal","radius","segments":[junction, tube]}]}.
nlohmann::json to_json(const Result& result);
nlohmann::json to_json(const Stats& stats);

}  // namespace angiomesh::segmentation
