// Stage 2: fast marching with topology control (core/levelset/levelset.h).
#include "angiomesh/isosurface/isosurface.h"
#include "angiomesh/levelset/levelset.h"
#include "angiomesh/mesh/report.h"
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

// A box of uniform bright intensity: the cost is cost_min everywhere (no gradient, f = 1).
Volume bright_box(int64_t nx, int64_t ny, int64_t nz, double spacing = 0.5) {
  Volume v;
  v.dims = {nx, ny, nz};
  v.spacing = Eigen::Vector3d::Constant(spacing);
  v.data.assign(static_cast<size_t>(v.voxel_count()), 1.f);
  return v;
}

TEST(LevelsetTest, FillsTheVolumeUpToButNeverOntoItsBorder) {
  const Volume v = bright_box(14, 11, 9);
  levelset::Options o;
  o.level = 1.0;  // far beyond any arrival time here (at most ~20 steps of cost_min · 0.87 mm)
  const auto r = levelset::run(v, {Eigen::Vector3i(6, 5, 4)}, o);
  int64_t border_inside = 0;
  for (int64_t k = 0; k < v.dims[2]; ++k)
    for (int64_t j = 0; j < v.dims[1]; ++j)
      for (int64_t i = 0; i < v.dims[0]; ++i) {
        const bool border = i == 0 || j == 0 || k == 0 || i == v.dims[0] - 1 ||
                            j == v.dims[1] - 1 || k == v.dims[2] - 1;
        border_inside += border && r.inside[v.index(i, j, k)];
      }
  EXPECT_EQ(border_inside, 0) << "the object never touches the volume border";
  EXPECT_EQ(r.conquered, (v.dims[0] - 2) * (v.dims[1] - 2) * (v.dims[2] - 2))
      << "a convex box is contractible: every voxel off the border is conquered in the end";
  EXPECT_EQ(r.components, 1);
  // Uniform cost: the arrival time along an axis is steps · cost_min · spacing, on the voxels
  // next to the border (one-sided gradients there) as in the middle.
  EXPECT_FLOAT_EQ(r.arrival[v.index(9, 5, 4)], float(3 * o.cost_min * 0.5));
  EXPECT_FLOAT_EQ(r.arrival[v.index(1, 5, 4)], float(5 * o.cost_min * 0.5));
  EXPECT_FLOAT_EQ(r.arrival[v.index(0, 5, 4)], float(6 * o.cost_min * 0.5))
      << "border voxels are reached (they carry an arrival time) but not conquered";
}

TEST(LevelsetTest, GivesArrivalTimesExactlyWhereTheFrontReached) {
  const Volume v = torus_volume();
  levelset::Options o;
  o.level = 0.05;  // level given: every conquered voxel is inside
  const auto r = levelset::run(v, {levelset::automatic_seed(v)}, o);
  const auto& offsets = levelset::neighbour_offsets();
  int64_t reached = 0, unexplained = 0, missing = 0;
  for (int64_t k = 1; k + 1 < v.dims[2]; ++k)
    for (int64_t j = 1; j + 1 < v.dims[1]; ++j)
      for (int64_t i = 1; i + 1 < v.dims[0]; ++i) {
        const int64_t idx = v.index(i, j, k);
        bool inside_neighbour = false;
        for (const auto& d : offsets) {
          const int64_t y = v.index(i + d.x(), j + d.y(), k + d.z());
          inside_neighbour |= r.inside[y] != 0;
          // Conquering a voxel gives every neighbour an arrival time.
          if (r.inside[idx] && !std::isfinite(r.arrival[y])) ++missing;
        }
        if (!std::isfinite(r.arrival[idx])) continue;
        ++reached;
        if (!r.inside[idx] && !inside_neighbour) ++unexplained;
      }
  EXPECT_GT(reached, r.conquered) << "the front reaches a band around the object";
  EXPECT_EQ(missing, 0) << "a neighbour of an inside voxel has no arrival time";
  EXPECT_EQ(unexplained, 0) << "an arrival time on a voxel no inside voxel reaches";
}

TEST(LevelsetTest, ClipsTheArrivalArtifactAtTheGivenTime) {
  const Volume v = torus_volume();
  const auto r = levelset::run(v, {levelset::automatic_seed(v)});
  const auto clipped = levelset::clipped_arrival(r, 2 * r.level);
  ASSERT_EQ(clipped.size(), r.arrival.size());
  int64_t wrong = 0;
  for (size_t n = 0; n < clipped.size(); ++n)
    wrong += clipped[n] != std::min(r.arrival[n], float(2 * r.level));
  EXPECT_EQ(wrong, 0) << "each voxel holds min(eta, 2t), unreached voxels 2t";
}

