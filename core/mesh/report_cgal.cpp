// The geometric parts of the mesh report, kept in this one file with CGAL's headers (they dominate
// compile time): self-intersections (candidate pairs from a uniform grid over the triangles' boxes,
// a floating-point filter with a proven error bound, then CGAL's exact predicates on Epick: the
// intersection *tests* are exact) and distances (closest points through mesh::TriangleTree,
// plain floating point). Measured on the paper-scale phantom's final mesh (237k faces, 270k-face reference), CPU
// seconds on a loaded 2-core machine: self-intersections 0.80 -> 0.42 (and now parallel),
// distances 3.1 -> 1.5; the same counts and distances as CGAL's box_self_intersection_d and AABB
// tree gave. The grid and the shared-vertex filter (tubes issue 6) took the self-intersection
// test of the 73k-face final mesh from 0.41 to 0.22 s and of AVM's 309k faces from 0.83 to 0.45 s
// (2 threads, loaded machine), the same pairs.
#include "angiomesh/mesh/geometry.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/mesh/report_internal.h"
#include "angiomesh/mesh/triangle_tree.h"
#include "angiomesh/util/error.h"

#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <spdlog/spdlog.h>
#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_invoke.h>
#include <tbb/parallel_reduce.h>
#include <tbb/parallel_sort.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <initializer_list>
#include <limits>
#include <map>
#include <numeric>
#include <optional>

