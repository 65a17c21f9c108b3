// The whole pipeline on the real volumes and surfaces in ../shared/data (skipped when the folder
// is absent): every stage runs, the segments and tubes keep their invariants, and the assembled
// mesh is one closed, oriented, genus-0 2-manifold.
#include "angiomesh/mesh/report.h"
#include "angiomesh/pipeline/pipeline.h"
#include "support/test_support.h"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <cctype>
#include <cstdio>
#include <filesystem>
#include <map>
#include <string>

namespace angiomesh {
namespace {

class PipelineOnRealData : public ::testing::TestWithParam<const char*> {};

TEST_P(PipelineOnRealData, EveryStageRunsAndTheMeshKeepsItsInvariants) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  // Junctions by MIQ; a patch it cannot quadrangulate keeps its triangles (counted below).
  pipeline::Params params;
  pipeline::apply(params, "junction_mesher", "miq");
  pipeline::apply(params, "junction_fallback", "triangles");
  const auto result = pipeline::run({data / GetParam(), nullptr}, params);
  ASSERT_EQ(result.last_stage, "assembly");
  ASSERT_TRUE(result.mesh);
  const PolygonSoup& m = *result.mesh;
  const auto whole = mesh::report(m, nullptr, {.self_intersections = false});
  EXPECT_TRUE(whole.closed && whole.manifold && whole.oriented) << GetParam();
  EXPECT_EQ(whole.components, 1);
  EXPECT_EQ(whole.genus, 0);
  EXPECT_EQ(whole.inverted_faces, 0);
  // Nothing crosses: the conditioned surface does not, and re-meshed pieces that would cross
  // another piece (vessels lying against each other) keep their triangles (stage 8).
  const auto& assembly = result.stages.back();
  ASSERT_EQ(assembly.name, "assembly");
  EXPECT_EQ(assembly.stats["self_intersections"].get<int64_t>(), 0) << GetParam();

  // Per segment, from the labels of the final mesh: tubes are cylinders (χ = 0, two boundary
  // loops), junctions and caps spheres with k holes.
  std::map<int32_t, PolygonSoup> parts;
  std::map<int32_t, int32_t> kind_of;
  for (size_t f = 0; f < m.faces.size(); ++f) {
    const int32_t s = m.face_ints.at("segment")[f];
    kind_of[s] = m.face_ints.at("kind")[f];
    parts[s].faces.push_back(m.faces[f]);
  }
  int tubes = 0, junctions = 0, endpoints = 0;
  for (auto& [s, part] : parts) {
    part.points = m.points;
    const auto r = mesh::report(part, nullptr, {.self_intersections = false});
    EXPECT_TRUE(r.manifold && r.oriented) << "segment " << s;
    EXPECT_EQ(r.components, 1) << "segment " << s;
    EXPECT_EQ(r.euler_characteristic, 2 - r.boundary_loops) << "segment " << s;
    if (kind_of[s] == 0) {
      ++tubes;
      EXPECT_EQ(r.boundary_loops, 2) << "tube segment " << s;
      EXPECT_EQ(r.inverted_faces, 0) << "tube segment " << s;
    } else if (kind_of[s] == 2) {
      ++endpoints;
      EXPECT_EQ(r.boundary_loops, 1) << "endpoint segment " << s;
    } else {
      ++junctions;
    }
  }
  EXPECT_GT(tubes, 0);
  const auto& miq = result.stages[result.stages.size() - 3].stats;
  ASSERT_EQ(miq["mesher"], "miq");
  std::printf("%s: %d tubes, %d junctions, %d endpoints; %zu faces, quad ratio %.3f; MIQ patches "
              "%d, kept as triangles %d\n",
              GetParam(), tubes, junctions, endpoints, m.faces.size(), whole.quad_ratio,
              miq["junctions"].get<int>(), miq["kept_as_triangles"].get<int>());
  RecordProperty("tubes", tubes);
  RecordProperty("junctions", junctions);
  RecordProperty("endpoints", endpoints);
}

// The bounds of issue 7 on a finished run's mesh: one closed, oriented genus-0 2-manifold, nothing
// inverted or crossing (the assembly's exact test), quad ratio >= 0.95, mean quad angle deviation
// <= 10°. Prints the figures under `name`.
void expect_quad_mesh_within_the_bounds(const pipeline::Result& result, const std::string& name) {
  ASSERT_EQ(result.last_stage, "assembly") << name;
  ASSERT_TRUE(result.mesh) << name;
  const auto whole = mesh::report(*result.mesh, nullptr, {.self_intersections = false});
  EXPECT_TRUE(whole.closed && whole.manifold && whole.oriented) << name;
  EXPECT_EQ(whole.components, 1) << name;
  EXPECT_EQ(whole.genus, 0) << name;
  EXPECT_EQ(whole.inverted_faces, 0) << name;
  EXPECT_EQ(result.stages.back().stats["self_intersections"].get<int64_t>(), 0) << name;
  EXPECT_GE(whole.quad_ratio, 0.95) << name;
  EXPECT_LE(whole.angle_deviation_mean, 10.0) << name;
  std::printf("%s: %zu faces, quad ratio %.3f, mean angle deviation %.2f°\n", name.c_str(),
              result.mesh->faces.size(), whole.quad_ratio, whole.angle_deviation_mean);
}

// Default parameters (MIQ, patches it cannot mesh recombined into quads): the bounds of issue 7
// on every real input — quad ratio ≥ 0.95, mean quad angle deviation ≤ 10°, nothing inverted or
// crossing, one closed genus-0 surface.
TEST_P(PipelineOnRealData, DefaultParametersGiveAQuadMeshWithinTheBounds) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const auto result = pipeline::run({data / GetParam(), nullptr}, pipeline::Params{});
  expect_quad_mesh_within_the_bounds(result, std::string(GetParam()) + ", default parameters");
}

