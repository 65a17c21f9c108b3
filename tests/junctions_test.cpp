// Stage 7: the steps of the junction mesher (core/junctions/) on patches built in code (a flat
// square, a hemisphere cap, spheres with 0, 3 and 4 holes) and on the junctions and endpoint caps
// of the tree phantom's segmentation.
#include "angiomesh/junctions/cross_field.h"
#include "angiomesh/junctions/cut_graph.h"

#include "angiomesh/conditioning/conditioning.h"
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/segmentation/segmentation.h"
#include "angiomesh/skeleton/skeleton.h"
#include "angiomesh/util/error.h"
#include "support/test_support.h"

#include <gtest/gtest.h>

#include <array>
#include <chrono>
#include <cmath>
#include <map>
#include <numbers>
#include <set>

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
};

PhantomPatches make_tree_patches() {
  auto p = testing::normalized_phantom(phantom::Preset::kTree);
  const auto ls = levelset::run(p.volume, {levelset::automatic_seed(p.volume)});
  conditioning::Options co;
  co.voxel_size = p.volume.spacing.mean();
  co.check_self_intersections = false;
  const TriMesh mesh = conditioning::run(isosurface::run(p.volume, ls).mesh, co).mesh;
  const auto seg = segmentation::run(mesh, skeleton::run(mesh).skeleton);
  PhantomPatches out;
  for (size_t i = 0; i < seg.segments.size(); ++i) {
    const auto& s = seg.segments[i];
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

}  // namespace
}  // namespace angiomesh
