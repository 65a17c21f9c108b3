// Stage 4: smoothing, isotropic remeshing and surface input (core/conditioning/conditioning.h).
#include "angiomesh/conditioning/conditioning.h"
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/phantom/phantom.h"
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"
#include "support/test_support.h"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <cmath>
#include <iostream>
#include <numbers>

namespace angiomesh {
namespace {

struct PhantomSurface {
  phantom::Phantom phantom;
  PolygonSoup surface;
  double voxel = 0;
};

PhantomSurface phantom_surface(phantom::Preset preset) {
  phantom::Options o;
  o.preset = preset;
  PhantomSurface s{phantom::generate(o), {}, 0};
  volume::normalize(s.phantom.volume);
  const auto ls = levelset::run(s.phantom.volume, {levelset::automatic_seed(s.phantom.volume)});
  s.surface = isosurface::run(s.phantom.volume, ls).mesh;
  s.voxel = s.phantom.volume.spacing.mean();
  return s;
}

// The tree phantom's isosurface and its conditioning with the automatic target, computed once.
struct TreeCase {
  PhantomSurface input = phantom_surface(phantom::Preset::kTree);
  conditioning::Result result = [this] {
    conditioning::Options o;
    o.voxel_size = input.voxel;
    return conditioning::run(input.surface, o);
  }();
  PolygonSoup output = mesh::to_soup(result.mesh);
};
const TreeCase& tree_case() {
  static const TreeCase c;
  return c;
}

double mean_edge(const PolygonSoup& s) {
  double sum = 0;
  int64_t n = 0;
  for (const auto& f : s.faces)
    for (size_t c = 0; c < f.size(); ++c, ++n)
      sum += (s.points[size_t(f[c])] - s.points[size_t(f[(c + 1) % f.size()])]).norm();
  return sum / double(n);
}

// A triangulated torus (genus 1), major radius R, minor radius r.
PolygonSoup torus(double R = 10, double r = 3, int nu = 32, int nv = 16) {
  PolygonSoup s;
  for (int i = 0; i < nu; ++i)
    for (int j = 0; j < nv; ++j) {
      const double u = 2 * std::numbers::pi * i / nu, v = 2 * std::numbers::pi * j / nv;
      s.points.emplace_back((R + r * std::cos(v)) * std::cos(u), (R + r * std::cos(v)) * std::sin(u),
                            r * std::sin(v));
    }
  auto id = [&](int i, int j) { return int32_t(((i + nu) % nu) * nv + (j + nv) % nv); };
  for (int i = 0; i < nu; ++i)
    for (int j = 0; j < nv; ++j) {
      s.faces.push_back({id(i, j), id(i + 1, j), id(i + 1, j + 1)});
      s.faces.push_back({id(i, j), id(i + 1, j + 1), id(i, j + 1)});
    }
  return s;
}

// An octahedron-based sphere (subdivided and projected), centre c, radius r.
PolygonSoup sphere(const Eigen::Vector3d& c, double r) {
  PolygonSoup s;
  s.points = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
  s.faces = {{0, 2, 4}, {2, 1, 4}, {1, 3, 4}, {3, 0, 4}, {2, 0, 5}, {1, 2, 5}, {3, 1, 5}, {0, 3, 5}};
  for (int level = 0; level < 3; ++level) {
    std::map<std::pair<int32_t, int32_t>, int32_t> mid;
    auto midpoint = [&](int32_t a, int32_t b) {
      const auto key = std::minmax(a, b);
      auto [it, fresh] = mid.try_emplace(key, int32_t(s.points.size()));
      if (fresh) s.points.push_back((s.points[size_t(a)] + s.points[size_t(b)]).normalized());
      return it->second;
    };
    std::vector<std::vector<int32_t>> faces;
    for (const auto& f : s.faces) {
      const int32_t ab = midpoint(f[0], f[1]), bc = midpoint(f[1], f[2]), ca = midpoint(f[2], f[0]);
      faces.push_back({f[0], ab, ca});
      faces.push_back({ab, f[1], bc});
      faces.push_back({ca, bc, f[2]});
      faces.push_back({ab, bc, ca});
    }
    s.faces = std::move(faces);
  }
  for (auto& p : s.points) p = c + r * p;
  return s;
}

std::string invalid_input_message(const std::function<void()>& f) {
  try {
    f();
  } catch (const InvalidInput& e) {
    return e.message();
  }
  return "(no InvalidInput thrown)";
}

TEST(ConditioningTest, KeepsAClosedManifoldGenusZeroSurfaceOnAPhantomIsosurface) {
  const auto& c = tree_case();
  mesh::ReportOptions ro;
  ro.self_intersections = false;
  const auto r = mesh::report(c.output, nullptr, ro);
  EXPECT_TRUE(r.closed) << "closed";
  EXPECT_TRUE(r.manifold) << "2-manifold";
  EXPECT_TRUE(r.oriented) << "consistently oriented";
  EXPECT_EQ(r.components, 1) << "one component";
  ASSERT_TRUE(r.genus.has_value());
  EXPECT_EQ(*r.genus, 0) << "genus 0";
  EXPECT_EQ(r.degenerate_faces, 0) << "no degenerate face";
}

TEST(ConditioningTest, IntroducesNoSelfIntersections) {
  const auto& s = tree_case().result.stats;
  ASSERT_GE(s.self_intersections_out, 0) << "checked on the output";
  if (s.self_intersections_in >= 0)
    EXPECT_LE(s.self_intersections_out, s.self_intersections_in) << "no new intersecting pairs";
  else
    EXPECT_EQ(s.self_intersections_out, 0) << "the input is counted only when the output has any";
  // Independently of the stage's own count: the mesh report's CGAL test.
  EXPECT_EQ(mesh::report(tree_case().output).self_intersections, 0) << "the output has none";
}

TEST(ConditioningTest, ReportsADistanceToItsInputBelowAVoxel) {
  const auto& c = tree_case();
  const auto& s = c.result.stats;
  const auto d = mesh::distance(c.output, c.input.surface);
  // The stage samples more sparsely than mesh::distance (vertices and centroids): same figures
  // within sampling error.
  EXPECT_NEAR(s.mean_distance, d.mean_to_ref, 0.15 * d.mean_to_ref) << "mean distance";
  EXPECT_NEAR(s.hausdorff_to_input, d.hausdorff_to_ref, 0.1 * c.input.voxel) << "to the input";
  EXPECT_NEAR(s.hausdorff_from_input, d.hausdorff_from_ref, 0.1 * c.input.voxel) << "from it";
  EXPECT_DOUBLE_EQ(s.hausdorff, std::max(s.hausdorff_to_input, s.hausdorff_from_input));
  EXPECT_GT(s.hausdorff, 0) << "the surface did move";
  EXPECT_LT(s.mean_distance, c.input.voxel) << "mean distance to the input below one voxel";
  EXPECT_LT(s.hausdorff, 3 * c.input.voxel) << "Hausdorff distance below three voxels";
  // And against the analytic surface: smoothing removes staircase, it does not shrink vessels.
  double sum = 0, signed_sum = 0;
  for (const auto& p : c.output.points) {
    sum += std::abs(c.input.phantom.truth.phi(p));
    signed_sum += c.input.phantom.truth.phi(p);
  }
  const double n = double(c.output.points.size());
  EXPECT_LT(sum / n, 0.5 * c.input.voxel) << "mean |phi| of the output vertices, mm";
  EXPECT_LT(std::abs(signed_sum / n), 0.25 * c.input.voxel) << "no shrinking or inflation bias";
}

TEST(ConditioningTest, UsesTheVoxelSizeAsAutomaticTargetAndMeetsIt) {
  const auto& c = tree_case();
  EXPECT_TRUE(c.result.stats.target_edge_length_automatic);
  EXPECT_DOUBLE_EQ(c.result.stats.target_edge_length, c.input.voxel) << "auto = voxel size";
  EXPECT_NEAR(mean_edge(c.output), c.input.voxel, 0.2 * c.input.voxel) << "mean edge within 20 %";
  EXPECT_EQ(c.result.stats.vertices_out, int64_t(c.output.points.size()));
}

TEST(ConditioningTest, RespectsAnExplicitTargetEdgeLength) {
  const auto& c = tree_case();
  for (double target : {0.6, 0.9}) {
    conditioning::Options o;
    o.target_edge_length = target;
    o.check_self_intersections = false;
    const auto r = conditioning::run(c.input.surface, o);
    EXPECT_FALSE(r.stats.target_edge_length_automatic);
    EXPECT_NEAR(mean_edge(mesh::to_soup(r.mesh)), target, 0.2 * target)
        << "mean edge within 20 % of " << target << " mm";
  }
}

TEST(ConditioningTest, CollapsesShortEdgesFirstWithoutMovingTheSurface) {
  const auto& c = tree_case();
  conditioning::Options off;
  off.voxel_size = c.input.voxel;
  off.collapse_below = 0;
  const auto plain = conditioning::run(c.input.surface, off);
  const auto& with = c.result.stats;
  EXPECT_EQ(plain.stats.short_edges_collapsed, 0) << "pre-pass off";
  EXPECT_GT(with.short_edges_collapsed, with.vertices_in / 10) << "marching-tets slivers collapsed";
  // Same surface as CGAL's remeshing alone, to within a fraction of a voxel.
  EXPECT_LT(with.hausdorff, plain.stats.hausdorff + 0.25 * c.input.voxel);
  EXPECT_LT(with.mean_distance, plain.stats.mean_distance + 0.05 * c.input.voxel);
  EXPECT_NEAR(double(with.vertices_out), double(plain.stats.vertices_out),
              0.15 * double(plain.stats.vertices_out)) << "about the target's vertex count";
  // Topology kept (the final check would have thrown; asserted here on the mesh itself).
  mesh::ReportOptions ro;
  ro.self_intersections = false;
  const auto r = mesh::report(c.output, nullptr, ro);
  ASSERT_TRUE(r.genus.has_value());
  EXPECT_EQ(*r.genus, 0);
  EXPECT_EQ(r.components, 1);
}

TEST(ConditioningTest, GivesTheSameSurfaceForAnyThreadCount) {
  const auto& c = tree_case();
  conditioning::Options o;
  o.voxel_size = c.input.voxel;
  StageContext one, two;
  one.threads = 1;
  two.threads = 2;
  const auto a = mesh::to_soup(conditioning::run(c.input.surface, o, one).mesh);
  const auto b = mesh::to_soup(conditioning::run(c.input.surface, o, two).mesh);
  ASSERT_EQ(a.points.size(), b.points.size());
  ASSERT_EQ(a.faces, b.faces);
  for (size_t i = 0; i < a.points.size(); ++i) ASSERT_EQ(a.points[i], b.points[i]) << i;
  EXPECT_EQ(b.points, c.output.points) << "and the same as with all threads";
}

// Two disjoint spheres in one soup: two components.
PolygonSoup two_spheres() {
  PolygonSoup two = sphere({0, 0, 0}, 3);
  const PolygonSoup other = sphere({10, 0, 0}, 3);
  const int32_t offset = int32_t(two.points.size());
  two.points.insert(two.points.end(), other.points.begin(), other.points.end());
  for (auto f : other.faces) {
    for (auto& v : f) v += offset;
    two.faces.push_back(f);
  }
  return two;
}

TEST(ConditioningTest, RunRejectsAnOpenOrSplitSurfaceNamingTheDefect) {
  PolygonSoup open = sphere({0, 0, 0}, 3);
  open.faces.pop_back();
  const auto msg = invalid_input_message([&] { conditioning::run(open); });
  EXPECT_NE(msg.find("not closed"), std::string::npos) << msg;
  const PolygonSoup two = two_spheres();
  const auto two_msg = invalid_input_message([&] { conditioning::run(two); });
  EXPECT_NE(two_msg.find("2 components"), std::string::npos) << two_msg;
}

TEST(ConditioningTest, RejectsATorusNamingTheGenus) {
  const auto msg = invalid_input_message([] { conditioning::prepare_surface(torus()); });
  EXPECT_NE(msg.find("genus 1"), std::string::npos) << msg;
  const auto run_msg = invalid_input_message([] { conditioning::run(torus()); });
  EXPECT_NE(run_msg.find("genus 1"), std::string::npos) << run_msg;
}

TEST(ConditioningTest, RejectsTwoComponentsNamingThem) {
  const PolygonSoup two = two_spheres();
  const auto msg = invalid_input_message([&] { conditioning::prepare_surface(two); });
  EXPECT_NE(msg.find("2 components"), std::string::npos) << msg;
}

TEST(ConditioningTest, RejectsANonManifoldSurface) {
  // Two spheres glued at one vertex: a non-manifold vertex.
  PolygonSoup s = sphere({0, 0, 0}, 3);
  const PolygonSoup other = sphere({6, 0, 0}, 3);  // its point (-1,0,0)·3 + c touches (3,0,0)
  const int32_t offset = int32_t(s.points.size());
  std::vector<int32_t> map(other.points.size());
  for (size_t i = 0; i < other.points.size(); ++i) {
    map[i] = (other.points[i] - Eigen::Vector3d(3, 0, 0)).norm() < 1e-9
                 ? 0  // s.points[0] is (3,0,0)
                 : offset + int32_t(i);
  }
  s.points.insert(s.points.end(), other.points.begin(), other.points.end());
  for (auto f : other.faces) {
    for (auto& v : f) v = map[size_t(v)];
    s.faces.push_back(f);
  }
  const auto msg = invalid_input_message([&] { conditioning::prepare_surface(s); });
  EXPECT_NE(msg.find("non-manifold"), std::string::npos) << msg;
}

TEST(ConditioningTest, CapsTheThreeOpenEndsOfTheAortaStl) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const auto open = mesh::read(data / "vmtk-aorta-mra" / "aorta-surface-open-ends.stl");
  mesh::ReportOptions ro;
  ro.self_intersections = false;
  ASSERT_EQ(mesh::report(open, nullptr, ro).boundary_loops, 3) << "the file has three open ends";
  const auto repair = conditioning::prepare_surface(open);
  EXPECT_EQ(repair.holes_filled, 3) << "inlet and two outlets capped";
  const auto r = mesh::report(repair.surface, nullptr, ro);
  EXPECT_TRUE(r.closed && r.manifold && r.oriented) << "capped surface is a closed 2-manifold";
  ASSERT_TRUE(r.genus.has_value());
  EXPECT_EQ(*r.genus, 0);
  EXPECT_EQ(r.components, 1);
  // The caps stay near the open ends: the capped surface is within a few mm of the open one.
  const auto d = mesh::distance(repair.surface, open);
  EXPECT_LT(d.hausdorff_to_ref, 10.0) << "caps bulge less than 10 mm beyond the cut";
  const auto conditioned = conditioning::run(repair.surface);
  EXPECT_TRUE(mesh::report(mesh::to_soup(conditioned.mesh), nullptr, ro).closed);
  EXPECT_LT(conditioned.stats.mean_distance, 0.5) << "mm";
  std::cout << "aorta open ends: " << repair.cap_faces << " cap faces, conditioned "
            << nlohmann::json(conditioning::to_json(conditioned.stats)).dump() << "\n";
}

// A C-shaped tube: a circle of radius r swept around the z axis at radius R from angle a to
// 2π − a, closed by flat end caps. The caps face each other across a wedge-shaped gap of
// 2ρ·sin(a) at distance ρ from the axis (the "kissing" of two vessel walls).
PolygonSoup c_tube(double R, double r, double a, int nu, int nv) {
  PolygonSoup s;
  for (int i = 0; i <= nu; ++i)
    for (int j = 0; j < nv; ++j) {
      const double u = a + (2 * std::numbers::pi - 2 * a) * i / nu;
      const double v = 2 * std::numbers::pi * j / nv;
      s.points.emplace_back((R + r * std::cos(v)) * std::cos(u), (R + r * std::cos(v)) * std::sin(u),
                            r * std::sin(v));
    }
  const int32_t first = int32_t(s.points.size());
  for (double u : {a, 2 * std::numbers::pi - a}) s.points.emplace_back(R * std::cos(u), R * std::sin(u), 0);
  auto id = [&](int i, int j) { return int32_t(i * nv + (j + nv) % nv); };
  for (int i = 0; i < nu; ++i)
    for (int j = 0; j < nv; ++j) {
      s.faces.push_back({id(i, j), id(i + 1, j), id(i + 1, j + 1)});
      s.faces.push_back({id(i, j), id(i + 1, j + 1), id(i, j + 1)});
    }
  for (int j = 0; j < nv; ++j) {
    s.faces.push_back({first, id(0, j), id(0, j + 1)});
    s.faces.push_back({first + 1, id(nu, j + 1), id(nu, j)});
  }
  return s;
}

TEST(ConditioningTest, KeepsNearlyTouchingWallsApart) {
  // Target 0.5 mm; the caps are 0.05 mm (0.1 × target) apart at the inner rim, 0.1 mm outside.
  const PolygonSoup input = c_tube(3, 1, std::asin(0.05 / 4), 150, 48);
  ASSERT_EQ(mesh::report(input).self_intersections, 0) << "the input does not intersect itself";
  conditioning::Options o;
  o.target_edge_length = 0.5;
  conditioning::Options plain = o;
  plain.clearance_fraction = 0;
  plain.repair_iterations = 0;
  const auto p = conditioning::run(input, plain);
  const auto r = conditioning::run(input, o);
  std::cout << "plain: fallback " << p.stats.fallback << ", pairs " << p.stats.self_intersections_out
            << "; with clearance and repair: " << r.stats.fallback << ", repaired pairs "
            << r.stats.repair_pairs << ", limited vertices " << r.stats.clearance_limited_vertices
            << "\n";
  EXPECT_GT(r.stats.clearance_limited_vertices, 0) << "the caps' vertices see the facing cap";
  EXPECT_EQ(r.stats.fallback, "none");
  EXPECT_EQ(r.stats.self_intersections_out, 0);
  const auto report = mesh::report(mesh::to_soup(r.mesh));
  EXPECT_EQ(report.self_intersections, 0) << "no intersecting pair in the output";
  EXPECT_TRUE(report.closed && report.manifold);
  ASSERT_TRUE(report.genus.has_value());
  EXPECT_EQ(*report.genus, 0);
  EXPECT_EQ(report.components, 1);
}

}  // namespace
}  // namespace angiomesh