namespace angiomesh::mesh {
namespace {

using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = K::Point_3;
using Triangle = K::Triangle_3;
using Segment = K::Segment_3;

struct IndexedTriangle {
  std::array<int32_t, 3> v;
  int32_t face;
};

Point to_point(const Eigen::Vector3d& p) {
  return {p.x(), p.y(), p.z()};
}

// Fan triangulation of every face, skipping marked faces and exactly collinear triangles.
std::vector<IndexedTriangle> fan_triangles(const PolygonSoup& soup, const std::vector<Point>& pts,
                                           const std::vector<char>* skip) {
  std::vector<IndexedTriangle> out;
  out.reserve(soup.faces.size());
  for (size_t f = 0; f < soup.faces.size(); ++f) {
    if (skip != nullptr && (*skip)[f]) continue;
    const auto& face = soup.faces[f];
    for (size_t k = 1; k + 1 < face.size(); ++k) {
      const IndexedTriangle t{{face[0], face[k], face[k + 1]}, static_cast<int32_t>(f)};
      if (CGAL::collinear(pts[t.v[0]], pts[t.v[1]], pts[t.v[2]])) continue;
      out.push_back(t);
    }
  }
  return out;
}

// Sign of orient3d(a, b, c, d) (the side of plane abc that d is on) when the floating-point
// evaluation is certain, by Shewchuk's static error bound for orient3d (Shewchuk 1997, errboundA);
// 0 when it is not (then the exact predicate decides).
int certain_orientation(const Point& a, const Point& b, const Point& c, const Point& d) {
  constexpr double kEpsilon = 0x1p-53;
  constexpr double kBound = (7.0 + 56.0 * kEpsilon) * kEpsilon;
  const double adx = a.x() - d.x(), bdx = b.x() - d.x(), cdx = c.x() - d.x();
  const double ady = a.y() - d.y(), bdy = b.y() - d.y(), cdy = c.y() - d.y();
  const double adz = a.z() - d.z(), bdz = b.z() - d.z(), cdz = c.z() - d.z();
  const double bc = bdx * cdy, cb = cdx * bdy, ca = cdx * ady, ac = adx * cdy, ab = adx * bdy,
               ba = bdx * ady;
  const double det = adz * (bc - cb) + bdz * (ca - ac) + cdz * (ab - ba);
  const double permanent = (std::abs(bc) + std::abs(cb)) * std::abs(adz) +
                           (std::abs(ca) + std::abs(ac)) * std::abs(bdz) +
                           (std::abs(ab) + std::abs(ba)) * std::abs(cdz);
  const double bound = kBound * permanent;
  return det > bound ? 1 : (-det > bound ? -1 : 0);
}

// Whether all of `points` are certainly strictly on one side of the plane through t.
bool certainly_one_side(const std::array<const Point*, 3>& t,
                        std::initializer_list<const Point*> points) {
  int side = 0;
  for (const Point* q : points) {
    const int o = certain_orientation(*t[0], *t[1], *t[2], *q);
    if (o == 0 || (side != 0 && o != side)) return false;
    side = o;
  }
  return true;
}

// Whether the line through p and q certainly passes outside triangle t: two of the orientations
// of p, q against t's edges are certainly of opposite signs (a segment meets the triangle only if
// its line passes through it, where all three orientations agree or vanish).
bool certainly_misses(const Point* p, const Point* q, const std::array<const Point*, 3>& t) {
  const int o0 = certain_orientation(*p, *q, *t[0], *t[1]);
  const int o1 = certain_orientation(*p, *q, *t[1], *t[2]);
  const int o2 = certain_orientation(*p, *q, *t[2], *t[0]);
  return o0 * o1 < 0 || o1 * o2 < 0 || o2 * o0 < 0;
}

// A floating-point filter in front of intersect(): true when the pair certainly does not overlap
// beyond what it shares (a strict separating plane, or the two triangles of an edge not coplanar);
// false when the exact predicates must decide. Most candidate pairs of a surface end here.
bool certainly_apart(const IndexedTriangle& a, const IndexedTriangle& b,
                     const std::vector<Point>& p) {
  const std::array<const Point*, 3> ta{&p[a.v[0]], &p[a.v[1]], &p[a.v[2]]};
  const std::array<const Point*, 3> tb{&p[b.v[0]], &p[b.v[1]], &p[b.v[2]]};
  std::array<const Point*, 3> only_a{}, only_b{};  // vertices not shared
  int na = 0, nb = 0;
  for (int i = 0; i < 3; ++i) {
    if (a.v[i] != b.v[0] && a.v[i] != b.v[1] && a.v[i] != b.v[2]) only_a[na++] = ta[i];
    if (b.v[i] != a.v[0] && b.v[i] != a.v[1] && b.v[i] != a.v[2]) only_b[nb++] = tb[i];
  }
  if (na == 3) {
    return certainly_one_side(tb, {only_a[0], only_a[1], only_a[2]}) ||
           certainly_one_side(ta, {only_b[0], only_b[1], only_b[2]});
  }
  if (na == 2) {
    // One shared vertex s: when the two other vertices of one triangle are strictly on one side
    // of the other's plane (which holds s), that triangle meets the plane only at s, so the two
    // meet only at s. Otherwise they meet beyond s only if an opposite edge crosses the other
    // triangle, which needs the edge's line to pass inside it.
    return certainly_one_side(tb, {only_a[0], only_a[1]}) ||
           certainly_one_side(ta, {only_b[0], only_b[1]}) ||
           (certainly_misses(only_a[0], only_a[1], tb) &&
            certainly_misses(only_b[0], only_b[1], ta));
  }
  if (na == 1) {
    // A shared edge: they overlap only when coplanar.
    return certain_orientation(*ta[0], *ta[1], *ta[2], *only_b[0]) != 0;
  }
  return false;
}

// Whether two non-degenerate triangles overlap beyond the vertices they share (by index).
bool intersect(const IndexedTriangle& a, const IndexedTriangle& b, const std::vector<Point>& p) {
  if (certainly_apart(a, b, p)) return false;
  int shared = 0;
  int ia = -1, ib = -1;  // positions of one shared vertex
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      if (a.v[i] == b.v[j]) {
        ++shared;
        ia = i;
        ib = j;
      }
    }
  }
  const auto tri = [&](const IndexedTriangle& t) {
    return Triangle(p[t.v[0]], p[t.v[1]], p[t.v[2]]);
  };
  if (shared == 0) return CGAL::do_intersect(tri(a), tri(b));
  if (shared == 3) return true;  // the same triangle twice
  if (shared == 1) {
    // They meet beyond the shared vertex iff an opposite edge meets the other triangle.
    const Segment ea(p[a.v[(ia + 1) % 3]], p[a.v[(ia + 2) % 3]]);
    const Segment eb(p[b.v[(ib + 1) % 3]], p[b.v[(ib + 2) % 3]]);
    return CGAL::do_intersect(ea, tri(b)) || CGAL::do_intersect(eb, tri(a));
  }
  // Two shared vertices (an edge): they overlap iff coplanar with the third vertices on the same
  // side of the shared edge.
  int32_t c = -1, d = -1;
  for (const int32_t v : a.v) {
    if (v != b.v[0] && v != b.v[1] && v != b.v[2]) c = v;
  }
  for (const int32_t v : b.v) {
    if (v != a.v[0] && v != a.v[1] && v != a.v[2]) d = v;
  }
  int32_t s0 = -1, s1 = -1;
  for (const int32_t v : a.v) {
    if (v == c) continue;
    (s0 < 0 ? s0 : s1) = v;
  }
  return CGAL::coplanar(p[s0], p[s1], p[c], p[d]) &&
         CGAL::coplanar_orientation(p[s0], p[s1], p[c], p[d]) == CGAL::POSITIVE;
}

