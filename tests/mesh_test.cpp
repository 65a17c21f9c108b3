// Mesh files, conversions and the mesh report, on meshes built in code (and, in the Data* suites,
// on the real surfaces in ../shared/data).
#include "angiomesh/mesh/closed_mesh.h"
#include "angiomesh/mesh/geometry.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/mesh/report_internal.h"
#include "angiomesh/mesh/triangle_tree.h"
#include "angiomesh/util/error.h"
#include "support/test_support.h"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <numbers>
#include <random>

namespace angiomesh::mesh {
namespace {

using angiomesh::testing::TempDir;

// ---------------------------------------------------------------------------------------------
// Meshes built in code.

PolygonSoup icosphere(int subdivisions, double radius = 1.0,
                      const Eigen::Vector3d& center = Eigen::Vector3d::Zero()) {
  const double t = (1 + std::sqrt(5.0)) / 2;
  PolygonSoup s;
  s.points = {{-1, t, 0},  {1, t, 0},  {-1, -t, 0}, {1, -t, 0}, {0, -1, t},  {0, 1, t},
              {0, -1, -t}, {0, 1, -t}, {t, 0, -1},  {t, 0, 1},  {-t, 0, -1}, {-t, 0, 1}};
  s.faces = {{0, 11, 5},  {0, 5, 1},  {0, 1, 7},  {0, 7, 10}, {0, 10, 11}, {1, 5, 9}, {5, 11, 4},
             {11, 10, 2}, {10, 7, 6}, {7, 1, 8},  {3, 9, 4},  {3, 4, 2},   {3, 2, 6}, {3, 6, 8},
             {3, 8, 9},   {4, 9, 5},  {2, 4, 11}, {6, 2, 10}, {8, 6, 7},   {9, 8, 1}};
  for (auto& p : s.points) p.normalize();
  for (int level = 0; level < subdivisions; ++level) {
    std::map<std::pair<int, int>, int> midpoint;
    auto mid = [&](int a, int b) {
      const auto key = std::minmax(a, b);
      const auto it = midpoint.find(key);
      if (it != midpoint.end()) return it->second;
      s.points.push_back((s.points[a] + s.points[b]).normalized());
      return midpoint[key] = static_cast<int>(s.points.size()) - 1;
    };
    std::vector<std::vector<int32_t>> faces;
    for (const auto& f : s.faces) {
      const int a = mid(f[0], f[1]), b = mid(f[1], f[2]), c = mid(f[2], f[0]);
      faces.push_back({f[0], a, c});
      faces.push_back({f[1], b, a});
      faces.push_back({f[2], c, b});
      faces.push_back({a, b, c});
    }
    s.faces = std::move(faces);
  }
  for (auto& p : s.points) p = center + radius * p;
  return s;
}

// Quads between latitude rings, triangle fans at the poles (outward orientation).
PolygonSoup uv_sphere(int rings, int segments, double radius = 1.0) {
  PolygonSoup s;
  s.points.emplace_back(0, 0, radius);
  for (int i = 1; i < rings; ++i) {
    const double theta = std::numbers::pi * i / rings;
    for (int j = 0; j < segments; ++j) {
      const double phi = 2 * std::numbers::pi * j / segments;
      s.points.emplace_back(radius * std::sin(theta) * std::cos(phi),
                            radius * std::sin(theta) * std::sin(phi), radius * std::cos(theta));
    }
  }
  s.points.emplace_back(0, 0, -radius);
  const int south = static_cast<int>(s.points.size()) - 1;
  auto ring = [&](int i, int j) { return 1 + (i - 1) * segments + (j % segments); };
  for (int j = 0; j < segments; ++j) s.faces.push_back({0, ring(1, j), ring(1, j + 1)});
  for (int i = 1; i + 1 < rings; ++i) {
    for (int j = 0; j < segments; ++j) {
      s.faces.push_back({ring(i, j), ring(i + 1, j), ring(i + 1, j + 1), ring(i, j + 1)});
    }
  }
  for (int j = 0; j < segments; ++j) {
    s.faces.push_back({south, ring(rings - 1, j + 1), ring(rings - 1, j)});
  }
  return s;
}

PolygonSoup torus(int n, int m, double big = 2.0, double small = 0.5) {
  PolygonSoup s;
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < m; ++j) {
      const double u = 2 * std::numbers::pi * i / n, v = 2 * std::numbers::pi * j / m;
      s.points.emplace_back((big + small * std::cos(v)) * std::cos(u),
                            (big + small * std::cos(v)) * std::sin(u), small * std::sin(v));
    }
  }
  auto at = [&](int i, int j) { return (i % n) * m + (j % m); };
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < m; ++j)
      s.faces.push_back({at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)});
  }
  return s;
}

PolygonSoup open_cylinder(int segments, int rows) {
  PolygonSoup s;
  for (int i = 0; i <= rows; ++i) {
    for (int j = 0; j < segments; ++j) {
      const double phi = 2 * std::numbers::pi * j / segments;
      s.points.emplace_back(std::cos(phi), std::sin(phi), 0.5 * i);
    }
  }
  auto at = [&](int i, int j) { return i * segments + (j % segments); };
  for (int i = 0; i < rows; ++i) {
    for (int j = 0; j < segments; ++j)
      s.faces.push_back({at(i, j), at(i, j + 1), at(i + 1, j + 1), at(i + 1, j)});
  }
  return s;
}

// nx × ny unit quads in the z = 0 plane; x is sheared by shear·y.
PolygonSoup quad_grid(int nx, int ny, double shear = 0) {
  PolygonSoup s;
  for (int j = 0; j <= ny; ++j) {
    for (int i = 0; i <= nx; ++i) s.points.emplace_back(i + shear * j, j, 0);
  }
  auto at = [&](int i, int j) { return j * (nx + 1) + i; };
  for (int j = 0; j < ny; ++j) {
    for (int i = 0; i < nx; ++i)
      s.faces.push_back({at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)});
  }
  return s;
}

// Two triangles that meet only at vertex 0.
PolygonSoup bow_tie() {
  PolygonSoup s;
  s.points = {{0, 0, 0}, {1, 1, 0}, {1, -1, 0}, {-1, 1, 0}, {-1, -1, 0}};
  s.faces = {{0, 2, 1}, {0, 3, 4}};
  return s;
}

