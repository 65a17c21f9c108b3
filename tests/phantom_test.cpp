// Procedural phantoms (core/phantom): determinism, the implicit function phi, the intensity
// profile, noise / bias / blobs, and the geometric promises of each preset.
#include "angiomesh/phantom/phantom.h"
#include "angiomesh/util/error.h"

#include <gtest/gtest.h>
#include <tbb/global_control.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <iostream>
#include <map>
#include <numbers>
#include <queue>
#include <random>
#include <set>

namespace angiomesh::phantom {
namespace {

using Eigen::Vector3d;

double profile(double phi, double h) {
  return 0.1 + 0.8 * 0.5 * std::erfc(phi / (0.5 * h * std::numbers::sqrt2));
}

Vector3d centre(const Volume& v, int64_t i, int64_t j, int64_t k) {
  return v.to_physical(Vector3d(double(i), double(j), double(k)));
}

std::map<int, int> degrees(const Truth& t) {
  std::map<int, int> degree;
  for (const Node& n : t.nodes) degree[n.id] = 0;
  for (const Edge& e : t.edges) {
    ++degree[e.a];
    ++degree[e.b];
  }
  return degree;
}

int count_degree(const Truth& t, int at_least, int at_most) {
  int count = 0;
  for (const auto& [id, d] : degrees(t)) count += (d >= at_least && d <= at_most) ? 1 : 0;
  return count;
}

const Node& node_by_id(const Truth& t, int id) {
  for (const Node& n : t.nodes) {
    if (n.id == id) return n;
  }
  throw std::runtime_error("no node " + std::to_string(id));
}

bool connected(const Truth& t) {
  if (t.nodes.empty()) return true;
  std::map<int, std::vector<int>> adjacent;
  for (const Edge& e : t.edges) {
    adjacent[e.a].push_back(e.b);
    adjacent[e.b].push_back(e.a);
  }
  std::set<int> seen{t.nodes.front().id};
  std::queue<int> todo;
  todo.push(t.nodes.front().id);
  while (!todo.empty()) {
    const int n = todo.front();
    todo.pop();
    for (int m : adjacent[n]) {
      if (seen.insert(m).second) todo.push(m);
    }
  }
  return seen.size() == t.nodes.size();
}

// Distance between segments p0p1 and q0q1: the distance from p(s) to the segment q is convex in s,
// so a ternary search finds its minimum.
double segment_distance(const Vector3d& p0, const Vector3d& p1, const Vector3d& q0,
                        const Vector3d& q1) {
  const Vector3d d = q1 - q0;
  auto to_q = [&](double s) {
    const Vector3d p = p0 + (p1 - p0) * s;
    const double t =
        d.squaredNorm() > 0 ? std::clamp((p - q0).dot(d) / d.squaredNorm(), 0.0, 1.0) : 0.0;
    return (p - (q0 + t * d)).norm();
  };
  double lo = 0, hi = 1;
  for (int it = 0; it < 100; ++it) {
    const double m1 = lo + (hi - lo) / 3, m2 = hi - (hi - lo) / 3;
    if (to_q(m1) <= to_q(m2)) {
      hi = m2;
    } else {
      lo = m1;
    }
  }
  return std::min({to_q(0.5 * (lo + hi)), to_q(0), to_q(1)});
}

// Euler characteristic of the union of the closed voxel cubes {intensity > level}: 1 - handles for
// a solid object without cavities.
int64_t euler_characteristic(const Volume& v, float level) {
  const int64_t nx = v.dims[0], ny = v.dims[1], nz = v.dims[2];
  auto in = [&](int64_t i, int64_t j, int64_t k) {
    return v.contains(i, j, k) && v.at(i, j, k) > level;
  };
  int64_t chi = 0;
  // Lattice cell (i,j,k) of dimension given by the odd coordinates of (2i+a, 2j+b, 2k+c): a cell is
  // present if any voxel whose closed cube contains it is in the set.
  for (int64_t z = 0; z <= 2 * nz; ++z) {
    for (int64_t y = 0; y <= 2 * ny; ++y) {
      for (int64_t x = 0; x <= 2 * nx; ++x) {
        const int dim = int(x & 1) + int(y & 1) + int(z & 1);
        bool present = false;
        for (int64_t dz = (z & 1) ? 0 : -1; dz <= 0 && !present; ++dz) {
          for (int64_t dy = (y & 1) ? 0 : -1; dy <= 0 && !present; ++dy) {
            for (int64_t dx = (x & 1) ? 0 : -1; dx <= 0 && !present; ++dx) {
              present = in(x / 2 + dx, y / 2 + dy, z / 2 + dz);
            }
          }
        }
        if (present) chi += (dim % 2 == 0) ? 1 : -1;
      }
    }
  }
  return chi;
}

Phantom timed_generate(const Options& options, double* seconds = nullptr) {
  const auto start = std::chrono::steady_clock::now();
  Phantom p = generate(options);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (seconds) *seconds = s;
  std::cout << "[ phantom  ] " << to_string(options.preset) << ": " << p.volume.dims[0] << "x"
            << p.volume.dims[1] << "x" << p.volume.dims[2] << " voxels at " << p.volume.spacing[0]
            << " mm, " << p.truth.nodes.size() << " nodes, " << p.truth.edges.size() << " edges, "
            << s << " s\n";
  return p;
}

const std::vector<Preset> kSmallPresets = {Preset::kTree, Preset::kLoop, Preset::kKissing,
                                           Preset::kTortuous, Preset::kStenosis};

const Phantom& paper_scale() {
  static const Phantom p = timed_generate({.preset = Preset::kPaperScale});
  return p;
}

TEST(Phantom, PresetNamesRoundTripAndUnknownNamesListTheValidOnes) {
  const auto names = preset_names();
  ASSERT_EQ(names.size(), 6u);
  for (const auto& name : names) EXPECT_EQ(to_string(parse_preset(name)), name);
  EXPECT_EQ(parse_preset("paper-scale"), Preset::kPaperScale);
  try {
    parse_preset("bogus");
    FAIL() << "parse_preset accepted an unknown name";
  } catch (const InvalidInput& e) {
    EXPECT_NE(std::string(e.what()).find("bogus"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("kissing"), std::string::npos) << e.what();
  }
}

TEST(Phantom, SameSeedGivesIdenticalVolumeBytes) {
  const Options o{.preset = Preset::kTree, .seed = 7, .noise_sigma = 0.1, .bias = 0.2, .blobs = 3};
  const Phantom a = generate(o), b = generate(o);
  ASSERT_EQ(a.volume.dims, b.volume.dims);
  ASSERT_EQ(a.volume.data.size(), b.volume.data.size());
  EXPECT_EQ(
      std::memcmp(a.volume.data.data(), b.volume.data.data(), a.volume.data.size() * sizeof(float)),
      0)
      << "two runs with the same seed differ";
}

TEST(Phantom, DifferentSeedChangesNoiseAndBlobsButNotTheFixedDesigns) {
  const Options o{.preset = Preset::kTree, .seed = 1, .noise_sigma = 0.1};
  Options other = o;
  other.seed = 2;
  EXPECT_NE(generate(o).volume.data, generate(other).volume.data) << "noise ignores the seed";

  Options blobs{.preset = Preset::kTree, .seed = 1, .blobs = 3};
  Options blobs2 = blobs;
  blobs2.seed = 2;
  EXPECT_NE(generate(blobs).volume.data, generate(blobs2).volume.data) << "blobs ignore the seed";

  const Options plain{.preset = Preset::kTree, .seed = 1};
  Options plain2 = plain;
  plain2.seed = 99;
  EXPECT_EQ(generate(plain).volume.data, generate(plain2).volume.data)
      << "the tree preset is a fixed design; without noise or blobs the seed must not matter";
}

TEST(Phantom, IdenticalForAnyThreadCount) {
  const Options o{.preset = Preset::kTortuous, .seed = 3, .noise_sigma = 0.2, .blobs = 2};
  const Phantom parallel = generate(o);
  Phantom serial;
  {
    tbb::global_control one(tbb::global_control::max_allowed_parallelism, 1);
    serial = generate(o);
  }
  EXPECT_EQ(parallel.volume.data, serial.volume.data) << "result depends on the thread count";
}

TEST(Phantom, PhiIsNegativeAtNodesAndPositiveFarAway) {
  for (Preset preset : kSmallPresets) {
    const Phantom p = generate({.preset = preset});
    for (const Node& n : p.truth.nodes) {
      EXPECT_LE(p.truth.phi(n.position), -n.radius + 1e-9)
          << to_string(preset) << " node " << n.id << " is not inside its own sphere";
    }
    const Vector3d far = p.volume.origin - Vector3d::Constant(20);
    EXPECT_GT(p.truth.phi(far), 15) << to_string(preset);
    const Vector3d corner = centre(p.volume, 0, 0, 0);
    EXPECT_GT(p.truth.phi(corner), 2) << to_string(preset) << ": vessels touch the volume corner";
  }
}

TEST(Phantom, PhiIsZeroAtRadiusFromAStraightSegmentsAxis) {
  Truth t;
  t.nodes = {Node{10, {0, 0, 0}, 2.0}, Node{20, {10, 0, 0}, 2.0}};
  t.edges = {Edge{10, 20}};
  EXPECT_NEAR(t.phi({5, 2.0, 0}), 0.0, 1e-12);
  EXPECT_NEAR(t.phi({3, 0, -2.0}), 0.0, 1e-12);
  EXPECT_NEAR(t.phi({5, 0, 0}), -2.0, 1e-12) << "on the axis phi = -radius";
  EXPECT_NEAR(t.phi({5, 5, 0}), 3.0, 1e-12) << "outside phi is the distance to the surface";
  EXPECT_NEAR(t.phi({-3, 0, 0}), 1.0, 1e-12) << "beyond an end the cap is a hemisphere";

  // A tapered cone (linear radius 2 -> 1 along 10 mm): off the ends, phi is the exact distance to
  // the hull of the end spheres, so a point at r(t) from the axis is within the slope correction.
  t.nodes[1].radius = 1.0;
  const double r_mid = 1.5, slope = 0.1;
  const double expected = r_mid * (std::sqrt(1 + slope * slope) - 1);  // hull is slightly wider
  EXPECT_NEAR(t.phi({5, r_mid, 0}), -expected, 0.01);
}

TEST(Phantom, PhiEvaluatorAgreesWithTruthPhi) {
  const Phantom p = generate({.preset = Preset::kLoop});
  const Phi phi(p.truth);
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> u(-20, 20);
  for (int s = 0; s < 500; ++s) {
    const Vector3d q(u(rng), u(rng) * 0.2, u(rng));
    EXPECT_EQ(phi(q), p.truth.phi(q));
  }
  Truth broken = p.truth;
  broken.edges.push_back(Edge{0, 12345});
  EXPECT_THROW(Phi{broken}, InvalidInput) << "an edge to a missing node";
  EXPECT_THROW(broken.phi(Vector3d::Zero()), InvalidInput);
}

TEST(Phantom, PhiIsOneLipschitzAndSmoothAtJunctions) {
  const Phantom p = generate({.preset = Preset::kTree});
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(0, 1);
  const Vector3d size = p.volume.spacing.cwiseProduct(
      Vector3d(double(p.volume.dims[0]), double(p.volume.dims[1]), double(p.volume.dims[2])));
  for (int s = 0; s < 2000; ++s) {
    const Vector3d a = p.volume.origin + Vector3d(u(rng), u(rng), u(rng)).cwiseProduct(size);
    const Vector3d b = a + 0.3 * Vector3d(u(rng) - 0.5, u(rng) - 0.5, u(rng) - 0.5);
    EXPECT_LE(std::abs(p.truth.phi(a) - p.truth.phi(b)), 1.06 * (a - b).norm())
        << "phi is not ~1-Lipschitz near " << a.transpose();
  }
  // The fillet at a junction makes the surface fuller than the plain union of the cones there.
  const Node& j = node_by_id(p.truth, 1);  // the first bifurcation
  double deepest_fillet = 0;
  for (int s = 0; s < 2000; ++s) {
    const Vector3d q =
        j.position + 2.5 * j.radius * Vector3d(u(rng) - 0.5, u(rng) - 0.5, u(rng) - 0.5);
    double hard = 1e300;
    for (const Edge& e : p.truth.edges) {
      Truth one;
      one.nodes = {node_by_id(p.truth, e.a), node_by_id(p.truth, e.b)};
      one.edges = {e};
      hard = std::min(hard, one.phi(q));
    }
    const double smooth = p.truth.phi(q);
    EXPECT_LE(smooth, hard + 1e-12) << "the smooth union must contain the plain union";
    deepest_fillet = std::max(deepest_fillet, hard - smooth);
  }
  EXPECT_GT(deepest_fillet, 0.01) << "no fillet at the junction";
  EXPECT_LT(deepest_fillet, 0.25 * j.radius / 4 + 1e-9) << "fillet larger than k/4";
}

TEST(Phantom, IntensityIsTheBlurredIndicatorOfPhiWithoutNoise) {
  const Phantom p = generate({.preset = Preset::kTree});
  const Volume& v = p.volume;
  const double h = v.spacing[0];
  const Phi phi_of(p.truth);
  int64_t inside = 0, outside = 0;
  for (int64_t k = 0; k < v.dims[2]; k += 3) {
    for (int64_t j = 0; j < v.dims[1]; j += 2) {
      for (int64_t i = 0; i < v.dims[0]; i += 2) {
        const double phi = phi_of(centre(v, i, j, k));
        const float value = v.at(i, j, k);
        ASSERT_NEAR(value, profile(phi, h), 1e-5) << "voxel " << i << "," << j << "," << k;
        if (phi < -h) {
          EXPECT_GT(value, 0.88);
          ++inside;
        } else if (phi > h) {
          EXPECT_LT(value, 0.12);
          ++outside;
        }
        if (phi < -2 * h) {
          EXPECT_NEAR(value, 0.9, 1e-3);
        }
        if (phi > 2 * h) {
          EXPECT_NEAR(value, 0.1, 1e-3);
        }
      }
    }
  }
  EXPECT_GT(inside, 300);
  EXPECT_GT(outside, 10000);
}

TEST(Phantom, NoiseStdDevIsSigmaTimesContrastInTheBackground) {
  const double sigma = 0.1;
  const Phantom p = generate({.preset = Preset::kTree, .seed = 11, .noise_sigma = sigma});
  const Volume& v = p.volume;
  double sum = 0, sum2 = 0;
  int64_t n = 0;
  for (int64_t k = 0; k < v.dims[2]; ++k) {
    for (int64_t j = 0; j < v.dims[1]; ++j) {
      for (int64_t i = 0; i < v.dims[0]; ++i) {
        if (i > 8 && j > 8 && k > 8) continue;  // keep only slabs next to three faces: background
        const double x = v.at(i, j, k) - 0.1;
        sum += x;
        sum2 += x * x;
        ++n;
      }
    }
  }
  ASSERT_GT(n, 100000);
  const double mean = sum / double(n);
  const double sd = std::sqrt(sum2 / double(n) - mean * mean);
  EXPECT_NEAR(mean, 0.0, 0.002) << "noise is not zero-mean";
  EXPECT_NEAR(sd, sigma * 0.8, 0.02 * sigma * 0.8) << "noise std-dev is not sigma * contrast";
}

TEST(Phantom, BiasIsALinearRampAcrossTheVolume) {
  const double bias = 0.5;
  const Phantom p = generate({.preset = Preset::kLoop, .bias = bias});
  const Volume& v = p.volume;
  const auto last = [&](int a) { return v.dims[a] - 1; };
  EXPECT_NEAR(v.at(0, 0, 0), 0.1 - 0.5 * bias * 0.8, 1e-5);
  EXPECT_NEAR(v.at(last(0), last(1), last(2)), 0.1 + 0.5 * bias * 0.8, 1e-5);
  EXPECT_NEAR(v.at(last(0), 0, 0), 0.1 + (1.0 / 3 - 0.5) * bias * 0.8, 1e-5);
}

TEST(Phantom, TreeHasOneTrifurcationAndSeveralBifurcationsFarApart) {
  const Phantom p = generate({.preset = Preset::kTree});
  const Truth& t = p.truth;
  EXPECT_EQ(count_degree(t, 4, 4), 1) << "exactly one trifurcation";
  EXPECT_GE(count_degree(t, 3, 3), 2) << "bifurcations";
  EXPECT_EQ(count_degree(t, 5, 1000), 0);
  EXPECT_TRUE(connected(t));
  EXPECT_EQ(t.edges.size() + 1, t.nodes.size()) << "a tree";
  double rmin = 1e9, rmax = 0;
  for (const Node& n : t.nodes) {
    rmin = std::min(rmin, n.radius);
    rmax = std::max(rmax, n.radius);
  }
  EXPECT_NEAR(rmax, 3.0, 0.3);
  EXPECT_NEAR(rmin, 1.0, 0.2);
  const auto degree = degrees(t);
  for (const Node& a : t.nodes) {
    for (const Node& b : t.nodes) {
      if (a.id >= b.id || degree.at(a.id) < 3 || degree.at(b.id) < 3) continue;
      EXPECT_GT((a.position - b.position).norm(), 3 * std::max(a.radius, b.radius))
          << "junctions " << a.id << " and " << b.id << " too close";
    }
  }
  for (int a = 0; a < 3; ++a) {
    EXPECT_GE(p.volume.dims[a], 64);
    EXPECT_LE(p.volume.dims[a], 100);
  }
}

TEST(Phantom, LoopHasExactlyOneCycle) {
  const Truth t = generate({.preset = Preset::kLoop}).truth;
  EXPECT_TRUE(connected(t));
  EXPECT_EQ(t.edges.size(), t.nodes.size()) << "connected with E = V: exactly one cycle";
}

TEST(Phantom, ThresholdingShowsTheTrueHandlesExceptWhereVesselsKiss) {
  // Union of closed voxel cubes above 0.5: chi = 1 - handles. The kissing vessels are a tree
  // (genus 0) but plain thresholding fuses them into a handle.
  const std::map<Preset, int64_t> expected = {{Preset::kTree, 1},
                                              {Preset::kLoop, 0},
                                              {Preset::kKissing, 0},
                                              {Preset::kTortuous, 1},
                                              {Preset::kStenosis, 1}};
  for (const auto& [preset, chi] : expected) {
    const Phantom p = generate({.preset = preset});
    EXPECT_EQ(euler_characteristic(p.volume, 0.5f), chi) << to_string(preset);
  }
}

TEST(Phantom, KissingVesselsPassCloserThanOneVoxelWithoutJoining) {
  const Phantom p = generate({.preset = Preset::kKissing});
  const Truth& t = p.truth;
  const double h = p.volume.spacing[0];
  EXPECT_TRUE(connected(t));
  EXPECT_EQ(t.edges.size() + 1, t.nodes.size()) << "one tree, so a single seed reaches both";
  // Closest surface gap between edges that share no node and no neighbour (graph distance >= 3).
  std::map<int, std::set<int>> adjacent;
  for (const Edge& e : t.edges) {
    adjacent[e.a].insert(e.b);
    adjacent[e.b].insert(e.a);
  }
  auto near = [&](int x, int y) {
    if (x == y || adjacent[x].count(y)) return true;
    for (int z : adjacent[x]) {
      if (adjacent[y].count(z)) return true;
    }
    return false;
  };
  double gap = 1e300;
  Vector3d closest_mid;
  for (size_t e = 0; e < t.edges.size(); ++e) {
    for (size_t f = e + 1; f < t.edges.size(); ++f) {
      const Edge &a = t.edges[e], &b = t.edges[f];
      if (near(a.a, b.a) || near(a.a, b.b) || near(a.b, b.a) || near(a.b, b.b)) continue;
      const Node &a0 = node_by_id(t, a.a), &a1 = node_by_id(t, a.b);
      const Node &b0 = node_by_id(t, b.a), &b1 = node_by_id(t, b.b);
      const double g = segment_distance(a0.position, a1.position, b0.position, b1.position) -
                       std::max(a0.radius, a1.radius) - std::max(b0.radius, b1.radius);
      if (g < gap) {
        gap = g;
        closest_mid = 0.25 * (a0.position + a1.position + b0.position + b1.position);
      }
    }
  }
  EXPECT_GT(gap, 0.3 * h) << "the kissing vessels touch";
  EXPECT_LT(gap, 0.5 * h) << "the kissing vessels are not closer than half a voxel";
  // Between the two surfaces phi is positive: the true surface does not bridge the gap.
  EXPECT_GT(t.phi(closest_mid), 0.3 * 0.5 * h) << "phi bridges the kissing gap";
  EXPECT_NEAR(t.phi(closest_mid), 0.5 * gap, 0.05 * h);
}

TEST(Phantom, StenosisNarrowsToThirtyPercentOfItsNeighbours) {
  const Truth t = generate({.preset = Preset::kStenosis}).truth;
  EXPECT_TRUE(connected(t));
  EXPECT_EQ(t.edges.size() + 1, t.nodes.size());
  // Walk the chain through the narrowest node until the radius stops rising on both sides.
  const Node* narrow = &t.nodes.front();
  for (const Node& n : t.nodes) {
    if (n.radius < narrow->radius) narrow = &n;
  }
  std::map<int, std::vector<int>> adjacent;
  for (const Edge& e : t.edges) {
    adjacent[e.a].push_back(e.b);
    adjacent[e.b].push_back(e.a);
  }
  ASSERT_EQ(adjacent[narrow->id].size(), 2u) << "the narrowest node lies inside a vessel";
  std::vector<double> shoulders;
  for (int side : adjacent[narrow->id]) {
    int prev = narrow->id, cur = side;
    while (true) {
      int next = -1;
      for (int m : adjacent[cur]) {
        if (m != prev) next = m;
      }
      if (next < 0 || adjacent[cur].size() != 2 ||
          node_by_id(t, next).radius <= node_by_id(t, cur).radius) {
        break;
      }
      prev = cur;
      cur = next;
    }
    shoulders.push_back(node_by_id(t, cur).radius);
  }
  for (double shoulder : shoulders) EXPECT_NEAR(narrow->radius / shoulder, 0.30, 0.02);
}

TEST(Phantom, TortuousVesselsCurveStrongly) {
  const Truth t = generate({.preset = Preset::kTortuous}).truth;
  // Sum of turning angles along degree-2 chains: at least two full turns in all.
  std::map<int, std::vector<int>> adjacent;
  for (const Edge& e : t.edges) {
    adjacent[e.a].push_back(e.b);
    adjacent[e.b].push_back(e.a);
  }
  double turning = 0;
  for (const auto& [id, neighbours] : adjacent) {
    if (neighbours.size() != 2) continue;
    const Vector3d p = node_by_id(t, id).position;
    const Vector3d u = (p - node_by_id(t, neighbours[0]).position).normalized();
    const Vector3d w = (node_by_id(t, neighbours[1]).position - p).normalized();
    turning += std::acos(std::clamp(u.dot(w), -1.0, 1.0));
  }
  EXPECT_GT(turning, 4 * std::numbers::pi);
}

TEST(Phantom, SuggestedSeedsLieDeepInsideTheTree) {
  for (Preset preset : kSmallPresets) {
    const Phantom p = generate({.preset = preset});
    ASSERT_FALSE(p.suggested_seeds.empty()) << to_string(preset);
    for (const Eigen::Vector3i& s : p.suggested_seeds) {
      ASSERT_TRUE(p.volume.contains(s.x(), s.y(), s.z())) << to_string(preset);
      EXPECT_LT(p.truth.phi(centre(p.volume, s.x(), s.y(), s.z())), -1.0) << to_string(preset);
      EXPECT_GT(p.volume.at(s.x(), s.y(), s.z()), 0.89) << to_string(preset);
    }
  }
}

TEST(Phantom, BlobsAreBrightAndAwayFromTheVessels) {
  constexpr int kBlobs = 4;
  const Phantom p = generate({.preset = Preset::kTree, .seed = 4, .blobs = kBlobs});
  const Volume& v = p.volume;
  const double h = v.spacing[0];
  // Bright voxels that are not vessel: every one far from the vessel surface; kBlobs components.
  std::vector<uint8_t> blob(v.data.size(), 0);
  const Phi phi_of(p.truth);
  double nearest = 1e300;
  for (int64_t k = 0; k < v.dims[2]; ++k) {
    for (int64_t j = 0; j < v.dims[1]; ++j) {
      for (int64_t i = 0; i < v.dims[0]; ++i) {
        if (v.at(i, j, k) <= 0.5) continue;
        const double phi = phi_of(centre(v, i, j, k));
        if (phi <= h) continue;
        blob[v.index(i, j, k)] = 1;
        nearest = std::min(nearest, phi);
      }
    }
  }
  EXPECT_GE(nearest, 1.9) << "a blob lies within 2 mm of a vessel";
  int components = 0;
  for (int64_t start = 0; start < int64_t(blob.size()); ++start) {
    if (blob[start] != 1) continue;
    ++components;
    std::vector<int64_t> stack{start};
    blob[start] = 2;
    while (!stack.empty()) {
      const int64_t x = stack.back();
      stack.pop_back();
      const int64_t i = x % v.dims[0], j = (x / v.dims[0]) % v.dims[1],
                    k = x / (v.dims[0] * v.dims[1]);
      const int64_t n[6][3] = {{i - 1, j, k}, {i + 1, j, k}, {i, j - 1, k},
                               {i, j + 1, k}, {i, j, k - 1}, {i, j, k + 1}};
      for (const auto& q : n) {
        if (!v.contains(q[0], q[1], q[2])) continue;
        const int64_t y = v.index(q[0], q[1], q[2]);
        if (blob[y] == 1) {
          blob[y] = 2;
          stack.push_back(y);
        }
      }
    }
  }
  EXPECT_EQ(components, kBlobs);
  EXPECT_THROW(generate({.preset = Preset::kTree, .blobs = 1000}), InvalidInput)
      << "more blobs than fit must be refused, not silently dropped";
}

TEST(Phantom, TruthJsonRoundTrips) {
  const Truth t = generate({.preset = Preset::kLoop}).truth;
  const nlohmann::json j = to_json(t);
  ASSERT_TRUE(j.contains("nodes") && j.contains("edges"));
  EXPECT_EQ(j["nodes"][0]["position"].size(), 3u);
  const Truth back = truth_from_json(nlohmann::json::parse(j.dump()));
  ASSERT_EQ(back.nodes.size(), t.nodes.size());
  ASSERT_EQ(back.edges.size(), t.edges.size());
  for (size_t i = 0; i < t.nodes.size(); ++i) {
    EXPECT_EQ(back.nodes[i].id, t.nodes[i].id);
    EXPECT_EQ(back.nodes[i].position, t.nodes[i].position);
    EXPECT_EQ(back.nodes[i].radius, t.nodes[i].radius);
  }
  for (size_t i = 0; i < t.edges.size(); ++i) {
    EXPECT_EQ(back.edges[i].a, t.edges[i].a);
    EXPECT_EQ(back.edges[i].b, t.edges[i].b);
  }
  const Vector3d q(1.5, 0.2, -3);
  EXPECT_EQ(back.phi(q), t.phi(q));
}

TEST(Phantom, MalformedTruthJsonIsInvalidInput) {
  using nlohmann::json;
  const json node = {{"id", 1}, {"position", {0, 0, 0}}, {"radius", 1.0}};
  const json node2 = {{"id", 2}, {"position", {1, 0, 0}}, {"radius", 1.0}};
  EXPECT_THROW(truth_from_json(json::array()), InvalidInput);
  EXPECT_THROW(truth_from_json({{"nodes", {node}}}), InvalidInput) << "edges missing";
  EXPECT_THROW(truth_from_json({{"nodes", {node, node}}, {"edges", json::array()}}), InvalidInput)
      << "repeated id";
  EXPECT_THROW(truth_from_json({{"nodes", {node, node2}}, {"edges", {{1, 3}}}}), InvalidInput)
      << "edge to a missing node";
  EXPECT_THROW(truth_from_json({{"nodes", {node, node2}}, {"edges", {{1, 1}}}}), InvalidInput);
  json bad_radius = node;
  bad_radius["radius"] = -1;
  EXPECT_THROW(truth_from_json({{"nodes", {bad_radius}}, {"edges", json::array()}}), InvalidInput);
  json bad_position = node;
  bad_position["position"] = {0, 0};
  EXPECT_THROW(truth_from_json({{"nodes", {bad_position}}, {"edges", json::array()}}),
               InvalidInput);
  EXPECT_NO_THROW(truth_from_json({{"nodes", {node, node2}}, {"edges", {{1, 2}}}}));
}

TEST(Phantom, BadOptionsAreRefused) {
  EXPECT_THROW(generate({.noise_sigma = -1}), InvalidInput);
  EXPECT_THROW(generate({.noise_sigma = std::nan("")}), InvalidInput);
  EXPECT_THROW(generate({.blobs = -1}), InvalidInput);
  EXPECT_THROW(generate({.spacing = -0.5}), InvalidInput);
  EXPECT_THROW(generate({.preset = Preset::kPaperScale, .spacing = 0.05}), ResourceExhausted);
}

TEST(Phantom, SpacingOptionScalesTheGridNotTheAnatomy) {
  const Phantom fine = generate({.preset = Preset::kStenosis});
  const Phantom coarse = generate({.preset = Preset::kStenosis, .spacing = 1.0});
  EXPECT_EQ(coarse.volume.spacing, Vector3d::Constant(1.0));
  EXPECT_EQ(to_json(coarse.truth), to_json(fine.truth)) << "the anatomy must not change";
  for (int a = 0; a < 3; ++a) {
    // The same box (plus a margin of at least 6 voxels) at half the resolution.
    const double fine_mm = 0.5 * double(fine.volume.dims[a] - 1);
    const double coarse_mm = 1.0 * double(coarse.volume.dims[a] - 1);
    EXPECT_GE(coarse_mm, fine_mm - 1.0);
    EXPECT_LE(coarse_mm, fine_mm + 2 * (6.0 - 5.0) + 1.0);
  }
  const Eigen::Vector3i s = coarse.suggested_seeds.at(0);
  EXPECT_GT(coarse.volume.at(s.x(), s.y(), s.z()), 0.89);
}

TEST(Phantom, PaperScaleHasThePapersDimsAndAbout200Junctions) {
  const Phantom& p = paper_scale();
  EXPECT_EQ(p.volume.dims, (std::array<int64_t, 3>{288, 384, 185}));
  const int junctions = count_degree(p.truth, 3, 1000);
  std::cout << "[ phantom  ] paper-scale junctions: " << junctions << "\n";
  EXPECT_GE(junctions, 150);
  EXPECT_LE(junctions, 250);
  EXPECT_TRUE(connected(p.truth));
  EXPECT_EQ(p.truth.edges.size() + 1, p.truth.nodes.size()) << "a tree";
  double rmin = 1e9, rmax = 0;
  for (const Node& n : p.truth.nodes) {
    rmin = std::min(rmin, n.radius);
    rmax = std::max(rmax, n.radius);
    const Vector3d v = p.volume.to_voxel(n.position);
    for (int a = 0; a < 3; ++a) {
      EXPECT_GE(v[a] - n.radius / 0.5, 0.0) << "node " << n.id << " leaves the volume";
      EXPECT_LE(v[a] + n.radius / 0.5, double(p.volume.dims[a] - 1));
    }
  }
  EXPECT_GE(rmin, 0.5 - 1e-9);
  EXPECT_LE(rmax, 4.0 + 1e-9);
  EXPECT_LT(rmin, 0.8) << "the tree reaches small vessels";
  const Eigen::Vector3i s = p.suggested_seeds.at(0);
  EXPECT_GT(p.volume.at(s.x(), s.y(), s.z()), 0.89);
}

TEST(Phantom, PaperScaleVesselsNeverTouchExceptAtTheirJunctions) {
  const Truth& t = paper_scale().truth;
  std::map<int, std::set<int>> adjacent;
  for (const Edge& e : t.edges) {
    adjacent[e.a].insert(e.b);
    adjacent[e.b].insert(e.a);
  }
  std::map<int, const Node*> by_id;
  for (const Node& n : t.nodes) by_id[n.id] = &n;
  int touching = 0;
  for (size_t e = 0; e < t.edges.size(); ++e) {
    const Edge& a = t.edges[e];
    const Node &a0 = *by_id[a.a], &a1 = *by_id[a.b];
    const double ra = std::max(a0.radius, a1.radius);
    for (size_t f = e + 1; f < t.edges.size(); ++f) {
      const Edge& b = t.edges[f];
      // Graph distance >= 3: no shared node and no common neighbour.
      bool near = false;
      for (int x : {a.a, a.b}) {
        for (int y : {b.a, b.b}) {
          if (x == y || adjacent[x].count(y)) near = true;
        }
      }
      if (near) continue;
      const Node &b0 = *by_id[b.a], &b1 = *by_id[b.b];
      const double rb = std::max(b0.radius, b1.radius);
      const double reach =
          ra + rb + (a0.position - a1.position).norm() + (b0.position - b1.position).norm();
      if ((a0.position - b0.position).norm() > reach) continue;
      const double d = segment_distance(a0.position, a1.position, b0.position, b1.position);
      if (d < ra + rb) ++touching;
    }
  }
  EXPECT_EQ(touching, 0) << "distant vessels of the paper-scale tree touch (would add handles)";
}

TEST(Phantom, PaperScaleLayoutFollowsTheSeed) {
  const Phantom& a = paper_scale();
  const Phantom b = timed_generate({.preset = Preset::kPaperScale, .seed = 2});
  EXPECT_NE(to_json(a.truth), to_json(b.truth)) << "the seed does not change the layout";
}

}  // namespace
}  // namespace angiomesh::phantom