// ---------------------------------------------------------------------------------------------

// Closed axis-aligned box of doubles; from exact input coordinates, so filtering by it loses no
// pair that the exact predicates would find (boxes that only touch are still tested).
struct Box {
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
  Eigen::Vector3d hi = Eigen::Vector3d::Constant(-std::numeric_limits<double>::infinity());
  void extend(const Eigen::Vector3d& p) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  void extend(const Box& b) {
    lo = lo.cwiseMin(b.lo);
    hi = hi.cwiseMax(b.hi);
  }
  bool overlaps(const Box& b) const {
    return (lo.array() <= b.hi.array()).all() && (b.lo.array() <= hi.array()).all();
  }
};

using Corners = std::array<Eigen::Vector3d, 3>;

// Squared distances to the triangles of a surface (mesh::TriangleTree, with hints).
using DistanceTree = TriangleTree;

struct Surface {
  const PolygonSoup* soup = nullptr;
  std::vector<char> referenced;
  std::vector<Corners> triangles;  // non-degenerate fan triangles
  double mean_edge = 0;
};

// Fan triangles of every face, leaving out exactly collinear ones (CGAL's exact predicate decides
// only where the floating-point cross product is too small to be sure).
Surface surface_of(const PolygonSoup& soup) {
  Surface s;
  s.soup = &soup;
  s.referenced.assign(soup.points.size(), 0);
  s.triangles.reserve(soup.faces.size());
  double length = 0;
  int64_t edges = 0;
  for (const auto& f : soup.faces) {
    for (size_t k = 0; k < f.size(); ++k) {
      s.referenced[f[k]] = 1;
      length += (soup.points[f[k]] - soup.points[f[(k + 1) % f.size()]]).norm();
      ++edges;
    }
    const Eigen::Vector3d& a = soup.points[f[0]];
    for (size_t k = 1; k + 1 < f.size(); ++k) {
      const Eigen::Vector3d& b = soup.points[f[k]];
      const Eigen::Vector3d& c = soup.points[f[k + 1]];
      const Eigen::Vector3d u = b - a, v = c - a;
      // The computed cross product is within ~1e-15·|u||v| of the exact one.
      const bool surely_not_collinear =
          u.cross(v).squaredNorm() > 1e-20 * u.squaredNorm() * v.squaredNorm();
      if (!surely_not_collinear && CGAL::collinear(to_point(a), to_point(b), to_point(c))) continue;
      s.triangles.push_back({a, b, c});
    }
  }
  s.mean_edge = edges > 0 ? length / static_cast<double>(edges) : 0;
  return s;
}

struct OneWay {
  double max = 0;
  double mean = 0;
  Eigen::Vector3d at = Eigen::Vector3d::Zero();  // the sample at the maximum
};