// Three triangles on the edge 0-1.
PolygonSoup fin() {
  PolygonSoup s;
  s.points = {{0, 0, 0}, {0, 0, 1}, {1, 0, 0}, {-1, 0, 0}, {0, 1, 0}};
  s.faces = {{0, 1, 2}, {1, 0, 3}, {0, 1, 4}};
  return s;
}

std::string slurp(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void spit(const std::filesystem::path& p, const std::string& bytes) {
  std::ofstream(p, std::ios::binary) << bytes;
}

template <typename T>
void put(std::string& out, T v, bool big_endian = false) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  if (big_endian) std::reverse(b, b + sizeof(T));
  out.append(b, sizeof(T));
}

PolygonSoup labelled_mixed_mesh() {
  PolygonSoup s = uv_sphere(6, 8, 2.5);
  for (size_t f = 0; f < s.faces.size(); ++f) {
    s.face_ints["segment"].push_back(static_cast<int32_t>(f % 7) - 2);
    s.face_ints["kind"].push_back(s.faces[f].size() == 4 ? 1 : 0);
  }
  s.points[3] += Eigen::Vector3d(1e-9, 1.0 / 3, -0.1);  // a coordinate without a short decimal
  return s;
}

// ---------------------------------------------------------------------------------------------
// Topology.

TEST(MeshReport, IcosphereIsClosedGenusZero) {
  const Report r = report(icosphere(2));
  EXPECT_EQ(r.faces, 320);
  EXPECT_EQ(r.vertices, 162);
  EXPECT_EQ(r.edges, 480);
  EXPECT_EQ(r.euler_characteristic, 2);
  ASSERT_TRUE(r.genus.has_value());
  EXPECT_EQ(*r.genus, 0);
  EXPECT_TRUE(r.closed);
  EXPECT_TRUE(r.manifold);
  EXPECT_TRUE(r.oriented);
  EXPECT_EQ(r.components, 1);
  EXPECT_EQ(r.boundary_loops, 0);
  EXPECT_EQ(r.self_intersections, 0);
  EXPECT_TRUE(r.self_intersections_checked);
  EXPECT_EQ(r.degenerate_faces, 0);
  EXPECT_EQ(r.valence.at(5), 12) << "the 12 icosahedron corners keep valence 5";
  EXPECT_EQ(r.valence.at(6), 150);
  EXPECT_EQ(r.quad_ratio, 0);
  EXPECT_GE(r.aspect_ratio_mean, 1.0);
  EXPECT_LT(r.aspect_ratio_max, 1.3) << "icosphere triangles are nearly equilateral";
}

TEST(MeshReport, UvSphereWithQuadsIsGenusZero) {
  const Report r = report(uv_sphere(8, 12));
  EXPECT_EQ(r.euler_characteristic, 2);
  EXPECT_EQ(r.genus.value_or(-1), 0);
  EXPECT_TRUE(r.closed);
  EXPECT_EQ(r.faces_by_size.at(3), 24);
  EXPECT_EQ(r.faces_by_size.at(4), 72);
  EXPECT_NEAR(r.quad_ratio, 72.0 / 96, 1e-12);
  EXPECT_EQ(r.inverted_faces, 0);
  EXPECT_EQ(r.self_intersections, 0);
}

// Shortest-edge-first collapses (the skeleton's coarse copy) stop at the count asked for and keep
// a closed genus-0 surface without degenerate faces, its orientation and roughly its shape; the
// same input gives the same output.
TEST(ClosedMesh, CollapsesToAVertexCountKeepingASphere) {
  const PolygonSoup sphere = icosphere(4);
  ClosedMeshDefects defects;
  ClosedMesh m = build_closed_mesh(sphere, defects);
  ASSERT_TRUE(defects.sphere());
  const int64_t collapses = collapse_to_vertex_count(m, 600);
  EXPECT_EQ(m.live_vertices, 600);
  EXPECT_EQ(collapses, int64_t(sphere.points.size()) - 600);
  const PolygonSoup coarse = to_soup(m);
  const Report r = report(coarse);
  EXPECT_EQ(r.vertices, 600);
  EXPECT_TRUE(r.closed && r.manifold && r.oriented);
  ASSERT_TRUE(r.genus.has_value());
  EXPECT_EQ(*r.genus, 0);
  EXPECT_EQ(r.degenerate_faces, 0);
  EXPECT_EQ(r.self_intersections, 0);
  // Outward: the faces' normals point away from the centre; the points stay near the sphere.
  for (const auto& f : coarse.faces) {
    const auto& a = coarse.points[size_t(f[0])];
    const auto& b = coarse.points[size_t(f[1])];
    const auto& c = coarse.points[size_t(f[2])];
    EXPECT_GT((b - a).cross(c - a).dot(a + b + c), 0);
  }
  for (const auto& p : coarse.points) EXPECT_NEAR(p.norm(), 1.0, 0.05);
  ClosedMesh again = build_closed_mesh(sphere, defects);
  collapse_to_vertex_count(again, 600);
  const PolygonSoup second = to_soup(again);
  EXPECT_EQ(second.points, coarse.points);
  EXPECT_EQ(second.faces, coarse.faces);
}

TEST(MeshReport, TorusHasGenusOne) {
  const Report r = report(torus(24, 12));
  EXPECT_EQ(r.euler_characteristic, 0);
  EXPECT_EQ(r.genus.value_or(-1), 1);
  EXPECT_TRUE(r.closed);
  EXPECT_EQ(r.quad_ratio, 1);
  EXPECT_EQ(r.valence.at(4), 24 * 12) << "every torus grid vertex is regular";
  EXPECT_EQ(r.self_intersections, 0);
}

TEST(MeshReport, TwoTorusesAddTheirGenus) {
  PolygonSoup a = torus(16, 8), b = torus(16, 8);
  const auto shift = static_cast<int32_t>(a.points.size());
  for (auto& p : b.points) a.points.push_back(p + Eigen::Vector3d(10, 0, 0));
  for (auto f : b.faces) {
    for (auto& v : f) v += shift;
    a.faces.push_back(f);
  }
  const Report r = report(a);
  EXPECT_EQ(r.components, 2);
  EXPECT_EQ(r.genus.value_or(-1), 2);
}

