#include "angiomesh/phantom/phantom.h"

#include "angiomesh/phantom/field.h"
#include "angiomesh/phantom/presets.h"
#include "angiomesh/util/error.h"

#include <spdlog/spdlog.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <nlohmann/json.hpp>

#include <array>
#include <chrono>
#include <cmath>
#include <limits>
#include <numbers>
#include <set>
#include <sstream>
#include <unordered_set>
#include <utility>

namespace angiomesh::phantom {

namespace {

using detail::kStage;
using Eigen::Vector3d;

constexpr double kBackground = 0.1;    // intensity far from vessels
constexpr double kContrast = 0.8;      // vessel minus background
constexpr double kBlurFraction = 0.5;  // partial-volume blur std-dev, fraction of the voxel size
constexpr double kTruncation = 4.0;    // phi is sampled exactly up to this many voxels outside
constexpr int64_t kMaxVoxels = int64_t{1} << 28;
constexpr int kMaxBlobs = 1000;
constexpr double kBlobRadiusMin = 0.75, kBlobRadiusMax = 1.5;  // mm

const std::pair<Preset, const char*> kPresetNames[] = {
    {Preset::kTree, "tree"},         {Preset::kLoop, "loop"},
    {Preset::kKissing, "kissing"},   {Preset::kTortuous, "tortuous"},
    {Preset::kStenosis, "stenosis"}, {Preset::kPaperScale, "paper-scale"},
};

void check_options(const Options& o) {
  if (!std::isfinite(o.noise_sigma) || o.noise_sigma < 0) {
    throw InvalidInput(kStage,
                       "noise_sigma must be finite and >= 0, got " + std::to_string(o.noise_sigma));
  }
  if (!std::isfinite(o.bias) || std::abs(o.bias) > 10) {
    throw InvalidInput(kStage,
                       "bias must be finite and within [-10, 10], got " + std::to_string(o.bias));
  }
  if (o.blobs < 0 || o.blobs > kMaxBlobs) {
    throw InvalidInput(kStage, "blobs must be within [0, " + std::to_string(kMaxBlobs) + "], got " +
                                   std::to_string(o.blobs));
  }
  if (!std::isfinite(o.spacing) || o.spacing < 0 || (o.spacing > 0 && o.spacing < 0.05) ||
      o.spacing > 10) {
    throw InvalidInput(kStage, "spacing must be 0 (preset default) or within [0.05, 10] mm, got " +
                                   std::to_string(o.spacing));
  }
}

// 0.1 + 0.8 * P(N(0, sigma) > phi): the indicator of {phi < 0} blurred across the surface.
double profile(double phi, double sigma) {
  return kBackground + kContrast * 0.5 * std::erfc(phi / (sigma * std::numbers::sqrt2));
}

// Standard normals by voxel index: voxels 2m and 2m+1 take the cosine and the sine of one
// Box-Muller pair drawn from counter m, so a voxel's value depends only on (key, index), never on
// the thread count or order; consecutive voxels reuse the pair.
class CounterNormal {
 public:
  explicit CounterNormal(uint64_t key) : key_(key) {}
  double operator()(uint64_t voxel) {
    const uint64_t pair = voxel >> 1;
    if (pair != pair_) {
      const uint64_t a = detail::mix64(key_ + 2 * pair + 1);
      const uint64_t b = detail::mix64(key_ ^ detail::mix64(2 * pair + 2));
      const double u1 = 1.0 - double(a >> 11) * 0x1.0p-53;  // (0, 1]
      const double u2 = double(b >> 11) * 0x1.0p-53;
      const double r = std::sqrt(-2.0 * std::log(u1));
      const double angle = 2.0 * std::numbers::pi * u2;
      cos_ = r * std::cos(angle);
      sin_ = r * std::sin(angle);
      pair_ = pair;
    }
    return (voxel & 1) ? sin_ : cos_;
  }

