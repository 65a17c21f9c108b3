#pragma once
// The one parameter set of the pipeline (DESIGN §1 Parameters). The same names are used by the
// CLI's `--set key=value`, JSON config files and the proto's `parameters` map.
#include <nlohmann/json_fwd.hpp>
#include <Eigen/Core>
#include <optional>
#include <string>
#include <vector>

namespace angiomesh::pipeline {

// A seed for the level set: either a voxel index or a physical point (mm, the volume's LPS frame).
struct Seed {
  enum class Kind { kVoxel, kPhysical };
  Kind kind = Kind::kVoxel;
  Eigen::Vector3d value = Eigen::Vector3d::Zero();  // (i,j,k) for kVoxel, (x,y,z) mm for kPhysical
};

enum class JunctionMesher { kMiq, kTriangles };
// What stage 7 does with a junction MIQ cannot mesh validly (or one over junction_max_faces):
// recombine its triangles into quads (junctions/recombine.h), keeping the triangles where that
// fails too; keep its triangles; or fail the job.
enum class JunctionFallback { kFail, kTriangles, kQuads };

struct Params {
  std::vector<Seed> seeds;                 // empty: automatic seed (levelset/seeds.h)
  std::optional<double> level;             // arrival time t of the isosurface; nullopt = auto
  double cost_min = 1e-3;                  // lower clamp of the fast-marching cost, > 0
  bool close_notches = true;               // levelset: close blocked voxels walled in by bright
                                           // voxels (levelset/levelset.h; on since session 15)
  std::optional<double> target_edge_length;  // mm; nullopt = auto from the voxel spacing
  int smoothing_iterations = 3;            // conditioning smoothing passes, 0..100
  double prune_factor = 1.0;               // skeleton branches shorter than factor*radius are pruned
  double junction_radius_factor = 1.5;     // Algorithm 1 growth radius factor, 0.5..5
  double short_tube_factor = 1.0;          // tubes shorter than factor x target_edge_length join
                                           // their junctions, 0..10 (0: every tube kept)
  JunctionMesher junction_mesher = JunctionMesher::kMiq;
  JunctionFallback junction_fallback = JunctionFallback::kQuads;
  int64_t junction_max_faces = 10000;      // larger junction patches are not given to MIQ (the
                                           // rounding's cost grows steeply): a junction failure
  int64_t recombine_max_faces = 2000000;   // under junction_fallback=quads, larger patches keep
                                           // their triangles (the recombination's smoothing and
                                           // crossing checks grow with the patch)
  int64_t recombine_coarse_max_faces = 50000;  // larger patches are recombined on their own
                                               // triangles, without the coarse remeshing
  bool recombine_decimate = true;              // ... first on their triangles coarsened by
                                               // checked collapses (quads of about h, not h/2)
  double recombine_decimate_scale = 2.0;       // ... to this edge length × h, [1, 4]
  double recombine_coarse_scale = 3;           // × h: the coarse triangles' edge length of the
                                               // recombination (its quads are half that), [1, 4]
  double recombine_pair_deviation = 45;        // degrees: two coarse triangles pair into a
                                               // quad only if its corners are this near 90°
  double follow_distance = 0.5;                // × h: the assembly pulls a mesh vertex onto each
                                 // conditioned-surface vertex further than this, [0, 10]
  double anisotropy = 3.0;                 // tube anisotropy s, 1..10
  double tube_max_deviation = 1.0;         // × target edge length: a tube farther than this from
                                           // its triangles (or than every junction mesh from its
                                           // own, if closer; not below 0.25) is meshed again with
                                           // closer rings (s/2, then 1); 0 = never
  bool rotation_optimisation = true;       // tube ring rotation (paper §2.3)
  int threads = 0;                         // 0 = all hardware threads, else 1..256
  std::optional<double> window_low;        // explicit intensity window (raw units); both or neither
  std::optional<double> window_high;       // > window_low; unset: robust percentile window
  double percentile_low = 0.5;             // robust window percentiles when no explicit window
  double percentile_high = 99.5;
  int64_t max_voxels = int64_t{1} << 30;   // refuse volumes larger than this
};

// Sets one parameter from text, e.g. apply(p, "anisotropy", "3"). Throws InvalidInput naming the
// key and its valid range for unknown keys and out-of-range or malformed values.
void apply(Params& params, const std::string& key, const std::string& value);
// Checks relations between parameters (window given together and ordered, percentiles ordered).
// Throws InvalidInput. run() calls it.
void validate(const Params& params);
// Applies every member of a JSON object (numbers, strings or, for "seeds", an array of
// {"voxel":[i,j,k]} / {"mm":[x,y,z]} objects). Throws InvalidInput as apply().
void apply_json(Params& params, const nlohmann::json& object);
// Parses "i,j,k" (or "x,y,z") into a seed of the given kind. Throws InvalidInput.
Seed parse_seed(const std::string& text, Seed::Kind kind);
nlohmann::json to_json(const Params& params);
// Every key apply() accepts, with its default and range, for `--help` and docs.
std::vector<std::pair<std::string, std::string>> describe_params();

}  // namespace angiomesh::pipeline