TEST(MeshReport, OpenCylinderHasTwoBoundaryLoops) {
  const Report r = report(open_cylinder(16, 5));
  EXPECT_EQ(r.boundary_loops, 2);
  EXPECT_EQ(r.boundary_edges, 32);
  EXPECT_EQ(r.euler_characteristic, 0);
  EXPECT_EQ(r.genus.value_or(-1), 0) << "a cylinder is a sphere with two holes";
  EXPECT_FALSE(r.closed);
  EXPECT_TRUE(r.manifold);
}

TEST(MeshReport, BowTieIsANonManifoldVertex) {
  const Report r = report(bow_tie());
  EXPECT_EQ(r.non_manifold_vertices, 1);
  EXPECT_EQ(r.non_manifold_edges, 0);
  EXPECT_FALSE(r.manifold);
  EXPECT_FALSE(r.genus.has_value()) << "genus is only defined on manifolds";
  EXPECT_EQ(r.components, 1) << "components connect through shared vertices";
  EXPECT_EQ(r.boundary_loops, 2) << "each triangle keeps its own boundary loop";
  EXPECT_EQ(r.self_intersections, 0) << "sharing a vertex is not an intersection";
}

TEST(MeshReport, ThreeFacesOnAnEdgeAreANonManifoldEdge) {
  const Report r = report(fin());
  EXPECT_EQ(r.non_manifold_edges, 1);
  EXPECT_EQ(r.non_manifold_vertices, 0);
  EXPECT_FALSE(r.manifold);
  EXPECT_EQ(r.self_intersections, 0);
}

TEST(MeshReport, FlippedFaceBreaksOrientation) {
  PolygonSoup s = icosphere(1);
  std::reverse(s.faces[7].begin(), s.faces[7].end());
  const Report r = report(s);
  EXPECT_EQ(r.inconsistently_oriented_edges, 3);
  EXPECT_FALSE(r.oriented);
  EXPECT_TRUE(r.manifold);
  EXPECT_TRUE(r.closed);
  EXPECT_FALSE(r.genus.has_value());
}

TEST(MeshReport, CountsDegenerateFaces) {
  PolygonSoup s = icosphere(1);
  s.points.emplace_back(0.5, 0.5, 0.5);
  const int32_t extra = static_cast<int32_t>(s.points.size()) - 1;
  s.faces.push_back({0, 1, 0});                          // repeated vertex
  s.points.emplace_back(2 * s.points[0] - s.points[1]);  // collinear with 0 and 1
  s.faces.push_back({0, 1, static_cast<int32_t>(s.points.size()) - 1});
  const Report r = report(s);
  EXPECT_EQ(r.degenerate_faces, 2);
  EXPECT_EQ(r.unreferenced_vertices, 1) << "vertex " << extra << " is used by no face";
}

TEST(MeshReport, FindsIntersectingTrianglePair) {
  PolygonSoup s;
  s.points = {{0, 0, 0}, {2, 0, 0}, {0, 2, 0}, {0.5, 0.5, -1}, {0.5, 0.5, 1}, {3, 3, 0}};
  s.faces = {{0, 1, 2}, {3, 4, 5}};
  EXPECT_EQ(report(s).self_intersections, 1);
  s.points[3] = {5, 5, -1};
  s.points[4] = {5, 5, 1};
  s.points[5] = {6, 5, 0};
  EXPECT_EQ(report(s).self_intersections, 0) << "triangles far apart";
}

TEST(MeshReport, FindsIntersectionsBetweenFacesSharingVertices) {
  // Shares vertex 0 and pierces the first triangle.
  PolygonSoup s;
  s.points = {{0, 0, 0}, {2, 0, 0}, {0, 2, 0}, {1, 0.5, -1}, {1, 0.5, 1}};
  s.faces = {{0, 1, 2}, {0, 3, 4}};
  EXPECT_EQ(report(s).self_intersections, 1);
  // Shares edge 0-1 and folds back onto the first triangle (coplanar, same side).
  PolygonSoup t;
  t.points = {{0, 0, 0}, {2, 0, 0}, {0, 2, 0}, {1, 1, 0}};
  t.faces = {{0, 1, 2}, {1, 0, 3}};
  EXPECT_EQ(report(t).self_intersections, 1);
  // Shares edge 0-1 and continues in the plane on the other side: a valid fold-free pair.
  t.points[3] = {1, -1, 0};
  EXPECT_EQ(report(t).self_intersections, 0);
  // The pairs themselves: face 0 with face 1 in s, none in t.
  EXPECT_EQ(self_intersecting_pairs(s), (std::vector<std::pair<int32_t, int32_t>>{{0, 1}}));
  EXPECT_TRUE(self_intersecting_pairs(t).empty());
}

// A tangle of random triangles and quads over a small pool of points, so that many faces share
// vertices or edges with faces they also cross, plus exactly repeated and coplanar neighbours.
PolygonSoup tangle(int faces, int points, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  std::uniform_int_distribution<int32_t> pick(0, points - 1);
  PolygonSoup s;
  for (int i = 0; i < points; ++i) s.points.emplace_back(u(rng), u(rng), 0.3 * u(rng));
  for (int i = 0; i < 8; ++i) s.points[size_t(i)].z() = 0;  // a coplanar patch
  for (int f = 0; f < faces; ++f) {
    std::vector<int32_t> face;
    const int n = f % 5 == 0 ? 4 : 3;
    while (int(face.size()) < n) {
      const int32_t v = f < 12 ? pick(rng) % 8 : pick(rng);
      if (std::find(face.begin(), face.end(), v) == face.end()) face.push_back(v);
    }
    s.faces.push_back(face);
  }
  s.faces.push_back(s.faces[20]);  // a repeated face
  return s;
}

TEST(MeshReport, SelfIntersectionTreeFindsEveryPairThatAllPairsFinds) {
  for (const unsigned seed : {1u, 2u, 3u}) {
    const PolygonSoup s = tangle(400, 150, seed);
    const std::vector<char> skip(s.faces.size(), 0);
    const int64_t all = detail::count_self_intersections_all_pairs(s, skip);
    EXPECT_GT(all, 100) << "the tangle really is tangled (seed " << seed << ")";
    EXPECT_EQ(detail::count_self_intersections(s, skip), all) << "seed " << seed;
    EXPECT_EQ(report(s).self_intersections, all) << "the report counts the same pairs";
    const auto pairs = self_intersecting_pairs(s);
    EXPECT_EQ(int64_t(pairs.size()), all) << "seed " << seed;
    EXPECT_TRUE(std::is_sorted(pairs.begin(), pairs.end()));
    for (const auto& [a, b] : pairs) EXPECT_LT(a, b);
  }
}

