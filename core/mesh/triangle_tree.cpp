// mesh::TriangleTree (core/mesh/triangle_tree.h).
#include "angiomesh/mesh/triangle_tree.h"

#include "angiomesh/mesh/geometry.h"
#include "angiomesh/util/error.h"
#include "angiomesh/util/huge_pages.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_invoke.h>

#include <algorithm>
#include <cstdint>
#include <limits>
#include <string>
#include <utility>

namespace angiomesh::mesh {
namespace {

// Slab test of the segment o + t·d, t in [0, t_max]; t_near: where it enters the box.
template <class Node>
bool ray_box(const Node& n, const Eigen::Vector3d& o, const Eigen::Vector3d& inv, double t_max,
             double& t_near) {
  double t0 = 0, t1 = t_max;
  for (int k = 0; k < 3; ++k) {
    double a = (n.lo[k] - o[k]) * inv[k], b = (n.hi[k] - o[k]) * inv[k];
    if (a > b) std::swap(a, b);
    if (a > t0) t0 = a;  // NaN (o on a slab of a flat axis) compares false: kept
    if (b < t1) t1 = b;
    if (t0 > t1) return false;
  }
  t_near = t0;
  return true;
}

// Nodes of the subtree over n items: a leaf holds up to 4, an inner node splits at n / 2.
int32_t subtree_nodes(int32_t n) {
  return n <= 4 ? 1 : 1 + subtree_nodes(n / 2) + subtree_nodes(n - n / 2);
}

// v.resize(n) for an empty v, in transparent huge pages (util/huge_pages.h): the tree's arrays
// are written once right after allocation; a 1.2M-triangle tree touches ~250 MB, 0.6 s of page
// faults, more than its build.
template <class T>
void resize_in_huge_pages(std::vector<T>& v, size_t n) {
  reserve_in_huge_pages(v, n);
  v.resize(n);
}

template <class Node>
double box_distance(const Node& n, const Eigen::Vector3d& q) {
  return (n.lo - q).cwiseMax(q - n.hi).cwiseMax(0.0).squaredNorm();
}

// Squared distance from q to the bounding box of triangle t: a lower bound of its distance.
double triangle_box_distance(const std::array<Eigen::Vector3d, 3>& t, const Eigen::Vector3d& q) {
  const Eigen::Vector3d lo = t[0].cwiseMin(t[1]).cwiseMin(t[2]);
  const Eigen::Vector3d hi = t[0].cwiseMax(t[1]).cwiseMax(t[2]);
  return (lo - q).cwiseMax(q - hi).cwiseMax(0.0).squaredNorm();
}

}  // namespace

TriangleTree::TriangleTree(const PolygonSoup& soup) {
  const size_t n = soup.faces.size();
  for (size_t i = 0; i < n; ++i)
    if (soup.faces[i].size() != 3)
      throw InvalidInput("mesh", "triangle tree: face " + std::to_string(i) + " has " +
                                     std::to_string(soup.faces[i].size()) + " corners");
  std::vector<Triangle> input;
  std::vector<std::array<int32_t, 3>> corners;
  resize_in_huge_pages(input, n);
  resize_in_huge_pages(corners, n);
  tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 8192), [&](const auto& range) {
    for (size_t i = range.begin(); i != range.end(); ++i)
      for (size_t c = 0; c < 3; ++c) {
        input[i][c] = soup.points[size_t(soup.faces[i][c])];
        corners[i][c] = soup.faces[i][c];
      }
  });
  build_all(input, corners);
}

TriangleTree::TriangleTree(const std::vector<Triangle>& triangles) {
  build_all(triangles, std::vector<std::array<int32_t, 3>>(triangles.size(), {-1, -1, -1}));
}

void TriangleTree::build_all(const std::vector<Triangle>& input,
                             const std::vector<std::array<int32_t, 3>>& corners) {
  const size_t n = input.size();
  resize_in_huge_pages(items_, n);
  tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 8192), [&](const auto& range) {
    for (size_t i = range.begin(); i != range.end(); ++i) {
      const Eigen::Vector3d c = (input[i][0] + input[i][1] + input[i][2]) / 3;
      items_[i] = {{float(c.x()), float(c.y()), float(c.z())}, int32_t(i)};
    }
  });
  resize_in_huge_pages(nodes_, n > 0 ? size_t(subtree_nodes(int32_t(n))) : 0);
  resize_in_huge_pages(triangles_, n);
  resize_in_huge_pages(normals_, n);
  resize_in_huge_pages(corners_, n);
  if (n > 0) build(input, corners, 0, int32_t(n), 0);
  items_ = {};
}

