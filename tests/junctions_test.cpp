// Stage 7: the steps of the junction mesher (core/junctions/) on patches built in code (a flat
// square, a hemisphere cap, spheres with 0, 3 and 4 holes) and on the junctions and endpoint caps
// of the tree phantom's segmentation.
#include "angiomesh/junctions/cross_field.h"
#include "angiomesh/junctions/cut_graph.h"
#include "angiomesh/junctions/junction_mesher.h"
#include "angiomesh/junctions/recombine.h"
#include "angiomesh/junctions/parametrisation.h"
#include "angiomesh/junctions/quad_extraction.h"

#include "angiomesh/conditioning/conditioning.h"
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/segmentation/segmentation.h"
#include "angiomesh/skeleton/skeleton.h"
#include "angiomesh/util/error.h"

#include <nlohmann/json.hpp>
#include "support/test_support.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <map>
#include <numbers>
#include <set>
#include <thread>

namespace angiomesh {
namespace {

using Eigen::Vector3d;
using junctions::CrossField;
constexpr double kPi = std::numbers::pi;

// ---- Patches built in code ----

TriMesh from_lists(const std::vector<Vector3d>& points,
                   const std::vector<std::array<int32_t, 3>>& faces) {
  TriMesh mesh;
  std::vector<int32_t> used(points.size(), -1);
  std::vector<TriMesh::VertexHandle> handles;
  for (const auto& f : faces)
    for (int32_t v : f)
      if (used[size_t(v)] < 0) {
        used[size_t(v)] = int32_t(handles.size());
        handles.push_back(mesh.add_vertex({points[size_t(v)].x(), points[size_t(v)].y(),
                                           points[size_t(v)].z()}));
      }
  for (const auto& f : faces)
    mesh.add_face(handles[size_t(used[size_t(f[0])])], handles[size_t(used[size_t(f[1])])],
                  handles[size_t(used[size_t(f[2])])]);
  return mesh;
}

// A unit square in the plane z = 0 as an n×n grid of split squares.
TriMesh flat_square(int n) {
  std::vector<Vector3d> p;
  std::vector<std::array<int32_t, 3>> f;
  for (int j = 0; j <= n; ++j)
    for (int i = 0; i <= n; ++i) p.emplace_back(double(i) / n, double(j) / n, 0);
  auto id = [n](int i, int j) { return int32_t(j * (n + 1) + i); };
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i) {
      f.push_back({id(i, j), id(i + 1, j), id(i + 1, j + 1)});
      f.push_back({id(i, j), id(i + 1, j + 1), id(i, j + 1)});
    }
  return from_lists(p, f);
}

// The upper unit hemisphere, open at the equator: latitude rings of about equal spacing, each
// ring's count chosen for near-equilateral triangles, neighbouring rings zipped by azimuth.
TriMesh hemisphere(int rings) {
  std::vector<Vector3d> p{{0, 0, 1}};
  std::vector<std::vector<int32_t>> ring_ids{{0}};
  std::vector<std::vector<double>> ring_angles{{0}};
  for (int i = 1; i <= rings; ++i) {
    const double polar = kPi / 2 * i / rings;
    const int m = std::max(5, int(std::lround(2 * kPi * std::sin(polar) / (kPi / 2 / rings))));
    std::vector<int32_t> ids;
    std::vector<double> angles;
    for (int j = 0; j < m; ++j) {
      const double az = 2 * kPi * (j + 0.5 * (i % 2)) / m;
      ids.push_back(int32_t(p.size()));
      angles.push_back(az);
      p.emplace_back(std::sin(polar) * std::cos(az), std::sin(polar) * std::sin(az),
                     std::cos(polar));
    }
    ring_ids.push_back(ids);
    ring_angles.push_back(angles);
  }
  std::vector<std::array<int32_t, 3>> f;
  for (size_t j = 0; j < ring_ids[1].size(); ++j)
    f.push_back({0, ring_ids[1][j], ring_ids[1][(j + 1) % ring_ids[1].size()]});
  for (int i = 1; i < rings; ++i) {
    const auto &a = ring_ids[size_t(i)], &b = ring_ids[size_t(i + 1)];
    const auto &aa = ring_angles[size_t(i)], &ba = ring_angles[size_t(i + 1)];
    size_t ia = 0, ib = 0;
    while (ia < a.size() || ib < b.size()) {
      const double next_a = ia < a.size() ? (ia + 1 < a.size() ? aa[ia + 1] : aa[0] + 2 * kPi)
                                          : 1e9;
      const double next_b = ib < b.size() ? (ib + 1 < b.size() ? ba[ib + 1] : ba[0] + 2 * kPi)
                                          : 1e9;
      if (next_a < next_b) {
        f.push_back({a[ia], b[ib % b.size()], a[(ia + 1) % a.size()]});
        ++ia;
      } else {
        f.push_back({a[ia % a.size()], b[ib], b[(ib + 1) % b.size()]});
        ++ib;
      }
    }
  }
  return from_lists(p, f);
}

// A cone of unit slant height with its apex at the origin, opening downwards, open at the rim:
// rings of about equal spacing as in hemisphere(). A half-angle of 25–40° concentrates enough
// curvature at the apex for an index +1/2 singularity there.
TriMesh cone(int rings, double half_angle) {
  std::vector<Vector3d> p{{0, 0, 0}};
  std::vector<std::vector<int32_t>> ring_ids{{0}};
  std::vector<std::vector<double>> ring_angles{{0}};
  for (int i = 1; i <= rings; ++i) {
    const double s = double(i) / rings, r = s * std::sin(half_angle);
    const int m = std::max(5, int(std::lround(2 * kPi * r * rings)));
    std::vector<int32_t> ids;
    std::vector<double> angles;
    for (int j = 0; j < m; ++j) {
      const double az = 2 * kPi * (j + 0.5 * (i % 2)) / m;
      ids.push_back(int32_t(p.size()));
      angles.push_back(az);
      p.emplace_back(r * std::cos(az), r * std::sin(az), -s * std::cos(half_angle));
    }
    ring_ids.push_back(ids);
    ring_angles.push_back(angles);
  }
  std::vector<std::array<int32_t, 3>> f;  // outward: the apex looks up (+z)
  for (size_t j = 0; j < ring_ids[1].size(); ++j)
    f.push_back({0, ring_ids[1][(j + 1) % ring_ids[1].size()], ring_ids[1][j]});
  for (int i = 1; i < rings; ++i) {
    const auto &a = ring_ids[size_t(i)], &b = ring_ids[size_t(i + 1)];
    const auto &aa = ring_angles[size_t(i)], &ba = ring_angles[size_t(i + 1)];
    size_t ia = 0, ib = 0;
    while (ia < a.size() || ib < b.size()) {
      const double next_a = ia < a.size() ? (ia + 1 < a.size() ? aa[ia + 1] : aa[0] + 2 * kPi)
                                          : 1e9;
      const double next_b = ib < b.size() ? (ib + 1 < b.size() ? ba[ib + 1] : ba[0] + 2 * kPi)
                                          : 1e9;
      if (next_a < next_b) {
        f.push_back({a[ia], a[(ia + 1) % a.size()], b[ib % b.size()]});
        ++ia;
      } else {
        f.push_back({a[ia % a.size()], b[(ib + 1) % b.size()], b[ib]});
        ++ib;
      }
    }
  }
  return from_lists(p, f);
}

// The unit icosphere subdivided `levels` times, without the faces whose centroid lies within
// `hole_angle` (radians) of one of `holes` (unit directions).
TriMesh sphere_with_holes(int levels, const std::vector<Vector3d>& holes, double hole_angle) {
  const double t = (1 + std::sqrt(5.0)) / 2;
  std::vector<Vector3d> p{{-1, t, 0}, {1, t, 0},  {-1, -t, 0}, {1, -t, 0},
                          {0, -1, t}, {0, 1, t},  {0, -1, -t}, {0, 1, -t},
                          {t, 0, -1}, {t, 0, 1},  {-t, 0, -1}, {-t, 0, 1}};
  for (auto& q : p) q.normalize();
  std::vector<std::array<int32_t, 3>> f{{0, 11, 5}, {0, 5, 1},  {0, 1, 7},   {0, 7, 10}, {0, 10, 11},
                                        {1, 5, 9},  {5, 11, 4}, {11, 10, 2}, {10, 7, 6}, {7, 1, 8},
                                        {3, 9, 4},  {3, 4, 2},  {3, 2, 6},   {3, 6, 8},  {3, 8, 9},
                                        {4, 9, 5},  {2, 4, 11}, {6, 2, 10},  {8, 6, 7},  {9, 8, 1}};
  for (int l = 0; l < levels; ++l) {
    std::map<std::pair<int32_t, int32_t>, int32_t> mid;
    auto midpoint = [&](int32_t a, int32_t b) {
      const auto key = std::minmax(a, b);
      auto it = mid.find(key);
      if (it != mid.end()) return it->second;
      p.push_back((p[size_t(a)] + p[size_t(b)]).normalized());
      return mid[key] = int32_t(p.size() - 1);
    };
    std::vector<std::array<int32_t, 3>> g;
    for (const auto& [a, b, c] : f) {
      const int32_t ab = midpoint(a, b), bc = midpoint(b, c), ca = midpoint(c, a);
      g.push_back({a, ab, ca});
      g.push_back({b, bc, ab});
      g.push_back({c, ca, bc});
      g.push_back({ab, bc, ca});
    }
    f = std::move(g);
  }
  std::vector<std::array<int32_t, 3>> kept;
  for (const auto& tri : f) {
    const Vector3d c = (p[size_t(tri[0])] + p[size_t(tri[1])] + p[size_t(tri[2])]).normalized();
    bool removed = false;
    for (const auto& h : holes) removed |= c.dot(h.normalized()) > std::cos(hole_angle);
    if (!removed) kept.push_back(tri);
  }
  // Clean interfaces, as the segmentation's planar cuts give: the boundary vertices move onto the
  // circle at exactly `hole_angle` from their hole's axis, then the vertices near a hole are
  // relaxed (a few Laplacian steps on the sphere) so the zigzag of removed faces leaves no
  // distorted triangle.
  // Ears (faces with two boundary edges) go first: their three corners would land on the circle.
  std::map<std::pair<int32_t, int32_t>, int32_t> edge_use;
  for (bool changed = true; changed;) {
    edge_use.clear();
    for (const auto& tri : kept)
      for (int k = 0; k < 3; ++k)
        ++edge_use[std::minmax(tri[size_t(k)], tri[size_t((k + 1) % 3)])];
    const size_t before = kept.size();
    std::erase_if(kept, [&](const auto& tri) {
      int boundary = 0;
      for (int k = 0; k < 3; ++k)
        boundary += edge_use[std::minmax(tri[size_t(k)], tri[size_t((k + 1) % 3)])] == 1;
      return boundary >= 2;
    });
    changed = kept.size() != before;
  }
  std::set<int32_t> rim;
  for (const auto& [e, n] : edge_use)
    if (n == 1) rim.insert({e.first, e.second});
  auto nearest_hole = [&](const Vector3d& q) {
    Vector3d best = holes.front().normalized();
    for (const auto& h : holes)
      if (q.dot(h.normalized()) > q.dot(best)) best = h.normalized();
    return best;
  };
  for (int32_t v : rim) {
    const Vector3d a = nearest_hole(p[size_t(v)]);
    const Vector3d w = (p[size_t(v)] - p[size_t(v)].dot(a) * a).normalized();
    p[size_t(v)] = std::cos(hole_angle) * a + std::sin(hole_angle) * w;
  }
  std::vector<std::set<int32_t>> neighbours(p.size());
  for (const auto& [e, n] : edge_use) {
    neighbours[size_t(e.first)].insert(e.second);
    neighbours[size_t(e.second)].insert(e.first);
  }
  for (int iteration = 0; iteration < 5 && !holes.empty(); ++iteration) {
    std::vector<Vector3d> next = p;
    for (size_t v = 0; v < p.size(); ++v) {
      if (rim.count(int32_t(v)) || neighbours[v].empty()) continue;
      if (p[v].dot(nearest_hole(p[v])) < std::cos(hole_angle + 0.3)) continue;
      Vector3d mean = Vector3d::Zero();
      for (int32_t w : neighbours[v]) mean += p[size_t(w)];
      next[v] = mean.normalized();
    }
    p = std::move(next);
  }
  return from_lists(p, kept);
}

std::vector<Vector3d> three_holes() {
  return {{1, 0, 0}, {-0.5, std::sqrt(0.75), 0}, {-0.5, -std::sqrt(0.75), 0}};
}
std::vector<Vector3d> four_holes() {
  return {{1, 1, 1}, {1, -1, -1}, {-1, 1, -1}, {-1, -1, 1}};
}

int64_t euler(const TriMesh& m) {
  return int64_t(m.n_vertices()) - int64_t(m.n_edges()) + int64_t(m.n_faces());
}

// ---- The tree phantom's junctions ----

struct PhantomPatches {
  std::vector<TriMesh> junctions;  // k >= 3
  std::vector<TriMesh> caps;       // endpoints, k = 1
  std::vector<TriMesh> all;        // every junction and endpoint segment (k = 1 … 4)
  double edge_length = 0;          // mm, the conditioning's target edge length (the pipeline's h)
};

PhantomPatches make_tree_patches() {
  auto p = testing::normalized_phantom(phantom::Preset::kTree);
  const auto ls = levelset::run(p.volume, {levelset::automatic_seed(p.volume)});
  conditioning::Options co;
  co.voxel_size = p.volume.spacing.mean();
  co.check_self_intersections = false;
  const auto conditioned = conditioning::run(isosurface::run(p.volume, ls).mesh, co);
  const TriMesh& mesh = conditioned.mesh;
  const auto seg = segmentation::run(mesh, skeleton::run(mesh).skeleton);
  PhantomPatches out;
  out.edge_length = conditioned.stats.target_edge_length;
  for (size_t i = 0; i < seg.segments.size(); ++i) {
    const auto& s = seg.segments[i];
    if (s.kind != segmentation::Kind::kTube) out.all.push_back(segmentation::extract(seg, int32_t(i)));
    if (s.kind == segmentation::Kind::kJunction && s.interfaces.size() >= 3)
      out.junctions.push_back(segmentation::extract(seg, int32_t(i)));
    if (s.kind == segmentation::Kind::kEndpoint && out.caps.size() < 2)
      out.caps.push_back(segmentation::extract(seg, int32_t(i)));
  }
  return out;
}

const PhantomPatches& tree_patches() {
  static const PhantomPatches patches = make_tree_patches();
  return patches;
}

// A patch's own mean edge length (the pipeline's h for a phantom's patches).
double mean_edge_length(const TriMesh& m) {
  double length = 0;
  for (auto e : m.edges()) length += m.calc_edge_length(e);
  return length / double(m.n_edges());
}

// ---- Checks shared by the tests ----

// |sin 2φ| for the angle φ between unit vectors a and b: 0 when a cross through a contains b.
double sin_double_angle(const Vector3d& a, const Vector3d& b) {
  return 2 * a.cross(b).norm() * std::abs(a.dot(b));
}

// Largest angle (degrees) between a boundary face's cross and its boundary edge, over faces with
// exactly one boundary edge.
double boundary_misalignment_degrees(const TriMesh& m, const CrossField& field) {
  double worst = 0;
  for (auto f : m.faces()) {
    int boundary = 0;
    OpenMesh::SmartHalfedgeHandle edge;
    for (auto h : f.halfedges())
      if (h.opp().is_boundary()) {
        ++boundary;
        edge = h;
      }
    if (boundary != 1) continue;
    const auto d = m.calc_edge_vector(edge);
    const Vector3d e = Vector3d(d[0], d[1], d[2]).normalized();
    const Vector3d c = junctions::direction(field, f.idx());
    // The cross aligns when one branch is parallel or perpendicular to e: |sin 2φ| = 0.
    worst = std::max(worst, sin_double_angle(c, e));
  }
  return std::asin(std::min(1.0, worst)) / 2 * 180 / kPi;
}

int64_t quarter_turn_sum(const CrossField& field) {
  int64_t s = 0;
  for (const auto& x : field.singularities) s += x.quarter_turns;
  return s;
}

// ---- Step 1: the cross field ----

TEST(CrossField, IsConstantOnAFlatSquareWithItsFourCornersAsQuarterSingularities) {
  const TriMesh m = flat_square(12);
  const auto field = junctions::cross_field(m);
  const Vector3d first = junctions::direction(field, 0);
  for (auto f : m.faces()) {
    const Vector3d c = junctions::direction(field, f.idx());
    EXPECT_NEAR(sin_double_angle(c, first), 0, 1e-9)
        << "face " << f.idx() << ": the smoothest aligned field on a square is constant";
  }
  ASSERT_EQ(field.singularities.size(), 4u) << "one per corner";
  for (const auto& s : field.singularities) {
    EXPECT_TRUE(s.on_boundary);
    EXPECT_EQ(s.quarter_turns, 1) << "a 90° corner has index 1/4";
    const auto p = m.point(OpenMesh::VertexHandle(s.vertex));
    EXPECT_TRUE((p[0] == 0 || p[0] == 1) && (p[1] == 0 || p[1] == 1)) << "vertex " << s.vertex;
  }
}

struct NamedPatch {
  std::string name;
  TriMesh mesh;
};

// The tree phantom's junctions, then its caps, named.
std::vector<NamedPatch> named_tree_patches() {
  const auto& patches = tree_patches();
  std::vector<NamedPatch> all;
  for (size_t i = 0; i < patches.junctions.size(); ++i)
    all.push_back({"junction " + std::to_string(i), patches.junctions[i]});
  for (size_t i = 0; i < patches.caps.size(); ++i)
    all.push_back({"cap " + std::to_string(i), patches.caps[i]});
  return all;
}

std::vector<NamedPatch> built_patches() {
  return {{"hemisphere", hemisphere(12)},
          {"three_holes", sphere_with_holes(3, three_holes(), 0.45)},
          {"four_holes", sphere_with_holes(3, four_holes(), 0.4)}};
}

TEST(CrossField, BuiltPatchesHaveTheExpectedTopology) {
  const auto patches = built_patches();
  const std::map<std::string, int64_t> holes{{"hemisphere", 1}, {"three_holes", 3},
                                             {"four_holes", 4}};
  for (const auto& p : patches) {
    const auto rep = mesh::report(mesh::to_soup(p.mesh), nullptr, {false});
    EXPECT_TRUE(rep.manifold && rep.oriented) << p.name;
    EXPECT_EQ(rep.boundary_loops, holes.at(p.name)) << p.name;
    EXPECT_EQ(rep.euler_characteristic, 2 - holes.at(p.name)) << p.name;
    for (auto f : p.mesh.faces()) {  // outward orientation
      const auto n = p.mesh.calc_face_normal(f);
      const auto c = p.mesh.calc_face_centroid(f);
      ASSERT_GT(n | c, 0) << p.name << ": face " << f.idx() << " points inwards";
    }
  }
}

TEST(CrossField, AlignsWithTheBoundaryAndObeysPoincareHopfOnBuiltPatches) {
  for (const auto& p : built_patches()) {
    const auto field = junctions::cross_field(p.mesh);
    EXPECT_LT(boundary_misalignment_degrees(p.mesh, field), 1.0) << p.name;
    EXPECT_EQ(quarter_turn_sum(field), 4 * euler(p.mesh))
        << p.name << ": Σ index = χ = " << euler(p.mesh);
    for (const auto& s : field.singularities) {
      if (s.on_boundary) continue;
      EXPECT_EQ(std::abs(s.quarter_turns), 1)
          << p.name << ": interior singularity at vertex " << s.vertex << " has index "
          << s.quarter_turns << "/4";
    }
  }
}

TEST(CrossField, HemisphereCapHasFourQuarterSingularitiesInside) {
  const TriMesh m = hemisphere(12);
  const auto field = junctions::cross_field(m);
  int64_t inside = 0, boundary = 0;
  for (const auto& s : field.singularities) {
    if (s.on_boundary) {
      ++boundary;
      continue;
    }
    EXPECT_EQ(s.quarter_turns, 1) << "vertex " << s.vertex;
    ++inside;
  }
  EXPECT_EQ(boundary, 0) << "the equator is smooth: no boundary singularity";
  EXPECT_EQ(inside, 4) << "χ = 1 split into four index-1/4 singularities";
}

TEST(CrossField, UnitLengthSmoothingKeepsQuarterSingularitiesAndPoincareHopf) {
  junctions::CrossFieldOptions smoothed;
  smoothed.smoothing_sweeps = 200;
  for (const auto& p : built_patches()) {
    const auto field = junctions::cross_field(p.mesh, smoothed);
    EXPECT_LT(boundary_misalignment_degrees(p.mesh, field), 1.0) << p.name;
    EXPECT_EQ(quarter_turn_sum(field), 4 * euler(p.mesh)) << p.name;
    for (const auto& s : field.singularities) {
      if (s.on_boundary) continue;
      EXPECT_EQ(std::abs(s.quarter_turns), 1) << p.name << ": vertex " << s.vertex;
    }
  }
}

TEST(CrossField, ClosedSphereTakesTheSmallestEigenvectorAndHasIndexTwo) {
  const TriMesh m = sphere_with_holes(2, {}, 0);
  const auto field = junctions::cross_field(m);
  EXPECT_EQ(quarter_turn_sum(field), 8) << "χ(sphere) = 2";
  for (char c : field.constrained) ASSERT_EQ(c, 0);
}

TEST(CrossField, IsDeterministic) {
  const TriMesh m = sphere_with_holes(3, three_holes(), 0.45);
  const auto a = junctions::cross_field(m), b = junctions::cross_field(m);
  EXPECT_EQ(a.theta, b.theta);
  EXPECT_EQ(a.period_jump, b.period_jump);
  ASSERT_EQ(a.singularities.size(), b.singularities.size());
  for (size_t i = 0; i < a.singularities.size(); ++i) {
    EXPECT_EQ(a.singularities[i].vertex, b.singularities[i].vertex);
    EXPECT_EQ(a.singularities[i].quarter_turns, b.singularities[i].quarter_turns);
  }
}

TEST(CrossField, RejectsBadInput) {
  EXPECT_THROW(junctions::cross_field(TriMesh{}), InvalidInput);
  junctions::CrossFieldOptions o;
  o.smoothing_sweeps = -1;
  EXPECT_THROW(junctions::cross_field(flat_square(2), o), InvalidInput);
  TriMesh lone = from_lists({{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}, {{0, 1, 2}});
  EXPECT_THROW(junctions::cross_field(lone), InvalidInput) << "three boundary edges";
}

TEST(CrossField, AlignsWithTheInterfacesOfTheTreePhantomsJunctionsAndCaps) {
  const auto& patches = tree_patches();
  ASSERT_FALSE(patches.junctions.empty()) << "the tree phantom has a junction with k >= 3";
  ASSERT_FALSE(patches.caps.empty());
  std::vector<const TriMesh*> all;
  for (const auto& m : patches.junctions) all.push_back(&m);
  for (const auto& m : patches.caps) all.push_back(&m);
  for (const TriMesh* m : all) {
    const auto t0 = std::chrono::steady_clock::now();
    const auto field = junctions::cross_field(*m);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf("[ junctions ] cross field of a %zu-face patch (χ = %lld): %zu singularities, "
                "%.3f s\n",
                m->n_faces(), (long long)euler(*m), field.singularities.size(), s);
    EXPECT_LT(boundary_misalignment_degrees(*m, field), 1.0);
    EXPECT_EQ(quarter_turn_sum(field), 4 * euler(*m)) << "Poincaré–Hopf";
  }
}

// ---- Step 2: the cut graph ----

void expect_disk_through_singularities(const std::string& name, const TriMesh& m) {
  const auto field = junctions::cross_field(m);
  const auto cut = junctions::cut_graph(m, field);
  const TriMesh disk = junctions::cut_open(m, cut);
  const auto rep = mesh::report(mesh::to_soup(disk), nullptr, {false});
  EXPECT_EQ(rep.components, 1) << name;
  EXPECT_TRUE(rep.manifold && rep.oriented) << name;
  EXPECT_EQ(rep.euler_characteristic, 1) << name << ": the cut patch is a disk";
  EXPECT_EQ(rep.boundary_loops, 1) << name;
  // Every singularity is on the cut (or the boundary).
  std::vector<char> on_cut(m.n_vertices(), 0);
  for (auto e : m.edges())
    if (cut.cut[size_t(e.idx())]) on_cut[size_t(e.v0().idx())] = on_cut[size_t(e.v1().idx())] = 1;
  for (const auto& s : field.singularities)
    EXPECT_TRUE(on_cut[size_t(s.vertex)]) << name << ": singularity " << s.vertex << " not cut";
  // The combed field is continuous across every uncut edge, and still the same crosses.
  for (auto e : m.edges()) {
    if (cut.cut[size_t(e.idx())]) continue;
    EXPECT_EQ(cut.rotation[size_t(e.idx())], 0) << name << ": uncut edge " << e.idx();
  }
  for (auto f : m.faces()) {
    const double turns = (cut.field.theta[size_t(f.idx())] - field.theta[size_t(f.idx())]) /
                         (kPi / 2);
    EXPECT_NEAR(turns, std::round(turns), 1e-9) << name << ": combing turns by quarters only";
  }
  EXPECT_EQ(quarter_turn_sum(cut.field), quarter_turn_sum(field));
  EXPECT_EQ(disk.n_vertices(), cut.wedge_vertex.size());
}

TEST(CutGraph, CutsBuiltPatchesIntoADiskThroughEverySingularity) {
  for (const auto& p : built_patches()) expect_disk_through_singularities(p.name, p.mesh);
  expect_disk_through_singularities("flat_square", flat_square(8));
}

TEST(CutGraph, CutsTheTreePhantomsJunctionsIntoDisks) {
  const auto& patches = tree_patches();
  for (size_t i = 0; i < patches.junctions.size(); ++i)
    expect_disk_through_singularities("junction " + std::to_string(i), patches.junctions[i]);
  for (size_t i = 0; i < patches.caps.size(); ++i)
    expect_disk_through_singularities("cap " + std::to_string(i), patches.caps[i]);
}

TEST(CutGraph, DiskKeepsOnlyTheBoundaryWhenThereIsNoInteriorSingularity) {
  const TriMesh m = flat_square(8);
  const auto cut = junctions::cut_graph(m, junctions::cross_field(m));
  EXPECT_EQ(cut.cut_edges, 0) << "a disk without interior singularities needs no cut";
  EXPECT_EQ(cut.wedge_vertex.size(), m.n_vertices());
}

TEST(CutGraph, RejectsAClosedPatch) {
  const TriMesh m = sphere_with_holes(1, {}, 0);
  EXPECT_THROW(junctions::cut_graph(m, junctions::cross_field(m)), InvalidInput);
}


// ---- Step 3: the parametrisation ----

struct ParamCheck {
  junctions::Parametrisation param;
  double transition_residual = 0;   // |t at v1 − t at v0| and |R^r x_B + t − x_A|, worst
  double translation_fraction = 0;  // distance of t to the nearest integer, worst
  double singular_fraction = 0;     // distance of singular (u, v) to the integers, worst
  double boundary_residual = 0;     // |Δ| of the constant coordinate along a boundary edge
  double boundary_fraction = 0;     // distance of that coordinate to the integers, worst
  int64_t flipped = 0;              // faces with (u, v) signed area ≤ 0
  double mean_gradient = 0;         // area-weighted mean of |∇u| · h
  int64_t singular_corners = 0, transitions = 0;
};

Vector3d to_eigen_point(const OpenMesh::Vec3d& p) { return {p[0], p[1], p[2]}; }

double fraction(double x) { return std::abs(x - std::round(x)); }

Eigen::Vector2d quarter_turn(Eigen::Vector2d x, int32_t r) {
  for (int k = 0; k < r; ++k) x = Eigen::Vector2d(-x.y(), x.x());
  return x;
}

// Parametrises `m` at edge length h and measures every MIQ constraint from the corner (u, v)
// alone (the result's own statistics are not used).
ParamCheck check_parametrisation(const TriMesh& m, double h,
                                 junctions::Rounding rounding = junctions::Rounding::kGreedy) {
  const auto field = junctions::cross_field(m);
  const auto cut = junctions::cut_graph(m, field);
  junctions::ParametrisationOptions options;
  options.target_edge_length = h;
  options.rounding = rounding;
  ParamCheck out;
  out.param = junctions::parametrise(m, field, cut, options);
  const auto& uv = out.param.corner_uv;
  auto corner = [&](OpenMesh::FaceHandle f, OpenMesh::VertexHandle v) {
    int k = 0;
    for (auto w : m.fv_range(f)) {
      if (w == v) return size_t(3 * f.idx() + k);
      ++k;
    }
    return size_t(0);
  };
  for (auto e : m.edges()) {
    if (!cut.cut[size_t(e.idx())] || m.is_boundary(e)) continue;
    ++out.transitions;
    const auto h0 = m.halfedge_handle(e, 0), h1 = m.halfedge_handle(e, 1);
    const auto f0 = m.face_handle(h0), f1 = m.face_handle(h1);
    const int32_t r = cut.rotation[size_t(e.idx())];
    const auto v0 = m.from_vertex_handle(h0), v1 = m.to_vertex_handle(h0);
    const Eigen::Vector2d t0 = uv[corner(f0, v0)] - quarter_turn(uv[corner(f1, v0)], r);
    const Eigen::Vector2d t1 = uv[corner(f0, v1)] - quarter_turn(uv[corner(f1, v1)], r);
    out.transition_residual = std::max(out.transition_residual, (t1 - t0).cwiseAbs().maxCoeff());
    out.translation_fraction =
        std::max({out.translation_fraction, fraction(t0.x()), fraction(t0.y())});
  }
  std::vector<char> singular(m.n_vertices(), 0);
  for (const auto& s : cut.field.singularities) singular[size_t(s.vertex)] = 1;
  for (size_t c = 0; c < cut.corner_wedge.size(); ++c)
    if (singular[size_t(cut.wedge_vertex[size_t(cut.corner_wedge[c])])]) {
      ++out.singular_corners;
      out.singular_fraction =
          std::max({out.singular_fraction, fraction(uv[c].x()), fraction(uv[c].y())});
    }
  for (auto hb : m.halfedges()) {
    if (!m.is_boundary(hb)) continue;
    const auto h1 = m.opposite_halfedge_handle(hb);
    const auto f = m.face_handle(h1);
    const Eigen::Vector2d a = uv[corner(f, m.from_vertex_handle(h1))];
    const Eigen::Vector2d b = uv[corner(f, m.to_vertex_handle(h1))];
    const int c = std::abs(a.x() - b.x()) < std::abs(a.y() - b.y()) ? 0 : 1;  // the constant one
    out.boundary_residual = std::max(out.boundary_residual, std::abs(a[c] - b[c]));
    out.boundary_fraction = std::max(out.boundary_fraction, fraction(a[c]));
  }
  double area_sum = 0, gradient_sum = 0;
  for (auto f : m.faces()) {
    const size_t c = 3 * size_t(f.idx());
    const Eigen::Vector2d a = uv[c + 1] - uv[c], b = uv[c + 2] - uv[c];
    out.flipped += a.x() * b.y() - a.y() * b.x() <= 0;
    std::array<Vector3d, 3> p;
    int k = 0;
    for (auto v : m.fv_range(f)) {
      const auto q = m.point(v);
      p[size_t(k++)] = Vector3d(q[0], q[1], q[2]);
    }
    const Vector3d n2 = (p[1] - p[0]).cross(p[2] - p[0]);
    const double area = n2.norm() / 2;
    Vector3d grad = Vector3d::Zero();
    for (int j = 0; j < 3; ++j)
      grad += uv[c + size_t(j)].x() * n2.normalized().cross(p[size_t((j + 2) % 3)] -
                                                            p[size_t((j + 1) % 3)]) /
              (2 * area);
    area_sum += area;
    gradient_sum += area * grad.norm() * h;
  }
  out.mean_gradient = gradient_sum / area_sum;
  return out;
}

double bbox_diagonal(const TriMesh& m) {
  Vector3d lo = Vector3d::Constant(1e300), hi = -lo;
  for (auto v : m.vertices()) {
    const auto p = m.point(v);
    lo = lo.cwiseMin(Vector3d(p[0], p[1], p[2]));
    hi = hi.cwiseMax(Vector3d(p[0], p[1], p[2]));
  }
  return (hi - lo).norm();
}

void expect_integer_grid_map(const std::string& name, const ParamCheck& c) {
  EXPECT_LT(c.transition_residual, 1e-9) << name << ": seamless transitions";
  EXPECT_LT(c.translation_fraction, 1e-9) << name << ": integer translations";
  EXPECT_LT(c.singular_fraction, 1e-9) << name << ": singularities on integer points";
  EXPECT_LT(c.boundary_residual, 1e-9) << name << ": interfaces are iso-lines";
  EXPECT_LT(c.boundary_fraction, 1e-9) << name << ": interfaces on integer iso-lines";
  EXPECT_LT(c.param.max_constraint_residual, 1e-9) << name;
  EXPECT_EQ(c.flipped, 0) << name << ": no flipped triangle in (u, v)";
  EXPECT_EQ(c.param.flipped_faces, c.flipped) << name;
  EXPECT_NEAR(c.mean_gradient, 1.0, 0.2) << name << ": |∇u| ≈ 1/h on average";
  EXPECT_GE(c.param.energy, c.param.relaxed_energy - 1e-9) << name << ": rounding adds energy";
}

TEST(Parametrisation, IsTheExactIntegerGridOnAFlatSquare) {
  const TriMesh m = flat_square(8);
  const auto c = check_parametrisation(m, 0.25);
  expect_integer_grid_map("flat_square", c);
  EXPECT_LT(c.param.energy, 1e-12) << "the field is constant and the square is 4 × 4 cells";
  EXPECT_NEAR(c.mean_gradient, 1.0, 1e-9);
  EXPECT_EQ(c.singular_corners, 6) << "the four corners, in 2 + 1 + 1 + 2 faces";
}

TEST(Parametrisation, HemisphereCapIsAnIntegerGridMap) {
  const TriMesh m = hemisphere(12);
  const auto c = check_parametrisation(m, bbox_diagonal(m) / 8);
  std::printf("[ junctions ] hemisphere: %zu faces, %lld transitions, %lld of %lld integers "
              "rounded, %lld solves, energy %.4g (relaxed %.4g), %.3f s\n",
              m.n_faces(), (long long)c.transitions, (long long)c.param.rounded,
              (long long)c.param.integer_quantities, (long long)c.param.solves, c.param.energy,
              c.param.relaxed_energy, c.param.seconds);
  EXPECT_GT(c.transitions, 0) << "four interior singularities need cuts";
  EXPECT_GT(c.singular_corners, 0);
  expect_integer_grid_map("hemisphere", c);
}

// True when a singularity of the patch's cross field is a neighbour of a boundary vertex.
bool has_singularity_next_to_an_interface(const TriMesh& m) {
  for (const auto& s : junctions::cross_field(m).singularities)
    for (auto w : m.vv_range(OpenMesh::VertexHandle(s.vertex)))
      if (m.is_boundary(w)) return true;
  return false;
}

// True when two interfaces of the patch come closer than h (vertex to vertex): no room for a row
// of quads between them.
bool has_interfaces_closer_than(const TriMesh& m, double h) {
  const auto loops = junctions::boundary_loops(m);
  for (size_t i = 0; i < loops.size(); ++i)
    for (size_t j = i + 1; j < loops.size(); ++j)
      for (int32_t a : loops[i])
        for (int32_t b : loops[j])
          if ((m.point(OpenMesh::VertexHandle(a)) - m.point(OpenMesh::VertexHandle(b))).norm() < h)
            return true;
  return false;
}

TEST(Parametrisation, TreePhantomsJunctionsAndCapsAreIntegerGridMaps) {
  const auto& patches = tree_patches();
  ASSERT_FALSE(patches.junctions.empty());
  const std::vector<NamedPatch> all = named_tree_patches();
  int64_t fold_free = 0;
  for (const auto& p : all) {
    const TriMesh& m = p.mesh;
    const double h = bbox_diagonal(m) / 8;
    const auto c = check_parametrisation(m, h);
    const auto rep = mesh::report(mesh::to_soup(m), nullptr, {false});
    const bool next_to_interface =
        has_singularity_next_to_an_interface(m) || has_interfaces_closer_than(m, h);
    std::printf("[ junctions ] %s: %zu faces, %lld interfaces, %lld transitions, %lld of %lld "
                "integers rounded, %lld stiffening passes, %lld solves, energy %.4g (relaxed "
                "%.4g), %lld folded, worst residual %.1e, worst integer offset %.1e, %.3f s\n",
                p.name.c_str(), m.n_faces(), (long long)rep.boundary_loops,
                (long long)c.transitions, (long long)c.param.rounded,
                (long long)c.param.integer_quantities, (long long)c.param.stiffening_iterations,
                (long long)c.param.solves, c.param.energy, c.param.relaxed_energy,
                (long long)c.flipped,
                std::max({c.transition_residual, c.boundary_residual,
                          c.param.max_constraint_residual}),
                std::max({c.translation_fraction, c.singular_fraction, c.boundary_fraction}),
                c.param.seconds);
    EXPECT_LT(c.transition_residual, 1e-9) << p.name;
    EXPECT_LT(c.translation_fraction, 1e-9) << p.name;
    EXPECT_LT(c.singular_fraction, 1e-9) << p.name;
    EXPECT_LT(c.boundary_residual, 1e-9) << p.name;
    EXPECT_LT(c.boundary_fraction, 1e-9) << p.name;
    // Rounding and stiffening stretch the map on these small phantom patches (seen up to 1.2).
    EXPECT_NEAR(c.mean_gradient, 1.0, 0.3) << p.name << ": |∇u| ≈ 1/h on average";
    if (next_to_interface) {
      // Known limitation: a singularity one ring from an interface cannot sit on its own integer
      // point without folding its ring, nor can quads fit between two interfaces closer than h
      // (this test's h is an eighth of the patch's diagonal, coarser than the pipeline's, which
      // keeps interfaces an edge apart); the folds stay few (the patches come from the phantom's
      // skeleton, which is not bit-reproducible between processes, so the bound has slack).
      EXPECT_LE(double(c.flipped), 0.03 * double(m.n_faces())) << p.name;
    } else {
      EXPECT_EQ(c.flipped, 0) << p.name << ": no flipped triangle in (u, v)";
      ++fold_free;
    }
  }
  EXPECT_GE(fold_free, 2) << "at least two phantom junctions/caps have their singularities "
                             "away from the interfaces";
}

// The patches built in code and the tree phantom's junction patches.
std::vector<NamedPatch> built_and_tree_patches() {
  std::vector<NamedPatch> all = built_patches();
  const auto& patches = tree_patches();
  for (size_t i = 0; i < patches.junctions.size(); ++i)
    all.push_back({"junction " + std::to_string(i), patches.junctions[i]});
  return all;
}

// Steps 1–2 on a patch, and step 3's options for one rounding pass at h = diagonal / 10.
std::pair<junctions::CrossField, junctions::CutGraph> field_and_cut(const TriMesh& m) {
  auto field = junctions::cross_field(m);
  auto cut = junctions::cut_graph(m, field);
  return {std::move(field), std::move(cut)};
}
junctions::ParametrisationOptions one_pass_options(const TriMesh& m) {
  junctions::ParametrisationOptions o;
  o.target_edge_length = bbox_diagonal(m) / 10;
  o.stiffening_iterations = 0;
  return o;
}

// Batched rounding: many quantities per solve, and the number of solves bounded per pass
// (1 relaxed + ≤ 2 orders × (12 + 3 classes) + 5 stiffened re-solves) whatever the patch size.
TEST(Parametrisation, RoundsManyQuantitiesPerSolveWithBoundedSolves) {
  const std::vector<NamedPatch> all = built_and_tree_patches();
  int64_t batched = 0;
  for (const auto& p : all) {
    const TriMesh& m = p.mesh;
    const auto [field, cut] = field_and_cut(m);
    auto o = one_pass_options(m);
    const auto one_pass = junctions::parametrise(m, field, cut, o);
    o.stiffening_iterations = 10;
    const auto all_passes = junctions::parametrise(m, field, cut, o);
    std::printf("[ junctions ] %s: %lld rounded in %lld solves (one pass), %lld solves with "
                "stiffening, %.3f s\n",
                p.name.c_str(), (long long)one_pass.rounded, (long long)one_pass.solves,
                (long long)all_passes.solves, all_passes.seconds);
    EXPECT_LE(one_pass.solves, 1 + 2 * (12 + 3) + 5) << p.name;
    EXPECT_LE(all_passes.solves, 150 + 1 + 2 * (12 + 3) + 5) << p.name << ": the solve cap";
    batched += one_pass.solves < one_pass.rounded + 1;
  }
  EXPECT_GE(batched, 2) << "some solves round several quantities";
}

// The rounding solves go through one factorisation per pass and the Schur complement of the
// fixed integers: the same integers, (u, v) and energy as factorising the eliminated system for
// every solve, with a factorisation only for the stiffened re-solves.
TEST(Parametrisation, SchurComplementSolvesMatchFactorisingEverySolve) {
  const std::vector<NamedPatch> all = built_and_tree_patches();
  int64_t reused = 0;
  for (const auto& p : all) {
    const TriMesh& m = p.mesh;
    const auto [field, cut] = field_and_cut(m);
    auto o = one_pass_options(m);
    const auto schur = junctions::parametrise(m, field, cut, o);
    o.solves = junctions::RoundingSolves::kFactorise;
    const auto full = junctions::parametrise(m, field, cut, o);
    std::printf("[ junctions ] %s: %lld solves, %lld factorised (%lld with every solve "
                "factorised), %.3f s vs %.3f s\n",
                p.name.c_str(), (long long)schur.solves, (long long)schur.full_solves,
                (long long)full.full_solves, schur.seconds, full.seconds);
    EXPECT_EQ(full.full_solves, full.solves) << p.name;
    EXPECT_EQ(schur.full_solves, schur.stiffened_solves)
        << p.name << ": only the stiffened re-solves factorise";
    EXPECT_EQ(schur.solves, full.solves) << p.name << ": the same rounding path";
    EXPECT_EQ(schur.rounded, full.rounded) << p.name;
    EXPECT_EQ(schur.flipped_faces, full.flipped_faces) << p.name;
    EXPECT_NEAR(schur.energy, full.energy, 1e-6 * (1 + full.energy)) << p.name;
    ASSERT_EQ(schur.corner_uv.size(), full.corner_uv.size()) << p.name;
    double uv_difference = 0;
    for (size_t c = 0; c < full.corner_uv.size(); ++c)
      uv_difference =
          std::max(uv_difference, (schur.corner_uv[c] - full.corner_uv[c]).cwiseAbs().maxCoeff());
    EXPECT_LT(uv_difference, 1e-6) << p.name << ": the same minimiser";
    EXPECT_LT(schur.max_constraint_residual, 1e-9) << p.name;
    reused += schur.full_solves < schur.solves;
  }
  EXPECT_EQ(reused, int64_t(all.size())) << "every patch reuses its factorisation";
}

TEST(Parametrisation, RelaxedSolutionSatisfiesTheEqualitiesWithoutIntegers) {
  const TriMesh m = hemisphere(12);
  const auto c = check_parametrisation(m, bbox_diagonal(m) / 8, junctions::Rounding::kNone);
  EXPECT_LT(c.transition_residual, 1e-9);
  EXPECT_LT(c.boundary_residual, 1e-9);
  EXPECT_EQ(c.param.rounded, 0);
  EXPECT_EQ(c.param.solves, 1);
  EXPECT_NEAR(c.param.energy, c.param.relaxed_energy, 1e-12);
}

TEST(Parametrisation, RejectsANonPositiveEdgeLength) {
  const TriMesh m = flat_square(2);
  const auto field = junctions::cross_field(m);
  const auto cut = junctions::cut_graph(m, field);
  EXPECT_THROW(junctions::parametrise(m, field, cut, {}), InvalidInput) << "h = 0 by default";
  junctions::ParametrisationOptions o;
  o.target_edge_length = -1;
  EXPECT_THROW(junctions::parametrise(m, field, cut, o), InvalidInput);
  o.target_edge_length = 0.5;
  EXPECT_THROW(junctions::parametrise(flat_square(3), field, cut, o), InvalidInput)
      << "cut graph of another patch";
  o.stiffening_iterations = 101;
  EXPECT_THROW(junctions::parametrise(m, field, cut, o), InvalidInput);
}


// ---- Step 4 and the mesher: quad extraction, mesh_junction ----

struct MeshCheck {
  junctions::JunctionMesh result;
  double worst_boundary_offset = 0;  // mm, output boundary vertex to the patch polylines
  int64_t non_quads = 0;
  int64_t euler = 0, boundary_loops = 0;
  bool manifold = false, oriented = false;
};

double distance_to_segment(const Vector3d& p, const Vector3d& a, const Vector3d& b) {
  const Vector3d e = b - a;
  const double t = std::clamp((p - a).dot(e) / e.squaredNorm(), 0.0, 1.0);
  return (p - (a + t * e)).norm();
}

// Measures a junction mesher's result for patch `m` independently of its own statistics.
MeshCheck measure(const TriMesh& m, junctions::JunctionMesh result) {
  MeshCheck out;
  out.result = std::move(result);
  const PolyMesh& q = out.result.mesh;
  const auto rep = mesh::report(mesh::to_soup(q), nullptr, {false});
  out.manifold = rep.manifold;
  out.oriented = rep.oriented;
  out.euler = rep.euler_characteristic;
  out.boundary_loops = rep.boundary_loops;
  for (auto f : q.faces()) out.non_quads += q.valence(f) != 4;
  for (const auto& loop : out.result.boundary)
    for (int32_t v : loop) {
      const auto p = to_eigen_point(q.point(PolyMesh::VertexHandle(v)));
      double best = 1e300;
      for (auto hb : m.halfedges())
        if (m.is_boundary(hb))
          best = std::min(best, distance_to_segment(
                                    p, to_eigen_point(m.point(m.from_vertex_handle(hb))),
                                    to_eigen_point(m.point(m.to_vertex_handle(hb)))));
      out.worst_boundary_offset = std::max(out.worst_boundary_offset, best);
    }
  return out;
}

// Meshes `m` by MIQ at edge length h and measures the result.
MeshCheck check_mesh(const TriMesh& m, double h) {
  junctions::JunctionOptions o;
  o.target_edge_length = h;
  return measure(m, junctions::mesh_junction(m, junctions::boundary_loops(m), o));
}

void print_mesh(const std::string& name, const TriMesh& m, const MeshCheck& c, double h) {
  const auto& s = c.result.stats;
  std::printf("[ junctions ] mesh %s: %zu triangles → %lld faces (%lld quads, %lld other), "
              "%lld singularities, %lld folded uv, %lld inverted, min scaled Jacobian %.3f, "
              "Hausdorff %.3f h, %.3f s (param %.3f s)%s%s\n",
              name.c_str(), m.n_faces(), (long long)s.faces, (long long)s.quads,
              (long long)s.other_faces, (long long)s.singularities, (long long)s.flipped_uv_faces,
              (long long)s.inverted_faces, s.min_scaled_jacobian,
              s.hausdorff / h, s.seconds, s.parametrisation_seconds,
              c.result.failure.empty() ? "" : ": ", c.result.failure.c_str());
}

// The properties every valid junction mesh has, measured from the mesh itself.
void expect_valid_junction_mesh(const std::string& name, const TriMesh& m, const MeshCheck& c,
                                double h, double hausdorff_bound = 0.25) {
  const auto& r = c.result;
  EXPECT_EQ(r.failure, "") << name;
  const int64_t k = int64_t(junctions::boundary_loops(m).size());
  EXPECT_GT(r.stats.faces, 0) << name;
  EXPECT_EQ(c.non_quads, 0) << name << ": all faces quads";
  EXPECT_EQ(r.stats.quads, r.stats.faces) << name;
  EXPECT_EQ(r.stats.inverted_faces, 0) << name << ": no inverted quad";
  EXPECT_GT(r.stats.min_scaled_jacobian, 0) << name;
  EXPECT_TRUE(c.manifold && c.oriented) << name;
  EXPECT_EQ(c.euler, 2 - k) << name << ": χ = 2 − k";
  EXPECT_EQ(c.boundary_loops, k) << name;
  EXPECT_LE(c.worst_boundary_offset, 1e-9 * h) << name << ": boundary vertices on the polylines";
  EXPECT_LE(r.stats.hausdorff, hausdorff_bound * h) << name << ": Hausdorff to the patch";
  ASSERT_EQ(int64_t(r.boundary.size()), k) << name;
  const PolyMesh& q = r.mesh;
  for (size_t i = 0; i < r.boundary.size(); ++i) {
    const auto& loop = r.boundary[i];
    EXPECT_GE(loop.size(), 3u) << name << ": interface " << i;
    for (size_t j = 0; j < loop.size(); ++j) {
      const auto he = q.find_halfedge(PolyMesh::VertexHandle(loop[j]),
                                      PolyMesh::VertexHandle(loop[(j + 1) % loop.size()]));
      EXPECT_TRUE(he.is_valid() && q.is_boundary(he))
          << name << ": interface " << i << " vertices " << j << ", " << j + 1
          << " are not consecutive along the quad mesh's boundary";
    }
  }
}

TEST(QuadExtraction, FlatSquareGivesTheExactGrid) {
  const TriMesh m = flat_square(8);
  const auto field = junctions::cross_field(m);
  const auto cut = junctions::cut_graph(m, field);
  junctions::ParametrisationOptions o;
  o.target_edge_length = 0.25;
  const auto param = junctions::parametrise(m, field, cut, o);
  const auto q = junctions::extract_quads(m, cut, param);
  EXPECT_EQ(q.failure, "");
  EXPECT_EQ(q.mesh.n_vertices(), 25u) << "5 × 5 integer points";
  EXPECT_EQ(q.mesh.n_faces(), 16u) << "4 × 4 cells";
  EXPECT_EQ(q.quads, 16);
  int64_t on_boundary = 0;
  for (size_t v = 0; v < q.mesh.n_vertices(); ++v) {
    const auto p = q.mesh.point(PolyMesh::VertexHandle(int(v)));
    EXPECT_NEAR(p[0] * 4, std::round(p[0] * 4), 1e-12) << "vertex " << v << " on the grid";
    EXPECT_NEAR(p[1] * 4, std::round(p[1] * 4), 1e-12) << "vertex " << v << " on the grid";
    const bool boundary = p[0] < 1e-12 || p[0] > 1 - 1e-12 || p[1] < 1e-12 || p[1] > 1 - 1e-12;
    EXPECT_EQ(q.boundary_halfedge[v] >= 0, boundary) << "vertex " << v;
    on_boundary += boundary;
  }
  EXPECT_EQ(on_boundary, 16);
  for (auto f : q.mesh.faces()) {
    const auto n = q.mesh.calc_face_normal(f);
    EXPECT_GT(n[2], 0.99) << "face " << f.idx() << " oriented as the square (+z)";
  }
}

// flat_square(8) with an ear below bottom edge `i`: a boundary vertex M slightly below the edge's
// midpoint whose only triangle (a, M, b) has two boundary edges, so a–b becomes a chord. Both ear
// edges lie on the bottom interface's iso-line v = 0, so the ear's uv image is degenerate.
TriMesh square_with_ear(int i) {
  const TriMesh square = flat_square(8);
  std::vector<Vector3d> p;
  std::vector<std::array<int32_t, 3>> f;
  for (auto v : square.vertices()) p.push_back(to_eigen_point(square.point(v)));
  for (auto face : square.faces()) {
    std::array<int32_t, 3> t{};
    int k = 0;
    for (auto v : square.fv_range(face)) t[size_t(k++)] = v.idx();
    f.push_back(t);
  }
  auto at = [&](double x) {  // the bottom-edge vertex at (x, 0)
    for (size_t v = 0; v < p.size(); ++v)
      if (std::abs(p[v].x() - x) < 1e-12 && std::abs(p[v].y()) < 1e-12) return int32_t(v);
    return int32_t(-1);
  };
  const int32_t a = at(i / 8.0), b = at((i + 1) / 8.0);
  p.emplace_back((i + 0.5) / 8, -0.02, 0);
  f.push_back({b, a, int32_t(p.size() - 1)});
  return from_lists(p, f);
}

double uv_area2(const junctions::Parametrisation& param, int32_t f) {
  const auto &a = param.corner_uv[size_t(3 * f)], &b = param.corner_uv[size_t(3 * f + 1)],
             &c = param.corner_uv[size_t(3 * f + 2)];
  return (b - a).x() * (c - a).y() - (b - a).y() * (c - a).x();
}

// A trace along an interface through a boundary vertex whose last fan face is degenerate (the
// ear): the direction along the interface closes the sector of the face before it. Before, no
// face of the fan had it, and the trace "left the patch" / "arrived from a direction it does not
// have" (the phantom tree's junction, AVM patches).
TEST(QuadExtraction, TracesAlongAnInterfacePastADegenerateEarTriangle) {
  for (int i : {1, 2, 5}) {
    const TriMesh m = square_with_ear(i);
    const auto field = junctions::cross_field(m);
    const auto cut = junctions::cut_graph(m, field);
    junctions::ParametrisationOptions o;
    o.target_edge_length = 0.25;
    const auto param = junctions::parametrise(m, field, cut, o);
    const int32_t ear = int32_t(m.n_faces()) - 1;
    ASSERT_NEAR(uv_area2(param, ear), 0, 1e-9) << "ear " << i << ": its uv image is degenerate";
    const auto q = junctions::extract_quads(m, cut, param);
    EXPECT_EQ(q.failure, "") << "ear below edge " << i;
    EXPECT_EQ(q.mesh.n_vertices(), 25u) << "ear below edge " << i << ": 5 × 5 integer points";
    EXPECT_EQ(q.quads, 16) << "ear below edge " << i;
  }
}

// mesh_junction splits chords first, so no triangle has three interface corners: the ear becomes
// two triangles with an interior corner each, and the result is the valid 4 × 4 grid.
TEST(JunctionMesher, SplitsChordsSoAnEarOnTheInterfaceMeshesValidly) {
  for (int i : {1, 2, 5}) {
    const TriMesh m = square_with_ear(i);
    const auto c = check_mesh(m, 0.25);
    const std::string name = "square with an ear below edge " + std::to_string(i);
    print_mesh(name, m, c, 0.25);
    expect_valid_junction_mesh(name, m, c, 0.25);
    EXPECT_EQ(c.result.stats.quads, 16) << name;
    EXPECT_EQ(c.result.stats.flipped_uv_faces, 0) << name << ": no degenerate or folded triangle";
  }
}

TEST(JunctionMesher, BuiltPatchesBecomeValidQuadMeshes) {
  for (const auto& p : built_patches()) {
    const double h = bbox_diagonal(p.mesh) / 10;
    const auto c = check_mesh(p.mesh, h);
    print_mesh(p.name, p.mesh, c, h);
    expect_valid_junction_mesh(p.name, p.mesh, c, h);
    EXPECT_GT(c.result.stats.singularities, 0) << p.name;
  }
}

// The phantom's patches come from the whole upstream chain; a patch the method cannot mesh must
// say why (the pipeline then falls back), and most must succeed.
TEST(JunctionMesher, TreePhantomsJunctionsAndCapsBecomeValidQuadMeshesOrSayWhyNot) {
  const std::vector<NamedPatch> all = named_tree_patches();
  int64_t valid = 0;
  for (const auto& p : all) {
    const double h = bbox_diagonal(p.mesh) / 10;
    const auto c = check_mesh(p.mesh, h);
    print_mesh(p.name, p.mesh, c, h);
    if (!c.result.failure.empty()) {
      EXPECT_NE(c.result.failure.find_first_not_of(' '), std::string::npos);
      continue;
    }
    ++valid;
    expect_valid_junction_mesh(p.name, p.mesh, c, h, 0.35);
  }
  EXPECT_GE(valid, int64_t(all.size()) - 2) << "at most two phantom patches fail";
}

// At the pipeline's own edge length (the conditioning's, about the triangles' edge length) the
// cross field puts −1/4 singularities one ring from an interface on the 4-interface junction
// (three of its eight); rounded onto the interface's iso-line they collapsed their fan and the
// junction was kept as triangles (quad ratio of the README demo 0.67). Every patch must mesh.
TEST(JunctionMesher, TreePhantomsPatchesAllMeshValidlyAtThePipelinesEdgeLength) {
  const auto& patches = tree_patches();
  ASSERT_GT(patches.edge_length, 0);
  ASSERT_GE(patches.all.size(), 8u) << "the tree phantom has junctions and endpoint caps";
  bool four_interfaces = false;
  for (size_t i = 0; i < patches.all.size(); ++i) {
    const auto& m = patches.all[i];
    const std::string name = "tree patch " + std::to_string(i) + " (" +
                             std::to_string(junctions::boundary_loops(m).size()) + " interfaces)";
    four_interfaces |= junctions::boundary_loops(m).size() == 4;
    const auto c = check_mesh(m, patches.edge_length);
    print_mesh(name, m, c, patches.edge_length);
    EXPECT_EQ(c.result.failure, "") << name << " must mesh validly at h = the pipeline's";
    EXPECT_EQ(c.result.stats.attempts, 1)
        << name << " meshes at h itself, without the retry: " << c.result.stats.first_failure;
    if (!c.result.failure.empty()) continue;
    expect_valid_junction_mesh(name, m, c, patches.edge_length, 0.35);
    EXPECT_EQ(mesh::report(mesh::to_soup(c.result.mesh), nullptr, {false}).inverted_faces, 0)
        << name << ": no concave quad (the pipeline's own check)";
  }
  EXPECT_TRUE(four_interfaces) << "the 4-interface junction is among the patches";
}

// An index +1/2 singularity (the cone's apex) is an integer point in only two quads, with two
// corners of ≈ 180° that invert once flat in 3D (the most common failure on the paper-scale
// phantom's small caps); the extraction merges the two quads.
TEST(JunctionMesher, ConeApexWithAHalfSingularityBecomesValidQuads) {
  for (const double degrees : {25.0, 30.0, 40.0}) {
    const TriMesh m = cone(8, degrees * kPi / 180);
    const std::string name = "cone " + std::to_string(int(degrees)) + "°";
    const auto field = junctions::cross_field(m);
    const bool half = std::any_of(field.singularities.begin(), field.singularities.end(),
                                  [](const auto& s) { return s.quarter_turns == 2; });
    ASSERT_TRUE(half) << name << ": the apex carries an index 1/2 singularity";
    const double h = 0.1;
    const auto c = check_mesh(m, h);
    print_mesh(name, m, c, h);
    // The merged quad spans the apex, whose tip it cuts off: the Hausdorff distance is the tip's
    // height above that quad (≈ h / tan(half-angle) / 3), not the 0.25 h of smooth patches.
    expect_valid_junction_mesh(name, m, c, h, 1.5);
    for (auto v : c.result.mesh.vertices()) {
      if (!c.result.mesh.is_boundary(v)) {
        EXPECT_GE(c.result.mesh.valence(v), 3u) << name << ": interior vertex " << v.idx();
      }
    }
  }
}

// Coarse to fine on the built patches: every result is a valid mesh or names its failure; the
// checks before OpenMesh (faces through a point twice, two-sided faces) keep folds from aborting.
TEST(JunctionMesher, EdgeLengthSweepGivesValidMeshesOrAFailure) {
  int64_t valid = 0, total = 0;
  for (const auto& p : built_patches())
    for (const double divisions : {4.0, 5.0, 7.0, 9.0, 12.0}) {
      const double h = bbox_diagonal(p.mesh) / divisions;
      const auto c = check_mesh(p.mesh, h);
      const std::string name = p.name + " h = diagonal/" + std::to_string(int(divisions));
      ++total;
      if (!c.result.failure.empty()) {
        std::printf("[ junctions ] %s: %s\n", name.c_str(), c.result.failure.c_str());
        continue;
      }
      ++valid;
      expect_valid_junction_mesh(name, p.mesh, c, h, 0.6);  // coarse h: ≤ 0.54 h measured
    }
  std::printf("[ junctions ] edge length sweep: %lld of %lld valid\n", (long long)valid,
              (long long)total);
  EXPECT_GE(2 * valid, total) << "most of the sweep is valid";
  EXPECT_GE(valid, 14) << "with the second retry at 0.6·h (12 of 15 without it)";
}

// The 4-hole sphere at h = diagonal/5 and the 3-hole one at diagonal/4 fail at h and at 0.9·h;
// the second retry at 0.6·h meshes them, and the stats say so. Without it they fail.
TEST(JunctionMesher, RetriesAgainMuchFinerWhenTheRetryFailsOnASmallPatch) {
  const auto patches = built_patches();
  for (const auto& [name, divisions] : {std::pair<std::string, double>{"four_holes", 5.0},
                                        std::pair<std::string, double>{"three_holes", 4.0}}) {
    const auto it = std::find_if(patches.begin(), patches.end(),
                                 [&](const NamedPatch& p) { return p.name == name; });
    ASSERT_NE(it, patches.end());
    const double h = bbox_diagonal(it->mesh) / divisions;
    const auto c = check_mesh(it->mesh, h);
    const std::string label = name + " h = diagonal/" + std::to_string(int(divisions));
    print_mesh(label, it->mesh, c, h);
    EXPECT_EQ(c.result.failure, "") << label;
    EXPECT_EQ(c.result.stats.attempts, 3) << label << ": h and 0.9·h fail";
    EXPECT_NE(c.result.stats.first_failure, "") << label;
    EXPECT_DOUBLE_EQ(c.result.stats.edge_length,
                     junctions::JunctionOptions{}.second_retry_edge_length_scale * h);
    expect_valid_junction_mesh(label + " (second retry)", it->mesh, c, h, 0.6);
    junctions::JunctionOptions one_retry;
    one_retry.target_edge_length = h;
    one_retry.second_retry_edge_length_scale = 0;
    const auto second =
        junctions::mesh_junction(it->mesh, junctions::boundary_loops(it->mesh), one_retry);
    EXPECT_NE(second.failure, "") << label << ": without the second retry the patch fails";
    EXPECT_EQ(second.stats.attempts, 2) << label;
    one_retry.second_retry_edge_length_scale = 0.6;
    one_retry.second_retry_max_faces = int64_t(it->mesh.n_faces()) - 1;
    const auto too_large =
        junctions::mesh_junction(it->mesh, junctions::boundary_loops(it->mesh), one_retry);
    EXPECT_EQ(too_large.stats.attempts, 2) << label << ": over second_retry_max_faces";
  }
}

// The 4-hole sphere at h = diagonal/7 folds at h (a trace gets stuck); the retry at 0.9·h meshes
// it, and the stats say so.
TEST(JunctionMesher, RetriesOnceAtAFinerEdgeLengthWhenTheFirstAttemptFails) {
  const auto patches = built_patches();
  const auto it = std::find_if(patches.begin(), patches.end(),
                               [](const NamedPatch& p) { return p.name == "four_holes"; });
  ASSERT_NE(it, patches.end());
  const double h = bbox_diagonal(it->mesh) / 7;
  const auto c = check_mesh(it->mesh, h);
  print_mesh("four_holes h = diagonal/7", it->mesh, c, h);
  EXPECT_EQ(c.result.stats.attempts, 2) << "the first attempt fails at this h";
  EXPECT_NE(c.result.stats.first_failure, "") << "and says why";
  EXPECT_DOUBLE_EQ(c.result.stats.edge_length,
                   junctions::JunctionOptions{}.retry_edge_length_scale * h);
  junctions::JunctionOptions no_retry;
  no_retry.target_edge_length = h;
  no_retry.retry_max_faces = 0;
  const auto once =
      junctions::mesh_junction(it->mesh, junctions::boundary_loops(it->mesh), no_retry);
  EXPECT_NE(once.failure, "") << "without the retry the patch fails";
  EXPECT_EQ(once.stats.attempts, 1);
  expect_valid_junction_mesh("four_holes h = diagonal/7 (retried)", it->mesh, c, h, 0.6);
  // A patch that meshes at once is not retried.
  const auto& hemisphere = patches.front();
  const double h0 = bbox_diagonal(hemisphere.mesh) / 10;
  const auto first = check_mesh(hemisphere.mesh, h0);
  EXPECT_EQ(first.result.failure, "") << hemisphere.name;
  EXPECT_EQ(first.result.stats.attempts, 1) << hemisphere.name;
  EXPECT_EQ(first.result.stats.edge_length, h0) << hemisphere.name;
}

// The apex of a cone sharper than ~20° carries an index +3/4 singularity: an integer point of
// valence 1 whose edge dangles into the face around it, which then passed its neighbour twice
// ("a face passes … twice", a failure). The extraction drops the dangling edge.
TEST(QuadExtraction, DropsTheDanglingEdgeOfAThreeQuarterSingularity) {
  int64_t three_quarters = 0;
  for (const double degrees : {10.0, 12.0, 15.0, 18.0}) {
    const TriMesh m = cone(8, degrees * kPi / 180);
    const std::string name = "cone " + std::to_string(int(degrees)) + "°";
    const auto field = junctions::cross_field(m);
    if (std::none_of(field.singularities.begin(), field.singularities.end(),
                     [](const auto& s) { return s.quarter_turns == 3; }))
      continue;
    ++three_quarters;
    const double h = 0.1;
    const auto c = check_mesh(m, h);
    print_mesh(name, m, c, h);
    EXPECT_EQ(c.result.failure.find("twice"), std::string::npos)
        << name << ": no face through one point twice";
    // The quads around the apex are a manifold disk (the apex quad may still be inverted in 3D:
    // the retry does not help on a cone this sharp).
    EXPECT_GT(c.result.stats.faces, 0) << name;
    EXPECT_EQ(c.non_quads, 0) << name;
    EXPECT_TRUE(c.manifold) << name;
    EXPECT_EQ(c.euler, 1) << name << ": a disk";
  }
  EXPECT_GT(three_quarters, 0) << "some cone apex has an index 3/4 singularity";
}

TEST(JunctionMesher, IsDeterministicAndThreadSafe) {
  const auto patches = built_patches();
  std::vector<junctions::JunctionMesh> serial, parallel(patches.size());
  std::vector<junctions::JunctionOptions> options(patches.size());
  for (size_t i = 0; i < patches.size(); ++i) {
    options[i].target_edge_length = bbox_diagonal(patches[i].mesh) / 10;
    serial.push_back(junctions::mesh_junction(patches[i].mesh,
                                              junctions::boundary_loops(patches[i].mesh),
                                              options[i]));
  }
  std::vector<std::thread> threads;
  for (size_t i = 0; i < patches.size(); ++i)
    threads.emplace_back([&, i] {
      parallel[i] = junctions::mesh_junction(patches[i].mesh,
                                             junctions::boundary_loops(patches[i].mesh),
                                             options[i]);
    });
  for (auto& t : threads) t.join();
  for (size_t i = 0; i < patches.size(); ++i) {
    const auto a = mesh::to_soup(serial[i].mesh), b = mesh::to_soup(parallel[i].mesh);
    EXPECT_EQ(a.points, b.points) << patches[i].name;
    EXPECT_EQ(a.faces, b.faces) << patches[i].name;
    EXPECT_EQ(serial[i].boundary, parallel[i].boundary) << patches[i].name;
    EXPECT_EQ(serial[i].failure, parallel[i].failure) << patches[i].name;
  }
}

TEST(JunctionMesher, SaysWhyWhenTheEdgeLengthIsTooLargeForTheInterfaces) {
  const TriMesh m = hemisphere(12);
  junctions::JunctionOptions o;
  o.target_edge_length = 3 * bbox_diagonal(m);  // the equator is < 1 h long: < 3 vertices
  const auto r = junctions::mesh_junction(m, junctions::boundary_loops(m), o);
  std::printf("[ junctions ] h = bbox diagonal on the hemisphere: \"%s\"\n", r.failure.c_str());
  EXPECT_FALSE(r.failure.empty()) << "a mesh too coarse for the tube mesher is not valid";
  EXPECT_EQ(r.stats.faces == 0 || r.boundary.empty() || r.boundary[0].size() < 3, true)
      << "nothing usable: no faces or an interface with < 3 vertices";
}

TEST(JunctionMesher, RejectsBadInput) {
  const TriMesh m = hemisphere(6);
  const auto loops = junctions::boundary_loops(m);
  junctions::JunctionOptions o;
  EXPECT_THROW(junctions::mesh_junction(m, loops, o), InvalidInput) << "h = 0";
  o.target_edge_length = 0.3;
  auto reversed = loops;
  std::reverse(reversed[0].begin(), reversed[0].end());
  EXPECT_THROW(junctions::mesh_junction(m, reversed, o), InvalidInput) << "loop against the "
                                                                          "boundary halfedges";
  EXPECT_THROW(junctions::mesh_junction(m, {}, o), InvalidInput) << "loop count";
  auto shortened = loops;
  shortened[0].pop_back();
  EXPECT_THROW(junctions::mesh_junction(m, shortened, o), InvalidInput) << "loop not closed";
  const TriMesh sphere = sphere_with_holes(1, {}, 0);
  EXPECT_THROW(junctions::mesh_junction(sphere, {}, o), InvalidInput) << "no interface";
  const TriMesh square = flat_square(4);
  auto torus_like = junctions::boundary_loops(square);
  EXPECT_NO_THROW(junctions::mesh_junction(square, torus_like, o)) << "a disk is a sphere with "
                                                                      "one hole";
  const auto stats = junctions::to_json(junctions::mesh_junction(m, loops, o).stats);
  EXPECT_TRUE(stats.contains("hausdorff") && stats.contains("quads") &&
              stats.contains("attempts"));
  auto bad = o;
  bad.retry_edge_length_scale = 0;
  EXPECT_THROW(junctions::mesh_junction(m, loops, bad), InvalidInput) << "retry scale 0";
  bad = o;
  bad.retry_max_faces = -1;
  EXPECT_THROW(junctions::mesh_junction(m, loops, bad), InvalidInput) << "retry_max_faces < 0";
  bad.retry_max_faces = 4000;
  bad.second_retry_edge_length_scale = 1.5;
  EXPECT_THROW(junctions::mesh_junction(m, loops, bad), InvalidInput)
      << "second_retry_edge_length_scale > 1";
  bad.second_retry_edge_length_scale = 0.6;
  bad.second_retry_max_faces = -1;
  EXPECT_THROW(junctions::mesh_junction(m, loops, bad), InvalidInput)
      << "second_retry_max_faces < 0";
}

// ---- The quad fallback: recombination (recombine.h) ----

MeshCheck check_recombined(const TriMesh& m, double h) {
  junctions::RecombineOptions o;
  o.target_edge_length = h;
  return measure(m, junctions::recombine_junction(m, junctions::boundary_loops(m), o));
}

// Every face a quad, valid to glue: the same checks as MIQ's meshes, with the fallback's looser
// shape (mean corner angle within 15° of 90°) and size (Hausdorff within h: quads of about h
// over the patch's triangles).
void expect_valid_recombined_mesh(const std::string& name, const TriMesh& m, const MeshCheck& c,
                                  double h) {
  expect_valid_junction_mesh(name, m, c, h, 1.0);
  const auto& s = c.result.stats;
  EXPECT_EQ(s.mesher, "recombined") << name;
  const auto rep = mesh::report(mesh::to_soup(c.result.mesh), nullptr, {true});
  EXPECT_EQ(rep.self_intersections, 0) << name;
  EXPECT_EQ(rep.inverted_faces, 0) << name << ": no concave quad";
  EXPECT_LT(rep.angle_deviation_mean, 15.0) << name;
  std::printf("[ junctions ] recombined %s: %zu triangles → %lld quads, %lld irregular, angle "
              "deviation %.2f°, min scaled Jacobian %.3f, Hausdorff %.3f h, attempts %lld, "
              "%.3f s\n",
              name.c_str(), m.n_faces(), (long long)s.quads, (long long)s.irregular_vertices,
              rep.angle_deviation_mean, s.min_scaled_jacobian, s.hausdorff / h,
              (long long)s.attempts, s.seconds);
}

TEST(Recombine, BuiltPatchesBecomeValidQuadMeshes) {
  for (const auto& p : built_patches()) {
    const double h = bbox_diagonal(p.mesh) / 10;
    expect_valid_recombined_mesh(p.name, p.mesh, check_recombined(p.mesh, h), h);
  }
}

TEST(Recombine, TreePhantomsJunctionsAndCapsBecomeValidQuadMeshes) {
  const std::vector<NamedPatch> all = named_tree_patches();
  for (const auto& p : all) {
    // The patches' own edge length (the pipeline's h): coarse triangles at 2h.
    const double h = mean_edge_length(p.mesh);
    expect_valid_recombined_mesh(p.name, p.mesh, check_recombined(p.mesh, h), h);
  }
}

// Boundary samples halve the interface polyline between the coarse boundary vertices: an even
// count on every interface, each on the polyline, in the loop's direction from its first vertex.
TEST(Recombine, InterfaceSamplesLieOnThePolylinesInTheLoopsDirection) {
  const TriMesh m = sphere_with_holes(3, three_holes(), 0.45);
  const double h = bbox_diagonal(m) / 10;
  const auto loops = junctions::boundary_loops(m);
  junctions::RecombineOptions o;
  o.target_edge_length = h;
  const auto r = junctions::recombine_junction(m, loops, o);
  ASSERT_EQ(r.failure, "");
  ASSERT_EQ(r.boundary.size(), loops.size());
  for (size_t i = 0; i < loops.size(); ++i) {
    EXPECT_EQ(r.boundary[i].size() % 2, 0u) << "interface " << i;
    // Arc length along the loop of each sample, from loops[i][0]: increasing.
    std::vector<double> at{0};
    for (size_t j = 0; j < loops[i].size(); ++j)
      at.push_back(at.back() + (m.point(TriMesh::VertexHandle(loops[i][j])) -
                                m.point(TriMesh::VertexHandle(loops[i][(j + 1) %
                                                                       loops[i].size()])))
                                   .norm());
    double last = -1;
    for (int32_t v : r.boundary[i]) {
      const auto p = to_eigen_point(r.mesh.point(PolyMesh::VertexHandle(v)));
      double best = 1e300, s = 0;
      for (size_t j = 0; j < loops[i].size(); ++j) {
        const auto a = to_eigen_point(m.point(TriMesh::VertexHandle(loops[i][j])));
        const auto b =
            to_eigen_point(m.point(TriMesh::VertexHandle(loops[i][(j + 1) % loops[i].size()])));
        const double d = distance_to_segment(p, a, b);
        if (d < best) {
          best = d;
          s = at[j] + (p - a).norm();
        }
      }
      EXPECT_LT(best, 1e-9 * h) << "interface " << i << ": sample off the polyline";
      EXPECT_GT(s, last) << "interface " << i << ": samples out of the loop's order";
      last = s;
    }
  }
}

// A patch over coarse_max_faces (AVM's 211k-triangle nidus) is recombined on its own triangles,
// or, with decimate_large, on them coarsened by collapses: the interfaces keep the patch's own
// vertices (no midpoints: a tube beside it meets them as it would the triangles), one triangle
// is left per interface edge, and nothing crosses (the split points lie on the triangles).
TEST(Recombine, LargePatchesKeepTheirInterfaceVerticesAndCrossNothing) {
  const auto& patches = tree_patches();
  for (size_t i = 0; i < patches.junctions.size(); ++i) {
    const TriMesh& m = patches.junctions[i];
    const double h = mean_edge_length(m);
    const auto loops = junctions::boundary_loops(m);
    int64_t own_quads = 0;
    for (const bool decimate : {false, true}) {
      const std::string name = "junction " + std::to_string(i) + (decimate ? " decimated" : " own");
      junctions::RecombineOptions o;
      o.target_edge_length = h;
      o.coarse_max_faces = 0;
      o.decimate_large = decimate;
      const auto r = junctions::recombine_junction(m, loops, o);
      ASSERT_EQ(r.failure, "") << name;
      EXPECT_EQ(r.stats.collapses, decimate) << name;
      ASSERT_EQ(r.boundary.size(), loops.size()) << name;
      int64_t interface_edges = 0;
      for (size_t k = 0; k < loops.size(); ++k) {
        ASSERT_EQ(r.boundary[k].size(), loops[k].size()) << name << ": interface " << k;
        for (size_t j = 0; j < loops[k].size(); ++j)
          EXPECT_LT((to_eigen_point(r.mesh.point(PolyMesh::VertexHandle(r.boundary[k][j]))) -
                     to_eigen_point(m.point(TriMesh::VertexHandle(loops[k][j]))))
                        .norm(),
                    1e-9 * h)
              << name << ": interface " << k << " sample " << j;
        interface_edges += int64_t(loops[k].size());
      }
      const auto rep = mesh::report(mesh::to_soup(r.mesh), nullptr, {true});
      EXPECT_EQ(rep.self_intersections, 0) << name;
      EXPECT_EQ(rep.inverted_faces, 0) << name;
      EXPECT_EQ(rep.boundary_loops, int64_t(loops.size())) << name;
      EXPECT_EQ(rep.euler_characteristic, 2 - int64_t(loops.size())) << name;
      EXPECT_LE(r.stats.faces - r.stats.quads, interface_edges) << name;
      // Decimated, the interfaces keep their edges of h beside coarse triangles of 1.6 h: on a
      // patch this small the skewed rim dominates (17.9–22.4° here with the flips and the
      // relaxation after the collapses, 20.0–23.5° with collapses alone; AVM's nidus 9.2°).
      EXPECT_LT(rep.angle_deviation_mean, decimate ? 23.0 : 15.0) << name;
      if (decimate)
        EXPECT_LT(r.stats.quads, own_quads) << name;
      else
        own_quads = r.stats.quads;
      std::printf("[ junctions ] recombined %s: %zu triangles → %lld quads + %lld triangles, "
                  "angle deviation %.2f°, Hausdorff %.3f h\n",
                  name.c_str(), m.n_faces(), (long long)r.stats.quads,
                  (long long)(r.stats.faces - r.stats.quads), rep.angle_deviation_mean,
                  r.stats.hausdorff / h);
    }
  }
}

// The exact split is valid by itself, before any smoothing: the crossing repair sends quads back
// to it. An unpaired triangle with one interface edge kept whole used to split at its centroid,
// which lies on both medians its quad over the interface edge could use: a corner of exactly 180°
// (AVM's nidus decimated at 2h kept 3 such quads, and the patch failed).
TEST(Recombine, RimTrianglesSplitWithoutAFlatCorner) {
  using Eigen::Vector3d;
  const std::vector<std::array<Vector3d, 3>> triangles = {
      {Vector3d(0, 0, 0), Vector3d(1, 0, 0), Vector3d(0.5, std::sqrt(0.75), 0)},  // equilateral
      {Vector3d(0, 0, 0), Vector3d(1, 0, 0), Vector3d(0, 1, 0)},                  // right at b
      {Vector3d(0, 0, 0), Vector3d(2, 0, 0), Vector3d(1, 0.4, 0)},                // obtuse at y
      {Vector3d(0, 0, 0), Vector3d(0.5, 0, 0), Vector3d(0.2, 1.5, 0)},            // tall
      {Vector3d(1, 2, 3), Vector3d(2, 2.5, 3), Vector3d(1.2, 3, 4)},              // tilted
  };
  for (size_t t = 0; t < triangles.size(); ++t) {
    const auto& [b, b_next, y] = triangles[t];
    const Vector3d n = (b_next - b).cross(y - b).normalized();
    const Vector3d centroid = (b + b_next + y) / 3;
    EXPECT_NEAR(junctions::detail::rim_triangle_split_jacobian(b, b_next, y, centroid, n), 0, 1e-9)
        << "triangle " << t << ": the centroid's split has a flat corner";
    const Vector3d c = junctions::detail::rim_triangle_centre(b, b_next, y, n);
    const double j = junctions::detail::rim_triangle_split_jacobian(b, b_next, y, c, n);
    EXPECT_GT(j, 0.15) << "triangle " << t;
    // Inside the triangle, so the split still covers exactly the triangle.
    const double area = (b_next - b).cross(y - b).dot(n);
    for (const auto& [p, q] : {std::pair(b, b_next), std::pair(b_next, y), std::pair(y, b)})
      EXPECT_GT((q - p).cross(c - p).dot(n) / area, 0.05) << "triangle " << t;
    std::printf("[ junctions ] rim triangle %zu: smallest corner Jacobian %.3f (centroid 0)\n", t,
                j);
  }
}

// The same on whole patches: with no pairs, every triangle of each tree junction is split on its
// own, those along the interfaces included (either of the two rim orders), and no corner of the
// split is flat or folded.
TEST(Recombine, TheExactSplitOfUnpairedTrianglesHasNoFlatCorner) {
  const auto& patches = tree_patches();
  for (size_t i = 0; i < patches.junctions.size(); ++i) {
    const TriMesh& m = patches.junctions[i];
    const auto loops = junctions::boundary_loops(m);
    for (const bool decimate : {false, true}) {
      const std::string name = "junction " + std::to_string(i) + (decimate ? " decimated" : " own");
      junctions::RecombineOptions o;
      o.target_edge_length = mean_edge_length(m);
      o.coarse_max_faces = 0;
      o.decimate_large = decimate;
      o.max_pair_deviation = 0;  // no pairs
      o.rescue_pair_deviation = 0;
      const auto r = junctions::recombine_junction(m, loops, o);
      ASSERT_EQ(r.failure, "") << name;
      EXPECT_GT(r.stats.split_min_scaled_jacobian, 1e-3) << name;
      std::printf("[ junctions ] %s unpaired: split's smallest corner Jacobian %.3f\n",
                  name.c_str(), r.stats.split_min_scaled_jacobian);
    }
  }
}

// The surface beside a patch (RecombineOptions::obstacles: in the pipeline, the other pieces'
// triangles near it, vessels lying against it) is not crossed by its decimation: here a copy of
// each tree junction moved inwards by a small fraction of h, which the decimated quads' chords
// cut through on the convex parts when they do not know of it.
TEST(Recombine, DecimationCrossesNoObstacle) {
  const auto& patches = tree_patches();
  int64_t crossed_without = 0;
  for (size_t i = 0; i < patches.junctions.size(); ++i) {
    const TriMesh& m = patches.junctions[i];
    const double h = mean_edge_length(m);
    const auto loops = junctions::boundary_loops(m);
    // The shell: every vertex 0.1 h along its inward (area-weighted) normal.
    std::vector<Vector3d> normal(m.n_vertices(), Vector3d::Zero());
    for (auto f : m.faces()) {
      std::vector<Vector3d> c;
      for (auto v : m.fv_range(f)) c.push_back(to_eigen_point(m.point(v)));
      const Vector3d n = (c[1] - c[0]).cross(c[2] - c[0]);
      for (auto v : m.fv_range(f)) normal[size_t(v.idx())] += n;
    }
    auto shell = std::make_shared<std::vector<std::array<Vector3d, 3>>>();
    PolygonSoup shell_soup;
    for (auto v : m.vertices())
      shell_soup.points.push_back(to_eigen_point(m.point(v)) -
                                  0.1 * h * normal[size_t(v.idx())].normalized());
    for (auto f : m.faces()) {
      std::array<Vector3d, 3> t;
      std::vector<int32_t> face;
      size_t k = 0;
      for (auto v : m.fv_range(f)) {
        t[k++] = shell_soup.points[size_t(v.idx())];
        face.push_back(v.idx());
      }
      shell->push_back(t);
      shell_soup.faces.push_back(face);
    }
    // Pairs between the result and the shell (the shell's points after the result's).
    const auto crossings = [&](const PolyMesh& quads) {
      PolygonSoup both = mesh::to_soup(quads);
      const size_t own = both.faces.size(), base = both.points.size();
      both.points.insert(both.points.end(), shell_soup.points.begin(), shell_soup.points.end());
      for (auto face : shell_soup.faces) {
        for (auto& v : face) v += int32_t(base);
        both.faces.push_back(face);
      }
      std::vector<char> focus(both.faces.size(), 0);
      std::fill(focus.begin(), focus.begin() + long(own), 1);
      int64_t n = 0;
      for (const auto& [a, b] : mesh::self_intersecting_pairs(both, focus))
        n += (size_t(a) < own) != (size_t(b) < own);
      return n;
    };
    ASSERT_EQ(crossings(mesh::to_polymesh(mesh::to_soup(m))), 0)
        << "junction " << i << ": the shell lies apart from the patch";
    junctions::RecombineOptions o;
    o.target_edge_length = h;
    o.coarse_max_faces = 0;
    o.decimate_large = true;
    const auto without = junctions::recombine_junction(m, loops, o);
    ASSERT_EQ(without.failure, "") << "junction " << i;
    crossed_without += crossings(without.mesh);
    o.obstacles = shell;
    const auto with = junctions::recombine_junction(m, loops, o);
    ASSERT_EQ(with.failure, "") << "junction " << i;
    EXPECT_TRUE(with.stats.collapses) << "junction " << i << ": still decimated";
    EXPECT_EQ(crossings(with.mesh), 0) << "junction " << i;
    EXPECT_EQ(mesh::report(mesh::to_soup(with.mesh), nullptr, {true}).self_intersections, 0);
  }
  std::printf(
      "[ junctions ] decimated tree junctions: %lld pairs cross the shell without the "
      "obstacles, 0 with them\n",
      (long long)crossed_without);
  EXPECT_GT(crossed_without, 0) << "without the obstacles the decimation does cut the shell";
}

// A patch whose coarse attempts all fail (here: a Hausdorff bound none can meet) tries its
// triangles coarsened by collapses at the same two lengths before its own triangles, unless
// collapse_fallback is off; the last attempt keeps what it gets.
TEST(Recombine, TriesCollapsesBeforeThePatchsOwnTriangles) {
  const TriMesh& m = tree_patches().junctions[0];
  const auto loops = junctions::boundary_loops(m);
  for (const bool fallback : {true, false}) {
    junctions::RecombineOptions o;
    o.target_edge_length = mean_edge_length(m);
    o.max_hausdorff = 1e-6;
    o.collapse_fallback = fallback;
    const auto r = junctions::recombine_junction(m, loops, o);
    EXPECT_EQ(r.failure, "");
    // Coarse at 2h and 1.5h; with the fallback, collapses to both lengths, each then bounded
    // (every attempt is too far from the patch here); last the patch's own triangles.
    EXPECT_EQ(r.stats.attempts, fallback ? 7 : 3);
    EXPECT_FALSE(r.stats.collapses) << "the last attempt is on the patch's own triangles";
  }
}

// The attempts' schedule. A small patch: coarse remeshing at 2h (capped so that its shortest
// interface gets 6 coarse edges, not below h) and ¾ of it, then collapses at the longer of that
// and decimate_scale·h (the decimation keeps every interface vertex: no cap), and ¾ of it while
// over 1.2 h, then its own triangles. A large one: collapses only, then its own triangles split
// exactly.
TEST(Recombine, AttemptsTheCoarseLengthsInOrder) {
  using Attempts = std::vector<std::pair<double, bool>>;
  junctions::RecombineOptions o;
  o.target_edge_length = 1;
  o.decimate_large = true;
  const auto close = [](const Attempts& got, const Attempts& want) {
    bool same = got.size() == want.size();
    for (size_t i = 0; same && i < got.size(); ++i)
      same = std::abs(got[i].first - want[i].first) < 1e-12 && got[i].second == want[i].second;
    return same;
  };
  EXPECT_TRUE(close(junctions::detail::recombine_attempts(1000, 100, o),
                    {{2, false}, {1.5, false}, {2, true}, {1.5, true}, {0, false}}))
      << "a wide patch";
  EXPECT_TRUE(close(junctions::detail::recombine_attempts(1000, 7.92, o),
                    {{1.32, false}, {1.6, true}, {1.2, true}, {0, false}}))
      << "carotid's main patch: the coarse length capped at 1.32 h, its collapses not";
  EXPECT_TRUE(close(junctions::detail::recombine_attempts(1000, 3, o),
                    {{1, false}, {1.6, true}, {1.2, true}, {0, false}}))
      << "a thin interface: coarse at h";
  EXPECT_TRUE(close(junctions::detail::recombine_attempts(100000, 5.3, o),
                    {{1.6, true}, {1.2, true}, {0, true}}))
      << "a large patch (AVM's nidus)";
  o.collapse_fallback = false;
  o.decimate_large = false;
  EXPECT_TRUE(close(junctions::detail::recombine_attempts(1000, 100, o),
                    {{2, false}, {1.5, false}, {0, false}}));
  EXPECT_TRUE(close(junctions::detail::recombine_attempts(100000, 100, o), {{0, true}}));
}

// Walls closer than a coarse edge (a sphere with a hole flattened to 5 % of its height: two sheets
// close together, like vessels lying against each other): the quads of CGAL's coarse triangles
// at 2h cross, and the patch goes straight to the decimation instead of being remeshed again at
// 1.5 h.
TEST(Recombine, CoarseTrianglesThatCrossGoStraightToTheDecimation) {
  TriMesh m = sphere_with_holes(4, {Vector3d(1, 0, 0)}, 0.5);
  for (auto v : m.vertices()) {
    auto p = m.point(v);
    p[2] *= 0.05;
    m.set_point(v, p);
  }
  const auto loops = junctions::boundary_loops(m);
  junctions::RecombineOptions o;
  o.target_edge_length =
      2 * mean_edge_length(m);  // coarse triangles of 4 edges: wider than the gap
  const auto r = junctions::recombine_junction(m, loops, o);
  ASSERT_EQ(r.failure, "");
  EXPECT_TRUE(r.stats.collapses);
  EXPECT_EQ(r.stats.attempts, 2) << "coarse at 2h, then decimated at 2h";
  const auto rep = mesh::report(mesh::to_soup(r.mesh), nullptr, {true});
  EXPECT_EQ(rep.self_intersections, 0);
  EXPECT_EQ(rep.inverted_faces, 0);
}

// A thin finger on a flat patch: decimated to 2h without a bound, its collapses and relaxation
// moves shorten it a little at a time (each turns its triangles by less than 30°) and the quads
// end up further than max_hausdorff·h from the patch; the same length with the decimation bounded
// (decimate_reach) keeps it. Without the bounded retry the patch went to the next, finer length.
TEST(Recombine, ABoundedDecimationKeepsAThinFinger) {
  constexpr int n = 60;
  TriMesh m = flat_square(n);
  for (auto v : m.vertices()) {
    auto p = m.point(v);
    const double r2 = std::pow(p[0] - 0.5, 2) + std::pow(p[1] - 0.5, 2);
    p[2] = 0.4 * std::exp(-r2 / (2 * 0.03 * 0.03));
    m.set_point(v, p);
  }
  const auto loops = junctions::boundary_loops(m);
  junctions::RecombineOptions o;
  o.target_edge_length = 1.14 / n;  // about the square's edge length
  o.coarse_max_faces = 0;           // the decimation on the patch's own triangles (the nidus's)
  o.decimate_large = true;
  o.decimate_scale = 2;
  // The pairing of session 15 (before the rescue, the 90° fold and the exchanges): with today's,
  // this finger's unbounded decimation already stays within max_hausdorff, and the retry is
  // what is tested here.
  o.regular_pairs = false;
  o.rescue_pair_deviation = 45;
  o.max_pair_fold = 60;
  const auto r = junctions::recombine_junction(m, loops, o);
  ASSERT_EQ(r.failure, "");
  EXPECT_TRUE(r.stats.collapses);
  EXPECT_EQ(r.stats.attempts, 2) << "unbounded, then bounded at the same length";
  EXPECT_NEAR(r.stats.edge_length, o.target_edge_length, 1e-12) << "2h coarse, split in two";
  EXPECT_LE(r.stats.hausdorff, o.max_hausdorff * o.target_edge_length);
  const auto rep = mesh::report(mesh::to_soup(r.mesh), nullptr, {true});
  EXPECT_EQ(rep.self_intersections, 0);
  EXPECT_EQ(rep.inverted_faces, 0);
  std::printf("[ junctions ] finger: %lld quads, Hausdorff %.3f h, angle deviation %.2f°\n",
              (long long)r.stats.quads, r.stats.hausdorff / o.target_edge_length,
              rep.angle_deviation_mean);
}

// rest_near (stage 8's remedy for quads that cross another piece): on the patch's own triangles
// the vertices near the given points stay where the split put them (a patch vertex, the midpoint
// of a patch edge, the centroid of a patch triangle: on the triangles), the others are smoothed
// as without rest_near.
TEST(Recombine, LeavesTheVerticesNearTheGivenPointsWhereTheSplitPutThem) {
  const TriMesh& m = tree_patches().junctions[0];
  const auto loops = junctions::boundary_loops(m);
  junctions::RecombineOptions o;
  o.target_edge_length = mean_edge_length(m);
  o.coarse_max_faces = 0;  // on the patch's own triangles
  auto near_options = o;
  // The patch vertex farthest from its boundary.
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  double clearance = -1;
  for (auto v : m.vertices()) {
    double d = std::numeric_limits<double>::infinity();
    for (const auto& loop : loops)
      for (const int32_t b : loop)
        d = std::min(d, (m.point(v) - m.point(TriMesh::VertexHandle(b))).norm());
    if (d > clearance) {
      clearance = d;
      centre = to_eigen_point(m.point(v));
    }
  }
  near_options.rest_near = {centre};
  near_options.rest_radius = 3 * o.target_edge_length;
  const auto smoothed = junctions::recombine_junction(m, loops, o);
  const auto near = junctions::recombine_junction(m, loops, near_options);
  ASSERT_EQ(smoothed.failure, "");
  ASSERT_EQ(near.failure, "");
  const auto a = mesh::to_soup(smoothed.mesh), c = mesh::to_soup(near.mesh);
  ASSERT_EQ(a.faces, c.faces) << "the same split";
  // Where the split puts points: patch vertices, edge midpoints, triangle centroids.
  std::vector<Eigen::Vector3d> split_points;
  for (auto v : m.vertices()) split_points.push_back(to_eigen_point(m.point(v)));
  for (auto e : m.edges()) {
    const auto he = m.halfedge_handle(e, 0);
    split_points.push_back(0.5 * (to_eigen_point(m.point(m.from_vertex_handle(he))) +
                                  to_eigen_point(m.point(m.to_vertex_handle(he)))));
  }
  for (auto f : m.faces()) {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    for (auto v : m.fv_range(f)) sum += to_eigen_point(m.point(v));
    split_points.push_back(sum / 3);
  }
  const auto at_a_split_point = [&](const Eigen::Vector3d& p) {
    for (const auto& q : split_points)
      if ((p - q).norm() < 1e-9 * o.target_edge_length) return true;
    return false;
  };
  int64_t near_count = 0, at_rest = 0, moved_by_smoothing = 0, far = 0, smoothed_alike = 0;
  for (size_t v = 0; v < c.points.size(); ++v) {
    if ((c.points[v] - centre).norm() < 0.5 * near_options.rest_radius) {
      ++near_count;
      at_rest += at_a_split_point(c.points[v]);
      moved_by_smoothing += !at_a_split_point(a.points[v]);
    } else if ((c.points[v] - centre).norm() > 2 * near_options.rest_radius) {
      ++far;
      smoothed_alike += c.points[v] == a.points[v];
    }
  }
  EXPECT_GT(near_count, 10);
  // All but the few the untangling moves off the split (a corner it left below the floor).
  EXPECT_GE(double(at_rest), 0.9 * double(near_count));
  EXPECT_GT(moved_by_smoothing, near_count / 2) << "without rest_near they are smoothed";
  std::printf("[ junctions ] rest_near: %lld of %lld vertices near the point where the split put "
              "them (%lld without rest_near); %lld of %lld far ones as smoothed\n",
              (long long)at_rest, (long long)near_count,
              (long long)(near_count - moved_by_smoothing), (long long)smoothed_alike,
              (long long)far);
  EXPECT_GE(double(smoothed_alike), 0.95 * double(far)) << "far vertices are smoothed as before";
  EXPECT_EQ(mesh::report(c, nullptr, {false}).inverted_faces, 0);
  near_options.rest_radius = std::numeric_limits<double>::infinity();
  EXPECT_THROW(junctions::recombine_junction(m, loops, near_options), InvalidInput);
}

TEST(Recombine, IsDeterministic) {
  const TriMesh m = sphere_with_holes(3, four_holes(), 0.4);
  const double h = bbox_diagonal(m) / 10;
  const auto a = check_recombined(m, h).result, b = check_recombined(m, h).result;
  EXPECT_EQ(mesh::to_soup(a.mesh).points, mesh::to_soup(b.mesh).points);
  EXPECT_EQ(mesh::to_soup(a.mesh).faces, mesh::to_soup(b.mesh).faces);
  EXPECT_EQ(a.boundary, b.boundary);
}

// Smoothing is what brings the corners towards 90°: without it the split coarse pairs keep the
// rhombi's 60°/120°.
TEST(Recombine, SmoothingStraightensTheCorners) {
  const TriMesh m = hemisphere(12);
  const double h = bbox_diagonal(m) / 10;
  junctions::RecombineOptions o;
  o.target_edge_length = h;
  const auto loops = junctions::boundary_loops(m);
  const auto smoothed = junctions::recombine_junction(m, loops, o);
  o.smoothing_iterations = 0;
  const auto raw = junctions::recombine_junction(m, loops, o);
  ASSERT_EQ(smoothed.failure, "");
  ASSERT_EQ(raw.failure, "");
  const double a = mesh::report(mesh::to_soup(smoothed.mesh), nullptr, {false}).angle_deviation_mean;
  const double b = mesh::report(mesh::to_soup(raw.mesh), nullptr, {false}).angle_deviation_mean;
  std::printf("[ junctions ] recombined hemisphere: angle deviation %.2f° smoothed, %.2f° not\n",
              a, b);
  EXPECT_LT(a, b - 2);
}

// The exchanges of pairs after the greedy pass (RecombineOptions::regular_pairs) leave fewer
// irregular vertices in the split, on the tree's junctions decimated like AVM's nidus, and the
// rescue paths with the 90° fold leave fewer triangles unpaired: fewer quads (an unpaired
// triangle gives three, a pair four for two).
TEST(Recombine, ExchangedAndRescuedPairsMakeFewerIrregularVerticesAndQuads) {
  int64_t irregular_greedy = 0, irregular_exchanged = 0, quads_strict = 0, quads_rescued = 0;
  for (const auto& m : tree_patches().junctions) {
    const auto loops = junctions::boundary_loops(m);
    junctions::RecombineOptions o;
    o.target_edge_length = mean_edge_length(m);
    o.coarse_max_faces = 0;
    o.decimate_large = true;
    o.decimate_scale = 2;
    const auto run = [&](bool regular, double rescue, double fold) {
      auto oo = o;
      oo.regular_pairs = regular;
      oo.rescue_pair_deviation = rescue;
      oo.max_pair_fold = fold;
      auto r = junctions::recombine_junction(m, loops, oo);
      EXPECT_EQ(r.failure, "");
      return r.stats;
    };
    const auto greedy = run(false, 55, 90), exchanged = run(true, 55, 90);
    const auto rescued = greedy, strict = run(false, 45, 60);
    irregular_greedy += greedy.irregular_vertices;
    irregular_exchanged += exchanged.irregular_vertices;
    quads_strict += strict.quads;
    quads_rescued += rescued.quads;
  }
  std::printf(
      "[ junctions ] tree junctions decimated at 2h: %lld irregular vertices greedy, %lld "
      "exchanged; %lld quads, %lld with the rescue and the 90° fold\n",
      (long long)irregular_greedy, (long long)irregular_exchanged, (long long)quads_strict,
      (long long)quads_rescued);
  EXPECT_LT(double(irregular_exchanged), 0.95 * double(irregular_greedy));
  EXPECT_LT(quads_rescued, quads_strict);
}

TEST(Recombine, RejectsBadInput) {
  const TriMesh m = hemisphere(6);
  const auto loops = junctions::boundary_loops(m);
  junctions::RecombineOptions o;
  EXPECT_THROW(junctions::recombine_junction(m, loops, o), InvalidInput) << "h = 0";
  o.target_edge_length = 0.3;
  EXPECT_THROW(junctions::recombine_junction(m, {}, o), InvalidInput) << "loop count";
  auto bad = o;
  bad.coarse_scale = 0.5;
  EXPECT_THROW(junctions::recombine_junction(m, loops, bad), InvalidInput) << "coarse_scale";
  bad = o;
  bad.decimate_scale = 4.5;
  EXPECT_THROW(junctions::recombine_junction(m, loops, bad), InvalidInput) << "decimate_scale";
  for (const double reach : {0.0, 2.0}) {
    bad = o;
    bad.decimate_reach = reach;
    EXPECT_THROW(junctions::recombine_junction(m, loops, bad), InvalidInput) << "decimate_reach";
  }
  bad = o;
  bad.rescue_pair_deviation = 91;
  EXPECT_THROW(junctions::recombine_junction(m, loops, bad), InvalidInput) << "rescue";
  bad = o;
  bad.max_pair_fold = -1;
  EXPECT_THROW(junctions::recombine_junction(m, loops, bad), InvalidInput) << "fold";
  bad = o;
  bad.smoothing_iterations = -1;
  EXPECT_THROW(junctions::recombine_junction(m, loops, bad), InvalidInput) << "smoothing";
  bad = o;
  bad.max_pair_deviation = 91;
  EXPECT_THROW(junctions::recombine_junction(m, loops, bad), InvalidInput) << "pair deviation";
  bad = o;
  bad.valence_weight = -1;
  EXPECT_THROW(junctions::recombine_junction(m, loops, bad), InvalidInput) << "valence weight";
  EXPECT_NO_THROW(junctions::recombine_junction(m, loops, o));
}

}  // namespace
}  // namespace angiomesh