// The focused test (pairs with a face in `focus`, the pipeline's crossing rounds after a piece
// changed) finds exactly those of the whole test's pairs, on a tangle and on a jittered sphere
// (where most faces are far from the focus and are left out before any test).
TEST(MeshReport, FocusedSelfIntersectionPairsAreTheWholeTestsPairsWithAFocusFace) {
  PolygonSoup sphere = icosphere(4);
  std::mt19937 rng(11);
  std::normal_distribution<double> g(0, 0.04);
  for (auto& p : sphere.points) p += Eigen::Vector3d(g(rng), g(rng), g(rng));
  for (const PolygonSoup& s : {tangle(400, 150, 4), sphere}) {
    const auto all = self_intersecting_pairs(s);
    ASSERT_GT(all.size(), 20u);
    for (const size_t every : {3u, 7u}) {
      std::vector<char> focus(s.faces.size(), 0);
      for (size_t f = 0; f < focus.size(); f += every) focus[f] = 1;
      std::vector<std::pair<int32_t, int32_t>> expected;
      for (const auto& [a, b] : all)
        if (focus[size_t(a)] || focus[size_t(b)]) expected.emplace_back(a, b);
      ASSERT_FALSE(expected.empty());
      EXPECT_EQ(self_intersecting_pairs(s, focus), expected) << "every " << every << "th face";
    }
    EXPECT_TRUE(self_intersecting_pairs(s, std::vector<char>(s.faces.size(), 0)).empty());
    EXPECT_THROW(self_intersecting_pairs(s, std::vector<char>(3, 1)), InvalidInput);
  }
}

// crosses_any (the recombination's local test) answers as the whole test's pairs do: whether a
// pair has one of the first `own` triangles. On windows of a triangulated tangle (shared corners,
// repeated and coplanar faces), for several `own`, and on degenerate triangles, which it leaves
// out as the report does.
TEST(MeshReport, CrossesAnyAgreesWithTheSelfIntersectionPairs) {
  PolygonSoup sphere = icosphere(3);  // jittered: a few crossings among many near misses
  std::mt19937 rng(12);
  std::normal_distribution<double> g(0, 0.05);
  for (auto& p : sphere.points) p += Eigen::Vector3d(g(rng), g(rng), g(rng));
  int agreed_true = 0, agreed_false = 0;
  for (const PolygonSoup& whole : {tangle(400, 150, 5), sphere}) {
    PolygonSoup tris;  // triangles only: quads fan-split as the report splits them
    tris.points = whole.points;
    for (const auto& f : whole.faces)
      for (size_t k = 1; k + 1 < f.size(); ++k) tris.faces.push_back({f[0], f[k], f[k + 1]});
    for (size_t start = 0; start + 12 <= tris.faces.size(); start += 9) {
      PolygonSoup window;  // 12 consecutive triangles over the whole point pool
      window.points = tris.points;
      window.faces.assign(tris.faces.begin() + long(start), tris.faces.begin() + long(start) + 12);
      std::vector<std::array<int32_t, 3>> triangles;
      for (const auto& f : window.faces) triangles.push_back({f[0], f[1], f[2]});
      const auto pairs = self_intersecting_pairs(window);
      for (const size_t own : {size_t(1), size_t(4), size_t(12)}) {
        bool expected = false;
        for (const auto& [a, b] : pairs) expected = expected || size_t(a) < own;
        EXPECT_EQ(crosses_any(window.points, triangles, own), expected)
            << "window at " << start << ", own " << own;
        (expected ? agreed_true : agreed_false) += 1;
      }
    }
  }
  EXPECT_GT(agreed_true, 10) << "both answers are exercised";
  EXPECT_GT(agreed_false, 10);
  // A triangle with a repeated corner or collinear corners crosses nothing.
  const std::vector<Eigen::Vector3d> points{{0, 0, 0},    {2, 0, 0},   {0, 2, 0},
                                            {1, 0.5, -1}, {1, 0.5, 1}, {2, 1, 3}};
  EXPECT_TRUE(crosses_any(points, {{0, 1, 2}, {5, 3, 4}}, 1)) << "the segment 3-4 pierces it";
  EXPECT_FALSE(crosses_any(points, {{0, 1, 2}, {3, 4, 4}}, 1)) << "a repeated corner";
  EXPECT_FALSE(crosses_any(points, {{3, 4, 4}, {0, 1, 2}}, 1));
  EXPECT_FALSE(crosses_any(points, {{0, 1, 2}, {5, 3, 4}}, 0)) << "no own triangle";
}

TEST(MeshReport, SelfIntersectionCountIsDeterministicOnALargeMesh) {
  // 20k jittered triangles (edges ~0.03): hundreds of crossing pairs, found by parallel tasks.
  PolygonSoup s = icosphere(5);
  std::mt19937 rng(7);
  std::normal_distribution<double> g(0, 0.01);
  for (auto& p : s.points) p += Eigen::Vector3d(g(rng), g(rng), g(rng));
  const std::vector<char> skip(s.faces.size(), 0);
  const int64_t first = detail::count_self_intersections(s, skip);
  EXPECT_GT(first, 100);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(detail::count_self_intersections(s, skip), first);
}

TEST(MeshReport, SelfIntersectionCheckCanBeSkipped) {
  PolygonSoup s;
  s.points = {{0, 0, 0}, {2, 0, 0}, {0, 2, 0}, {0.5, 0.5, -1}, {0.5, 0.5, 1}, {3, 3, 0}};
  s.faces = {{0, 1, 2}, {3, 4, 5}};
  const Report r = report(s, nullptr, ReportOptions{.self_intersections = false});
  EXPECT_FALSE(r.self_intersections_checked);
  EXPECT_EQ(r.self_intersections, 0);
}

// ---------------------------------------------------------------------------------------------
// Quality.

