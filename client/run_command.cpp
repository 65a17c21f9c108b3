// `angiomesh run`: the whole pipeline in-process, without a server.
#include "commands.h"
#include "progress_display.h"

#include "angiomesh/mesh/io.h"
#include "angiomesh/phantom/phantom.h"
#include "angiomesh/pipeline/pipeline.h"
#include "angiomesh/skeleton/skeleton.h"
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"

#include <nlohmann/json.hpp>
#include <csignal>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <sstream>

namespace angiomesh::cli {
namespace {

struct RunArgs {
  std::string input;
  std::vector<std::string> seeds, seeds_mm, sets;
  std::string config, until, output, intermediates, report;
  uint64_t phantom_seed = 1;
  double phantom_noise = 0;
  bool quiet = false;
};

std::string two_digits(int n) {
  std::ostringstream os;
  os << std::setw(2) << std::setfill('0') << n;
  return os.str();
}

void write_artifact(const pipeline::Artifact& a, const std::filesystem::path& dir) {
  const std::string base = two_digits(a.number) + "-" + a.stage;
  switch (a.kind) {
    case pipeline::Artifact::Kind::kMesh:
      mesh::write(*a.mesh, dir / (base + ".ply"));
      if (!a.json.is_null()) std::ofstream(dir / (base + ".json")) << a.json.dump(2);
      break;
    case pipeline::Artifact::Kind::kVolume: volume::write(*a.volume, dir / (base + ".nii.gz")); break;
    case pipeline::Artifact::Kind::kJson:
      std::ofstream(dir / (base + ".json")) << a.json.dump(2);
      if (a.stage == "skeleton")  // also as a VTK polyline with radii, for ParaView
        std::ofstream(dir / (base + ".vtk")) << skeleton::to_vtk(skeleton::from_json(a.json));
      break;
  }
}

std::string summary(const nlohmann::json& stats) {
  std::ostringstream os;
  int shown = 0;
  for (const auto& [k, v] : stats.items()) {
    if (!v.is_primitive() || shown == 4) continue;
    os << (shown++ ? ", " : "") << k << "=" << v.dump();
  }
  return os.str();
}

pipeline::Params params_from(const RunArgs& args) {
  pipeline::Params params;
  if (!args.config.empty()) {
    std::ifstream in(args.config);
    if (!in) throw InvalidInput("params", "cannot open config file " + args.config);
    nlohmann::json j;
    try {
      in >> j;
    } catch (const nlohmann::json::exception& e) {
      throw InvalidInput("params", args.config + ": " + e.what());
    }
    pipeline::apply_json(params, j);
  }
  for (const auto& kv : args.sets) {
    const auto eq = kv.find('=');
    if (eq == std::string::npos) throw InvalidInput("params", "--set '" + kv + "' is not key=value");
    pipeline::apply(params, kv.substr(0, eq), kv.substr(eq + 1));
  }
  if (!args.seeds.empty() || !args.seeds_mm.empty()) params.seeds.clear();
  for (const auto& s : args.seeds)
    params.seeds.push_back(pipeline::parse_seed(s, pipeline::Seed::Kind::kVoxel));
  for (const auto& s : args.seeds_mm)
    params.seeds.push_back(pipeline::parse_seed(s, pipeline::Seed::Kind::kPhysical));
  return params;
}

CancelToken* g_cancel = nullptr;
extern "C" void on_interrupt(int) {
  if (g_cancel) g_cancel->cancel();
}

void run(const RunArgs& args) {
  const pipeline::Params params = params_from(args);
  pipeline::Input input;
  if (args.input.rfind("phantom:", 0) == 0) {
    phantom::Options po;
    po.preset = phantom::parse_preset(args.input.substr(8));
    po.seed = args.phantom_seed;
    po.noise_sigma = args.phantom_noise;
    input.volume = std::make_shared<Volume>(phantom::generate(po).volume);
    input.path = args.input;
  } else {
    input.path = args.input;
  }
  if (!args.intermediates.empty()) std::filesystem::create_directories(args.intermediates);

  ProgressDisplay display(args.quiet);
  pipeline::Callbacks callbacks;
  callbacks.stage_started = [&](const std::string& s, int n, int c) { display.stage_started(s, n, c); };
  callbacks.progress = [&](const std::string& s, double f, std::string_view m) {
    display.progress(s, f, m);
  };
  callbacks.stage_finished = [&](const pipeline::StageReport& r) {
    display.stage_finished(r.name, r.seconds, summary(r.stats));
  };
  if (!args.intermediates.empty())
    callbacks.artifact = [&](const pipeline::Artifact& a) { write_artifact(a, args.intermediates); };

  CancelToken cancel;
  g_cancel = &cancel;
  std::signal(SIGINT, on_interrupt);
  pipeline::RunOptions options;
  options.until = args.until;
  const auto result = pipeline::run(input, params, options, callbacks, cancel);
  g_cancel = nullptr;

  if (!args.output.empty()) {
    if (!result.mesh)
      throw InvalidInput("run", "-o needs a mesh, but the run stopped at '" + result.last_stage +
                                    "' before any mesh was made");
    mesh::write(*result.mesh, args.output);
    display.message("wrote " + args.output);
  }
  if (!args.report.empty()) {
    std::ofstream out(args.report);
    if (!out) throw InvalidInput("run", "cannot write report " + args.report);
    out << result.report.dump(2) << "\n";
  }
  if (result.report.contains("result") && !result.report["result"].empty()) {
    const auto& r = result.report["result"];
    std::cout << "mesh: " << r.value("vertices", 0) << " vertices, " << r.value("faces", 0)
              << " faces, genus " << r.value("genus", nlohmann::json()).dump() << ", closed "
              << r.value("closed", false) << ", manifold " << r.value("manifold", false) << "\n";
  }
}

}  // namespace

void add_run_command(CLI::App& app) {
  auto args = std::make_shared<RunArgs>();
  std::string stages;
  for (const auto& s : pipeline::stage_names()) stages += (stages.empty() ? "" : ", ") + s;
  std::string keys;
  for (const auto& [k, d] : pipeline::describe_params()) keys += "\n    " + k + ": " + d;
  auto* cmd = app.add_subcommand(
      "run", "Run the pipeline in-process on a volume (or 'phantom:NAME' for a generated phantom)");
  cmd->footer("Stages: " + stages + "\nParameters (--set key=value):" + keys);
  cmd->add_option("input", args->input,
                  "Volume file (.nii/.nii.gz/.nrrd/.nhdr/.mha/.mhd/.vtk), DICOM folder, or "
                  "phantom:tree|loop|kissing|tortuous|stenosis|paper-scale")
      ->required();
  cmd->add_option("--seed", args->seeds, "Seed voxel i,j,k (repeatable)");
  cmd->add_option("--seed-mm", args->seeds_mm, "Seed point x,y,z in mm, the volume's LPS frame");
  cmd->add_option("--until", args->until, "Last stage to run (" + stages + ")");
  cmd->add_option("-o,--output", args->output, "Write the mesh (.ply .obj .off .vtk .vtp .stl)");
  cmd->add_option("--intermediates", args->intermediates,
                  "Write each finished stage's artifact as DIR/NN-stage.ext");
  cmd->add_option("--report", args->report, "Write the JSON run report");
  cmd->add_option("--set", args->sets, "Pipeline parameter key=value (repeatable)");
  cmd->add_option("--config", args->config, "JSON file with pipeline parameters");
  cmd->add_option("--phantom-seed", args->phantom_seed, "Random seed for phantom: inputs");
  cmd->add_option("--phantom-noise", args->phantom_noise, "Noise sigma for phantom: inputs");
  cmd->add_flag("-q,--quiet", args->quiet, "No progress output");
  cmd->callback([args] { run(*args); });
}

}  // namespace angiomesh::cli
