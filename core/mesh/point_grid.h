#pragma once
// Ids bucketed by position in a uniform grid, for "the points within r of c" (the segmentation's
// cut planes, the assembly's far points). The grid stores ids only; the caller keeps the
// positions and tests the distance, so ids may be added as points appear.
#include <Eigen/Core>

#include <cstdint>
#include <unordered_map>
#include <vector>

namespace angiomesh::mesh {

class PointGrid {
 public:
  explicit PointGrid(double cell) : cell_(cell) {}
  void add(int32_t id, const Eigen::Vector3d& p) { cells_[key(cell_of(p))].push_back(id); }
  // visit(id) for every id in the cells that meet the box around the ball of radius r at c: a
  // superset of the ids within r, in no particular order.
  template <class Visit>
  void candidates(const Eigen::Vector3d& c, double r, Visit&& visit) const {
    const Eigen::Array3i lo = cell_of(c - Eigen::Vector3d::Constant(r));
    const Eigen::Array3i hi = cell_of(c + Eigen::Vector3d::Constant(r));
    for (int z = lo.z(); z <= hi.z(); ++z)
      for (int y = lo.y(); y <= hi.y(); ++y)
        for (int x = lo.x(); x <= hi.x(); ++x) {
          const auto it = cells_.find(key({x, y, z}));
          if (it == cells_.end()) continue;
          for (const int32_t id : it->second) visit(id);
        }
  }

 private:
  Eigen::Array3i cell_of(const Eigen::Vector3d& p) const {
    return (p.array() / cell_).floor().cast<int>();
  }
  // 21 bits per axis: cells a million apart share a list, which the distance test sorts out.
  static uint64_t key(const Eigen::Array3i& c) {
    auto part = [](int x) { return uint64_t(uint32_t(x + (1 << 20)) & 0x1fffff); };
    return part(c.x()) | (part(c.y()) << 21) | (part(c.z()) << 42);
  }
  double cell_;
  std::unordered_map<uint64_t, std::vector<int32_t>> cells_;
};

}  // namespace angiomesh::mesh