TEST(TriangleTree, ClosestPointsAndRaysAgreeWithBruteForce) {
  const PolygonSoup sphere = icosphere(3, 2.0);
  const TriangleTree tree(sphere);
  ASSERT_EQ(tree.size(), sphere.faces.size());
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-3, 3);
  for (int i = 0; i < 200; ++i) {
    const Eigen::Vector3d q(u(rng), u(rng), u(rng));
    double brute = std::numeric_limits<double>::infinity();
    for (const auto& f : sphere.faces)
      brute = std::min(brute, (closest_on_triangle(q, sphere.points[size_t(f[0])],
                                                   sphere.points[size_t(f[1])],
                                                   sphere.points[size_t(f[2])]) - q).norm());
    EXPECT_NEAR(tree.distance(q), brute, 1e-12) << "query " << i;
  }
  // Points close to the surface, each search started from the previous one's nearest triangle
  // (as the distance sampling does): the same squared distance as the brute-force minimum of the
  // same per-triangle computation, exactly — the boxes that prune leaves and triangles never drop
  // the nearest one.
  int32_t hint = -1;
  for (int i = 0; i < 400; ++i) {
    const Eigen::Vector3d q =
        Eigen::Vector3d(u(rng), u(rng), u(rng)).normalized() * (2.0 + 0.01 * u(rng));
    double brute = std::numeric_limits<double>::infinity();
    for (const auto& f : sphere.faces)
      brute = std::min(brute, (closest_on_triangle(q, sphere.points[size_t(f[0])],
                                                   sphere.points[size_t(f[1])],
                                                   sphere.points[size_t(f[2])]) - q).squaredNorm());
    EXPECT_EQ(tree.squared_distance(q, hint), brute) << "query " << i;
  }
  // Facing +x: only the x ≥ 0 half answers, so a point just inside the −x wall is far from it.
  const Eigen::Vector3d x(1, 0, 0), q(-1.9, 0, 0);
  EXPECT_GE(tree.closest_point(q, &x).x(), 0);
  EXPECT_GT((tree.closest_point(q, &x) - q).norm(), 2.5);
  EXPECT_LT((tree.closest_point(q) - q).norm(), 0.2);
  // Rays from the centre hit the inscribed polyhedron just inside radius 2; a short ray misses.
  EXPECT_NEAR(tree.first_hit(Eigen::Vector3d::Zero(), x, 10, -1), 2, 0.05);
  EXPECT_EQ(tree.first_hit(Eigen::Vector3d::Zero(), x, 1, -1), 1);
  // Empty trees answer without a surface; polygons are refused.
  const TriangleTree empty{PolygonSoup{}};
  EXPECT_EQ(empty.closest_point(x), x);
  EXPECT_EQ(empty.first_hit(x, x, 3, -1), 3);
  PolygonSoup quad;
  quad.points = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}};
  quad.faces = {{0, 1, 2, 3}};
  EXPECT_THROW(TriangleTree{quad}, InvalidInput);
}

TEST(MeshReport, SquareGridIsPerfect) {
  const Report r = report(quad_grid(5, 4));
  EXPECT_EQ(r.quad_ratio, 1);
  EXPECT_NEAR(r.angle_deviation_mean, 0, 1e-9);
  EXPECT_NEAR(r.angle_deviation_max, 0, 1e-9);
  EXPECT_NEAR(r.scaled_jacobian_min, 1, 1e-12);
  EXPECT_NEAR(r.scaled_jacobian_mean, 1, 1e-12);
  EXPECT_NEAR(r.aspect_ratio_max, 1, 1e-12);
  EXPECT_EQ(r.inverted_faces, 0);
  EXPECT_EQ(r.boundary_loops, 1);
  EXPECT_EQ(r.genus.value_or(-1), 0);
}

TEST(MeshReport, ShearedGridHasKnownAngleDeviation) {
  const double shear = std::tan(20 * std::numbers::pi / 180);
  const Report r = report(quad_grid(4, 3, shear));
  EXPECT_NEAR(r.angle_deviation_mean, 20, 1e-9) << "every corner is 70 or 110 degrees";
  EXPECT_NEAR(r.angle_deviation_max, 20, 1e-9);
  EXPECT_NEAR(r.scaled_jacobian_min, std::cos(20 * std::numbers::pi / 180), 1e-12);
  EXPECT_EQ(r.inverted_faces, 0);
}

TEST(MeshReport, RectangleAspectRatioIsSideRatio) {
  PolygonSoup s;
  s.points = {{0, 0, 0}, {2, 0, 0}, {2, 1, 0}, {0, 1, 0}};
  s.faces = {{0, 1, 2, 3}};
  EXPECT_NEAR(report(s).aspect_ratio_max, 2, 1e-12);
}

TEST(MeshReport, ConcaveQuadIsInverted) {
  PolygonSoup s;
  s.points = {{0, 0, 0}, {2, 0, 0}, {0.5, 0.5, 0}, {0, 2, 0}};  // arrow head, reflex at 2
  s.faces = {{0, 1, 2, 3}};
  const Report r = report(s);
  EXPECT_EQ(r.inverted_faces, 1);
  EXPECT_LT(r.scaled_jacobian_min, 0);
}

// ---------------------------------------------------------------------------------------------
// Distances.

TEST(MeshDistance, ConcentricSpheresAreTheirRadiusDifferenceApart) {
  const PolygonSoup inner = icosphere(4, 1.0), outer = icosphere(3, 1.25);
  const DistanceReport d = distance(outer, inner);
  EXPECT_NEAR(d.hausdorff_to_ref, 0.25, 0.01);
  EXPECT_NEAR(d.hausdorff_from_ref, 0.25, 0.01);
  EXPECT_NEAR(d.hausdorff, 0.25, 0.01);
  EXPECT_NEAR(d.mean_to_ref, 0.25, 0.01);
  EXPECT_NEAR(d.mean_from_ref, 0.25, 0.01);
  const Report r = report(outer, &inner);
  ASSERT_TRUE(r.distance.has_value());
  EXPECT_NEAR(r.distance->hausdorff, 0.25, 0.01);
}

TEST(MeshDistance, CoarseMeshIsMeasuredOverItsFaces) {
  // An octahedron's vertices lie on the unit sphere, but its face centres are 1/sqrt(3) from
  // the centre: a vertex-only sample would report ~0 instead of 1 - 1/sqrt(3).
  PolygonSoup octa;
  octa.points = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
  octa.faces = {{0, 2, 4}, {2, 1, 4}, {1, 3, 4}, {3, 0, 4},
                {2, 0, 5}, {1, 2, 5}, {3, 1, 5}, {0, 3, 5}};
  const DistanceReport d = distance(octa, icosphere(4));
  EXPECT_NEAR(d.hausdorff_to_ref, 1 - 1 / std::sqrt(3.0), 0.01);
}

