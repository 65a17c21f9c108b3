// `angiomesh phantom --preset NAME --out FILE`: a procedural vessel phantom (core/phantom) written
// as a volume, plus its ground truth (centre lines and radii) as JSON.
#include "commands.h"

#include "angiomesh/phantom/phantom.h"
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"

#include <nlohmann/json.hpp>

#include <fstream>
#include <iostream>
#include <map>
#include <memory>
#include <string>

namespace angiomesh::cli {
namespace {

struct PhantomArgs {
  std::string preset = "tree";
  std::string out;
  std::string truth;
  phantom::Options options;
};

int junction_count(const phantom::Truth& truth) {
  std::map<int, int> degree;
  for (const phantom::Edge& e : truth.edges) {
    ++degree[e.a];
    ++degree[e.b];
  }
  int junctions = 0;
  for (const auto& [id, d] : degree) junctions += d >= 3 ? 1 : 0;
  return junctions;
}

// The contract's to_json plus what a reader of the file needs to line it up with the volume;
// truth_from_json ignores the extra keys.
nlohmann::json truth_json(const phantom::Phantom& p, const phantom::Options& options) {
  nlohmann::json json = phantom::to_json(p.truth);
  json["preset"] = phantom::to_string(options.preset);
  json["seed"] = options.seed;
  json["dims"] = {p.volume.dims[0], p.volume.dims[1], p.volume.dims[2]};
  json["spacing"] = {p.volume.spacing[0], p.volume.spacing[1], p.volume.spacing[2]};
  json["origin"] = {p.volume.origin[0], p.volume.origin[1], p.volume.origin[2]};
  nlohmann::json seeds = nlohmann::json::array();
  for (const Eigen::Vector3i& s : p.suggested_seeds) seeds.push_back({s.x(), s.y(), s.z()});
  json["suggested_seeds"] = seeds;
  return json;
}

void run(PhantomArgs args) {
  args.options.preset = phantom::parse_preset(args.preset);
  // Open the truth file first so that a bad path fails before the (slower) volume is written.
  std::ofstream truth_file;
  if (!args.truth.empty()) {
    truth_file.open(args.truth);
    if (!truth_file) throw InvalidInput("phantom", "cannot open '" + args.truth + "' for writing");
  }
  const phantom::Phantom p = phantom::generate(args.options);
  volume::write(p.volume, args.out);
  if (!args.truth.empty()) {
    truth_file << truth_json(p, args.options).dump(1) << "\n";
    truth_file.close();
    if (!truth_file) throw InvalidInput("phantom", "writing '" + args.truth + "' failed");
  }
  const Eigen::Vector3i seed =
      p.suggested_seeds.empty() ? Eigen::Vector3i::Zero() : p.suggested_seeds.front();
  std::cout << "phantom " << phantom::to_string(args.options.preset) << ": " << p.volume.dims[0]
            << " x " << p.volume.dims[1] << " x " << p.volume.dims[2] << " voxels at "
            << p.volume.spacing[0] << " mm, " << p.truth.nodes.size() << " nodes, "
            << p.truth.edges.size() << " edges, " << junction_count(p.truth)
            << " junctions; seed voxel " << seed.x() << " " << seed.y() << " " << seed.z()
            << "\nwrote " << args.out << (args.truth.empty() ? "" : " and " + args.truth) << "\n";
}

}  // namespace

void add_phantom_command(CLI::App& app) {
  auto args = std::make_shared<PhantomArgs>();
  std::string names;
  for (const auto& n : phantom::preset_names()) names += (names.empty() ? "" : ", ") + n;
  CLI::App* cmd = app.add_subcommand(
      "phantom",
      "Write a procedural vessel-tree phantom volume with its ground truth (centre "
      "lines, radii) for tests and demos");
  cmd->add_option("--preset", args->preset, "Phantom: " + names)->capture_default_str();
  cmd->add_option("--out,-o", args->out, "Output volume (.nii, .nii.gz, .nrrd, .nhdr, .mha, .mhd)")
      ->required();
  cmd->add_option("--truth", args->truth,
                  "Also write the ground truth as JSON: nodes (id, position mm, radius mm), edges, "
                  "plus preset, seed, dims, spacing, origin, suggested_seeds (voxel indices)");
  cmd->add_option("--seed", args->options.seed, "Random seed (noise, blobs, paper-scale layout)")
      ->capture_default_str();
  cmd->add_option("--noise", args->options.noise_sigma,
                  "Gaussian noise std-dev, in units of the vessel contrast (0.8)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  cmd->add_option("--bias", args->options.bias,
                  "Linear intensity ramp along the volume diagonal, fraction of the contrast")
      ->capture_default_str();
  cmd->add_option("--blobs", args->options.blobs,
                  "Bright spherical non-vessel blobs, placed away from the vessels")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  cmd->add_option("--spacing", args->options.spacing,
                  "Voxel size in mm (isotropic); 0 = the preset's default (0.5)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  cmd->callback([args] { run(*args); });
}

}  // namespace angiomesh::cli