// vtk-carotid-pcmra: where the front met itself inside the vessel (one bright voxel blocked,
// (20, 14, 17)) the isosurface has a slit, a fin on which MIQ fails at every edge length and the
// main junction is recombined. close_notches closes it, and MIQ meshes every junction.
// The whole job on `input` with close_notches=on.
pipeline::Result run_with_notches_closed(const std::filesystem::path& input) {
  pipeline::Params params;
  pipeline::apply(params, "close_notches", "on");
  return pipeline::run({input, nullptr}, params);
}

// The stats of the stage `name` of a run (null if it did not run).
nlohmann::json stage_stats(const pipeline::Result& result, const std::string& name) {
  for (const auto& s : result.stages)
    if (s.name == name) return s.stats;
  return nlohmann::json();
}

TEST(PipelineOnCarotid, ClosingTheNotchLetsMiqMeshEveryJunction) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const auto result = run_with_notches_closed(data / "vtk-carotid-pcmra/carotid.vtk");
  ASSERT_EQ(result.last_stage, "assembly");
  EXPECT_GE(stage_stats(result, "levelset")["notches_closed"].get<int64_t>(), 1);
  const auto junctions = stage_stats(result, "junctions");
  EXPECT_EQ(junctions["recombined"].get<int64_t>(), 0) << junctions["recombined_junctions"];
  EXPECT_EQ(junctions["kept_as_triangles"].get<int64_t>(), 0);
  expect_quad_mesh_within_the_bounds(result, "carotid.vtk, close_notches=on");
}

// AVM.nii.gz with close_notches: a tube keeps its triangles (it crosses another tube) and they
// cannot be conformed to the MIQ junctions beside it. Those junctions go back, and are recombined
// on their own triangles, whose interface vertices the tube's triangles meet; they kept 13k
// triangles before (quad ratio 0.947).
TEST(PipelineOnAvm, JunctionsSentBackForATubeAreRecombined) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const auto result = run_with_notches_closed(data / "prism-avm-ctdsa/AVM.nii.gz");
  ASSERT_EQ(result.last_stage, "assembly");
  const auto tubes = stage_stats(result, "tubes");
  EXPECT_GE(tubes["junctions_recombined_on_their_triangles_for_tubes"].size(), 1u)
      << "the path was not exercised: " << tubes.dump();
  EXPECT_EQ(tubes["junctions_kept_as_triangles_for_tubes"].size(), 0u);
  expect_quad_mesh_within_the_bounds(result, "AVM.nii.gz, close_notches=on");
}