TEST(MeshDistance, IdenticalMeshesAreZeroApart) {
  const PolygonSoup s = uv_sphere(10, 16);
  const DistanceReport d = distance(s, s);
  EXPECT_LT(d.hausdorff, 1e-9);
}

TEST(MeshDistance, EmptyReferenceIsInvalid) {
  EXPECT_THROW(distance(icosphere(1), PolygonSoup{}), InvalidInput);
}

// ---------------------------------------------------------------------------------------------
// Files.

void expect_same(const PolygonSoup& a, const PolygonSoup& b, bool labels, const std::string& what) {
  ASSERT_EQ(a.points.size(), b.points.size()) << what;
  for (size_t i = 0; i < a.points.size(); ++i) {
    ASSERT_EQ(a.points[i], b.points[i]) << what << ": point " << i << " is not bit-identical";
  }
  EXPECT_EQ(a.faces, b.faces) << what;
  if (labels) {
    EXPECT_EQ(a.face_ints, b.face_ints) << what;
  }
}

TEST(MeshIo, RoundTripsEveryFormat) {
  const TempDir dir;
  const PolygonSoup s = labelled_mixed_mesh();
  for (const char* ext : {".obj", ".off", ".ply", ".vtk", ".vtp"}) {
    const auto path = dir / (std::string("mesh") + ext);
    write(s, path);
    const PolygonSoup back = read(path);
    const bool labels =
        std::string(ext) == ".ply" || std::string(ext) == ".vtk" || std::string(ext) == ".vtp";
    expect_same(s, back, labels, ext);
  }
}

TEST(MeshIo, PlyKeepsFaceIntegerProperties) {
  const TempDir dir;
  const PolygonSoup s = labelled_mixed_mesh();
  write(s, dir / "m.ply");
  const PolygonSoup back = read(dir / "m.ply");
  ASSERT_EQ(back.face_ints.count("segment"), 1u);
  ASSERT_EQ(back.face_ints.count("kind"), 1u);
  EXPECT_EQ(back.face_ints.at("segment"), s.face_ints.at("segment"));
  EXPECT_EQ(back.face_ints.at("kind"), s.face_ints.at("kind"));
  EXPECT_NE(slurp(dir / "m.ply").find("format binary_little_endian"), std::string::npos);
}

TEST(MeshIo, StlRoundTripTriangulatesAndWelds) {
  const TempDir dir;
  const PolygonSoup s = uv_sphere(6, 8);
  write(s, dir / "m.stl");
  const std::string bytes = slurp(dir / "m.stl");
  const size_t triangles = 8 * 2 + 8 * 4 * 2;
  EXPECT_EQ(bytes.size(), 84 + 50 * triangles) << "binary STL";
  const PolygonSoup back = read(dir / "m.stl");
  EXPECT_EQ(back.faces.size(), triangles);
  EXPECT_EQ(back.points.size(), s.points.size()) << "identical corners are merged";
  // Each triangle has the corners of the fan of the source polygon (in float precision).
  size_t t = 0;
  for (const auto& f : s.faces) {
    for (size_t k = 1; k + 1 < f.size(); ++k, ++t) {
      const int32_t src[3] = {f[0], f[k], f[k + 1]};
      for (int c = 0; c < 3; ++c) {
        EXPECT_LT((back.points[back.faces[t][c]] - s.points[src[c]]).norm(), 1e-6);
      }
    }
  }
  const Report r = report(back);
  EXPECT_TRUE(r.closed);
  EXPECT_EQ(r.genus.value_or(-1), 0);
}

TEST(MeshIo, ReadsAsciiStl) {
  const TempDir dir;
  spit(dir / "a.stl",
       "solid two\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1 0 0\n"
       "   vertex 0 1 0\n  endloop\n endfacet\n facet normal 0 0 1\n  outer loop\n"
       "   vertex 1 0 0\n   vertex 1 1 0\n   vertex 0 1 0\n  endloop\n endfacet\nendsolid two\n");
  const PolygonSoup s = read(dir / "a.stl");
  EXPECT_EQ(s.faces.size(), 2u);
  EXPECT_EQ(s.points.size(), 4u);
  EXPECT_EQ(report(s).boundary_loops, 1);
}

TEST(MeshIo, ReadsAsciiPlyWithFaceProperties) {
  const TempDir dir;
  spit(dir / "a.ply",
       "ply\nformat ascii 1.0\ncomment hand made\nelement vertex 4\nproperty float x\n"
       "property float y\nproperty float z\nproperty uchar red\nelement face 2\n"
       "property list uchar int vertex_indices\nproperty int segment\nproperty float quality\n"
       "end_header\n0 0 0 255\n1 0 0 0\n1 1 0 0\n0 1 0 0\n3 0 1 2 7 0.5\n3 0 2 3 -3 1.5\n");
  const PolygonSoup s = read(dir / "a.ply");
  ASSERT_EQ(s.points.size(), 4u);
  EXPECT_EQ(s.points[2], Eigen::Vector3d(1, 1, 0));
  EXPECT_EQ(s.faces, (std::vector<std::vector<int32_t>>{{0, 1, 2}, {0, 2, 3}}));
  EXPECT_EQ(s.face_ints.at("segment"), (std::vector<int32_t>{7, -3}));
  EXPECT_EQ(s.face_ints.count("quality"), 0u) << "float face properties are not face_ints";
}

TEST(MeshIo, ReadsBigEndianBinaryPly) {
  const TempDir dir;
  std::string bytes =
      "ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty double x\nproperty double y\n"
      "property double z\nelement face 1\nproperty list uchar uint vertex_indices\n"
      "property short kind\nend_header\n";
  const double xyz[9] = {0, 0, 0, 1.5, 0, 0, 0, -2.25, 1};
  for (const double v : xyz) put(bytes, v, true);
  put(bytes, uint8_t{3}, true);
  for (const uint32_t v : {0u, 1u, 2u}) put(bytes, v, true);
  put(bytes, int16_t{-5}, true);
  spit(dir / "b.ply", bytes);
  const PolygonSoup s = read(dir / "b.ply");
  ASSERT_EQ(s.points.size(), 3u);
  EXPECT_EQ(s.points[2], Eigen::Vector3d(0, -2.25, 1));
  EXPECT_EQ(s.faces, (std::vector<std::vector<int32_t>>{{0, 1, 2}}));
  EXPECT_EQ(s.face_ints.at("kind"), (std::vector<int32_t>{-5}));
}

