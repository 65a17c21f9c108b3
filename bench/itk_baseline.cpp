// angiomesh-itk-baseline: ITK's topology-checked fast marching alone, in a process of its own with
// glibc's allocator, as a program built on ITK runs it. angiomesh-bench times ITK in its own
// process, which runs on angiomesh's tuned allocator (tcmalloc on transparent huge pages,
// core/util/allocator.h); that makes ITK's filter about 1.7× faster on these virtual machines,
// since most of its time there goes to faulting in fresh memory. This program links neither, so
// bench/run can report both baselines. The volume is normalised as the pipeline does it, and the
// seeds, level and voxel count come from angiomesh-bench's report.
#include "cases.h"
#include "itk_fast_marching.h"

#include "angiomesh/util/error.h"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>
#include <algorithm>
#include <fstream>
#include <iostream>
#include <limits>
#include <sstream>

namespace {

using namespace angiomesh;

std::array<int, 3> parse_voxel(const std::string& text) {
  std::array<int, 3> v{};
  char c1 = 0, c2 = 0;
  std::istringstream in(text);
  if (!(in >> v[0] >> c1 >> v[1] >> c2 >> v[2]) || c1 != ',' || c2 != ',' || !in.eof())
    throw InvalidInput("itk-baseline", "--seed expects i,j,k, got '" + text + "'");
  return v;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"angiomesh-itk-baseline: ITK's fast marching (TopologyCheck Strict) on its own"};
  std::string name = "phantom:paper-scale", data = "../shared/data", out;
  std::vector<std::string> seed_texts;
  double level = 0;
  int64_t count = 0;
  int repeat = 3;
  bool whole = false;
  app.add_option("--case", name, "phantom:NAME or a path relative to --data");
  app.add_option("--data", data, "The shared data folder");
  app.add_option("--seed", seed_texts, "Seed voxel i,j,k (repeatable)")->required();
  app.add_option("--level", level, "Stopping arrival time t");
  app.add_option("--count", count, "Stop once this many voxels are alive instead");
  app.add_flag("--whole-volume", whole, "March until nothing is left to conquer");
  app.add_option("--repeat", repeat, "Runs (the fastest is reported)")->check(CLI::Range(1, 100));
  app.add_option("--out", out, "Write the JSON report here (default: stdout)");
  CLI11_PARSE(app, argc, argv);
  spdlog::set_level(spdlog::level::warn);
  try {
    if (!whole && count <= 0 && !(level > 0))
      throw InvalidInput("itk-baseline", "give --level > 0, --count > 0 or --whole-volume");
    if (whole) level = double(std::numeric_limits<float>::max());
    std::vector<std::array<int, 3>> seeds;
    for (const auto& s : seed_texts) seeds.push_back(parse_voxel(s));
    const pipeline::Params params;
    const auto normalized = bench::normalized_volume(bench::case_input(name, data), params);
    for (const auto& s : seeds)
      if (!normalized->contains(s[0], s[1], s[2]))
        throw InvalidInput("itk-baseline", "a seed lies outside the volume");
    const auto& sp = normalized->spacing;
    bench::ItkFastMarchingResult best;
    best.seconds = std::numeric_limits<double>::infinity();
    for (int n = 0; n < repeat; ++n) {
      const auto r =
          bench::itk_fast_marching(normalized->dims, {sp.x(), sp.y(), sp.z()}, normalized->data,
                                   seeds, level, params.cost_min, whole ? 0 : count);
      if (r.seconds < best.seconds) best = r;
    }
    const nlohmann::json report{
        {"case", name},
        {"allocator", "glibc"},
        {"level", level},
        {"target_alive", whole ? 0 : count},
        {"whole_volume", whole},
        {"repeat", repeat},
        {"seconds", best.seconds},
        {"cpu_seconds", best.cpu_seconds},
        {"alive_voxels", best.alive},
        {"reached_voxels", best.reached},
        {"voxels_per_second", best.seconds > 0 ? double(best.alive) / best.seconds : 0.0}};
    if (out.empty())
      std::cout << report.dump(2) << "\n";
    else
      std::ofstream(out) << report.dump(2) << "\n";
  } catch (const angiomesh::Error& e) {
    std::cerr << "angiomesh-itk-baseline: " << e.what() << "\n";
    return 2;
  }
  return 0;
}
