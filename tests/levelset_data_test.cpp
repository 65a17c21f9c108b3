// Stages 1-3 on the real volumes in ../shared/data (skipped when the folder is absent).
#include "angiomesh/mesh/io.h"
#include "angiomesh/mesh/report.h"
#include "angiomesh/pipeline/pipeline.h"
#include "support/test_support.h"

#include <gtest/gtest.h>

namespace angiomesh {
namespace {

pipeline::Result run_to_isosurface(const std::filesystem::path& path,
                                   std::vector<pipeline::Seed> seeds = {}) {
  pipeline::Params params;
  params.seeds = std::move(seeds);
  pipeline::RunOptions options;
  options.until = "isosurface";
  return pipeline::run({path, nullptr}, params, options);
}

void expect_sphere(const PolygonSoup& soup, const std::string& what) {
  const auto r = mesh::report(soup, nullptr, {.self_intersections = false});
  EXPECT_TRUE(r.closed) << what;
  EXPECT_TRUE(r.manifold) << what;
  EXPECT_TRUE(r.oriented) << what;
  EXPECT_EQ(r.components, 1) << what;
  ASSERT_TRUE(r.genus.has_value()) << what;
  EXPECT_EQ(*r.genus, 0) << what;
  EXPECT_EQ(r.degenerate_faces, 0) << what;
}

TEST(LevelsetDataTest, AortaFromVmtkSeedIsASphereCloseToVmtksSurface) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const auto result = run_to_isosurface(data / "vmtk-aorta-mra/aorta.mha",
                                        {{pipeline::Seed::Kind::kVoxel, {71, 213, 16}}});
  ASSERT_TRUE(result.mesh);
  expect_sphere(*result.mesh, "aorta");
  // VMTK's surfaces are in a frame with origin +|Offset| and no direction matrix (SOURCE.txt):
  // (x, y, z)_vtk = (−x, −y, z)_LPS. We compare its vessel wall (aorta-surface-open-ends.stl, the
  // closed aorta-surface.vtp without its end caps): the caps cut across the lumen where VMTK's level
  // set stopped, while our surface continues along the vessels, so cap points lie up to a radius
  // inside ours and say nothing about accuracy.
  auto vmtk = mesh::read(data / "vmtk-aorta-mra/aorta-surface-open-ends.stl");
  for (auto& p : vmtk.points) p = Eigen::Vector3d(-p.x(), -p.y(), p.z());
  const auto d = mesh::distance(vmtk, *result.mesh);
  RecordProperty("vmtk_to_ours_hausdorff_mm", std::to_string(d.hausdorff_to_ref));
  RecordProperty("vmtk_to_ours_mean_mm", std::to_string(d.mean_to_ref));
  std::printf("aorta: VMTK vessel wall -> ours: mean %.3f mm, max %.3f mm\n", d.mean_to_ref,
              d.hausdorff_to_ref);
  // Measured: mean 0.63 mm, max 2.1 mm (voxels are 0.88 x 0.88 x 1.5 mm).
  EXPECT_LT(d.mean_to_ref, 1.0) << "VMTK's vessel wall lies on ours (mean, mm)";
  EXPECT_LT(d.hausdorff_to_ref, 3.0) << "VMTK's vessel wall lies on ours (max, mm)";
}

TEST(LevelsetDataTest, AutomaticSeedGivesASphereOnEveryRealVolume) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  for (const char* file : {"prism-avm-ctdsa/AVM.nii.gz", "vmtk-aorta-mra/aorta.mha",
                           "vtk-carotid-pcmra/carotid.vtk"}) {
    const auto result = run_to_isosurface(data / file);
    ASSERT_TRUE(result.mesh) << file;
    expect_sphere(*result.mesh, file);
    const auto& ls = result.stages.at(1).stats;
    std::printf("%s: level %.4g, %lld voxels, %lld blocked, %zu faces\n", file,
                ls["level"].get<double>(), (long long)ls["conquered_voxels"].get<int64_t>(),
                (long long)ls["blocked_voxels"].get<int64_t>(), result.mesh->faces.size());
  }
}

}  // namespace
}  // namespace angiomesh