TEST(MeshIo, ReadsObjIndexForms) {
  const TempDir dir;
  spit(dir / "a.obj",
       "# comment\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0 1.0\nvt 0 0\nvn 0 0 1\n"
       "f 1/1/1 2/1/1 3/1/1 4/1/1\nf -4//1 -2//1 -1//1\ng part\nf 1/1 3/1 4/1\n");
  const PolygonSoup s = read(dir / "a.obj");
  EXPECT_EQ(s.points.size(), 4u);
  EXPECT_EQ(s.faces, (std::vector<std::vector<int32_t>>{{0, 1, 2, 3}, {0, 2, 3}, {0, 2, 3}}));
}

TEST(MeshIo, ReadsLegacyVtkNewCellLayoutAndFieldData) {
  const TempDir dir;
  spit(dir / "a.vtk",
       "# vtk DataFile Version 5.1\nx\nASCII\nDATASET POLYDATA\nPOINTS 4 float\n"
       "0 0 0 1 0 0 1 1 0 0 1 0\nPOLYGONS 3 7\nOFFSETS vtktypeint64\n0 3 7\n"
       "CONNECTIVITY vtktypeint64\n0 1 2 0 1 2 3\nCELL_DATA 2\nFIELD FieldData 2\n"
       "region 1 2 int\n4 9\nweight 1 2 double\n0.5 0.25\n"
       "POINT_DATA 4\nNORMALS n float\n0 0 1 0 0 1 0 0 1 0 0 1\n");
  const PolygonSoup s = read(dir / "a.vtk");
  EXPECT_EQ(s.faces, (std::vector<std::vector<int32_t>>{{0, 1, 2}, {0, 1, 2, 3}}));
  EXPECT_EQ(s.face_ints.at("region"), (std::vector<int32_t>{4, 9}));
  EXPECT_EQ(s.face_ints.count("weight"), 0u);
}

TEST(MeshIo, ReadsVtpStripsAndBase64) {
  const TempDir dir;
  // Two triangles as one strip, inline base64 of an uncompressed UInt32-headed Float32 array.
  std::string pts;
  put(pts, uint32_t{48});
  for (const float v : {0.f, 0.f, 0.f, 1.f, 0.f, 0.f, 0.f, 1.f, 0.f, 1.f, 1.f, 0.f}) put(pts, v);
  static const char* alphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string b64;
  for (size_t i = 0; i < pts.size(); i += 3) {
    uint32_t n = 0;
    const size_t len = std::min<size_t>(3, pts.size() - i);
    for (size_t k = 0; k < 3; ++k) n = (n << 8) | (k < len ? static_cast<uint8_t>(pts[i + k]) : 0);
    for (size_t k = 0; k < 4; ++k) b64 += k <= len ? alphabet[(n >> (18 - 6 * k)) & 63] : '=';
  }
  spit(dir / "s.vtp",
       "<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"0.1\" "
       "byte_order=\"LittleEndian\">\n<PolyData>\n<Piece NumberOfPoints=\"4\" NumberOfStrips=\"1\">"
       "\n<Points><DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"binary\">" +
           b64 +
           "</DataArray></Points>\n<Strips><DataArray type=\"Int32\" Name=\"connectivity\" "
           "format=\"ascii\">0 1 2 3</DataArray>\n<DataArray type=\"Int32\" Name=\"offsets\" "
           "format=\"ascii\">4</DataArray></Strips>\n</Piece></PolyData></VTKFile>\n");
  const PolygonSoup s = read(dir / "s.vtp");
  EXPECT_EQ(s.points[3], Eigen::Vector3d(1, 1, 0));
  EXPECT_EQ(s.faces, (std::vector<std::vector<int32_t>>{{0, 1, 2}, {2, 1, 3}}));
  const Report r = report(s);
  EXPECT_TRUE(r.oriented) << "strip triangles alternate so they keep one orientation";
}