// Distances from samples of `from` to the triangles in `tree` (see report.h for the sampling).
// Fixed chunks of consecutive triangles, summed in order: the figures do not depend on the thread
// count. Within a chunk the previous sample's nearest triangle starts each search.
OneWay one_way(const Surface& from, const DistanceTree& tree, double spacing) {
  constexpr double kMaxSamples = 4e6;
  constexpr int kMaxSubdivision = 64;
  // k such that each of the k² sub-triangles is about as large as an equilateral triangle of
  // side 1.5·h and no sub-edge is longer than 1.5·h.
  auto subdivision = [&](const Corners& t, double h) {
    if (!(h > 0)) return 1;
    const double side = 1.5 * h;
    const double longest = std::sqrt(std::max(
        {(t[0] - t[1]).squaredNorm(), (t[1] - t[2]).squaredNorm(), (t[2] - t[0]).squaredNorm()}));
    const double area = 0.5 * (t[1] - t[0]).cross(t[2] - t[0]).norm();
    const double by_area = std::sqrt(area / (std::sqrt(3.0) / 4 * side * side));
    const double k = std::ceil(std::max(by_area, longest / side));
    return static_cast<int>(std::clamp(k, 1.0, double{kMaxSubdivision}));
  };
  double total = 0;
  for (const auto& t : from.triangles) total += std::pow(subdivision(t, spacing), 2);
  if (total > kMaxSamples) spacing *= std::sqrt(total / kMaxSamples);
  spdlog::debug("mesh distance: {} triangles, ~{:.0f} face samples, {} vertices",
                from.triangles.size(), std::min(total, kMaxSamples), from.soup->points.size());

  struct Acc {
    double max = 0, weighted = 0, weight = 0;
    Eigen::Vector3d at = Eigen::Vector3d::Zero();
    void take(double d, const Eigen::Vector3d& q) {
      if (d > max) max = d, at = q;
    }
  };
  constexpr size_t kChunk = 1024;
  const auto chunked = [](size_t n, auto&& body) {
    std::vector<Acc> partial((n + kChunk - 1) / kChunk);
    tbb::parallel_for(size_t{0}, partial.size(), [&](size_t c) {
      partial[c] = body(c * kChunk, std::min(n, (c + 1) * kChunk));
    });
    Acc all;
    for (const Acc& p : partial) {
      all.take(p.max, p.at);  // the first chunk's on ties: independent of the thread count
      all.weighted += p.weighted;
      all.weight += p.weight;
    }
    return all;
  };
  // Distance at q, the previous sample's nearest triangle as the hint.
  const auto measure = [&](const Eigen::Vector3d& q, int32_t& hint) {
    return std::sqrt(tree.squared_distance(q, hint));
  };
  const Acc faces = chunked(from.triangles.size(), [&](size_t begin, size_t end) {
    Acc acc;
    int32_t hint = -1;
    for (size_t i = begin; i != end; ++i) {
      const Corners& t = from.triangles[i];
      const int k = subdivision(t, spacing);
      const double w = 0.5 * (t[1] - t[0]).cross(t[2] - t[0]).norm() / (k * k);
      const Eigen::Vector3d u = (t[1] - t[0]) / k, v = (t[2] - t[0]) / k;
      for (int a = 0; a < k; ++a) {
        for (int b = 0; a + b < k; ++b) {
          for (int down = 0; down < 2; ++down) {
            if (down && a + b > k - 2) continue;
            const double s = down ? 2.0 / 3 : 1.0 / 3;
            const Eigen::Vector3d q = t[0] + u * (a + s) + v * (b + s);
            const double d = measure(q, hint);
            acc.take(d, q);
            acc.weighted += w * d;
            acc.weight += w;
          }
        }
      }
    }
    return acc;
  });
  const Acc vertices = chunked(from.soup->points.size(), [&](size_t begin, size_t end) {
    Acc acc;
    int32_t hint = -1;
    for (size_t i = begin; i != end; ++i) {
      if (from.referenced[i]) acc.take(measure(from.soup->points[i], hint), from.soup->points[i]);
    }
    return acc;
  });
  const Acc& far = vertices.max > faces.max ? vertices : faces;
  return {far.max, faces.weight > 0 ? faces.weighted / faces.weight : 0, far.at};
}

