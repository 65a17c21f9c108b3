#pragma once
// The baseline of the level-set benchmark: ITK's topology-checked fast marching
// (itk::FastMarchingImageFilterBase, TopologyCheck Strict) on the same volume, from the same
// seeds, to the same stopping arrival time (or to the same number of conquered voxels). Plain
// arrays only: ITK 5.2 bundles Eigen 3.3, which cannot share a translation unit with the system
// Eigen that angiomesh's headers use.
#include <array>
#include <cstdint>
#include <vector>

namespace angiomesh::bench {

struct ItkFastMarchingResult {
  double seconds = 0;      // wall time of the filter's Update()
  double cpu_seconds = 0;  // process CPU time of the same
  int64_t reached = 0;     // voxels with arrival time <= stopping value
  int64_t alive = 0;       // voxels the march conquered (ITK's Alive label)
};

// Speed F(y) = 1 / max((1 − f(y))², cost_min): the isotropic part of the paper's cost (ITK's
// eikonal solver has no direction-dependent term), so both marches integrate the same cost per mm.
// `normalized` holds dims[0]*dims[1]*dims[2] intensities in [0,1], i fastest. The march stops at
// arrival time `stopping_value`, or, with `target_alive` > 0, once that many voxels are alive.
ItkFastMarchingResult itk_fast_marching(const std::array<int64_t, 3>& dims,
                                        const std::array<double, 3>& spacing,
                                        const std::vector<float>& normalized,
                                        const std::vector<std::array<int, 3>>& seeds,
                                        double stopping_value, double cost_min,
                                        int64_t target_alive = 0);

}  // namespace angiomesh::bench
