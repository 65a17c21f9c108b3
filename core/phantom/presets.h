#pragma once
// Private to core/phantom: the centre-line graphs of the presets and the physical box each volume
// covers. All lengths in mm; node ids are their indices.
#include "angiomesh/phantom/phantom.h"

#include <Eigen/Core>
#include <cstdint>

namespace angiomesh::phantom::detail {

struct PresetGeometry {
  Truth truth;
  Eigen::Vector3d box_min = Eigen::Vector3d::Zero();   // physical position of voxel (0,0,0)
  Eigen::Vector3d box_size = Eigen::Vector3d::Zero();  // extent from the first to the last voxel
  int root = 0;                                        // node index where the seed goes
};

// Default voxel size of every preset (mm, isotropic).
double default_spacing(Preset preset);

// The graph and box of `preset` for voxel size `spacing` (the kissing gap is a fraction of it);
// `seed` drives the random layout of paper-scale (the other presets are fixed designs).
PresetGeometry build_preset(Preset preset, double spacing, uint64_t seed);

// Counter-based generator: splitmix64's finaliser of `x` (a bijection on 64-bit words).
uint64_t mix64(uint64_t x);

// Sequential generator for layouts (splitmix64), identical on every platform.
class Random {
 public:
  explicit Random(uint64_t seed) : state_(seed) {}
  uint64_t next();
  double uniform();                      // [0, 1)
  double uniform(double lo, double hi);  // [lo, hi)
  double normal();                       // standard normal (Box-Muller)
  Eigen::Vector3d unit_vector();         // uniform on the sphere

 private:
  uint64_t state_;
};

}  // namespace angiomesh::phantom::detail