 private:
  uint64_t key_;
  uint64_t pair_ = ~uint64_t{0};
  double cos_ = 0, sin_ = 0;
};

struct Blob {
  Vector3d centre;
  double radius;
};

// Blobs at random places where the vessel surface is at least max(2 r, 4 voxels) away and that
// keep 2 mm from each other and 3 voxels from the border. Throws InvalidInput when fewer fit.
std::vector<Blob> place_blobs(int count, uint64_t seed, const detail::Field& phi,
                              const Volume& grid) {
  std::vector<Blob> blobs;
  if (count == 0) return blobs;
  detail::Random random(detail::mix64(seed ^ 0x626c6f6273ULL));
  const double h = grid.spacing.minCoeff();
  const Vector3d lo = grid.origin;
  const Vector3d size =
      (Vector3d(double(grid.dims[0] - 1), double(grid.dims[1] - 1), double(grid.dims[2] - 1)))
          .cwiseProduct(grid.spacing);
  const int attempts = 200 * count + 1000;
  for (int t = 0; t < attempts && int(blobs.size()) < count; ++t) {
    const double r = random.uniform(kBlobRadiusMin, kBlobRadiusMax);
    const double border = r + 3 * h;
    if ((size.array() <= 2 * border).any()) continue;
    Vector3d c;
    for (int a = 0; a < 3; ++a) c[a] = lo[a] + random.uniform(border, size[a] - border);
    bool ok = phi(c) >= r + std::max(2 * r, 4 * h);
    for (const Blob& b : blobs) ok = ok && (c - b.centre).norm() >= r + b.radius + 2;
    if (ok) blobs.push_back(Blob{c, r});
  }
  if (int(blobs.size()) < count) {
    throw InvalidInput(kStage, "only " + std::to_string(blobs.size()) + " of " +
                                   std::to_string(count) +
                                   " blobs fit away from the vessels; ask for fewer");
  }
  return blobs;
}

// Blobs join the sampled field as spheres (they are not part of the truth).
void add_blob(const Blob& blob, const Volume& grid, std::vector<float>& phi) {
  const Vector3d lo = grid.to_voxel(blob.centre - Vector3d::Constant(blob.radius + 1));
  const Vector3d hi = grid.to_voxel(blob.centre + Vector3d::Constant(blob.radius + 1));
  std::array<int64_t, 3> from{}, to{};
  for (int a = 0; a < 3; ++a) {
    from[a] = std::max<int64_t>(0, int64_t(std::floor(std::min(lo[a], hi[a]))));
    to[a] = std::min<int64_t>(grid.dims[a] - 1, int64_t(std::ceil(std::max(lo[a], hi[a]))));
  }
  for (int64_t k = from[2]; k <= to[2]; ++k) {
    for (int64_t j = from[1]; j <= to[1]; ++j) {
      for (int64_t i = from[0]; i <= to[0]; ++i) {
        const Vector3d p = grid.to_physical(Vector3d(double(i), double(j), double(k)));
        float& v = phi[grid.index(i, j, k)];
        v = std::min(v, float((p - blob.centre).norm() - blob.radius));
      }
    }
  }
}

}  // namespace

double Truth::phi(const Eigen::Vector3d& p) const {
  return detail::Field(*this)(p);
}

Phi::Phi(const Truth& truth) : field_(std::make_shared<const detail::Field>(truth)) {}

double Phi::operator()(const Eigen::Vector3d& p) const {
  return (*field_)(p);
}

Phantom generate(const Options& options) {
  check_options(options);
  const auto start = std::chrono::steady_clock::now();
  const double h = options.spacing > 0 ? options.spacing : detail::default_spacing(options.preset);
  detail::PresetGeometry geometry = detail::build_preset(options.preset, h, options.seed);

  Phantom phantom;
  Volume& volume = phantom.volume;
  volume.spacing = Vector3d::Constant(h);
  volume.origin = geometry.box_min;
  volume.direction = Eigen::Matrix3d::Identity();
  for (int a = 0; a < 3; ++a) {
    volume.dims[a] = static_cast<int64_t>(std::ceil(geometry.box_size[a] / h - 1e-9)) + 1;
  }
  if (volume.voxel_count() > kMaxVoxels) {
    std::ostringstream mm;
    mm << h;
    throw ResourceExhausted(kStage, "a " + to_string(options.preset) + " phantom at " + mm.str() +
                                        " mm has " + std::to_string(volume.voxel_count()) +
                                        " voxels, over the limit of " + std::to_string(kMaxVoxels) +
                                        "; use a larger spacing");
  }

  const double layout_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const detail::Field field(geometry.truth);
  // The buffer holds phi first and becomes the intensities in place.
  volume.data.resize(static_cast<size_t>(volume.voxel_count()));
  std::vector<float>& phi = volume.data;
  field.sample(volume, kTruncation * h, phi);
  const double phi_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() -
      layout_seconds;
  const std::vector<Blob> blobs = place_blobs(options.blobs, options.seed, field, volume);
  for (const Blob& b : blobs) add_blob(b, volume, phi);

  const double sigma = kBlurFraction * h;
  const float far = float(profile(kTruncation * h, sigma));
  const uint64_t noise_key = detail::mix64(options.seed ^ 0x6e6f697365ULL);
  const int64_t nx = volume.dims[0], ny = volume.dims[1], nz = volume.dims[2];
  tbb::parallel_for(tbb::blocked_range<int64_t>(0, nz), [&](const tbb::blocked_range<int64_t>& r) {
    CounterNormal normal(noise_key);
    for (int64_t k = r.begin(); k != r.end(); ++k) {
      for (int64_t j = 0; j < ny; ++j) {
        for (int64_t i = 0; i < nx; ++i) {
          const int64_t v = volume.index(i, j, k);
          const double d = phi[v];
          double value = d >= kTruncation * h ? double(far) : profile(d, sigma);
          if (options.bias != 0) {
            // Linear ramp along the volume diagonal, from -bias/2 to +bias/2 of the contrast.
            const double ramp = (double(i) / double(std::max<int64_t>(nx - 1, 1)) +
                                 double(j) / double(std::max<int64_t>(ny - 1, 1)) +
                                 double(k) / double(std::max<int64_t>(nz - 1, 1))) /
                                3.0;
            value += options.bias * kContrast * (ramp - 0.5);
          }
          if (options.noise_sigma > 0) {
            value += options.noise_sigma * kContrast * normal(uint64_t(v));
          }
          volume.data[v] = float(value);
        }
      }
    }
  });

  phantom.truth = std::move(geometry.truth);
  const Node& root = phantom.truth.nodes[geometry.root];
  const Vector3d seed = volume.to_voxel(root.position);
  phantom.suggested_seeds.push_back(Eigen::Vector3i(
      int(std::lround(seed.x())), int(std::lround(seed.y())), int(std::lround(seed.z()))));
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  spdlog::debug(
      "phantom {}: {}x{}x{} voxels at {} mm, {} nodes, {} edges, {} blobs, {:.3f} s "
      "(layout {:.3f} s, phi {:.3f} s)",
      to_string(options.preset), nx, ny, nz, h, phantom.truth.nodes.size(),
      phantom.truth.edges.size(), blobs.size(), seconds, layout_seconds, phi_seconds);
  return phantom;
}

Preset parse_preset(const std::string& name) {
  for (const auto& [preset, preset_name] : kPresetNames) {
    if (name == preset_name) return preset;
  }
  std::string valid;
  for (const auto& n : preset_names()) valid += (valid.empty() ? "" : ", ") + n;
  throw InvalidInput(kStage, "unknown phantom preset '" + name + "'; valid presets: " + valid);
}

std::string to_string(Preset preset) {
  for (const auto& [p, name] : kPresetNames) {
    if (p == preset) return name;
  }
  return "unknown";
}

std::vector<std::string> preset_names() {
  std::vector<std::string> names;
  for (const auto& entry : kPresetNames) names.emplace_back(entry.second);
  return names;
}

nlohmann::json to_json(const Truth& truth) {
  nlohmann::json nodes = nlohmann::json::array();
  for (const Node& n : truth.nodes) {
    nodes.push_back({{"id", n.id},
                     {"position", {n.position.x(), n.position.y(), n.position.z()}},
                     {"radius", n.radius}});
  }
  nlohmann::json edges = nlohmann::json::array();
  for (const Edge& e : truth.edges) edges.push_back({e.a, e.b});
  return {{"nodes", std::move(nodes)}, {"edges", std::move(edges)}};
}

Truth truth_from_json(const nlohmann::json& json) {
  auto fail = [](const std::string& what) { throw InvalidInput(kStage, "truth JSON: " + what); };
  if (!json.is_object()) fail("expected an object with \"nodes\" and \"edges\"");
  if (!json.contains("nodes") || !json["nodes"].is_array()) fail("\"nodes\" must be an array");
  if (!json.contains("edges") || !json["edges"].is_array()) fail("\"edges\" must be an array");
  Truth truth;
  std::unordered_set<int> ids;
  const auto& nodes = json["nodes"];
  for (size_t i = 0; i < nodes.size(); ++i) {
    const auto& n = nodes[i];
    const std::string where = "nodes[" + std::to_string(i) + "]";
    if (!n.is_object()) fail(where + " must be an object");
    if (!n.contains("id") || !n["id"].is_number_integer()) fail(where + ".id must be an integer");
    if (!n.contains("position") || !n["position"].is_array() || n["position"].size() != 3) {
      fail(where + ".position must be an array of 3 numbers");
    }
    if (!n.contains("radius") || !n["radius"].is_number()) fail(where + ".radius must be a number");
    Node node;
    const auto id = n["id"].get<int64_t>();
    if (id < std::numeric_limits<int>::min() || id > std::numeric_limits<int>::max()) {
      fail(where + ".id is out of range");
    }
    node.id = int(id);
    for (int a = 0; a < 3; ++a) {
      const auto& c = n["position"][a];
      if (!c.is_number() || !std::isfinite(c.get<double>())) {
        fail(where + ".position[" + std::to_string(a) + "] must be a finite number");
      }
      node.position[a] = c.get<double>();
    }
    node.radius = n["radius"].get<double>();
    if (!std::isfinite(node.radius) || node.radius <= 0) {
      fail(where + ".radius must be finite and > 0");
    }
    if (!ids.insert(node.id).second) fail(where + ".id " + std::to_string(node.id) + " repeats");
    truth.nodes.push_back(node);
  }
  const auto& edges = json["edges"];
  std::set<std::pair<int, int>> seen;
  for (size_t i = 0; i < edges.size(); ++i) {
    const auto& e = edges[i];
    const std::string where = "edges[" + std::to_string(i) + "]";
    if (!e.is_array() || e.size() != 2 || !e[0].is_number_integer() || !e[1].is_number_integer()) {
      fail(where + " must be a pair of node ids");
    }
    const auto a = e[0].get<int64_t>(), b = e[1].get<int64_t>();
    for (const int64_t id : {a, b}) {
      if (id < std::numeric_limits<int>::min() || id > std::numeric_limits<int>::max() ||
          !ids.count(int(id))) {
        fail(where + " names node id " + std::to_string(id) + ", which does not exist");
      }
    }
    if (a == b) fail(where + " joins node " + std::to_string(a) + " to itself");
    if (!seen.insert({int(std::min(a, b)), int(std::max(a, b))}).second) {
      fail(where + " repeats the edge (" + std::to_string(a) + "," + std::to_string(b) + ")");
    }
    truth.edges.push_back(Edge{int(a), int(b)});
  }
  return truth;
}

}  // namespace angiomesh::phantom