// Malformed files: every one is InvalidInput naming the file.
void expect_invalid(const std::filesystem::path& path, const std::string& needle) {
  try {
    read(path);
    ADD_FAILURE() << path << " was accepted";
  } catch (const InvalidInput& e) {
    EXPECT_NE(std::string(e.what()).find(path.filename().string()), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(MeshIo, TruncatedBinaryPlyIsInvalid) {
  const TempDir dir;
  write(icosphere(1), dir / "full.ply");
  const std::string bytes = slurp(dir / "full.ply");
  spit(dir / "cut.ply", bytes.substr(0, bytes.size() - 7));
  expect_invalid(dir / "cut.ply", "truncated");
}

TEST(MeshIo, PlyClaimingATrillionFacesIsInvalidWithoutAllocating) {
  const TempDir dir;
  std::string bytes =
      "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
      "property float y\nproperty float z\nelement face 1000000000000\n"
      "property list uchar int vertex_indices\nend_header\n";
  for (int i = 0; i < 9; ++i) put(bytes, 0.5f * i);
  put(bytes, uint8_t{3});
  for (const int32_t v : {0, 1, 2}) put(bytes, v);
  spit(dir / "huge.ply", bytes);
  expect_invalid(dir / "huge.ply", "1000000000000");
}

TEST(MeshIo, ObjIndexOutOfRangeIsInvalid) {
  const TempDir dir;
  spit(dir / "bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n");
  expect_invalid(dir / "bad.obj", "out of range");
  spit(dir / "neg.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n");
  expect_invalid(dir / "neg.obj", "out of range");
}

TEST(MeshIo, OtherMalformedFilesAreInvalid) {
  const TempDir dir;
  spit(dir / "short.stl", std::string(84, '\0') + "xx");
  expect_invalid(dir / "short.stl", "binary STL");
  spit(dir / "nan.off", "OFF\n3 1 0\n0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n");
  expect_invalid(dir / "nan.off", "not finite");
  spit(dir / "bad.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 9\n");
  expect_invalid(dir / "bad.off", "out of range");
  spit(dir / "huge.vtk",
       "# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\nPOINTS 99999999999 float\n0 0 0\n");
  expect_invalid(dir / "huge.vtk", "99999999999");
  spit(dir / "bad.vtp",
       "<VTKFile type=\"PolyData\" compressor=\"vtkZLibDataCompressor\">"
       "<PolyData><Piece NumberOfPoints=\"1\"><Points><DataArray type=\"Float32\" "
       "NumberOfComponents=\"3\" format=\"binary\">AQAAAACAAAAMAAAAEAAAAA==AAAAAAAA"
       "AAAAAAAAAAAAAAAA</DataArray></Points></Piece></PolyData></VTKFile>");
  expect_invalid(dir / "bad.vtp", "zlib");
  spit(dir / "notxml.vtp", "hello");
  expect_invalid(dir / "notxml.vtp", "VTKFile");
  spit(dir / "noend.ply", "ply\nformat ascii 1.0\nelement vertex 1\n");
  expect_invalid(dir / "noend.ply", "end_header");
}

TEST(MeshIo, UnknownExtensionIsInvalid) {
  const TempDir dir;
  spit(dir / "mesh.xyz", "v 0 0 0\n");
  expect_invalid(dir / "mesh.xyz", "unknown mesh extension");
  EXPECT_THROW(write(icosphere(0), dir / "mesh.xyz"), InvalidInput);
}

TEST(MeshIo, MissingFileIsNotFound) {
  try {
    read("/nonexistent/mesh.obj");
    ADD_FAILURE() << "accepted a missing file";
  } catch (const Error& e) {
    EXPECT_EQ(e.code(), ErrorCode::kNotFound);
  }
}

// ---------------------------------------------------------------------------------------------
// OpenMesh conversions.

TEST(MeshConvert, PolyMeshRoundTripKeepsFacesAndLabels) {
  const PolygonSoup s = labelled_mixed_mesh();
  const PolyMesh m = to_polymesh(s);
  EXPECT_EQ(m.n_faces(), s.faces.size());
  OpenMesh::FPropHandleT<int> segment;
  ASSERT_TRUE(m.get_property_handle(segment, "f:segment"));
  EXPECT_EQ(m.property(segment, m.face_handle(5)), s.face_ints.at("segment")[5]);
  const PolygonSoup back = to_soup(m);
  expect_same(s, back, true, "polymesh");
}

TEST(MeshConvert, TriMeshTriangulatesPolygonsAndKeepsLabels) {
  const PolygonSoup s = labelled_mixed_mesh();
  const TriMesh m = to_trimesh(s);
  EXPECT_EQ(m.n_faces(), 16u + 8u * 4u * 2u);
  const PolygonSoup back = to_soup(m);
  EXPECT_EQ(back.face_ints.at("kind").size(), m.n_faces());
  const Report r = report(back);
  EXPECT_EQ(r.genus.value_or(-1), 0);
  EXPECT_EQ(r.faces_by_size.at(3), static_cast<int64_t>(m.n_faces()));
}

TEST(MeshConvert, NonManifoldSoupCannotBecomeAMesh) {
  try {
    to_trimesh(fin());
    ADD_FAILURE() << "three faces on one edge were accepted";
  } catch (const InvalidInput& e) {
    EXPECT_NE(std::string(e.what()).find("1 of 3 faces"), std::string::npos) << e.what();
  }
  PolygonSoup flipped = icosphere(1);
  std::reverse(flipped.faces[3].begin(), flipped.faces[3].end());
  EXPECT_THROW(to_polymesh(flipped), InvalidInput);
}

TEST(MeshReport, JsonAndTextNameTheFigures) {
  const PolygonSoup inner = icosphere(2);
  const Report r = report(torus(12, 6), &inner);
  const nlohmann::json j = to_json(r);
  EXPECT_EQ(j.at("genus").get<int>(), 1);
  EXPECT_EQ(j.at("faces_by_size").at("4").get<int>(), 72);
  EXPECT_TRUE(j.at("closed").get<bool>());
  EXPECT_TRUE(j.contains("distance"));
  const std::string text = to_text(r);
  EXPECT_NE(text.find("genus 1"), std::string::npos) << text;
  EXPECT_NE(text.find("Hausdorff"), std::string::npos) << text;
}

// ---------------------------------------------------------------------------------------------
// Real files in ../shared/data (skipped when absent).

TEST(DataMeshFiles, VmtkAortaSurfaceIsClosedGenusZero) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const PolygonSoup s = read(data / "vmtk-aorta-mra" / "aorta-surface.vtp");
  EXPECT_EQ(s.points.size(), 6468u);
  EXPECT_EQ(s.faces.size(), 12932u);
  const Report r = report(s);
  EXPECT_TRUE(r.closed);
  EXPECT_TRUE(r.manifold);
  EXPECT_EQ(r.components, 1);
  EXPECT_EQ(r.genus.value_or(-1), 0);
  EXPECT_EQ(r.degenerate_faces, 0);
  for (const auto& p : s.points) {
    ASSERT_GT(p.x(), 200.0) << "points are in the file's frame (x 231..292 mm)";
    ASSERT_LT(p.x(), 300.0);
  }
}

TEST(DataMeshFiles, VmtkOpenEndsStlHasThreeOpenings) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const PolygonSoup s = read(data / "vmtk-aorta-mra" / "aorta-surface-open-ends.stl");
  EXPECT_EQ(s.points.size(), 6068u);
  EXPECT_EQ(s.faces.size(), 11887u);
  const Report r = report(s, nullptr, {.self_intersections = false});
  EXPECT_EQ(r.boundary_loops, 3) << "one inlet and two outlets";
  EXPECT_FALSE(r.closed);
}

TEST(DataMeshFiles, SimVascularDemoModelHasFaceIds) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const PolygonSoup s = read(data / "simvascular-demo-aorta" / "demo_model.vtp");
  EXPECT_EQ(s.points.size(), 7319u);
  EXPECT_EQ(s.faces.size(), 14634u);
  ASSERT_EQ(s.face_ints.count("ModelFaceID"), 1u);
  const auto& ids = s.face_ints.at("ModelFaceID");
  EXPECT_EQ(std::count(ids.begin(), ids.end(), 1), 9267);
  EXPECT_EQ(std::count(ids.begin(), ids.end(), 5), 32);
  const Report r = report(s, nullptr, {.self_intersections = false});
  EXPECT_TRUE(r.closed);
  EXPECT_EQ(r.components, 1);
}

}  // namespace
}  // namespace angiomesh::mesh
