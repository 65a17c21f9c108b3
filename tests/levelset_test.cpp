// Stage 2: fast marching with topology control (core/levelset/levelset.h).
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/phantom/phantom.h"
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"
#include "support/test_support.h"

#include <gtest/gtest.h>
#include <chrono>
#include <cmath>
#include <thread>

namespace angiomesh {
namespace {

// A solid torus (ring radius R, tube radius r, mm) with a smooth partial-volume profile.
Volume torus_volume(double R = 8, double r = 2.5, double spacing = 0.5) {
  Volume v;
  const int64_t n = static_cast<int64_t>(2 * (R + r + 3) / spacing);
  v.dims = {n, n, static_cast<int64_t>(2 * (r + 3) / spacing)};
  v.spacing = Eigen::Vector3d::Constant(spacing);
  v.data.resize(static_cast<size_t>(v.voxel_count()));
  const Eigen::Vector3d centre = v.to_physical(
      Eigen::Vector3d(double(v.dims[0] - 1), double(v.dims[1] - 1), double(v.dims[2] - 1)) / 2);
  for (int64_t k = 0; k < v.dims[2]; ++k)
    for (int64_t j = 0; j < v.dims[1]; ++j)
      for (int64_t i = 0; i < v.dims[0]; ++i) {
        const Eigen::Vector3d p = v.to_physical(Eigen::Vector3d(double(i), double(j), double(k))) - centre;
        const double d = std::hypot(std::hypot(p.x(), p.y()) - R, p.z()) - r;
        v.at(i, j, k) = static_cast<float>(0.5 - 0.5 * std::tanh(d / spacing));
      }
  return v;
}

using testing::normalized_phantom;

TEST(LevelsetTest, HasTheFourteenFreudenthalNeighbours) {
  const auto& offsets = levelset::neighbour_offsets();
  ASSERT_EQ(offsets.size(), 14u) << "the Freudenthal triangulation has 14 neighbours per vertex";
  for (const auto& o : offsets) {
    const bool sign_consistent = (o.array() >= 0).all() || (o.array() <= 0).all();
    EXPECT_TRUE(sign_consistent) << "every edge runs along the main diagonal's orthant: " << o.transpose();
  }
}

TEST(LevelsetTest, ArrivalTimesStayBelowTheGivenLevelInside) {
  const Volume v = torus_volume();
  levelset::Options o;
  o.level = 0.05;
  const auto r = levelset::run(v, {levelset::automatic_seed(v)}, o);
  EXPECT_FALSE(r.level_automatic);
  EXPECT_DOUBLE_EQ(r.level, 0.05);
  int64_t inside = 0;
  for (size_t n = 0; n < r.inside.size(); ++n)
    if (r.inside[n]) {
      ++inside;
      EXPECT_LE(r.arrival[n], 0.05f) << "an inside voxel arrived after the level";
    }
  EXPECT_EQ(inside, r.conquered);
  EXPECT_GT(inside, 1000) << "the front filled the torus tube";
}

TEST(LevelsetTest, BlocksTheVoxelsThatWouldCloseTheRing) {
  const Volume v = torus_volume();
  const auto r = levelset::run(v, {levelset::automatic_seed(v)});
  EXPECT_GT(r.blocked, 0) << "the two fronts around the ring meet and must be kept apart";
  EXPECT_GT(r.cut_edges, 0);
  EXPECT_EQ(r.components, 1);
}

TEST(LevelsetTest, IsDeterministic) {
  const auto p = normalized_phantom(phantom::Preset::kTree, 0.1);
  const auto seed = levelset::automatic_seed(p.volume);
  const auto a = levelset::run(p.volume, {seed});
  const auto b = levelset::run(p.volume, {seed});
  EXPECT_EQ(a.level, b.level);
  EXPECT_EQ(a.inside, b.inside) << "same input, same conquered set";
  EXPECT_EQ(a.arrival, b.arrival) << "same input, same arrival times";
}

TEST(LevelsetTest, AutomaticSeedLiesInsideTheTreeOnEveryPreset) {
  for (const auto& name : phantom::preset_names()) {
    if (name == "paper-scale") continue;  // covered by the benchmark
    const auto p = normalized_phantom(phantom::parse_preset(name), 0.1);
    const auto s = levelset::automatic_seed(p.volume);
    const Eigen::Vector3d x = p.volume.to_physical(s.cast<double>());
    EXPECT_LT(p.truth.phi(x), 0) << name << ": the automatic seed lies inside a vessel";
  }
}

TEST(LevelsetTest, RejectsSeedsOutsideOnTheBorderOrInBackground) {
  const Volume v = torus_volume();
  auto expect_invalid = [&](const Eigen::Vector3d& s, const std::string& what) {
    try {
      levelset::validate_seeds(v, {s});
      FAIL() << "seed accepted: " << what;
    } catch (const InvalidInput& e) {
      EXPECT_NE(std::string(e.what()).find(what), std::string::npos) << e.what();
    }
  };
  expect_invalid({-1, 5, 5}, "outside the volume");
  expect_invalid({5, 5, double(v.dims[2] + 3)}, "outside the volume");
  expect_invalid({0, 5, 5}, "border");
  expect_invalid({2, 2, 2}, "background");
  const auto good = levelset::automatic_seed(v);
  EXPECT_NO_THROW(levelset::validate_seeds(v, {good.cast<double>()}));
}

TEST(LevelsetTest, ReportsNoVesselFoundOnAnEmptyVolume) {
  Volume v;
  v.dims = {20, 20, 20};
  v.data.assign(8000, 0.f);
  try {
    levelset::automatic_seed(v);
    FAIL() << "an all-zero volume has no vessel";
  } catch (const InvalidInput& e) {
    EXPECT_NE(std::string(e.what()).find("no vessel found"), std::string::npos) << e.what();
  }
}

TEST(LevelsetTest, CancelsWithinASecond) {
  const auto p = normalized_phantom(phantom::Preset::kTree);
  const auto seed = levelset::automatic_seed(p.volume);
  StageContext ctx;
  std::chrono::steady_clock::time_point cancelled_at;
  bool fired = false;
  ctx.progress = [&](double, std::string_view) {
    if (!fired) {
      fired = true;
      cancelled_at = std::chrono::steady_clock::now();
      ctx.cancel.cancel();
    }
  };
  EXPECT_THROW(levelset::run(p.volume, {seed}, {}, ctx), Cancelled);
  ASSERT_TRUE(fired) << "the march reports progress while it runs";
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - cancelled_at).count();
  EXPECT_LT(seconds, 1.0) << "cancellation reaches the marching loop promptly";
}

TEST(LevelsetTest, MergesFrontsOfSeveralSeedsIntoOneObject) {
  const Volume v = torus_volume();
  const auto a = levelset::automatic_seed(v);
  // The diametrically opposite point of the ring.
  const Eigen::Vector3i b(int(v.dims[0] - 1 - a.x()), int(v.dims[1] - 1 - a.y()), a.z());
  ASSERT_GT(v.at(b.x(), b.y(), b.z()), 0.5f);
  const auto r = levelset::run(v, {a, b});
  EXPECT_GE(r.merges, 1) << "the two fronts meet once and merge";
  EXPECT_EQ(r.components, 1);
  EXPECT_GT(r.blocked, 0) << "the second meeting would close the ring and is blocked";
}

}  // namespace
}  // namespace angiomesh