template <class Leaf>
void TriangleTree::descend(const Eigen::Vector3d& q, const double& best, Leaf&& leaf) const {
  if (nodes_.empty()) return;
  std::array<std::pair<int32_t, double>, 96> stack;
  int top = 0;
  stack[top++] = {0, box_distance(nodes_[0], q)};
  while (top > 0) {
    const auto [index, d] = stack[--top];
    if (d >= best) continue;
    const Node& node = nodes_[size_t(index)];
    if (node.count > 0) {
      // A triangle whose own box lies beyond `best` cannot lower it: skipped before the exact
      // closest point (most of a leaf's, once a good bound is known). The margin keeps every
      // triangle whose computed distance could round below `best`, so the outcome is the same.
      for (int32_t i = node.first; i < node.first + node.count; ++i)
        if (!(triangle_box_distance(triangles_[size_t(i)], q) > best * (1 + 1e-9))) leaf(i);
      continue;
    }
    const int32_t l = index + 1, r = node.first;  // left child follows its parent
    const double dl = box_distance(nodes_[size_t(l)], q), dr = box_distance(nodes_[size_t(r)], q);
    if (dl < dr) {
      if (dr < best) stack[top++] = {r, dr};
      if (dl < best) stack[top++] = {l, dl};
    } else {
      if (dl < best) stack[top++] = {l, dl};
      if (dr < best) stack[top++] = {r, dr};
    }
  }
}

double TriangleTree::squared_distance(const Eigen::Vector3d& q, int32_t& hint) const {
  const auto squared = [&](int32_t i) {
    const auto& t = triangles_[size_t(i)];
    return (closest_on_triangle(q, t[0], t[1], t[2]) - q).squaredNorm();
  };
  double best = std::numeric_limits<double>::infinity();
  if (hint >= 0 && size_t(hint) < triangles_.size()) best = squared(hint);
  descend(q, best, [&](int32_t i) {
    const double d2 = squared(i);
    if (d2 < best) {
      best = d2;
      hint = i;
    }
  });
  return best;
}

Eigen::Vector3d TriangleTree::closest_point(const Eigen::Vector3d& q,
                                            const Eigen::Vector3d* facing) const {
  int32_t hint = -1;
  return closest_point(q, facing, hint);
}

Eigen::Vector3d TriangleTree::closest_point(const Eigen::Vector3d& q, const Eigen::Vector3d* facing,
                                            int32_t& hint) const {
  double best = std::numeric_limits<double>::infinity();
  Eigen::Vector3d closest = q;
  const auto visit = [&](int32_t i) {
    if (facing && normals_[size_t(i)].dot(*facing) <= 0) return;
    const auto& t = triangles_[size_t(i)];
    const Eigen::Vector3d x = closest_on_triangle(q, t[0], t[1], t[2]);
    const double d2 = (x - q).squaredNorm();
    if (d2 < best) {
      best = d2;
      closest = x;
      hint = i;
    }
  };
  if (hint >= 0 && size_t(hint) < triangles_.size()) visit(hint);
  descend(q, best, visit);
  return closest;
}

