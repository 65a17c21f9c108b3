// angiomesh-bench: runs the pipeline on a benchmark case and writes a JSON report per stage
// (seconds, peak RSS, counts, quality), with ITK's topology-checked fast marching side by side.
// Run one case per process so peak RSS belongs to that case (bench/run does that).
#include "itk_fast_marching.h"

#include "angiomesh/mesh/report.h"
#include "angiomesh/phantom/phantom.h"
#include "angiomesh/pipeline/pipeline.h"
#include "angiomesh/util/error.h"
#include "angiomesh/volume/io.h"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>
#include <fstream>
#include <iostream>

namespace {

using namespace angiomesh;

nlohmann::json run_case(const std::string& name, const std::filesystem::path& data, bool with_itk,
                        const std::string& until, const pipeline::Params& params) {
  pipeline::Input input;
  if (name.rfind("phantom:", 0) == 0) {
    phantom::Options o;
    o.preset = phantom::parse_preset(name.substr(8));
    input.volume = std::make_shared<Volume>(phantom::generate(o).volume);
    input.path = name;
  } else {
    input.path = data / name;
    if (!std::filesystem::exists(input.path))
      return {{"case", name}, {"skipped", "not found: " + input.path.string()}};
  }
  std::shared_ptr<const Volume> normalized;
  std::shared_ptr<const PolygonSoup> conditioned, tubes;
  pipeline::Callbacks callbacks;
  callbacks.artifact = [&](const pipeline::Artifact& a) {
    if (a.stage == "volume") normalized = a.volume;
    if (a.stage == "conditioning") conditioned = a.mesh;
    if (a.stage == "tubes") tubes = a.mesh;
  };
  pipeline::RunOptions options;
  options.until = until;
  const auto result = pipeline::run(input, params, options, callbacks);
  nlohmann::json report = result.report;
  report["case"] = name;
  double ours_seconds = 0, ours_cpu = 0;
  for (const auto& s : result.stages)
    if (s.name == "levelset" || s.name == "isosurface") {
      ours_seconds += s.seconds;
      ours_cpu += s.cpu_seconds;
    }
  // The tubes on their own (the anisotropy comparison of issue 6): faces and their distance to the
  // conditioned surface they replace.
  if (tubes && conditioned && !tubes->faces.empty()) {
    const auto d = mesh::distance(*tubes, *conditioned);
    int64_t quads = 0;
    for (const auto& f : tubes->faces) quads += f.size() == 4;
    report["tubes_quality"] = {{"faces", tubes->faces.size()},
                               {"quads", quads},
                               {"quad_ratio", double(quads) / double(tubes->faces.size())},
                               {"hausdorff_to_conditioned", d.hausdorff_to_ref},
                               {"mean_to_conditioned", d.mean_to_ref}};
  }
  report["levelset_isosurface_seconds"] = ours_seconds;
  report["levelset_isosurface_cpu_seconds"] = ours_cpu;
  if (with_itk && normalized) {
    const auto& ls = result.stages.at(1).stats;
    std::vector<std::array<int, 3>> seeds;
    for (const auto& s : ls["seeds"]) seeds.push_back({s[0].get<int>(), s[1].get<int>(), s[2].get<int>()});
    const double level = ls["level"].get<double>();
    const auto& sp = normalized->spacing;
    const auto itk = bench::itk_fast_marching(normalized->dims, {sp.x(), sp.y(), sp.z()},
                                              normalized->data, seeds, level, params.cost_min);
    const double ours_levelset = result.stages.at(1).seconds;
    const double ours_levelset_cpu = result.stages.at(1).cpu_seconds;
    report["itk_fast_marching"] = {
        {"seconds", itk.seconds},
        {"cpu_seconds", itk.cpu_seconds},
        {"ours_levelset_cpu_seconds", ours_levelset_cpu},
        {"speedup_levelset_cpu", ours_levelset_cpu > 0 ? itk.cpu_seconds / ours_levelset_cpu : 0.0},
        {"reached_voxels", itk.reached},
        {"voxels_per_second", itk.seconds > 0 ? double(itk.reached) / itk.seconds : 0.0},
        {"ours_levelset_seconds", ours_levelset},
        {"ours_conquered_voxels", ls["conquered_voxels"]},
        {"speedup_levelset", ours_levelset > 0 ? itk.seconds / ours_levelset : 0.0},
        {"speedup_levelset_isosurface", ours_seconds > 0 ? itk.seconds / ours_seconds : 0.0}};
  }
  return report;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"angiomesh-bench: stage timings, memory and quality on one benchmark case"};
  std::string name = "phantom:paper-scale", out, until;
  std::string data = "../shared/data";
  bool no_itk = false;
  app.add_option("--case", name, "phantom:NAME or a path relative to --data");
  app.add_option("--data", data, "The shared data folder");
  app.add_option("--out", out, "Write the JSON report here (default: stdout)");
  app.add_option("--until", until, "Last stage to run");
  app.add_flag("--no-itk", no_itk, "Skip the ITK fast-marching baseline");
  std::vector<std::string> sets;
  app.add_option("--set", sets, "Pipeline parameter key=value (repeatable)");
  CLI11_PARSE(app, argc, argv);
  spdlog::set_level(spdlog::level::warn);
  try {
    pipeline::Params params;
    for (const auto& kv : sets) {
      const auto eq = kv.find('=');
      if (eq == std::string::npos) throw InvalidInput("bench", "--set expects key=value, got " + kv);
      pipeline::apply(params, kv.substr(0, eq), kv.substr(eq + 1));
    }
    auto report = run_case(name, data, !no_itk, until, params);
    report["set"] = sets;
    if (out.empty()) std::cout << report.dump(2) << "\n";
    else std::ofstream(out) << report.dump(2) << "\n";
  } catch (const angiomesh::Error& e) {
    std::cerr << "angiomesh-bench: " << e.what() << "\n";
    return 2;
  }
  return 0;
}