// A bright box in a dark border with one voxel of f = 0.55 in the middle: the island costs (1 − f)² per step, so
// the front wraps around it and meets itself there; topology control keeps the island from being
// enclosed by a slit of blocked voxels out to the border, a fin inside the vessel. close_notches
// closes it.
TEST(LevelsetTest, ClosesTheSlitWhereTheFrontWrappedAroundALateBrightVoxel) {
  Volume v = bright_box(15, 15, 15);
  for (int64_t k = 0; k < 15; ++k)
    for (int64_t j = 0; j < 15; ++j)
      for (int64_t i = 0; i < 15; ++i)
        if (std::min({i, j, k, 14 - i, 14 - j, 14 - k}) == 0) v.at(i, j, k) = 0.f;  // dark border
  v.at(7, 7, 7) = 0.55f;
  levelset::Options o;
  o.level = 0.05;  // the box arrives within ~0.02, the island after 0.1
  const auto plain = levelset::run(v, {Eigen::Vector3i(3, 7, 7)}, o);
  ASSERT_FALSE(plain.inside[v.index(7, 7, 7)]) << "the island arrives after the level";
  EXPECT_GT(plain.blocked, 0) << "the front met itself around the island";
  EXPECT_EQ(plain.notches_closed, 0) << "close_notches is off by default";
  const auto plain_surface = isosurface::run(v, plain);
  EXPECT_GT(plain_surface.cut_faces, 0) << "the slit is a membrane of cut faces";

  o.close_notches = true;
  const auto closed = levelset::run(v, {Eigen::Vector3i(3, 7, 7)}, o);
  EXPECT_EQ(closed.blocked, 0) << "every blocked voxel of the slit went in";
  EXPECT_GT(closed.notches_closed, 0);
  EXPECT_TRUE(closed.inside[v.index(7, 7, 7)]) << "the island went in with them";
  EXPECT_EQ(closed.conquered, 13 * 13 * 13) << "all of the box off its border";
  EXPECT_EQ(closed.conquered, plain.conquered + closed.notches_closed + closed.notch_voxels);
  EXPECT_LE(closed.arrival[v.index(7, 7, 7)], float(*o.level)) << "added voxels arrive at t";
  const auto surface = isosurface::run(v, closed);
  EXPECT_EQ(surface.cut_faces, 0);
  const auto report = mesh::report(surface.mesh);
  EXPECT_TRUE(report.closed && report.manifold);
  EXPECT_EQ(report.components, 1);
  EXPECT_EQ(report.genus, 0);
}

// Dark voxels never go in: the gap topology control keeps between the two ends of a ring (the
// torus) stays open with close_notches.
TEST(LevelsetTest, KeepsTheCutOfARingWithCloseNotches) {
  const Volume v = torus_volume();
  levelset::Options o;
  o.close_notches = true;
  const auto r = levelset::run(v, {levelset::automatic_seed(v)}, o);
  EXPECT_GT(r.blocked, 0) << "the ring is still cut";
  const auto report = mesh::report(isosurface::run(v, r).mesh);
  EXPECT_EQ(report.genus, 0);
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

// Two bright balls far apart (radius 6 and 4 voxels) with a smooth partial-volume profile.
Volume two_balls(double spacing = 0.5) {
  Volume v;
  v.dims = {44, 24, 24};
  v.spacing = Eigen::Vector3d::Constant(spacing);
  v.data.resize(static_cast<size_t>(v.voxel_count()));
  for (int64_t k = 0; k < v.dims[2]; ++k)
    for (int64_t j = 0; j < v.dims[1]; ++j)
      for (int64_t i = 0; i < v.dims[0]; ++i) {
        const Eigen::Vector3d p{double(i), double(j), double(k)};
        const double d = std::min((p - Eigen::Vector3d(11, 12, 12)).norm() - 6,
                                  (p - Eigen::Vector3d(32, 12, 12)).norm() - 4);
        v.at(i, j, k) = static_cast<float>(0.5 - 0.5 * std::tanh(d));
      }
  return v;
}

TEST(LevelsetTest, KeepsTheLargestObjectWhenFrontsOfSeveralSeedsNeverMeet) {
  const Volume v = two_balls();
  levelset::Options o;
  o.level = 0.05;  // the balls fill long before a front could cross 8 voxels of background
  const Eigen::Vector3i big(11, 12, 12), small(32, 12, 12);
  const auto r = levelset::run(v, {small, big}, o);
  EXPECT_EQ(r.components, 2) << "each seed's front is an object of its own";
  EXPECT_EQ(r.merges, 0);
  int64_t in_big = 0, in_small = 0;
  for (int64_t k = 0; k < v.dims[2]; ++k)
    for (int64_t j = 0; j < v.dims[1]; ++j)
      for (int64_t i = 0; i < v.dims[0]; ++i)
        if (r.inside[v.index(i, j, k)]) ++(i < 22 ? in_big : in_small);
  EXPECT_GT(in_big, 500) << "the larger ball is the object";
  EXPECT_EQ(in_small, 0) << "the smaller front is reported, not kept";
  EXPECT_EQ(in_big, r.conquered);
  const auto swapped = levelset::run(v, {big, small}, o);
  EXPECT_EQ(swapped.inside, r.inside) << "the seeds' order does not matter";
  EXPECT_EQ(swapped.arrival, r.arrival);
  const auto twice = levelset::run(v, {big, big}, o);
  EXPECT_EQ(twice.components, 1) << "a seed given twice is one seed";
  EXPECT_EQ(twice.inside, r.inside);
}

}  // namespace
}  // namespace angiomesh
