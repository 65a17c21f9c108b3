// The pipeline and its parameters (core/pipeline/).
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/io.h"
#include "angiomesh/phantom/phantom.h"
#include "angiomesh/pipeline/pipeline.h"
#include "angiomesh/util/error.h"

#include "support/test_support.h"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <cstdio>
#include <set>

namespace angiomesh {
namespace {

pipeline::Input phantom_input(phantom::Preset preset = phantom::Preset::kTree) {
  phantom::Options o;
  o.preset = preset;
  return {"phantom", std::make_shared<Volume>(phantom::generate(o).volume)};
}

// The final mesh report of a whole run: closed, 2-manifold, genus 0, no inverted face, no face
// crossing another.
void expect_valid_final_mesh(const nlohmann::json& result) {
  EXPECT_EQ(result["closed"], true);
  EXPECT_EQ(result["manifold"], true);
  EXPECT_EQ(result["genus"], 0);
  EXPECT_EQ(result["inverted_faces"], 0);
  EXPECT_EQ(result["self_intersections"], 0);
}

TEST(ParamsTest, RejectsUnknownKeysNamingTheValidOnes) {
  pipeline::Params p;
  try {
    pipeline::apply(p, "anisotropyy", "3");
    FAIL() << "unknown key accepted";
  } catch (const InvalidInput& e) {
    EXPECT_NE(std::string(e.what()).find("anisotropy"), std::string::npos) << e.what();
  }
}

TEST(ParamsTest, RejectsOutOfRangeValuesWithTheRange) {
  pipeline::Params p;
  try {
    pipeline::apply(p, "anisotropy", "0.5");
    FAIL() << "anisotropy 0.5 accepted";
  } catch (const InvalidInput& e) {
    EXPECT_NE(std::string(e.what()).find("[1, 10]"), std::string::npos) << e.what();
  }
  EXPECT_THROW(pipeline::apply(p, "threads", "many"), InvalidInput);
  EXPECT_THROW(pipeline::apply(p, "junction_mesher", "magic"), InvalidInput);
  EXPECT_THROW(pipeline::apply(p, "level", "-1"), InvalidInput);
}

TEST(ParamsTest, AppliesTextJsonAndSeeds) {
  pipeline::Params p;
  pipeline::apply(p, "level", "0.25");
  pipeline::apply(p, "level", "auto");
  EXPECT_FALSE(p.level.has_value());
  pipeline::apply_json(p, nlohmann::json::parse(
                              R"({"anisotropy": 2, "rotation_optimisation": false,
                                  "seeds": [{"voxel": [1, 2, 3]}, {"mm": [1.5, 2, -3]}]})"));
  EXPECT_DOUBLE_EQ(p.anisotropy, 2);
  EXPECT_FALSE(p.rotation_optimisation);
  ASSERT_EQ(p.seeds.size(), 2u);
  EXPECT_EQ(p.seeds[1].kind, pipeline::Seed::Kind::kPhysical);
  EXPECT_DOUBLE_EQ(p.seeds[1].value.z(), -3);
  EXPECT_THROW(pipeline::parse_seed("1,2", pipeline::Seed::Kind::kVoxel), InvalidInput);
  EXPECT_THROW(pipeline::parse_seed("1,2,3.5", pipeline::Seed::Kind::kVoxel), InvalidInput);
  const auto j = pipeline::to_json(p);
  EXPECT_EQ(j["seeds"].size(), 2u);
  EXPECT_EQ(j["level"], "auto");
}

TEST(PipelineTest, RunsStagesInOrderAndEmitsEachArtifact) {
  std::vector<std::string> started, finished, artifacts;
  pipeline::Callbacks cb;
  cb.stage_started = [&](const std::string& s, int n, int) {
    started.push_back(s);
    EXPECT_EQ(n, int(started.size())) << "stages are numbered from 1 in order";
  };
  cb.stage_finished = [&](const pipeline::StageReport& r) {
    finished.push_back(r.name);
    EXPECT_GE(r.seconds, 0);
    EXPECT_GT(r.peak_rss_bytes, 0);
  };
  cb.artifact = [&](const pipeline::Artifact& a) {
    artifacts.push_back(a.stage);
    if (a.kind == pipeline::Artifact::Kind::kMesh) EXPECT_TRUE(a.mesh && !a.mesh->faces.empty());
    if (a.kind == pipeline::Artifact::Kind::kVolume) EXPECT_TRUE(a.volume && !a.volume->empty());
  };
  const auto r = pipeline::run(phantom_input(), {}, {}, cb);
  const auto names = pipeline::stage_names();
  EXPECT_EQ(started, names);
  EXPECT_EQ(finished, names);
  EXPECT_EQ(artifacts, names);
  ASSERT_TRUE(r.mesh);
  EXPECT_EQ(r.report["stages"].size(), names.size());
  EXPECT_EQ(r.report["result"]["genus"], 0);
  EXPECT_TRUE(r.report["stages"][1]["stats"].contains("level")) << "the t used is reported";
}

TEST(PipelineTest, StopsAfterTheRequestedStage) {
  pipeline::RunOptions o;
  o.until = "levelset";
  const auto r = pipeline::run(phantom_input(), {}, o);
  EXPECT_EQ(r.last_stage, "levelset");
  EXPECT_EQ(r.stages.size(), 2u);
  EXPECT_FALSE(r.mesh) << "no mesh before the isosurface stage";
  o.until = "nonsense";
  EXPECT_THROW(pipeline::run(phantom_input(), {}, o), InvalidInput);
}

TEST(PipelineTest, ReportsNoVesselFoundOnAnAllZeroVolume) {
  auto v = std::make_shared<Volume>();
  v->dims = {16, 16, 16};
  v->data.assign(4096, 0.f);
  try {
    pipeline::run({"zeros", v}, {});
    FAIL() << "an all-zero volume produced a mesh";
  } catch (const InvalidInput& e) {
    EXPECT_NE(std::string(e.what()).find("no vessel found"), std::string::npos) << e.what();
  }
}

TEST(PipelineTest, StopsOnCancellation) {
  CancelToken cancel;
  pipeline::Callbacks cb;
  cb.stage_finished = [&](const pipeline::StageReport& r) {
    if (r.name == "volume") cancel.cancel();
  };
  EXPECT_THROW(pipeline::run(phantom_input(), {}, {}, cb, cancel), Cancelled);
}

TEST(PipelineTest, AcceptsSeedsInPhysicalCoordinates) {
  auto input = phantom_input();
  pipeline::RunOptions o;
  o.until = "levelset";
  const auto automatic = pipeline::run(input, {}, o);
  const auto& s = automatic.stages[1].stats["seeds"][0];
  const Eigen::Vector3d voxel(s[0].get<double>(), s[1].get<double>(), s[2].get<double>());
  pipeline::Params p;
  p.seeds.push_back({pipeline::Seed::Kind::kPhysical, input.volume->to_physical(voxel)});
  const auto physical = pipeline::run(input, p, o);
  EXPECT_EQ(physical.stages[1].stats["seeds"][0], s) << "the mm seed maps back to the same voxel";
  EXPECT_EQ(physical.stages[1].stats["seed_rule"], "given");
}

TEST(PipelineTest, RejectsSeedsInBackground) {
  pipeline::Params p;
  p.seeds.push_back({pipeline::Seed::Kind::kVoxel, {1, 1, 1}});
  EXPECT_THROW(pipeline::run(phantom_input(), p), InvalidInput);
}

TEST(PipelineTest, EndsWithOneClosedGenusZeroQuadDominantMeshWithSegmentLabels) {
  const auto r = pipeline::run(phantom_input(), {});
  EXPECT_EQ(r.last_stage, "assembly");
  ASSERT_TRUE(r.mesh);
  const auto& result = r.report["result"];
  EXPECT_EQ(result["genus"], 0);
  EXPECT_EQ(result["closed"], true);
  EXPECT_EQ(result["manifold"], true);
  EXPECT_EQ(result["components"], 1);
  const auto& kind = r.mesh->face_ints.at("kind");
  const auto& segment = r.mesh->face_ints.at("segment");
  ASSERT_EQ(kind.size(), r.mesh->faces.size());
  ASSERT_EQ(segment.size(), r.mesh->faces.size());
  int64_t tube_faces = 0, tube_quads = 0;
  for (size_t f = 0; f < kind.size(); ++f) {
    ASSERT_TRUE(kind[f] >= 0 && kind[f] <= 2);
    if (kind[f] == 0) {
      ++tube_faces;
      tube_quads += r.mesh->faces[f].size() == 4;
    }
  }
  ASSERT_GT(tube_faces, 0);
  // Tubes are quads but at their transitions (sample counts doubling towards the interface with
  // more samples; with MIQ junctions the two interfaces of a tube differ more, ~10 % triangles),
  // and no inner tube vertex off a transition is irregular.
  EXPECT_GT(double(tube_quads) / double(tube_faces), 0.8) << "tubes are quads but at transitions";
  EXPECT_EQ(r.stages[7].stats["irregular_vertices_off_transitions"], 0);
}

TEST(PipelineTest, ASurfaceFileEntersAtConditioning) {
  testing::TempDir dir;
  auto p = testing::normalized_phantom(phantom::Preset::kTree);
  const auto ls = levelset::run(p.volume, {levelset::automatic_seed(p.volume)});
  const auto path = dir.path() / "tree-surface.ply";
  mesh::write(isosurface::run(p.volume, ls).mesh, path);
  pipeline::RunOptions o;
  o.until = "segmentation";
  const auto r = pipeline::run({path, nullptr}, {}, o);
  ASSERT_EQ(r.stages.size(), 3u);
  EXPECT_EQ(r.stages[0].name, "conditioning");
  EXPECT_EQ(r.report["input"]["format"], "surface");
  EXPECT_GT(r.stages[2].stats["tubes"].get<int>(), 0);
  o.until = "isosurface";
  EXPECT_THROW(pipeline::run({path, nullptr}, {}, o), InvalidInput) << "ends before it enters";
}

// Junctions by MIQ (stage 7) hand their boundary vertices to the tubes (stage 8): the assembled
// mesh is closed with no T-junction, and the junctions are quads.
TEST(PipelineTest, MiqJunctionsMeetTheTubesInOneClosedQuadDominantMesh) {
  pipeline::Params p;  // the defaults: junction_mesher=miq, junction_fallback=quads
  EXPECT_EQ(p.junction_mesher, pipeline::JunctionMesher::kMiq);
  EXPECT_EQ(p.junction_fallback, pipeline::JunctionFallback::kQuads);
  const auto r = pipeline::run(phantom_input(), p);
  ASSERT_TRUE(r.mesh);
  const auto& result = r.report["result"];
  EXPECT_EQ(result["closed"], true);
  EXPECT_EQ(result["manifold"], true);
  EXPECT_EQ(result["components"], 1);
  EXPECT_EQ(result["genus"], 0);
  EXPECT_EQ(result["inverted_faces"], 0);
  const auto& junctions = r.stages[6].stats;
  ASSERT_EQ(junctions["mesher"], "miq");
  const int64_t patches = junctions["junctions"], kept = junctions["kept_as_triangles"];
  EXPECT_GE(patches, 5);
  EXPECT_LE(kept * 4, patches) << junctions.dump();
  // Faces of the junctions and caps that MIQ meshed are quads.
  const auto& kind = r.mesh->face_ints.at("kind");
  const auto& segment = r.mesh->face_ints.at("segment");
  std::set<int32_t> triangle_segments;
  for (const auto& k : junctions["kept_as_triangles_junctions"])
    for (int32_t g : k["segments"]) triangle_segments.insert(g);
  int64_t miq_faces = 0, miq_quads = 0;
  for (size_t f = 0; f < kind.size(); ++f)
    if (kind[f] != 0 && !triangle_segments.count(segment[f])) {
      ++miq_faces;
      miq_quads += r.mesh->faces[f].size() == 4;
    }
  ASSERT_GT(miq_faces, 0);
  EXPECT_EQ(miq_quads, miq_faces);
  EXPECT_LT(result["angle_deviation_mean_deg"].get<double>(), 10.0);
}

// A tube farther from its triangles than tube_max_deviation·h is meshed again with closer rings:
// on the tree phantom a bound just under the largest deviation of a run without it (0.95 ×)
// re-meshes a tube, brings the largest deviation within the bound, and the mesh stays valid; 0
// turns it off. (The bound is taken from the run without it, since any change upstream moves
// the tubes' deviations.)
TEST(PipelineTest, TubesFartherThanTubeMaxDeviationGetCloserRings) {
  pipeline::Params off;
  off.tube_max_deviation = 0;
  const auto a = pipeline::run(phantom_input(), off);
  ASSERT_TRUE(a.mesh);
  const auto& ta = a.stages[7].stats;
  ASSERT_EQ(ta["anisotropy"], 3.0);
  EXPECT_EQ(ta["remeshed_for_deviation"], 0);
  const double h = ta["target_edge_length"];
  const double bound = 0.95 * ta["deviation_max"].get<double>() / h;
  ASSERT_GT(bound, 0.05) << "the tree's tubes deviate from their triangles";
  pipeline::Params tight;
  tight.tube_max_deviation = bound;
  const auto b = pipeline::run(phantom_input(), tight);
  ASSERT_TRUE(b.mesh);
  const auto& tb = b.stages[7].stats;
  EXPECT_GE(tb["remeshed_for_deviation"].get<int>(), 1);
  EXPECT_LE(tb["deviation_max"].get<double>(), bound * h);
  EXPECT_LT(tb["deviation_max"].get<double>(), ta["deviation_max"].get<double>());
  EXPECT_GT(b.mesh->faces.size(), a.mesh->faces.size()) << "closer rings, more faces";
  expect_valid_final_mesh(b.report["result"]);
}

// By default the tubes' bound follows the junctions: on the tree phantom no tube mesh ends farther
// from its triangles than the farthest junction mesh from its own (or a quarter edge), where one
// tube at rings 3h apart was half as far again and set the mesh's Hausdorff distance alone.
TEST(PipelineTest, TubesAreNoFartherFromTheirTrianglesThanTheJunctionsByDefault) {
  const auto r = pipeline::run(phantom_input(), pipeline::Params{});
  ASSERT_TRUE(r.mesh);
  const auto& junctions = r.stages[6].stats;
  const auto& tubes = r.stages[7].stats;
  const double h = tubes["target_edge_length"];
  const double bound = std::max(junctions["hausdorff"].get<double>(), 0.25 * h);
  EXPECT_LE(tubes["deviation_max"].get<double>(), bound);
  EXPECT_GE(tubes["remeshed_for_deviation"].get<int>(), 1) << "a tube the bound catches";
}

// Issue 7's whole-pipeline check on every small preset: the MIQ mesh is closed, genus 0, without
// inverted faces, at least 95 % quads with angles within 10° of 90° on average, and irregular
// tube vertices only at transitions.
class MiqOnPreset : public ::testing::TestWithParam<phantom::Preset> {};

TEST_P(MiqOnPreset, GivesAClosedGenusZeroQuadMesh) {
  pipeline::Params p;
  pipeline::apply(p, "junction_mesher", "miq");
  pipeline::apply(p, "junction_fallback", "triangles");
  const auto r = pipeline::run(phantom_input(GetParam()), p);
  const auto& result = r.report["result"];
  expect_valid_final_mesh(result);
  const auto& junctions = r.stages[6].stats;
  const auto& tubes = r.stages[7].stats;
  EXPECT_EQ(tubes["irregular_vertices_off_transitions"], 0);
  std::printf("quad ratio %.3f, patches %d, kept as triangles %d\n",
              result["quad_ratio"].get<double>(), junctions["junctions"].get<int>(),
              junctions["kept_as_triangles"].get<int>());
  EXPECT_GE(result["quad_ratio"].get<double>(), 0.95)
      << "junctions kept as triangles: " << junctions["kept_as_triangles_junctions"].dump()
      << "; tubes: " << tubes["kept_as_triangles_segments"].dump();
  EXPECT_LE(result["angle_deviation_mean_deg"].get<double>(), 10.0);
}

INSTANTIATE_TEST_SUITE_P(Presets, MiqOnPreset,
                         ::testing::Values(phantom::Preset::kTree, phantom::Preset::kLoop,
                                           phantom::Preset::kKissing, phantom::Preset::kTortuous,
                                           phantom::Preset::kStenosis));

// The three fallbacks for patches MIQ does not mesh (here: every patch over junction_max_faces):
// recombined into quads (the default), kept as triangles, or the job fails with a typed error
// naming the junction and why.
TEST(PipelineTest, JunctionFallbackFailNamesTheJunctionItCannotMesh) {
  pipeline::Params p;
  pipeline::apply(p, "junction_max_faces", "300");
  pipeline::apply(p, "junction_fallback", "triangles");
  pipeline::RunOptions o;
  o.until = "junctions";
  const auto lenient = pipeline::run(phantom_input(), p, o);
  const auto& kept = lenient.stages.back().stats["kept_as_triangles_junctions"];
  ASSERT_FALSE(kept.empty()) << "the tree phantom has junction patches over 300 faces";
  const std::string reason = kept[0]["reason"];
  EXPECT_NE(reason.find("junction_max_faces"), std::string::npos) << reason;
  EXPECT_EQ(lenient.stages.back().stats["recombined"], 0);
  pipeline::apply(p, "junction_fallback", "fail");
  try {
    pipeline::run(phantom_input(), p, o);
    ADD_FAILURE() << "junction_fallback=fail did not fail the job";
  } catch (const InternalError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("junction segment"), std::string::npos) << what;
    EXPECT_NE(what.find("junction_fallback=quads"), std::string::npos) << what;
    EXPECT_NE(what.find("=triangles"), std::string::npos) << what;
  }
}

// junction_fallback=quads (the default) with every patch over junction_max_faces: all junctions
// and caps recombined (junctions/recombine.h), the whole mesh still closed, genus 0, without
// inverted or crossing faces and at least 95 % quads; the patches named with MIQ's reason.
// recombine_max_faces below the patches keeps them as triangles instead.
TEST(PipelineTest, RecombinedJunctionsGiveAClosedQuadMesh) {
  pipeline::Params p;
  pipeline::apply(p, "junction_max_faces", "100");
  const auto r = pipeline::run(phantom_input(), p);
  const auto& result = r.report["result"];
  expect_valid_final_mesh(result);
  const auto& junctions = r.stages[6].stats;
  EXPECT_EQ(junctions["recombined"], junctions["junctions"]) << junctions.dump();
  EXPECT_EQ(junctions["kept_as_triangles"], 0);
  const std::string reason = junctions["recombined_junctions"][0]["reason"];
  EXPECT_NE(reason.find("junction_max_faces"), std::string::npos) << reason;
  std::printf("recombined: quad ratio %.3f, angle deviation %.2f, faces %d\n",
              result["quad_ratio"].get<double>(), result["angle_deviation_mean_deg"].get<double>(),
              result["faces"].get<int>());
  EXPECT_GE(result["quad_ratio"].get<double>(), 0.95);
  EXPECT_LT(result["angle_deviation_mean_deg"].get<double>(), 12.0);
  EXPECT_EQ(r.stages[7].stats["junctions_kept_as_triangles_for_crossings"].size(), 0u);

  pipeline::apply(p, "recombine_max_faces", "100");
  pipeline::RunOptions o;
  o.until = "junctions";
  const auto capped = pipeline::run(phantom_input(), p, o);
  const auto& stats = capped.stages.back().stats;
  EXPECT_EQ(stats["recombined"], 0);
  EXPECT_EQ(stats["kept_as_triangles"], stats["junctions"]);
  const std::string why = stats["kept_as_triangles_junctions"][0]["reason"];
  EXPECT_NE(why.find("recombine_max_faces"), std::string::npos) << why;
}

TEST(PipelineTest, TrianglesJunctionMesherKeepsTheConditionedTriangles) {
  pipeline::Params p;
  pipeline::apply(p, "junction_mesher", "triangles");
  pipeline::RunOptions o;
  o.until = "junctions";
  const auto r = pipeline::run(phantom_input(), p, o);
  const auto& junctions = r.stages.back().stats;
  EXPECT_EQ(junctions["mesher"], "triangles");
  for (const auto& face : r.mesh->faces) ASSERT_EQ(face.size(), 3u);
}

}  // namespace
}  // namespace angiomesh
