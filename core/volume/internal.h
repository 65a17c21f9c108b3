#pragma once
// Private to core/volume: the parts of the shared checks that need the Volume types.
#include "angiomesh/volume/checks.h"
#include "angiomesh/volume/io.h"

namespace angiomesh::volume::detail {

// Applies the NonFinitePolicy to the intensities: rejects NaN/Inf (InvalidInput naming the count
// and the first voxel) or replaces them by the finite minimum. Throws InvalidInput when no voxel is
// finite. Returns the finite [min, max] afterwards.
std::pair<double, double> apply_non_finite_policy(std::vector<float>& data,
                                                  const std::array<int64_t, 3>& dims,
                                                  NonFinitePolicy policy, const std::string& what);

}  // namespace angiomesh::volume::detail
