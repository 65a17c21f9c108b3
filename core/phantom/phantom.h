#pragma once
// Procedural vessel-tree phantoms with analytic ground truth (DESIGN §4).
//
// A phantom is a centre-line graph with radii. Its true surface is the zero set of a smooth implicit
// function phi (negative inside, mm), the smooth union of tapered capsules around the edges. The
// volume samples an intensity profile of phi with partial-volume blur, plus optional noise, bias
// and bright non-vessel blobs. Everything is reproducible from the seed.
#include "angiomesh/volume/volume.h"

#include <nlohmann/json_fwd.hpp>
#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace angiomesh::phantom {

// The presets (default spacing 0.5 mm, isotropic; dims at that spacing; the small presets are fixed
// designs, the seed only drives noise, blobs and the paper-scale layout):
//   tree         92x66x99    bifurcations and one trifurcation (degree-4 node), radii 3 -> 1 mm
//   loop         97x30x104   a ring fed from below (circle of Willis): one cycle, genus 1
//   kissing      81x34x94    two branches of one tree cross with a surface gap of 0.4 voxel
//                            (0.2 mm): true genus 0, but thresholding fuses them into a handle
//   tortuous     73x47x91    a helix and a sine wave off one junction, genus 0
//   stenosis     61x33x132   carotid-like bifurcation, the internal branch narrows to 30 %
//   paper-scale  288x384x185 random recursive tree with 200 bifurcations, radii 0.5-4 mm
// Node radii are those of the spheres whose convex hulls (round cones) make the edges' vessels.
enum class Preset { kTree, kLoop, kKissing, kTortuous, kStenosis, kPaperScale };

struct Node {
  int id = 0;
  Eigen::Vector3d position = Eigen::Vector3d::Zero();  // mm, volume frame
  double radius = 1;                                   // mm
};
struct Edge {
  int a = 0, b = 0;  // node ids
};

struct Truth {
  std::vector<Node> nodes;
  std::vector<Edge> edges;
  // Signed implicit function of the true surface at p (mm): < 0 inside, 0 on the surface.
  double phi(const Eigen::Vector3d& p) const;
};

namespace detail {
class Field;
}
// Truth::phi for many points: builds the branch structure once (Truth::phi rebuilds it on every
// call, O(V + E)). Each evaluation is O(E). Copies share the immutable field; thread-safe.
// Throws InvalidInput when an edge names a node id that does not exist.
class Phi {
 public:
  explicit Phi(const Truth& truth);
  double operator()(const Eigen::Vector3d& p) const;

 private:
  std::shared_ptr<const detail::Field> field_;
};

struct Options {
  Preset preset = Preset::kTree;
  uint64_t seed = 1;            // random seed; same seed, same phantom
  double noise_sigma = 0;       // Gaussian noise std-dev, in units of the vessel contrast (0..1)
  double bias = 0;              // linear intensity bias across the volume, fraction of contrast
  int blobs = 0;                // bright spherical non-vessel blobs away from the vessels
  double spacing = 0;           // mm; 0 = the preset's default
};

struct Phantom {
  Volume volume;  // intensities: background ~0.1, vessel ~0.9 before noise
  Truth truth;
  std::vector<Eigen::Vector3i> suggested_seeds;  // voxel indices well inside the main tree
};

Phantom generate(const Options& options = {});
Preset parse_preset(const std::string& name);  // throws InvalidInput listing the presets
std::string to_string(Preset preset);
std::vector<std::string> preset_names();
// {"nodes":[{"id","position":[x,y,z],"radius"}], "edges":[[a,b],…]}, positions/radii in mm.
nlohmann::json to_json(const Truth& truth);
Truth truth_from_json(const nlohmann::json& json);

}  // namespace angiomesh::phantom
