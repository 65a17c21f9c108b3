// The CGAL parts of the mesh report, kept in this one file (CGAL's headers dominate compile time):
// self-intersections by box intersection + exact triangle predicates, and distances through an
// AABB tree. Kernel: Epick (exact predicates, inexact constructions) — intersection *tests* are
// exact; distances are floating point.
#include "angiomesh/mesh/report.h"
#include "angiomesh/mesh/report_internal.h"
#include "angiomesh/util/error.h"

#include <CGAL/AABB_traits.h>
#include <CGAL/AABB_tree.h>
#include <CGAL/AABB_triangle_primitive.h>
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/box_intersection_d.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_reduce.h>

#include <algorithm>
#include <cmath>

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

// Whether two non-degenerate triangles overlap beyond the vertices they share (by index).
bool intersect(const IndexedTriangle& a, const IndexedTriangle& b, const std::vector<Point>& p) {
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

struct Surface {
  std::vector<Point> points;
  std::vector<char> referenced;
  std::vector<Triangle> triangles;  // non-degenerate fan triangles
  double mean_edge = 0;
};

Surface surface_of(const PolygonSoup& soup) {
  Surface s;
  s.points.reserve(soup.points.size());
  for (const auto& q : soup.points) s.points.push_back(to_point(q));
  s.referenced.assign(soup.points.size(), 0);
  double length = 0;
  int64_t edges = 0;
  for (const auto& f : soup.faces) {
    for (size_t k = 0; k < f.size(); ++k) {
      s.referenced[f[k]] = 1;
      length += (soup.points[f[k]] - soup.points[f[(k + 1) % f.size()]]).norm();
      ++edges;
    }
  }
  for (const auto& t : fan_triangles(soup, s.points, nullptr)) {
    s.triangles.emplace_back(s.points[t.v[0]], s.points[t.v[1]], s.points[t.v[2]]);
  }
  s.mean_edge = edges > 0 ? length / static_cast<double>(edges) : 0;
  return s;
}

using Primitive = CGAL::AABB_triangle_primitive<K, std::vector<Triangle>::const_iterator>;
using Tree = CGAL::AABB_tree<CGAL::AABB_traits<K, Primitive>>;

struct OneWay {
  double max = 0;
  double mean = 0;
};

// Distances from samples of `from` to the triangles in `tree` (see report.h for the sampling).
OneWay one_way(const Surface& from, const Tree& tree, double spacing) {
  constexpr double kMaxSamples = 4e6;
  constexpr int kMaxSubdivision = 64;
  // k such that each of the k² sub-triangles is about as large as an equilateral triangle of
  // side 1.5·h and no sub-edge is longer than 1.5·h.
  auto subdivision = [&](const Triangle& t, double h) {
    if (!(h > 0)) return 1;
    const double side = 1.5 * h;
    const double longest =
        std::sqrt(std::max({CGAL::squared_distance(t[0], t[1]), CGAL::squared_distance(t[1], t[2]),
                            CGAL::squared_distance(t[2], t[0])}));
    const double by_area =
        std::sqrt(std::sqrt(t.squared_area()) / (std::sqrt(3.0) / 4 * side * side));
    const double k = std::ceil(std::max(by_area, longest / side));
    return static_cast<int>(std::clamp(k, 1.0, double{kMaxSubdivision}));
  };
  double total = 0;
  for (const auto& t : from.triangles) total += std::pow(subdivision(t, spacing), 2);
  if (total > kMaxSamples) spacing *= std::sqrt(total / kMaxSamples);

  using Range = tbb::blocked_range<size_t>;
  struct Acc {
    double max = 0, weighted = 0, weight = 0;
  };
  const auto join = [](Acc a, const Acc& b) {
    a.max = std::max(a.max, b.max);
    a.weighted += b.weighted;
    a.weight += b.weight;
    return a;
  };
  tree.squared_distance(from.triangles.front()[0]);  // builds the search structures once
  const Acc faces = tbb::parallel_reduce(
      Range(0, from.triangles.size(), 256), Acc{},
      [&](const Range& range, Acc acc) {
        for (size_t i = range.begin(); i != range.end(); ++i) {
          const Triangle& t = from.triangles[i];
          const int k = subdivision(t, spacing);
          const double w = std::sqrt(t.squared_area()) / (k * k);
          const K::Vector_3 u = (t[1] - t[0]) / k, v = (t[2] - t[0]) / k;
          for (int a = 0; a < k; ++a) {
            for (int b = 0; a + b < k; ++b) {
              for (int down = 0; down < 2; ++down) {
                if (down && a + b > k - 2) continue;
                const double s = down ? 2.0 / 3 : 1.0 / 3;
                const Point q = t[0] + u * (a + s) + v * (b + s);
                const double d = std::sqrt(tree.squared_distance(q));
                acc.max = std::max(acc.max, d);
                acc.weighted += w * d;
                acc.weight += w;
              }
            }
          }
        }
        return acc;
      },
      join);
  const Acc vertices = tbb::parallel_reduce(
      Range(0, from.points.size(), 1024), Acc{},
      [&](const Range& range, Acc acc) {
        for (size_t i = range.begin(); i != range.end(); ++i) {
          if (from.referenced[i])
            acc.max = std::max(acc.max, std::sqrt(tree.squared_distance(from.points[i])));
        }
        return acc;
      },
      join);
  return {std::max(faces.max, vertices.max), faces.weight > 0 ? faces.weighted / faces.weight : 0};
}

}  // namespace

