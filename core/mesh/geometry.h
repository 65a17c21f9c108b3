#pragma once
// Small geometric primitives shared by the mesh report, conditioning and the junction mesher,
// and the Z order both use to lay out their work for the cache.
#include <Eigen/Core>
#include <tbb/parallel_for.h>
#include <tbb/parallel_sort.h>

#include <cstdint>
#include <limits>
#include <vector>

namespace angiomesh::mesh {

// Barycentric coordinates (of a, b, c) of the point of triangle abc closest to p (Ericson,
// Real-Time Collision Detection, §5.1.5): each Voronoi region of a corner or an edge is tested
// first, the face last.
inline Eigen::Vector3d closest_barycentric(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                           const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  const Eigen::Vector3d ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return {1, 0, 0};
  const Eigen::Vector3d bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return {0, 1, 0};
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) {
    const double v = d1 / (d1 - d3);
    return {1 - v, v, 0};
  }
  const Eigen::Vector3d cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return {0, 0, 1};
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) {
    const double w = d2 / (d2 - d6);
    return {1 - w, 0, w};
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && d4 - d3 >= 0 && d5 - d6 >= 0) {
    const double w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
    return {0, 1 - w, w};
  }
  const double denom = 1 / (va + vb + vc);
  return {1 - (vb + vc) * denom, vb * denom, vc * denom};
}

// The point of triangle abc closest to p.
inline Eigen::Vector3d closest_on_triangle(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                           const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  const Eigen::Vector3d w = closest_barycentric(p, a, b, c);
  return w[0] * a + w[1] * b + w[2] * c;
}

// The indices 0..n-1 of `point(i)` in Z order (Morton code of the position on a 1024³ grid over
// their bounding box, ties by index): queries of a tree in this order follow its layout, so they
// hit the cache far more often than in mesh order. A fixed order: thread-count independent.
template <class PointAt>
std::vector<uint32_t> z_order(size_t n, PointAt&& point) {
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
  for (size_t i = 0; i < n; ++i) {
    lo = lo.cwiseMin(point(i));
    hi = hi.cwiseMax(point(i));
  }
  const Eigen::Vector3d scale = 1023.0 * (hi - lo).cwiseMax(1e-12).cwiseInverse();
  auto spread = [](uint64_t x) {  // bit b of x to bit 3b
    x &= 0x3FF;
    x = (x | x << 16) & 0x30000FF;
    x = (x | x << 8) & 0x300F00F;
    x = (x | x << 4) & 0x30C30C3;
    x = (x | x << 2) & 0x9249249;
    return x;
  };
  std::vector<uint64_t> key(n);
  tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 8192), [&](const auto& range) {
    for (size_t i = range.begin(); i != range.end(); ++i) {
      const Eigen::Vector3d q =
          ((point(i) - lo).cwiseProduct(scale)).cwiseMax(0.0).cwiseMin(1023.0);
      key[i] = (spread(uint64_t(q.x())) | spread(uint64_t(q.y())) << 1 |
                spread(uint64_t(q.z())) << 2) << 32 | uint64_t(i);
    }
  });
  tbb::parallel_sort(key.begin(), key.end());
  std::vector<uint32_t> order(n);
  for (size_t i = 0; i < n; ++i) order[i] = uint32_t(key[i]);
  return order;
}

}  // namespace angiomesh::mesh
