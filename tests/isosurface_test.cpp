// Stage 3: marching tetrahedra of the level set (core/isosurface/isosurface.h).
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/phantom/phantom.h"
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"
#include "support/test_support.h"

#include <gtest/gtest.h>
#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <unordered_set>

namespace angiomesh {
namespace {

struct Surface {
  isosurface::Result iso;
  mesh::Report report;
};

Surface extract(const Volume& v, const levelset::Result& ls) {
  Surface s{isosurface::run(v, ls), {}};
  s.report = mesh::report(s.iso.mesh);
  return s;
}

Surface ours(const Volume& v) {
  return extract(v, levelset::run(v, {levelset::automatic_seed(v)}));
}

// Plain thresholding at the same iso-intensity, contoured by the same marching tetrahedra: the
// baseline without topology control.
Surface thresholded(const Volume& v, double iso = 0.5) {
  levelset::Result ls;
  ls.level = 1;
  ls.inside.assign(v.data.size(), 0);
  ls.arrival.assign(v.data.size(), std::numeric_limits<float>::infinity());
  for (int64_t k = 1; k + 1 < v.dims[2]; ++k)
    for (int64_t j = 1; j + 1 < v.dims[1]; ++j)
      for (int64_t i = 1; i + 1 < v.dims[0]; ++i) {
        const int64_t n = v.index(i, j, k);
        if (v.data[n] >= iso) {
          ls.inside[n] = 1;
          ls.arrival[n] = 0;
        }
      }
  return extract(v, ls);
}

using testing::normalized_phantom;

double signed_volume(const PolygonSoup& s) {
  double v = 0;
  for (const auto& f : s.faces) v += s.points[f[0]].dot(s.points[f[1]].cross(s.points[f[2]])) / 6;
  return v;
}

void expect_sphere(const Surface& s, const std::string& what) {
  EXPECT_TRUE(s.report.closed) << what << ": closed";
  EXPECT_TRUE(s.report.manifold) << what << ": 2-manifold";
  EXPECT_TRUE(s.report.oriented) << what << ": consistently oriented";
  EXPECT_EQ(s.report.components, 1) << what << ": one component";
  EXPECT_EQ(s.report.euler_characteristic, 2) << what << ": Euler characteristic 2";
  ASSERT_TRUE(s.report.genus.has_value()) << what;
  EXPECT_EQ(*s.report.genus, 0) << what << ": genus 0";
  EXPECT_EQ(s.report.degenerate_faces, 0) << what << ": no degenerate face";
  EXPECT_GT(signed_volume(s.iso.mesh), 0) << what << ": oriented outward";
}

TEST(IsosurfaceTest, GivesASphereOnEveryPresetWithAndWithoutNoise) {
  for (const auto& name : phantom::preset_names()) {
    if (name == "paper-scale") continue;  // the benchmark runs it
    for (double noise : {0.0, 0.15}) {
      const auto p = normalized_phantom(phantom::parse_preset(name), noise);
      expect_sphere(ours(p.volume), name + " noise " + std::to_string(noise));
    }
  }
}

TEST(IsosurfaceTest, KeepsGenusZeroWhereThresholdingMakesAHandleInTheLoop) {
  const auto p = normalized_phantom(phantom::Preset::kLoop);
  const Surface plain = thresholded(p.volume);
  ASSERT_TRUE(plain.report.genus.has_value());
  EXPECT_GE(*plain.report.genus, 1) << "thresholding keeps the anastomosis as a handle";
  const Surface s = ours(p.volume);
  expect_sphere(s, "loop");
  EXPECT_GT(s.iso.cut_faces, 0) << "the loop is closed by a membrane of cut faces";
}

TEST(IsosurfaceTest, KeepsKissingVesselsApartWhereThresholdingFusesThem) {
  const auto p = normalized_phantom(phantom::Preset::kKissing);
  const Surface plain = thresholded(p.volume);
  ASSERT_TRUE(plain.report.genus.has_value());
  EXPECT_GE(*plain.report.genus, 1) << "thresholding fuses the kissing vessels into a handle";
  const auto ls = levelset::run(p.volume, {levelset::automatic_seed(p.volume)});
  const Surface s = extract(p.volume, ls);
  expect_sphere(s, "kissing");
  // Both vessels are segmented: every truth node away from the border is inside the object.
  int64_t nodes_inside = 0, nodes = 0;
  for (const auto& node : p.truth.nodes) {
    const Eigen::Vector3i ijk = p.volume.to_voxel(node.position).array().round().cast<int>();
    if (!p.volume.contains(ijk.x(), ijk.y(), ijk.z())) continue;
    ++nodes;
    nodes_inside += ls.inside[p.volume.index(ijk.x(), ijk.y(), ijk.z())];
  }
  EXPECT_EQ(nodes_inside, nodes) << "neither vessel is eroded away";
}

TEST(IsosurfaceTest, TurnsASolidTorusIntoASphereWithoutSelfIntersections) {
  Volume v;
  v.dims = {60, 60, 24};
  v.spacing = Eigen::Vector3d(0.5, 0.5, 0.6);
  v.data.resize(size_t(v.voxel_count()));
  for (int64_t k = 0; k < v.dims[2]; ++k)
    for (int64_t j = 0; j < v.dims[1]; ++j)
      for (int64_t i = 0; i < v.dims[0]; ++i) {
        const Eigen::Vector3d q = v.to_physical(Eigen::Vector3d(double(i), double(j), double(k))) -
                                  Eigen::Vector3d(15, 15, 7);
        const double d = std::hypot(std::hypot(q.x(), q.y()) - 9, q.z()) - 2.5;
        v.at(i, j, k) = float(0.5 - 0.5 * std::tanh(d / 0.5));
      }
  const Surface plain = thresholded(v);
  ASSERT_TRUE(plain.report.genus.has_value());
  EXPECT_EQ(*plain.report.genus, 1) << "the baseline sees the torus";
  const Surface s = ours(v);
  expect_sphere(s, "torus");
  EXPECT_EQ(s.report.self_intersections, 0) << "marching tetrahedra never self-intersect";
}

TEST(IsosurfaceTest, LiesWithinAThirdOfAVoxelOfTheAnalyticSurface) {
  for (auto preset : {phantom::Preset::kTree, phantom::Preset::kTortuous, phantom::Preset::kStenosis}) {
    const auto p = normalized_phantom(preset);
    const auto ls = levelset::run(p.volume, {levelset::automatic_seed(p.volume)});
    const auto iso = isosurface::run(p.volume, ls);
    const double h = p.volume.spacing.minCoeff();
    // Away from cuts: skip vertices within two voxels of a vertex on a cut edge.
    std::vector<Eigen::Vector3d> cuts;
    for (size_t n = 0; n < iso.mesh.points.size(); ++n)
      if (iso.cut_vertex[n]) cuts.push_back(iso.mesh.points[n]);
    double sum = 0, hausdorff = 0;
    int64_t count = 0;
    for (size_t n = 0; n < iso.mesh.points.size(); ++n) {
      const auto& x = iso.mesh.points[n];
      bool near_cut = false;
      for (const auto& c : cuts)
        if ((c - x).squaredNorm() < 4 * h * h * 4) {
          near_cut = true;
          break;
        }
      if (near_cut) continue;
      const double d = std::abs(p.truth.phi(x));
      sum += d;
      hausdorff = std::max(hausdorff, d);
      ++count;
    }
    ASSERT_GT(count, 100);
    const double mean = sum / double(count);
    EXPECT_LE(mean, 0.3 * h) << phantom::to_string(preset) << ": mean distance " << mean
                             << " mm, Hausdorff " << hausdorff << " mm";
    RecordProperty(phantom::to_string(preset) + "_mean_mm", std::to_string(mean));
    RecordProperty(phantom::to_string(preset) + "_hausdorff_mm", std::to_string(hausdorff));
  }
}

TEST(IsosurfaceTest, RejectsAnEmptyLevelSet) {
  Volume v;
  v.dims = {8, 8, 8};
  v.data.assign(512, 0.f);
  levelset::Result ls;
  ls.inside.assign(512, 0);
  ls.arrival.assign(512, 1.f);
  EXPECT_THROW(isosurface::run(v, ls), InvalidInput);
}

}  // namespace
}  // namespace angiomesh
