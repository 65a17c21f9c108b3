#pragma once
// The volume type of stage 1: a scalar image with its physical frame.
//
// Frame: ITK's LPS physical space as the file states it. A voxel index (i,j,k) maps to the physical
// point  p = origin + direction * diag(spacing) * (i,j,k)^T  in millimetres. Intensities are stored
// as float, i fastest: data[i + dims[0] * (j + dims[1] * k)].
#include <Eigen/Core>
#include <Eigen/LU>
#include <array>
#include <cstdint>
#include <vector>

namespace angiomesh {

struct Volume {
  std::array<int64_t, 3> dims{0, 0, 0};                    // voxels along i, j, k
  Eigen::Vector3d spacing = Eigen::Vector3d::Ones();        // mm per voxel along i, j, k (> 0)
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();         // physical position of voxel (0,0,0), mm
  Eigen::Matrix3d direction = Eigen::Matrix3d::Identity();  // columns: unit axis directions (LPS)
  std::vector<float> data;                                  // dims[0]*dims[1]*dims[2] intensities

  int64_t voxel_count() const { return dims[0] * dims[1] * dims[2]; }
  bool empty() const { return voxel_count() == 0; }
  int64_t index(int64_t i, int64_t j, int64_t k) const { return i + dims[0] * (j + dims[1] * k); }
  bool contains(int64_t i, int64_t j, int64_t k) const {
    return i >= 0 && j >= 0 && k >= 0 && i < dims[0] && j < dims[1] && k < dims[2];
  }
  float at(int64_t i, int64_t j, int64_t k) const { return data[index(i, j, k)]; }
  float& at(int64_t i, int64_t j, int64_t k) { return data[index(i, j, k)]; }

  // Continuous voxel coordinates (i,j,k) -> physical point (mm).
  Eigen::Vector3d to_physical(const Eigen::Vector3d& ijk) const {
    return origin + direction * spacing.cwiseProduct(ijk);
  }
  // Physical point (mm) -> continuous voxel coordinates.
  Eigen::Vector3d to_voxel(const Eigen::Vector3d& p) const {
    return (direction.inverse() * (p - origin)).cwiseQuotient(spacing);
  }
};

}  // namespace angiomesh