// Candidate pairs for the self-intersection test: a uniform grid over the triangles' boxes,
// cells kCellSize times the mean box extent (3 measured best of 1, 2, 3 on the phantom and AVM
// meshes), so a triangle lies in a few cells and a cell holds a few dozen. Each pair of
// overlapping boxes is visited once, in the cell that holds the low corner of their intersection
// (the per-axis maximum of the two low cells). Cheaper than the dual traversal of a box tree here:
// no tree to build, and the (cell, triangle) entries are one flat sorted array. Triangles
// spanning more than kMaxCells cells are kept out of the grid and tested against all.
class BoxGrid {
 public:
  explicit BoxGrid(const std::vector<Box>& boxes) : boxes_(boxes) {
    const size_t n = boxes.size();
    if (n < 2) return;
    Box all;
    double extent = 0;
    for (const Box& b : boxes) {
      all.extend(b);
      extent += (b.hi - b.lo).maxCoeff();
    }
    origin_ = all.lo;
    double h = kCellSize * extent / double(n);
    const Eigen::Vector3d span = all.hi - all.lo;
    if (!(h > 0)) h = std::max(span.maxCoeff(), 1.0);
    // At most 2^26 cells (keys are 32-bit).
    const auto cells_for = [&](double size) { return ((span / size).array().floor() + 1).prod(); };
    while (cells_for(h) > double(1 << 26)) h *= 2;
    inverse_ = 1 / h;
    for (int a = 0; a < 3; ++a) dims_[a] = int64_t(std::floor(span[a] * inverse_)) + 1;

    std::vector<uint32_t> count(n);
    tbb::parallel_for(size_t{0}, n, [&](size_t i) {
      const auto [lo, hi] = cells(boxes[i]);
      const int64_t c = (hi[0] - lo[0] + 1) * (hi[1] - lo[1] + 1) * (hi[2] - lo[2] + 1);
      count[i] = c > kMaxCells ? 0 : uint32_t(c);
    });
    std::vector<uint64_t> start(n + 1, 0);
    for (size_t i = 0; i < n; ++i) {
      start[i + 1] = start[i] + count[i];
      if (count[i] == 0) large_.push_back(int32_t(i));
    }
    entries_.resize(start[n]);
    tbb::parallel_for(size_t{0}, n, [&](size_t i) {
      if (count[i] == 0) return;
      const auto [lo, hi] = cells(boxes[i]);
      uint64_t e = start[i];
      for (int64_t x = lo[0]; x <= hi[0]; ++x)
        for (int64_t y = lo[1]; y <= hi[1]; ++y)
          for (int64_t z = lo[2]; z <= hi[2]; ++z) entries_[e++] = {key({x, y, z}), int32_t(i)};
    });
    tbb::parallel_sort(entries_.begin(), entries_.end(), [](const Entry& a, const Entry& b) {
      return a.key < b.key || (a.key == b.key && a.item < b.item);
    });
    for (size_t e = 0; e < entries_.size(); ++e) {
      if (e == 0 || entries_[e].key != entries_[e - 1].key) runs_.push_back(e);
    }
    runs_.push_back(entries_.size());
  }