double TriangleTree::first_hit(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t_max,
                               int32_t skip) const {
  double best = t_max;
  if (nodes_.empty()) return best;
  const Eigen::Vector3d inv = d.cwiseInverse();
  std::array<std::pair<int32_t, double>, 96> stack;
  int top = 0;
  double t0 = 0;
  if (!ray_box(nodes_[0], o, inv, best, t0)) return best;
  stack[top++] = {0, t0};
  while (top > 0) {
    const auto [index, t_near] = stack[--top];
    if (t_near >= best) continue;
    const Node& node = nodes_[size_t(index)];
    if (node.count > 0) {
      for (int32_t i = node.first; i < node.first + node.count; ++i) {
        const auto& c = corners_[size_t(i)];
        if (c[0] == skip || c[1] == skip || c[2] == skip) continue;
        const auto& t = triangles_[size_t(i)];
        const Eigen::Vector3d e1 = t[1] - t[0], e2 = t[2] - t[0], p = d.cross(e2);
        const double det = e1.dot(p);
        if (std::abs(det) < 1e-20) continue;
        const double f = 1 / det;
        const Eigen::Vector3d s = o - t[0];
        const double u = f * s.dot(p);
        if (u < 0 || u > 1) continue;
        const Eigen::Vector3d qv = s.cross(e1);
        const double v = f * d.dot(qv);
        if (v < 0 || u + v > 1) continue;
        const double hit = f * e2.dot(qv);
        if (hit > 0 && hit < best) best = hit;
      }
      continue;
    }
    const int32_t l = index + 1, r = node.first;
    double tl = 0, tr = 0;
    const bool hl = ray_box(nodes_[size_t(l)], o, inv, best, tl);
    const bool hr = ray_box(nodes_[size_t(r)], o, inv, best, tr);
    if (hl && hr && tl < tr) {
      stack[top++] = {r, tr};
      stack[top++] = {l, tl};
    } else {
      if (hl) stack[top++] = {l, tl};
      if (hr) stack[top++] = {r, tr};
    }
  }
  return best;
}

// Splits items [begin, end) at the median centroid along the longest axis of their centroids; a
// leaf copies its triangles into triangles_ in tree order. Node `index` is the subtree's root, its
// left child the next node and its right child after the left subtree, so the node layout is
// known before the subtrees are built, and large subtrees are built concurrently (the same tree
// for any thread count). Boxes are merged bottom-up.
void TriangleTree::build(const std::vector<Triangle>& input,
                         const std::vector<std::array<int32_t, 3>>& corners, int32_t begin,
                         int32_t end, int32_t index) {
  Node& node = nodes_[size_t(index)];
  if (end - begin <= 4) {
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
    Eigen::Vector3d hi = -lo;
    for (int32_t i = begin; i < end; ++i) {
      const auto id = size_t(items_[size_t(i)].id);
      auto& t = triangles_[size_t(i)];
      t = input[id];
      corners_[size_t(i)] = corners[id];
      for (const Eigen::Vector3d& p : t) {
        lo = lo.cwiseMin(p);
        hi = hi.cwiseMax(p);
      }
      normals_[size_t(i)] = (t[1] - t[0]).cross(t[2] - t[0]);
    }
    node = {lo, hi, begin, end - begin};
    return;
  }
  float lo[3] = {items_[size_t(begin)].c[0], items_[size_t(begin)].c[1], items_[size_t(begin)].c[2]};
  float hi[3] = {lo[0], lo[1], lo[2]};
  for (int32_t i = begin; i < end; ++i)
    for (int k = 0; k < 3; ++k) {
      lo[k] = std::min(lo[k], items_[size_t(i)].c[k]);
      hi[k] = std::max(hi[k], items_[size_t(i)].c[k]);
    }
  const int axis = hi[0] - lo[0] >= std::max(hi[1] - lo[1], hi[2] - lo[2]) ? 0
                   : hi[1] - lo[1] >= hi[2] - lo[2]                         ? 1
                                                                            : 2;
  const int32_t mid = begin + (end - begin) / 2;
  std::nth_element(items_.begin() + begin, items_.begin() + mid, items_.begin() + end,
                   [axis](const Item& x, const Item& y) {
                     return x.c[axis] < y.c[axis] || (x.c[axis] == y.c[axis] && x.id < y.id);
                   });
  const int32_t left = index + 1, right = left + subtree_nodes(mid - begin);
  if (end - begin > 16384) {
    tbb::parallel_invoke([&] { build(input, corners, begin, mid, left); },
                         [&] { build(input, corners, mid, end, right); });
  } else {
    build(input, corners, begin, mid, left);
    build(input, corners, mid, end, right);
  }
  const Node& l = nodes_[size_t(left)];
  const Node& r = nodes_[size_t(right)];
  node = {l.lo.cwiseMin(r.lo), l.hi.cwiseMax(r.hi), right, 0};
}

}  // namespace angiomesh::mesh
