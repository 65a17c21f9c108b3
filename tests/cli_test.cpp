// The angiomesh command line, run as a process: exit codes, files written, JSON shapes.
#include "support/test_support.h"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <fstream>

namespace angiomesh {
namespace {

using testing::run_command;

std::string cli() { return (testing::bin_dir() / "angiomesh").string(); }

nlohmann::json read_json(const std::filesystem::path& p) {
  std::ifstream in(p);
  return nlohmann::json::parse(in);
}

TEST(CliTest, PhantomThenInspectDescribesTheVolume) {
  testing::TempDir dir;
  const auto volume = dir / "tree.nii.gz";
  const auto truth = dir / "truth.json";
  auto r = run_command(cli() + " phantom --preset tree --out " + volume.string() + " --truth " +
                       truth.string() + " --seed 3");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  ASSERT_TRUE(std::filesystem::exists(volume));
  const auto t = read_json(truth);
  EXPECT_GT(t["nodes"].size(), 5u) << "the truth lists the centre-line nodes";
  EXPECT_GT(t["edges"].size(), 4u);
  r = run_command(cli() + " inspect " + volume.string() + " --json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto j = nlohmann::json::parse(r.output);
  EXPECT_EQ(j["dims"].size(), 3u);
  EXPECT_EQ(j["spacing"].size(), 3u);
  EXPECT_EQ(j["origin"].size(), 3u);
}

TEST(CliTest, RunWritesMeshIntermediatesAndReport) {
  testing::TempDir dir;
  const auto mesh = dir / "mesh.ply";
  const auto report = dir / "report.json";
  const auto inter = dir / "stages";
  const auto r = run_command(cli() + " run phantom:tree -o " + mesh.string() + " --intermediates " +
                             inter.string() + " --report " + report.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("[3/"), std::string::npos) << "plain progress lines per stage: " << r.output;
  EXPECT_TRUE(std::filesystem::exists(mesh));
  EXPECT_TRUE(std::filesystem::exists(inter / "01-volume.nii.gz"));
  EXPECT_TRUE(std::filesystem::exists(inter / "02-levelset.nii.gz"));
  EXPECT_TRUE(std::filesystem::exists(inter / "03-isosurface.ply"));
  const auto j = read_json(report);
  for (const char* key : {"input", "params", "stages", "result"})
    EXPECT_TRUE(j.contains(key)) << "report has " << key;
  ASSERT_GE(j["stages"].size(), 3u);
  for (const auto& s : j["stages"])
    for (const char* key : {"name", "seconds", "peak_rss_bytes", "stats"})
      EXPECT_TRUE(s.contains(key)) << "stage entry has " << key;
  EXPECT_EQ(j["result"]["genus"], 0);
  const auto check = run_command(cli() + " check " + mesh.string() + " --json");
  ASSERT_EQ(check.exit_code, 0) << check.output;
  const auto c = nlohmann::json::parse(check.output);
  EXPECT_EQ(c["genus"], 0) << "check reads the mesh run wrote";
}

TEST(CliTest, UntilStopsEarlyAndSetValidatesKeys) {
  testing::TempDir dir;
  auto r = run_command(cli() + " run phantom:tree --until levelset --intermediates " +
                       (dir / "s").string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_TRUE(std::filesystem::exists(dir / "s" / "02-levelset.nii.gz"));
  EXPECT_FALSE(std::filesystem::exists(dir / "s" / "03-isosurface.ply"));
  r = run_command(cli() + " run phantom:tree --set no_such_key=1");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("no_such_key"), std::string::npos) << r.output;
}

TEST(CliTest, BadInputExitsWithCodeTwo) {
  testing::TempDir dir;
  const auto bad = dir / "bad.nii";
  std::ofstream(bad) << "not a nifti file";
  auto r = run_command(cli() + " run " + bad.string());
  EXPECT_EQ(r.exit_code, 2) << r.output;
  r = run_command(cli() + " inspect " + (dir / "missing.nrrd").string());
  EXPECT_EQ(r.exit_code, 2) << r.output;
  r = run_command(cli() + " run phantom:tree --seed 1,1,1");
  EXPECT_EQ(r.exit_code, 2) << "a seed in background: " << r.output;
  EXPECT_NE(r.output.find("background"), std::string::npos) << r.output;
  r = run_command(cli() + " check " + bad.string());
  EXPECT_EQ(r.exit_code, 2) << r.output;
}

TEST(CliTest, CheckListsTheIntersectingFacePairs) {
  testing::TempDir dir;
  const auto path = dir / "crossing.off";
  // A horizontal triangle and a vertical one through it.
  std::ofstream(path) << "OFF\n6 2 0\n0 0 0\n2 0 0\n0 2 0\n0.5 0.2 -1\n0.5 0.8 -1\n0.5 0.5 1\n"
                         "3 0 1 2\n3 3 4 5\n";
  auto r = run_command(cli() + " check " + path.string() + " --list-self-intersections 5");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("intersecting pair: face 0 at"), std::string::npos) << r.output;
  r = run_command(cli() + " check " + path.string() + " --json --list-self-intersections 5");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto j = nlohmann::json::parse(r.output);
  ASSERT_EQ(j["intersecting_pairs"].size(), 1u) << r.output;
  EXPECT_EQ(j["intersecting_pairs"][0][0]["face"], 0);
  EXPECT_EQ(j["intersecting_pairs"][0][1]["face"], 1);
  EXPECT_NEAR(j["intersecting_pairs"][0][1]["centroid"][2].get<double>(), -1.0 / 3, 1e-9);
}

TEST(CliTest, PhysicalSeedOutsideTheVolumeIsRejected) {
  const auto r = run_command(cli() + " run phantom:tree --until levelset --seed-mm 9999,0,0");
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("outside the volume"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace angiomesh