  // Calls visit(i, j) once for every pair of distinct items whose boxes overlap (in parallel:
  // visit must be thread-safe).
  template <class Visit>
  void overlapping_pairs(const Visit& visit) const {
    const size_t n = boxes_.size();
    if (n < 2) return;
    tbb::parallel_for(tbb::blocked_range<size_t>(0, runs_.size() - 1, 64),
                      [&](const tbb::blocked_range<size_t>& range) {
      for (size_t r = range.begin(); r != range.end(); ++r) {
        const size_t begin = runs_[r], end = runs_[r + 1];
        const uint32_t cell = entries_[begin].key;
        for (size_t p = begin; p < end; ++p) {
          const int32_t i = entries_[p].item;
          const Box& a = boxes_[size_t(i)];
          for (size_t q = p + 1; q < end; ++q) {
            const int32_t j = entries_[q].item;
            const Box& b = boxes_[size_t(j)];
            if (!a.overlaps(b)) continue;
            // The cell of the intersection's low corner: visited there only.
            if (key(cell_of(a.lo.cwiseMax(b.lo))) == cell) visit(i, j);
          }
        }
      }
    });
    // Large triangles against all others (pairs of two large ones once).
    tbb::parallel_for(size_t{0}, large_.size(), [&](size_t k) {
      const int32_t i = large_[k];
      const Box& a = boxes_[size_t(i)];
      for (size_t j = 0; j < n; ++j) {
        if (int32_t(j) == i || !a.overlaps(boxes_[j])) continue;
        const bool also_large = std::binary_search(large_.begin(), large_.end(), int32_t(j));
        if (!also_large || int32_t(j) > i) visit(i, int32_t(j));
      }
    });
  }

 private:
  static constexpr double kCellSize = 3;
  static constexpr int64_t kMaxCells = 512;
  struct Entry {
    uint32_t key;
    int32_t item;
  };
  using Cell = std::array<int64_t, 3>;

  Cell cell_of(const Eigen::Vector3d& p) const {
    Cell c;
    for (int a = 0; a < 3; ++a)
      c[a] = std::clamp<int64_t>(int64_t((p[a] - origin_[a]) * inverse_), 0, dims_[a] - 1);
    return c;
  }
  std::pair<Cell, Cell> cells(const Box& b) const { return {cell_of(b.lo), cell_of(b.hi)}; }
  uint32_t key(const Cell& c) const { return uint32_t((c[0] * dims_[1] + c[1]) * dims_[2] + c[2]); }

  const std::vector<Box>& boxes_;
  Eigen::Vector3d origin_ = Eigen::Vector3d::Zero();
  double inverse_ = 1;
  std::array<int64_t, 3> dims_{1, 1, 1};
  std::vector<Entry> entries_;  // (cell, item), sorted
  std::vector<size_t> runs_;    // start of each cell's entries, then entries_.size()
  std::vector<int32_t> large_;  // items kept out of the grid, ascending
};

}  // namespace