// AVM.nii.gz's nidus (a 248k-triangle patch of vessels lying against each other, which MIQ
// cannot mesh) is recombined at its first attempt, decimated to 2h: about 125k quads. Session
// 16: a pair along one of its interfaces whose exact split had a concave quad (a corner Jacobian
// of −0.24) failed that attempt, and the ¾-length attempt after it made 208k quads, the whole
// mesh 263k faces instead of 176k. No pair is taken whose exact split is not convex now.
TEST(PipelineOnAvm, TheNidusIsRecombinedDecimatedToTwiceTheEdgeLength) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  const auto result =
      pipeline::run({data / "prism-avm-ctdsa/AVM.nii.gz", nullptr}, {}, {.until = "junctions"});
  ASSERT_EQ(result.last_stage, "junctions");
  const auto junctions = stage_stats(result, "junctions");
  int64_t nidus = 0;
  for (const auto& j : junctions["recombined_junctions"])
    nidus = std::max(nidus, j["quads"].get<int64_t>());
  std::printf("AVM.nii.gz: the nidus has %lld quads\n", (long long)nidus);
  EXPECT_GT(nidus, 100000);
  EXPECT_LT(nidus, 140000) << "the 2h attempt failed";
}

// AVM.nii.gz at 3 × the voxel size: the remeshing leaves folds that the repair collapses, and
// a vertex kept by one fold's collapse was collapsed away by the next fold's; the re-test then
// circulated around the removed vertex for ever (seen in session 12: no end after 12 minutes).
// The stage has to finish, with a valid surface whichever attempt it keeps.
TEST(PipelineOnAvm, ConditioningAtACoarseTargetFinishesWithAValidSurface) {
  ANGIOMESH_REQUIRE_SHARED_DATA(data);
  pipeline::Params params;
  pipeline::apply(params, "target_edge_length", "2.0938");
  const auto result = pipeline::run({data / "prism-avm-ctdsa/AVM.nii.gz", nullptr}, params,
                                    {.until = "conditioning"});
  ASSERT_EQ(result.last_stage, "conditioning");
  const auto& stats = result.stages.back().stats;
  EXPECT_GT(stats["repair_pairs"].get<int64_t>(), 0) << "the repair path was not exercised";
  const auto r = mesh::report(*result.mesh, nullptr, {.self_intersections = false});
  EXPECT_TRUE(r.closed && r.manifold && r.oriented);
  EXPECT_EQ(r.components, 1);
  EXPECT_EQ(r.genus, 0);
  std::printf("AVM.nii.gz at 2.09 mm: kept \"%s\", %zu faces, %d repair steps\n",
              stats["fallback"].get<std::string>().c_str(), result.mesh->faces.size(),
              stats["repair_iterations"].get<int>());
}

INSTANTIATE_TEST_SUITE_P(Shared, PipelineOnRealData,
                         ::testing::Values("vmtk-aorta-mra/aorta-surface-open-ends.stl",
                                           "vmtk-aorta-mra/aorta.mha",
                                           "vtk-carotid-pcmra/carotid.vtk",
                                           "simvascular-demo-aorta/demo_model.vtp",
                                           "prism-avm-ctdsa/AVM.nii.gz"),
                         [](const auto& param_info) {
                           std::string name = param_info.param;
                           name = name.substr(name.find('/') + 1);
                           for (char& c : name)
                             if (!std::isalnum(static_cast<unsigned char>(c))) c = '_';
                           return name;
                         });

}  // namespace
}  // namespace angiomesh