namespace detail {

int64_t count_self_intersections(const PolygonSoup& soup, const std::vector<char>& skip) {
  std::vector<Point> pts;
  pts.reserve(soup.points.size());
  for (const auto& q : soup.points) pts.push_back(to_point(q));
  const std::vector<IndexedTriangle> tris = fan_triangles(soup, pts, &skip);
  using Box = CGAL::Box_intersection_d::Box_with_info_d<double, 3, size_t>;
  std::vector<Box> boxes;
  boxes.reserve(tris.size());
  for (size_t i = 0; i < tris.size(); ++i) {
    const auto& t = tris[i];
    boxes.emplace_back(pts[t.v[0]].bbox() + pts[t.v[1]].bbox() + pts[t.v[2]].bbox(), i);
  }
  std::vector<std::pair<int32_t, int32_t>> pairs;
  CGAL::box_self_intersection_d<CGAL::Sequential_tag>(
      boxes.begin(), boxes.end(), [&](const Box& x, const Box& y) {
        const IndexedTriangle& a = tris[x.info()];
        const IndexedTriangle& b = tris[y.info()];
        if (a.face == b.face) return;
        if (intersect(a, b, pts)) pairs.emplace_back(std::minmax(a.face, b.face));
      });
  std::sort(pairs.begin(), pairs.end());
  return std::unique(pairs.begin(), pairs.end()) - pairs.begin();
}

}  // namespace detail

DistanceReport distance(const PolygonSoup& a, const PolygonSoup& reference) {
  const Surface sa = surface_of(a);
  const Surface sr = surface_of(reference);
  if (sa.triangles.empty())
    throw InvalidInput("mesh", "distance: the mesh has no non-degenerate faces");
  if (sr.triangles.empty()) {
    throw InvalidInput("mesh", "distance: the reference has no non-degenerate faces");
  }
  const Tree tree_a(sa.triangles.begin(), sa.triangles.end());
  const Tree tree_r(sr.triangles.begin(), sr.triangles.end());
  const OneWay to_ref = one_way(sa, tree_r, sr.mean_edge);
  const OneWay from_ref = one_way(sr, tree_a, sa.mean_edge);
  DistanceReport d;
  d.hausdorff_to_ref = to_ref.max;
  d.hausdorff_from_ref = from_ref.max;
  d.hausdorff = std::max(to_ref.max, from_ref.max);
  d.mean_to_ref = to_ref.mean;
  d.mean_from_ref = from_ref.mean;
  return d;
}

}  // namespace angiomesh::mesh