namespace detail {

int64_t count_self_intersections(const PolygonSoup& soup, const std::vector<char>& skip) {
  return int64_t(self_intersecting_pairs(soup, skip).size());
}

std::vector<std::pair<int32_t, int32_t>> self_intersecting_pairs(const PolygonSoup& soup,
                                                                 const std::vector<char>& skip,
                                                                 const std::vector<char>* focus) {
  std::vector<Point> pts(soup.points.size());
  tbb::parallel_for(size_t{0}, pts.size(), [&](size_t i) { pts[i] = to_point(soup.points[i]); });
  const std::vector<IndexedTriangle> tris = fan_triangles(soup, pts, &skip);
  std::vector<Box> boxes(tris.size());
  tbb::parallel_for(size_t{0}, tris.size(), [&](size_t i) {
    for (const int32_t v : tris[i].v) boxes[i].extend(soup.points[size_t(v)]);
  });
  const BoxGrid grid(boxes);
  // Pairs are collected per thread and sorted before counting, so the answer does not depend on
  // the scheduling.
  tbb::enumerable_thread_specific<std::vector<std::pair<int32_t, int32_t>>> found;
  grid.overlapping_pairs([&](int32_t i, int32_t j) {
    const IndexedTriangle& a = tris[size_t(i)];
    const IndexedTriangle& b = tris[size_t(j)];
    if (focus && !(*focus)[size_t(a.face)] && !(*focus)[size_t(b.face)]) return;
    if (a.face != b.face && intersect(a, b, pts))
      found.local().emplace_back(std::minmax(a.face, b.face));
  });
  std::vector<std::pair<int32_t, int32_t>> pairs;
  for (const auto& local : found) pairs.insert(pairs.end(), local.begin(), local.end());
  std::sort(pairs.begin(), pairs.end());
  pairs.erase(std::unique(pairs.begin(), pairs.end()), pairs.end());
  return pairs;
}

bool crosses_any(const std::vector<Eigen::Vector3d>& points,
                 const std::vector<std::array<int32_t, 3>>& triangles,
                 const std::vector<char>& skip, size_t own) {
  // Called for every tested change of a mesh: the buffers are kept between calls.
  thread_local std::vector<Point> pts;
  thread_local std::vector<IndexedTriangle> tris;
  thread_local std::vector<Box> boxes;
  pts.clear();
  for (const auto& q : points) pts.push_back(to_point(q));
  tris.clear();
  boxes.clear();
  for (size_t f = 0; f < triangles.size(); ++f) {  // fan_triangles' rule for a triangle
    const auto& v = triangles[f];
    if (skip[f] || CGAL::collinear(pts[size_t(v[0])], pts[size_t(v[1])], pts[size_t(v[2])]))
      continue;
    tris.push_back({v, int32_t(f)});
    boxes.emplace_back();
    for (const int32_t c : v) boxes.back().extend(points[size_t(c)]);
  }
  // In triangle order, so the own ones come first.
  for (size_t i = 0; i < tris.size() && size_t(tris[i].face) < own; ++i)
    for (size_t j = 0; j < tris.size(); ++j) {
      if (j == i || (size_t(tris[j].face) < own && j < i)) continue;
      if (boxes[i].overlaps(boxes[j]) && intersect(tris[i], tris[j], pts)) return true;
    }
  return false;
}

int64_t count_self_intersections_all_pairs(const PolygonSoup& soup, const std::vector<char>& skip) {
  std::vector<Point> pts;
  pts.reserve(soup.points.size());
  for (const auto& q : soup.points) pts.push_back(to_point(q));
  const std::vector<IndexedTriangle> tris = fan_triangles(soup, pts, &skip);
  std::vector<std::pair<int32_t, int32_t>> pairs;
  for (size_t i = 0; i < tris.size(); ++i) {
    for (size_t j = i + 1; j < tris.size(); ++j) {
      if (tris[i].face != tris[j].face && intersect(tris[i], tris[j], pts))
        pairs.emplace_back(std::minmax(tris[i].face, tris[j].face));
    }
  }
  std::sort(pairs.begin(), pairs.end());
  return std::unique(pairs.begin(), pairs.end()) - pairs.begin();
}

}  // namespace detail

DistanceReport distance(const PolygonSoup& a, const PolygonSoup& reference) {
  Surface sa, sr;
  tbb::parallel_invoke([&] { sa = surface_of(a); }, [&] { sr = surface_of(reference); });
  if (sa.triangles.empty())
    throw InvalidInput("mesh", "distance: the mesh has no non-degenerate faces");
  if (sr.triangles.empty()) {
    throw InvalidInput("mesh", "distance: the reference has no non-degenerate faces");
  }
  std::optional<DistanceTree> tree_a, tree_r;
  tbb::parallel_invoke([&] { tree_a.emplace(sa.triangles); },
                       [&] { tree_r.emplace(sr.triangles); });
  const OneWay to_ref = one_way(sa, *tree_r, sr.mean_edge);
  const OneWay from_ref = one_way(sr, *tree_a, sa.mean_edge);
  DistanceReport d;
  d.hausdorff_to_ref = to_ref.max;
  d.hausdorff_from_ref = from_ref.max;
  d.farthest_to_ref = to_ref.at;
  d.farthest_from_ref = from_ref.at;
  d.hausdorff = std::max(to_ref.max, from_ref.max);
  d.mean_to_ref = to_ref.mean;
  d.mean_from_ref = from_ref.mean;
  return d;
}

}  // namespace angiomesh::mesh
